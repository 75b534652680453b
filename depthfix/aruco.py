"""ArUco dictionaries and marker bit patterns, by OpenCV name.

The sticker sheet, the simulator's painted markers and the evaluator's
detector all take their bits from here, so that a marker is drawn, rendered
and detected from one definition.
"""

from __future__ import annotations

import cv2
import numpy as np

from depthfix.errors import DepthfixError

__all__ = ["dictionary", "dictionary_size", "marker_cells", "validate_marker_id"]


def _names() -> list[str]:
    return sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_") and "ARUCO_MIP" not in n)


def dictionary(name: str) -> cv2.aruco.Dictionary:
    """Return OpenCV's predefined dictionary ``name`` (e.g. ``"DICT_4X4_1000"``)."""
    code = getattr(cv2.aruco, name, None) if name.startswith("DICT_") else None
    if not isinstance(code, int):
        raise DepthfixError(
            f"unknown marker dictionary {name!r}",
            hint="use an OpenCV name such as DICT_4X4_1000; known: " + ", ".join(_names()),
        )
    return cv2.aruco.getPredefinedDictionary(code)


def dictionary_size(name: str) -> int:
    """Number of markers in dictionary ``name``."""
    return int(dictionary(name).bytesList.shape[0])


def validate_marker_id(name: str, marker_id: int) -> None:
    """Raise :class:`DepthfixError` unless ``marker_id`` exists in dictionary ``name``."""
    n = dictionary_size(name)
    if not 0 <= int(marker_id) < n:
        raise DepthfixError(
            f"marker id {marker_id} is not in {name}, which has ids 0 to {n - 1}",
            hint="choose ids in range, or another dictionary",
        )


def marker_cells(name: str, marker_id: int) -> np.ndarray:
    """Cells of a marker including its black border.

    Returns
    -------
    (k + 2, k + 2) bool
        ``True`` where the cell is white. Row 0 is the marker's own top edge
        and column 0 its left edge, as in ``cv2.aruco.generateImageMarker``.
    """
    validate_marker_id(name, marker_id)
    d = dictionary(name)
    bits = cv2.aruco.Dictionary.getBitsFromByteList(d.bytesList[int(marker_id)].reshape(1, -1, 4), d.markerSize)
    k = d.markerSize
    cells = np.zeros((k + 2, k + 2), dtype=bool)
    cells[1:-1, 1:-1] = bits.astype(bool)
    return cells
