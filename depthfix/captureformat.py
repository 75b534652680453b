"""What every capture layout shares: the frame type, the file names and the layout entry.

:mod:`depthfix.capture` holds the registry of layouts (single frame, sequence,
published) and finds a capture's layout; each layout's module
(:mod:`depthfix.capture` for the single frame, :mod:`depthfix.sequence`,
:mod:`depthfix.published`) builds its :class:`CaptureLayout` from the pieces
here, so no layout imports the registry that lists it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from depthfix.camera import Intrinsics
from depthfix.errors import DepthfixError
from depthfix.images import read_image_file
from depthfix.pose import Truth, read_truth

__all__ = [
    "CAMERA_MATRIX_FILE",
    "CAPTURE_FILE",
    "COLOR_FILE",
    "DEPTH_FILE",
    "FRAMES_DIR",
    "INTRINSICS_FILE",
    "TRUTH_FILE",
    "Capture",
    "CaptureFiles",
    "CaptureLayout",
    "depth_to_mm",
    "read_frame_folder",
    "read_frame_images",
    "read_image",
]

COLOR_FILE = "color.png"
DEPTH_FILE = "depth.png"
INTRINSICS_FILE = "intrinsics.json"
TRUTH_FILE = "truth.json"
CAPTURE_FILE = "capture.json"
FRAMES_DIR = "frames"
CAMERA_MATRIX_FILE = "camera_matrix.json"

_PLAUSIBLE_MEDIAN_MM = (50.0, 20_000.0)
_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


@dataclass(frozen=True, eq=False)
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
    truth : Truth or None
        ``truth.json`` of a synthetic capture.
    points_mm : (n, 3) float, mm, optional
        A camera-frame point cloud, for the published layout.
    source : Path or None
        The folder or file the capture was read from.
    timestamp_s : float or None
        When the frame was taken (sequence frames), seconds.
    """

    color: np.ndarray = field(repr=False)
    depth_mm: np.ndarray | None = field(repr=False)
    intrinsics: Intrinsics
    truth: Truth | None = None
    points_mm: np.ndarray | None = field(default=None, repr=False)
    source: Path | None = None
    timestamp_s: float | None = None

    @property
    def gray(self) -> np.ndarray:
        """(h, w) uint8: the image as grayscale."""
        if self.color.ndim == 2:
            return self.color
        import cv2

        return cv2.cvtColor(self.color, cv2.COLOR_RGB2GRAY)

    def points(self) -> np.ndarray:
        """(n, 3) float, mm: the valid camera-frame points of the capture."""
        if self.points_mm is not None:
            return self.points_mm
        if self.depth_mm is None:
            raise ValueError("the capture has neither depth nor points")
        xyz = self.intrinsics.deproject(self.depth_mm).reshape(-1, 3)
        return xyz[np.isfinite(xyz[:, 2])]


@dataclass(frozen=True)
class CaptureFiles:
    """The files a capture consists of (see the module docstring).

    Attributes
    ----------
    kind : {"frame", "sequence", "published"}
    root : Path
        The capture folder (published layout: the folder of the PLY).
    files : dict
        ``{role: path}`` of every file of the capture (or of the one frame
        asked for): what an evaluation records and hashes. Roles are file
        names relative to ``root`` (``color.png``, ``frames/000003/depth.png``),
        or ``image``, ``ply`` and ``intrinsics`` for the published layout.
    frames : tuple of str
        Sequence: the frame folder names, in order; empty otherwise.
    frame : str or None
        Sequence: the one frame the files were limited to.
    """

    kind: str
    root: Path
    files: dict[str, Path]
    frames: tuple[str, ...] = ()
    frame: str | None = None


