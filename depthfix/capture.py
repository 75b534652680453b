"""The capture: what the simulator and the importers write and the evaluator reads.

This module is the one home of the capture-folder contract. A capture is one
of three layouts, and :func:`capture_files` says which files each consists of
(the evaluator hashes exactly these, the batch's resume check compares them
and discovery finds them):

``frame`` (a single-frame folder)
    ``color.png`` (8-bit RGB or grayscale; markers are detected on it, an IR
    frame qualifies), ``depth.png`` (16-bit, pixel-aligned with ``color.png``;
    value x ``depth_scale`` = z in metres, 0 = no data), ``intrinsics.json``
    (:mod:`depthfix.camera`) and, for synthetic captures, ``truth.json``
    (:mod:`depthfix.pose`).
``sequence`` (a multi-frame folder, :mod:`depthfix.sequence`)
    ``intrinsics.json`` (the colour camera; depth aligned to colour),
    ``capture.json`` (schema ``depthfix.capture/1``: source, device, streams,
    sensor options, filters, alignment, timestamps, dropped frames) and
    ``frames/000000/color.png``, ``frames/000000/depth.png`` (and
    ``truth.json`` for synthetic frames), ``frames/000001/``...
``published`` (the Root AI layout, :mod:`depthfix.published`)
    An image, a camera-frame point-cloud PLY of the same stem, and
    ``camera_matrix.json``.

>>> import numpy as np, tempfile
>>> from depthfix.camera import Intrinsics
>>> folder = Path(tempfile.mkdtemp())
>>> k = Intrinsics(width=4, height=3, fx=500.0, fy=500.0, ppx=1.5, ppy=1.0, depth_scale=0.0001)
>>> write_capture(folder, np.zeros((3, 4), np.uint8), np.full((3, 4), 610.0), k)
>>> found = capture_files(folder)
>>> found.kind, sorted(found.files)
('frame', ['color.png', 'depth.png', 'intrinsics.json'])
>>> float(read_capture(folder).depth_mm[1, 2])
610.0
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from depthfix.camera import Intrinsics, load_intrinsics
from depthfix.errors import DepthfixError
from depthfix.hashing import sha256_file
from depthfix.images import read_image_file, write_png
from depthfix.jsonio import write_json
from depthfix.pose import Truth, read_truth

__all__ = [
    "CAMERA_MATRIX_FILE",
    "CAPTURE_FILE",
    "CAPTURE_KINDS",
    "COLOR_FILE",
    "DEPTH_FILE",
    "FRAMES_DIR",
    "INTRINSICS_FILE",
    "TRUTH_FILE",
    "Capture",
    "CaptureFiles",
    "capture_files",
    "capture_kind",
    "depth_to_mm",
    "hash_inputs",
    "read_capture",
    "read_frame_folder",
    "read_image",
    "write_capture",
]

COLOR_FILE = "color.png"
DEPTH_FILE = "depth.png"
INTRINSICS_FILE = "intrinsics.json"
TRUTH_FILE = "truth.json"
CAPTURE_FILE = "capture.json"
FRAMES_DIR = "frames"
CAMERA_MATRIX_FILE = "camera_matrix.json"
CAPTURE_KINDS = ("frame", "sequence", "published")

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


def _frame_names(folder: Path) -> tuple[str, ...]:
    frames = folder / FRAMES_DIR
    if not frames.is_dir():
        return ()
    return tuple(sorted(p.name for p in frames.iterdir() if p.is_dir() and p.name.isdigit()))


def capture_kind(folder: Path, names: Iterable[str] | None = None) -> str | None:
    """The layout of ``folder`` (``frame``, ``sequence``, ``published``), or None when it is no capture.

    Parameters
    ----------
    folder : Path
    names : iterable of str, optional
        The file names in ``folder``, when the caller has listed them already
        (``os.walk``); otherwise the folder is listed.
    """
    names = set(names) if names is not None else ({p.name for p in folder.iterdir() if p.is_file()}
                                                   if folder.is_dir() else set())
    if {CAPTURE_FILE, INTRINSICS_FILE} <= names and (folder / FRAMES_DIR).is_dir():
        return "sequence"
    if {COLOR_FILE, DEPTH_FILE, INTRINSICS_FILE} <= names:
        return "frame"
    if CAMERA_MATRIX_FILE in names and sum(n.lower().endswith(".ply") for n in names) == 1:
        return "published"
    return None


def _published_files(path: Path, image: Path | None = None, intrinsics: Path | None = None) -> CaptureFiles:
    if path.is_dir():
        plys = sorted(p for p in path.iterdir() if p.suffix.lower() == ".ply" and p.is_file())
        if len(plys) != 1:
            raise DepthfixError(f"{path} holds {len(plys)} .ply files; name the one to evaluate",
                                hint="a capture folder holds color.png, depth.png and intrinsics.json, a "
                                     "sequence capture.json and frames/, the published layout one .ply")
        path = plys[0]
    if not path.is_file():
        raise DepthfixError(f"point cloud {path} not found")
    if image is None:
        image = next((p for p in (path.with_suffix(s) for s in _IMAGE_SUFFIXES) if p.is_file()), None)
        if image is None:
            raise DepthfixError(f"no image {path.stem}.png beside {path}", hint="pass --image")
    intr = intrinsics if intrinsics is not None else path.parent / CAMERA_MATRIX_FILE
    return CaptureFiles("published", path.parent, {"image": Path(image), "ply": path, "intrinsics": Path(intr)})


def capture_files(path: str | Path, *, frame: int | None = None, image: str | Path | None = None,
                  intrinsics: str | Path | None = None) -> CaptureFiles:
    """Which files the capture at ``path`` consists of.

    Parameters
    ----------
    path : path
        A capture folder, a sequence folder, or the published layout (a
        ``.ply`` file or a folder holding one).
    frame : int, optional
        Sequence: only this frame's files (with ``intrinsics.json`` and
        ``capture.json``). Refused for a single-frame capture.
    image, intrinsics : path, optional
        Published layout: override the image and ``camera_matrix.json`` found.

    Raises
    ------
    DepthfixError
        When ``path`` is no capture, names a file inside one, lacks files, or
        ``frame`` is out of range.
    """
    path = Path(path)
    if not path.exists():
        raise DepthfixError(f"capture {path} not found")
    if path.is_file() and path.suffix.lower() != ".ply":
        parent_kind = capture_kind(path.parent)
        if parent_kind in ("frame", "sequence"):
            raise DepthfixError(f"{path} is a file of the capture {path.parent}",
                                hint=f"pass the capture folder {path.parent}, not one of its files")
        raise DepthfixError(f"{path} is not a capture",
                            hint="give a capture folder (color.png, depth.png, intrinsics.json), a sequence "
                                 "folder (capture.json, frames/) or a published .ply")
    kind = capture_kind(path) if path.is_dir() else "published"
    if kind is None and path.is_dir():
        names = {p.name for p in path.iterdir()}
        if any(n.lower().endswith(".ply") for n in names) and not ({COLOR_FILE, DEPTH_FILE} & names):
            kind = "published"
        else:
            expected = [f for f in (COLOR_FILE, DEPTH_FILE, INTRINSICS_FILE) if f not in names]
            raise DepthfixError(f"capture {path} lacks {', '.join(expected)}",
                                hint="a capture folder holds color.png, depth.png and intrinsics.json; a "
                                     "sequence holds intrinsics.json, capture.json and frames/NNNNNN/")
    if frame is not None and kind != "sequence":
        raise DepthfixError(f"--frame {frame}: {path} is a single-frame capture, not a sequence",
                            hint="leave out --frame")
    if kind == "published":
        return _published_files(path, Path(image) if image else None, Path(intrinsics) if intrinsics else None)
    if kind == "frame":
        return CaptureFiles("frame", path, {n: path / n for n in (COLOR_FILE, DEPTH_FILE, INTRINSICS_FILE,
                                                                   TRUTH_FILE) if (path / n).is_file()})
    frames = _frame_names(path)
    if not frames:
        raise DepthfixError(f"sequence {path} has no frames under {FRAMES_DIR}/",
                            hint="a sequence holds frames/000000/color.png and depth.png, ...")
    chosen = frames
    if frame is not None:
        if not 0 <= frame < len(frames):
            raise DepthfixError(f"--frame {frame} is outside the sequence {path}, which has {len(frames)} "
                                f"frames", hint=f"use 0 to {len(frames) - 1}")
        chosen = (frames[frame],)
    files = {n: path / n for n in (INTRINSICS_FILE, CAPTURE_FILE)}
    for name in chosen:
        for f in (COLOR_FILE, DEPTH_FILE, TRUTH_FILE):
            p = path / FRAMES_DIR / name / f
            if p.is_file():
                files[f"{FRAMES_DIR}/{name}/{f}"] = p
            elif f != TRUTH_FILE:
                raise DepthfixError(f"sequence {path}: frame {name} lacks {f}")
    return CaptureFiles("sequence", path, files, frames, chosen[0] if frame is not None else None)


def hash_inputs(files: Mapping[str, Path]) -> dict[str, dict[str, str]]:
    """``{role: {path, sha256}}`` of input files, as recorded in ``result.json``."""
    return {role: {"path": str(Path(p).resolve()), "sha256": sha256_file(Path(p))}
            for role, p in sorted(files.items())}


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
    """
    return np.where(raw > 0, raw.astype(np.float64) * (depth_scale * 1000.0), np.nan)


