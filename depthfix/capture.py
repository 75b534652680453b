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

import threading
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from depthfix.camera import Intrinsics, load_intrinsics
from depthfix.captureformat import (
    CAMERA_MATRIX_FILE,
    CAPTURE_FILE,
    COLOR_FILE,
    DEPTH_FILE,
    FRAMES_DIR,
    INTRINSICS_FILE,
    TRUTH_FILE,
    Capture,
    CaptureFiles,
    CaptureLayout,
    depth_to_mm,
    read_frame_folder,
    read_image,
)
from depthfix.errors import DepthfixError
from depthfix.hashing import sha256_file
from depthfix.images import write_png
from depthfix.jsonio import write_json
from depthfix.pose import Truth
from depthfix.published import PUBLISHED_LAYOUT
from depthfix.sequence import SEQUENCE_LAYOUT

__all__ = [
    "CAMERA_MATRIX_FILE",
    "CAPTURE_FILE",
    "CAPTURE_KINDS",
    "COLOR_FILE",
    "DEPTH_FILE",
    "FRAMES_DIR",
    "FRAME_LAYOUT",
    "INTRINSICS_FILE",
    "LAYOUTS",
    "TRUTH_FILE",
    "Capture",
    "CaptureFiles",
    "CaptureLayout",
    "capture_files",
    "capture_kind",
    "depth_to_mm",
    "hash_inputs",
    "layout",
    "read_capture",
    "read_found",
    "read_frame_folder",
    "read_image",
    "write_capture",
]


def _frame_sniff(folder: Path, names: Iterable[str]) -> bool:
    return {COLOR_FILE, DEPTH_FILE, INTRINSICS_FILE} <= set(names)


def _frame_files(path: Path, frame: int | None = None, image: Path | None = None,
                 intrinsics: Path | None = None) -> CaptureFiles:
    return CaptureFiles("frame", path, {n: path / n for n in (COLOR_FILE, DEPTH_FILE, INTRINSICS_FILE, TRUTH_FILE)
                                        if (path / n).is_file()})


def _frame_read(found: CaptureFiles, depth_scale: float | None) -> Capture:
    return read_frame_folder(found.root, load_intrinsics(found.root / INTRINSICS_FILE, depth_scale=depth_scale))


FRAME_LAYOUT = CaptureLayout("frame", _frame_sniff, _frame_files, _frame_read)
"""The single-frame layout's entry in :data:`LAYOUTS`."""

LAYOUTS: tuple[CaptureLayout, ...] = (SEQUENCE_LAYOUT, FRAME_LAYOUT, PUBLISHED_LAYOUT)
"""Every capture layout, in the order they are sniffed (a sequence folder also holds ``intrinsics.json``)."""

CAPTURE_KINDS = tuple(entry.name for entry in LAYOUTS)


def layout(kind: str) -> CaptureLayout:
    """The entry of :data:`LAYOUTS` named ``kind``."""
    for entry in LAYOUTS:
        if entry.name == kind:
            return entry
    raise ValueError(f"no capture layout {kind!r}; the layouts are {', '.join(CAPTURE_KINDS)}")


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
    return next((entry.name for entry in LAYOUTS if entry.sniff(folder, names)), None)


def _kind_of(path: Path) -> str:
    """The layout of an existing ``path``, or the error that names what it lacks."""
    if path.is_file():
        if path.suffix.lower() == ".ply":
            return "published"
        if capture_kind(path.parent) in ("frame", "sequence"):
            raise DepthfixError(f"{path} is a file of the capture {path.parent}",
                                hint=f"pass the capture folder {path.parent}, not one of its files")
        raise DepthfixError(f"{path} is not a capture",
                            hint="give a capture folder (color.png, depth.png, intrinsics.json), a sequence "
                                 "folder (capture.json, frames/) or a published .ply")
    kind = capture_kind(path)
    if kind is not None:
        return kind
    names = {p.name for p in path.iterdir()}
    if any(n.lower().endswith(".ply") for n in names) and not ({COLOR_FILE, DEPTH_FILE} & names):
        return "published"
    expected = [f for f in (COLOR_FILE, DEPTH_FILE, INTRINSICS_FILE) if f not in names]
    raise DepthfixError(f"capture {path} lacks {', '.join(expected)}",
                        hint="a capture folder holds color.png, depth.png and intrinsics.json; a "
                             "sequence holds intrinsics.json, capture.json and frames/NNNNNN/")


def capture_files(path: str | Path, *, frame: int | None = None, image: str | Path | None = None,
                  intrinsics: str | Path | None = None) -> CaptureFiles:
    """Which files the capture at ``path`` consists of: its layout found once, then that layout's files.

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
    kind = _kind_of(path)
    if frame is not None and kind != "sequence":
        raise DepthfixError(f"--frame {frame}: {path} is a single-frame capture, not a sequence",
                            hint="leave out --frame")
    return layout(kind).files(path, frame=frame, image=Path(image) if image else None,
                              intrinsics=Path(intrinsics) if intrinsics else None)


def hash_inputs(files: Mapping[str, Path], stop: threading.Event | None = None) -> dict[str, dict[str, str]]:
    """``{role: {path, sha256}}`` of input files, as recorded in ``result.json``.

    ``stop``: checked between files; once set, the files not yet hashed are left out (the caller has given
    up on the result: a sequence hashed in a thread of its own whose evaluation failed or was interrupted).
    """
    out = {}
    for role, p in sorted(files.items()):
        if stop is not None and stop.is_set():
            break
        out[role] = {"path": str(Path(p).resolve()), "sha256": sha256_file(Path(p))}
    return out


def read_found(found: CaptureFiles, depth_scale: float | None = None) -> Capture:
    """Read the capture whose files :func:`capture_files` found, with its layout's reader.

    Parameters
    ----------
    found : CaptureFiles
    depth_scale : float, optional
        As :func:`read_capture`'s.
    """
    return layout(found.kind).reader(found, depth_scale)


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
    return read_found(capture_files(path, frame=frame, image=image, intrinsics=intrinsics), depth_scale)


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