@dataclass(frozen=True)
class CaptureLayout:
    """One capture layout: an entry of :data:`depthfix.capture.LAYOUTS`.

    Attributes
    ----------
    name : str
        The layout's name (``frame``, ``sequence``,
        ``published``), recorded as ``result.json``'s ``inputs`` layout.
    sniff : callable
        ``sniff(folder, names) -> bool``: whether ``folder``, whose file names
        are ``names``, is a capture of this layout.
    files : callable
        ``files(path, frame=None, image=None, intrinsics=None) -> CaptureFiles``:
        the files of the capture at ``path`` (a folder this layout sniffed, or
        the published layout's ``.ply``), checked to be there.
    reader : callable
        ``reader(found, depth_scale) -> Capture``: read the capture whose files
        are ``found`` (a sequence: the frame ``found.frame``, else frame 0);
        ``depth_scale`` is the user's override or None.
    """

    name: str
    sniff: Callable[[Path, Iterable[str]], bool] = field(repr=False)
    files: Callable[..., CaptureFiles] = field(repr=False)
    reader: Callable[[CaptureFiles, float | None], Capture] = field(repr=False)


def read_image(path: str | Path) -> np.ndarray:
    """Read an 8-bit image as RGB (h, w, 3) or grayscale (h, w), with a clear error."""
    return read_image_file(path, depth=8)


def depth_to_mm(raw: np.ndarray, depth_scale: float) -> np.ndarray:
    """16-bit depth units to millimetres, NaN for 0 (no data).

    Parameters
    ----------
    raw : (h, w) uint16
    depth_scale : float
        Metres per unit.

    Returns
    -------
    (h, w) float, mm

    Examples
    --------
    >>> depth_to_mm(np.array([[0, 1000, 65535]], dtype=np.uint16), 0.0001).tolist()
    [[nan, 100.0, 6553.5]]
    """
    out = np.multiply(raw, depth_scale * 1000.0, dtype=np.float64)  # np.where(raw > 0, raw * s, nan)'s numbers
    np.copyto(out, np.nan, where=raw == 0)
    return out


def _median_mm(raw: np.ndarray, depth_scale: float) -> float:
    """The median of the valid (non-zero) raw units, in mm: ``np.median(raw[raw > 0]) * depth_scale * 1000``."""
    return float(np.median(raw[raw > 0])) * depth_scale * 1000.0


def _median_inside(raw: np.ndarray, valid: int, depth_scale: float, lo_mm: float, hi_mm: float) -> bool:
    """Whether :func:`_median_mm` lies inside ``[lo_mm, hi_mm]`` for sure, told by counts alone.

    True when both middle order statistics of the ``valid`` non-zero units lie
    a whole unit inside the bounds (so the median does, with room to spare for
    the scaling's round-off); False means "not known", and the caller computes
    the median. Three counts over the image cost a fifth of the median's partition.

    >>> raw = np.array([[0, 6000, 6100], [6200, 0, 6300]], dtype=np.uint16)
    >>> _median_inside(raw, 4, 0.0001, 50.0, 20_000.0), _median_inside(raw, 4, 0.0001, 700.0, 20_000.0)
    (True, False)
    """
    unit_mm = depth_scale * 1000.0
    a = max(1, math.ceil(lo_mm / unit_mm) + 1)  # units safely inside, within the 16 bits
    b = min(65535, math.floor(hi_mm / unit_mm) - 1)
    if not a <= b:
        return False
    lower, upper = (valid - 1) // 2, valid // 2  # the middle order statistics' ranks among the valid units
    below = int(np.count_nonzero(raw < a)) - (raw.size - valid)  # valid units under a
    above = int(np.count_nonzero(raw > b))
    return below <= lower and above <= valid - 1 - upper