def read_frame_folder(folder: Path, intrinsics: Intrinsics, name: str | None = None,
                      timestamp_s: float | None = None) -> Capture:
    """Read ``color.png``, ``depth.png`` (and ``truth.json``) of one frame, checked against ``intrinsics``.

    Parameters
    ----------
    folder : Path
        A single-frame capture folder or a sequence's ``frames/NNNNNN/``.
    intrinsics : Intrinsics
    name : str, optional
        How the frame is named in errors (default: the folder).
    timestamp_s : float, optional
        Recorded on the capture.
    """
    what = name or str(folder)
    color = read_image_file(folder / COLOR_FILE, depth=8)
    raw = read_image_file(folder / DEPTH_FILE, depth=16)
    if color.shape[:2] != raw.shape:
        raise DepthfixError(f"{what}: color.png is {color.shape[1]}x{color.shape[0]} but depth.png is "
                            f"{raw.shape[1]}x{raw.shape[0]}", hint="depth must be aligned to the colour frame")
    if (intrinsics.height, intrinsics.width) != raw.shape:
        raise DepthfixError(f"{what}: intrinsics say {intrinsics.width}x{intrinsics.height} but the images are "
                            f"{raw.shape[1]}x{raw.shape[0]}", hint="use the intrinsics of the aligned stream")
    if not (raw > 0).any():
        raise DepthfixError(f"depth image {folder / DEPTH_FILE} is all zero (no data)",
                            hint="was the depth stream enabled and aligned?")
    depth_mm = depth_to_mm(raw, intrinsics.depth_scale)
    # the median of the valid raw units, scaled (that of the mm values to round-off): 0.4 ms, not nanmedian's 7
    median_mm = float(np.median(raw[raw > 0])) * intrinsics.depth_scale * 1000.0
    lo, hi = _PLAUSIBLE_MEDIAN_MM
    if not lo <= median_mm <= hi:
        raise DepthfixError(
            f"depth_scale {intrinsics.depth_scale} puts the median depth at {median_mm:.1f} mm, which is implausible",
            hint="RealSense uses 0.001 m per unit; depthfix's simulator uses 0.0001")
    truth = read_truth(folder / TRUTH_FILE) if (folder / TRUTH_FILE).is_file() else None
    return Capture(color=color, depth_mm=depth_mm, intrinsics=intrinsics, truth=truth, source=folder,
                   timestamp_s=timestamp_s)


