"""The capture folder: what the simulator writes and the evaluator reads.

A capture is a folder holding

``color.png``
    8-bit RGB or grayscale; markers are detected on it (an IR frame qualifies).
``depth.png``
    16-bit, pixel-aligned with ``color.png``; value x ``depth_scale`` = z in
    metres, 0 = no data.
``intrinsics.json``
    ``{width, height, fx, fy, ppx, ppy, depth_scale}`` and optionally ``model``
    and ``coeffs`` (pyrealsense2 names).
``truth.json`` (synthetic captures only)
    ``R_camera_from_fixture`` (3x3), ``t_camera_from_fixture_mm`` (3), the
    camera and noise model with its parameters, and the seed.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from depthfix.camera import Intrinsics, load_intrinsics
from depthfix.errors import DepthfixError

__all__ = ["Capture", "read_capture", "write_capture"]

COLOR_FILE = "color.png"
DEPTH_FILE = "depth.png"
INTRINSICS_FILE = "intrinsics.json"
TRUTH_FILE = "truth.json"


@dataclass(frozen=True)
class Capture:
    """One frame: image, depth and intrinsics.

    Attributes
    ----------
    color : (h, w, 3) uint8 RGB or (h, w) uint8
        The image markers are detected on.
    depth_mm : (h, w) float, mm
        z per pixel, NaN where there is no data. ``None`` for a capture that
        carries a point cloud instead (the published layout).
    intrinsics : Intrinsics
    truth : dict or None
        The contents of ``truth.json`` for synthetic captures.
    points_mm : (n, 3) float, mm, optional
        A camera-frame point cloud, for the published layout.
    source : Path or None
        The folder or file the capture was read from.
    """

    color: np.ndarray
    depth_mm: np.ndarray | None
    intrinsics: Intrinsics
    truth: dict[str, Any] | None = None
    points_mm: np.ndarray | None = None
    source: Path | None = None

    @property
    def gray(self) -> np.ndarray:
        """(h, w) uint8: the image as grayscale."""
        if self.color.ndim == 2:
            return self.color
        return cv2.cvtColor(self.color, cv2.COLOR_RGB2GRAY)

    def points(self) -> np.ndarray:
        """(n, 3) float, mm: the valid camera-frame points of the capture."""
        if self.points_mm is not None:
            return self.points_mm
        assert self.depth_mm is not None
        xyz = self.intrinsics.deproject(self.depth_mm).reshape(-1, 3)
        return xyz[np.isfinite(xyz[:, 2])]


def read_image(path: Path) -> np.ndarray:
    """Read an 8-bit image as RGB (h, w, 3) or grayscale (h, w), with a clear error."""
    if not path.is_file():
        raise DepthfixError(f"image {path} not found")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DepthfixError(f"cannot read image {path}", hint="it must be a PNG or JPEG file")
    if img.dtype != np.uint8:
        raise DepthfixError(f"image {path} is {img.dtype}, not 8-bit", hint="save the colour or IR frame as 8-bit")
    if img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    elif img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return img


def read_capture(folder: str | Path, depth_scale: float | None = None) -> Capture:
    """Read a capture folder (see the module docstring), checking every file.

    Parameters
    ----------
    folder : path
        The capture folder.
    depth_scale : float, optional
        Metres per depth unit, overriding ``intrinsics.json``.

    Raises
    ------
    DepthfixError
        For a missing or unreadable file, mismatched sizes, absurd intrinsics,
        an implausible depth scale or an all-zero depth image.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise DepthfixError(f"capture folder {folder} not found")
    missing = [f for f in (COLOR_FILE, DEPTH_FILE, INTRINSICS_FILE) if not (folder / f).is_file()]
    if missing:
        raise DepthfixError(f"capture {folder} lacks {', '.join(missing)}",
                            hint="a capture folder holds color.png, depth.png and intrinsics.json")
    intr = load_intrinsics(folder / INTRINSICS_FILE, depth_scale=depth_scale)
    color = read_image(folder / COLOR_FILE)
    raw = cv2.imread(str(folder / DEPTH_FILE), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise DepthfixError(f"cannot read depth image {folder / DEPTH_FILE}")
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise DepthfixError(f"depth image {folder / DEPTH_FILE} must be single-channel 16-bit, "
                            f"got {raw.dtype} with shape {raw.shape}")
    if color.shape[:2] != raw.shape:
        raise DepthfixError(f"color.png is {color.shape[1]}x{color.shape[0]} but depth.png is "
                            f"{raw.shape[1]}x{raw.shape[0]}", hint="depth must be aligned to the colour frame")
    if (intr.height, intr.width) != raw.shape:
        raise DepthfixError(f"intrinsics say {intr.width}x{intr.height} but the images are "
                            f"{raw.shape[1]}x{raw.shape[0]}", hint="use the intrinsics of the aligned stream")
    valid = raw > 0
    if not valid.any():
        raise DepthfixError(f"depth image {folder / DEPTH_FILE} is all zero (no data)",
                            hint="was the depth stream enabled and aligned?")
    depth_mm = np.where(valid, raw.astype(np.float64) * (intr.depth_scale * 1000.0), np.nan)
    median_mm = float(np.nanmedian(depth_mm))
    if not 50.0 <= median_mm <= 20_000.0:
        raise DepthfixError(
            f"depth_scale {intr.depth_scale} puts the median depth at {median_mm:.1f} mm, which is implausible",
            hint="RealSense uses 0.001 m per unit; depthfix's simulator uses 0.0001")
    truth = None
    if (folder / TRUTH_FILE).is_file():
        try:
            truth = json.loads((folder / TRUTH_FILE).read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise DepthfixError(f"cannot read {folder / TRUTH_FILE}: {exc}") from None
    return Capture(color=color, depth_mm=depth_mm, intrinsics=intr, truth=truth, source=folder)


def write_capture(folder: Path, color: np.ndarray, depth_mm: np.ndarray, intrinsics: Intrinsics,
                  truth: dict[str, Any] | None = None) -> None:
    """Write a capture into an existing (temporary) folder.

    Parameters
    ----------
    folder : Path
        Destination; use :func:`depthfix.atomic.atomic_directory` around it.
    color : (h, w, 3) uint8 RGB or (h, w) uint8
    depth_mm : (h, w) float, mm
        NaN or 0 for no data; quantised with ``intrinsics.depth_scale``.
    intrinsics : Intrinsics
    truth : dict, optional
        Written as ``truth.json``.
    """
    h, w = depth_mm.shape
    if color.shape[:2] != (h, w) or (intrinsics.height, intrinsics.width) != (h, w):
        raise ValueError("color, depth and intrinsics must have the same size")
    units = np.nan_to_num(depth_mm, nan=0.0) / (intrinsics.depth_scale * 1000.0)
    if np.nanmax(units, initial=0) > 65535:
        raise DepthfixError(f"depth exceeds the 16-bit range at depth_scale {intrinsics.depth_scale}",
                            hint="use a larger --depth-scale")
    depth_u16 = np.rint(units).astype(np.uint16)
    bgr = color if color.ndim == 2 else cv2.cvtColor(color, cv2.COLOR_RGB2BGR)
    cv2.imwrite(str(folder / COLOR_FILE), bgr)
    cv2.imwrite(str(folder / DEPTH_FILE), depth_u16)
    for name, obj in ((INTRINSICS_FILE, intrinsics.to_json()), (TRUTH_FILE, truth)):
        if obj is not None:
            (folder / name).write_text(json.dumps(obj, indent=2, sort_keys=True) + "\n", encoding="utf-8")