def _both(first: Callable[[], np.ndarray], second: Callable[[], np.ndarray],
          overlap: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """``(first(), second())``; with ``overlap``, ``first`` in a thread meanwhile (a PNG's decoding releases the GIL).

    ``first``'s error is raised before ``second``'s, as if they had run one after the other.
    """
    if not overlap:
        done = first()
        return done, second()
    with ThreadPoolExecutor(1, thread_name_prefix="depthfix-decode") as pool:
        done = pool.submit(first)
        try:
            later = second()
        except Exception:
            done.result()  # first's error, if any, comes first
            raise
        return done.result(), later


def read_frame_images(folder: Path, intrinsics: Intrinsics, name: str | None = None, *,
                      overlap: bool = True) -> tuple[np.ndarray, np.ndarray, Truth | None]:
    """One frame's ``color.png``, ``depth.png`` in its 16-bit units and ``truth.json``, checked against ``intrinsics``.

    Parameters
    ----------
    folder : Path
        A single-frame capture folder or a sequence's ``frames/NNNNNN/``.
    intrinsics : Intrinsics
    name : str, optional
        How the frame is named in errors (default: the folder).
    overlap : bool
        Decode the colour PNG in a thread while the depth PNG is decoded (both
        release the GIL): less wall time for one frame. ``False`` decodes one
        after the other, for a caller whose cores are busy already (a
        sequence's frames in two processes), where the thread's hand-offs
        cost CPU and save no time.

    Returns
    -------
    color : (h, w, 3) uint8 RGB or (h, w) uint8
    raw : (h, w) uint16
        Depth units, 0 for none.
    truth : Truth or None

    Raises
    ------
    DepthfixError
        Images of different sizes or of another size than ``intrinsics``',
        a depth image without data, or one whose median depth under
        ``intrinsics.depth_scale`` is implausible.
    """
    what = name or str(folder)
    color, raw = _both(lambda: read_image_file(folder / COLOR_FILE, depth=8),
                       lambda: read_image_file(folder / DEPTH_FILE, depth=16), overlap)
    if color.shape[:2] != raw.shape:
        raise DepthfixError(f"{what}: color.png is {color.shape[1]}x{color.shape[0]} but depth.png is "
                            f"{raw.shape[1]}x{raw.shape[0]}", hint="depth must be aligned to the colour frame")
    if (intrinsics.height, intrinsics.width) != raw.shape:
        raise DepthfixError(f"{what}: intrinsics say {intrinsics.width}x{intrinsics.height} but the images are "
                            f"{raw.shape[1]}x{raw.shape[0]}", hint="use the intrinsics of the aligned stream")
    valid = int(np.count_nonzero(raw))
    if not valid:
        raise DepthfixError(f"depth image {folder / DEPTH_FILE} is all zero (no data)",
                            hint="was the depth stream enabled and aligned?")
    # the median of the valid raw units, scaled (that of the mm values to round-off), computed only when
    # counts cannot tell it plausible: the median cost 3 ms of a sequence's frame, nanmedian's 7
    lo, hi = _PLAUSIBLE_MEDIAN_MM
    if not (_median_inside(raw, valid, intrinsics.depth_scale, lo, hi)
            or lo <= (median_mm := _median_mm(raw, intrinsics.depth_scale)) <= hi):
        raise DepthfixError(
            f"depth_scale {intrinsics.depth_scale} puts the median depth at {median_mm:.1f} mm, which is implausible",
            hint="RealSense uses 0.001 m per unit; depthfix's simulator uses 0.0001")
    truth = read_truth(folder / TRUTH_FILE) if (folder / TRUTH_FILE).is_file() else None
    return color, raw, truth


def read_frame_folder(folder: Path, intrinsics: Intrinsics, name: str | None = None,
                      timestamp_s: float | None = None) -> Capture:
    """One frame read as a :class:`Capture`, its depth converted to millimetres (:func:`depth_to_mm`).

    ``folder``, ``intrinsics`` and ``name`` are :func:`read_frame_images`'s (and so are the checks);
    ``timestamp_s`` is recorded on the capture.
    """
    color, raw, truth = read_frame_images(folder, intrinsics, name)
    return Capture(color=color, depth_mm=depth_to_mm(raw, intrinsics.depth_scale), intrinsics=intrinsics,
                   truth=truth, source=folder, timestamp_s=timestamp_s)