def read_capture(path: str | Path, depth_scale: float | None = None, *, frame: int | None = None,
                 image: str | Path | None = None, intrinsics: str | Path | None = None) -> Capture:
    """Read one frame of any capture layout (see the module docstring), checking every file.

    Parameters
    ----------
    path : path
        A capture folder, a sequence folder or the published layout.
    depth_scale : float, optional
        Capture and sequence: metres per depth unit, overriding
        ``intrinsics.json``. Published layout: PLY units per mm (default
        0.001, a cloud in metres).
    frame : int, optional
        Sequence: which frame (default 0).
    image, intrinsics : path, optional
        Published layout: override the image and ``camera_matrix.json``.

    Raises
    ------
    DepthfixError
        For a missing or unreadable file, mismatched sizes, absurd intrinsics,
        an implausible depth scale or an all-zero depth image.
    """
    found = capture_files(path, frame=frame, image=image, intrinsics=intrinsics)
    if found.kind == "published":
        from depthfix.published import PUBLISHED_DEPTH_SCALE, read_published

        f = found.files
        return read_published(f["image"], f["ply"], f["intrinsics"],
                              PUBLISHED_DEPTH_SCALE if depth_scale is None else depth_scale)
    intr = load_intrinsics(found.root / INTRINSICS_FILE, depth_scale=depth_scale)
    if found.kind == "frame":
        return read_frame_folder(found.root, intr)
    from depthfix.sequence import read_sequence

    return read_sequence(found.root, depth_scale=depth_scale).frame(frame or 0)


def write_capture(folder: Path, color: np.ndarray, depth_mm: np.ndarray, intrinsics: Intrinsics,
                  truth: Truth | None = None) -> None:
    """Write a single-frame capture (or a sequence's frame folder) into an existing (temporary) folder.

    Parameters
    ----------
    folder : Path
        Destination; use :func:`depthfix.atomic.atomic_directory` around it.
    color : (h, w, 3) uint8 RGB or (h, w) uint8
    depth_mm : (h, w) float, mm
        NaN or 0 for no data; quantised with ``intrinsics.depth_scale``.
    intrinsics : Intrinsics
        Written as ``intrinsics.json`` (a sequence writes its own once).
    truth : Truth, optional
        Written as ``truth.json``.
    """
    h, w = depth_mm.shape
    if color.shape[:2] != (h, w) or (intrinsics.height, intrinsics.width) != (h, w):
        raise ValueError("color, depth and intrinsics must have the same size")
    units = np.nan_to_num(depth_mm, nan=0.0) / (intrinsics.depth_scale * 1000.0)
    if np.nanmax(units, initial=0) > 65535:
        raise DepthfixError(f"depth exceeds the 16-bit range at depth_scale {intrinsics.depth_scale}",
                            hint="use a larger --depth-scale")
    write_png(folder / COLOR_FILE, color)
    write_png(folder / DEPTH_FILE, np.rint(units).astype(np.uint16))
    write_json(folder / INTRINSICS_FILE, intrinsics.to_json())
    if truth is not None:
        write_json(folder / TRUTH_FILE, truth.to_json())
