"""Sequence captures: many frames of one camera, with the record of how they were taken.

A sequence folder holds ``intrinsics.json`` (the colour camera; depth is
aligned to colour), ``capture.json`` and one folder per frame,
``frames/000000/color.png`` and ``depth.png`` (and ``truth.json`` for a
synthetic frame). :func:`depthfix.capture.capture_files` says which files that
is; this module writes and reads them (:mod:`depthfix.capturerecord` checks
``capture.json``).

``capture.json`` (schema ``depthfix.capture/1``) records the measurement's
conditions, because a setting nobody wrote down (a hole-filling filter left
on) changes the numbers:

``source``
    ``{kind, file, ...}``: what the frames came from (``realsense-bag``,
    ``ros2``, ``kinect-mkv``, ``realsense-live``, ``simulator``...), with the
    topics or streams chosen.
``device``
    ``{name, serial, firmware, sdk}`` (``None`` where the source does not say).
``streams``
    ``[{name, width, height, fps, format}]``.
``options``
    Every sensor option the source exposes, ``{sensor: {option: value}}``
    (visual preset, laser power, exposure, depth units...).
``filters``
    ``[{name, options}]``: the post-processing applied before depthfix saw
    the frames (an empty list when the source says none were).
``alignment``
    ``{method, ...}``: how depth was brought into the colour frame.
``depth_scale``
    Metres per depth unit, as the source reported it.
``frames``
    ``[{name, index, timestamp_s, ...}]``: each saved frame, with the
    source's frame number and timestamp.
``dropped``
    ``[{index, timestamp_s, reason}]``: frames the source delivered that were
    not saved, and why.
``selection``
    ``{start, every, frames}``: which part of the source was kept.

>>> import numpy as np, tempfile
>>> from depthfix.camera import Intrinsics
>>> k = Intrinsics(width=4, height=3, fx=500.0, fy=500.0, ppx=1.5, ppy=1.0, depth_scale=0.001)
>>> folder = Path(tempfile.mkdtemp())
>>> w = SequenceWriter(folder, k, CaptureInfo(source={"kind": "example"}))
>>> for i in range(3):
...     _ = w.add(Frame(np.zeros((3, 4), np.uint8), np.full((3, 4), 600 + i, np.uint16), timestamp_s=i / 30))
>>> w.close()
>>> seq = read_sequence(folder)
>>> len(seq), float(seq.frame(2).depth_mm[0, 0])
(3, 602.0)
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from depthfix.camera import Intrinsics, load_intrinsics
from depthfix.captureformat import (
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
    read_frame_images,
)
from depthfix.capturerecord import disk_disagreement, finite_number, validate_record
from depthfix.errors import DepthfixError
from depthfix.jsonio import plain, read_object, write_json
from depthfix.limits import DEFAULT_LIMITS, Limits
from depthfix.pose import Truth

__all__ = ["CAPTURE_SCHEMA", "SEQUENCE_LAYOUT", "CaptureInfo", "Dropped", "Frame", "Sequence", "SequenceWriter",
           "frame_name", "open_sequence", "read_sequence", "sequence_files"]

CAPTURE_SCHEMA = "depthfix.capture/1"
_FIX_RECORD = "re-import the recording (depthfix import) rather than editing capture.json"
_NAME_DIGITS = 6


def frame_name(i: int) -> str:
    """The folder name of the ``i``-th saved frame (``000003``)."""
    return f"{i:0{_NAME_DIGITS}d}"


@dataclass(frozen=True, eq=False)
class Frame:
    """One frame from a source, depth aligned to colour, before it is written.

    Attributes
    ----------
    color : (h, w, 3) uint8 RGB or (h, w) uint8
    depth : (h, w) uint16
        Raw depth units, aligned to ``color``; 0 = no data. Times the depth
        scale, metres.
    timestamp_s : float or None
        The source's timestamp, seconds.
    index : int or None
        The source's frame number.
    metadata : dict
        Per-frame facts the source gives (exposure, colour and depth
        timestamps, frame numbers), recorded in ``capture.json``.
    truth : Truth or None
        For synthetic frames.
    """

    color: np.ndarray = field(repr=False)
    depth: np.ndarray = field(repr=False)
    timestamp_s: float | None = None
    index: int | None = None
    metadata: Mapping[str, Any] = field(default_factory=dict)
    truth: Truth | None = None

    def __post_init__(self) -> None:
        if self.depth.dtype != np.uint16 or self.depth.ndim != 2:
            raise ValueError(f"depth must be a (h, w) uint16 array, got {self.depth.dtype} {self.depth.shape}")
        if self.color.dtype != np.uint8 or self.color.shape[:2] != self.depth.shape:
            raise ValueError(f"color must be uint8 of the depth's size {self.depth.shape}, got "
                             f"{self.color.dtype} {self.color.shape}")

    def to_capture(self, intrinsics: Intrinsics) -> Capture:
        """The frame as a :class:`~depthfix.capture.Capture` (depth in mm)."""
        return Capture(color=self.color, depth_mm=depth_to_mm(self.depth, intrinsics.depth_scale),
                       intrinsics=intrinsics, truth=self.truth, timestamp_s=self.timestamp_s)


@dataclass(frozen=True)
class Dropped:
    """A frame the source delivered that was not kept.

    Attributes
    ----------
    index : int or None
        The source's frame number.
    timestamp_s : float or None
    reason : str
        Why (``"timestamp 0"``, ``"no depth within half a frame period"``...).
    """

    index: int | None
    timestamp_s: float | None
    reason: str

    def to_json(self) -> dict[str, Any]:
        """The ``capture.json`` form."""
        return {"index": self.index, "timestamp_s": self.timestamp_s, "reason": self.reason}


@dataclass(frozen=True)
class CaptureInfo:
    """The ``capture.json`` record of a sequence, but its frame list (see the module docstring).

    Attributes
    ----------
    source, device : dict
    streams, filters : list of dict
    options, alignment : dict
    """

    source: Mapping[str, Any] = field(default_factory=dict)
    device: Mapping[str, Any] = field(default_factory=lambda: {"name": None, "serial": None, "firmware": None,
                                                               "sdk": None})
    streams: tuple[Mapping[str, Any], ...] = ()
    options: Mapping[str, Any] = field(default_factory=dict)
    filters: tuple[Mapping[str, Any], ...] = ()
    alignment: Mapping[str, Any] = field(default_factory=lambda: {"method": "none"})

    def to_json(self) -> dict[str, Any]:
        """The keys of ``capture.json`` this record holds."""
        return {"source": dict(self.source), "device": dict(self.device), "streams": [dict(s) for s in self.streams],
                "options": dict(self.options), "filters": [dict(f) for f in self.filters],
                "alignment": dict(self.alignment)}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> CaptureInfo:
        """Read the keys written by :meth:`to_json`."""
        return cls(source=dict(data.get("source") or {}), device=dict(data.get("device") or {}),
                   streams=tuple(data.get("streams") or ()), options=dict(data.get("options") or {}),
                   filters=tuple(data.get("filters") or ()), alignment=dict(data.get("alignment") or {}))


class SequenceWriter:
    """Write a sequence capture frame by frame into an existing (temporary) folder.

    Use it inside :func:`depthfix.atomic.atomic_directory`, so a sequence
    appears whole or not at all; :meth:`close` writes ``capture.json``.
    Frames' PNGs are encoded in a thread pool while the next frame is read
    (:class:`~depthfix.pngwriter.PngWriter`; the bytes are those of a
    synchronous write) and written by this writer's calls, the last of them
    by :meth:`close`.

    Parameters
    ----------
    folder : Path
        The (empty) folder to fill.
    intrinsics : Intrinsics
        Of the colour stream, with the depth scale of ``Frame.depth``.
    info : CaptureInfo
    selection : dict, optional
        ``{start, every, frames}`` recorded in ``capture.json``.
    limits : Limits
        ``max_frames``.
    """

    def __init__(self, folder: Path, intrinsics: Intrinsics, info: CaptureInfo,
                 selection: Mapping[str, Any] | None = None, limits: Limits = DEFAULT_LIMITS) -> None:
        self.folder = Path(folder)
        self.intrinsics = intrinsics
        self.info = info
        self.selection = dict(selection or {})
        self.limits = limits
        self.frames: list[dict[str, Any]] = []
        self.dropped: list[Dropped] = []
        self.closed = False
        from depthfix.pngwriter import PngWriter  # a writer's only: reading needs no thread pool

        self._png = PngWriter()
        (self.folder / FRAMES_DIR).mkdir(parents=True, exist_ok=True)
        write_json(self.folder / INTRINSICS_FILE, intrinsics.to_json())

    def __len__(self) -> int:
        return len(self.frames)

    def add(self, frame: Frame) -> int:
        """Write one frame; return its position in the sequence."""
        if self.closed:
            raise RuntimeError("the sequence is closed")
        h, w = frame.depth.shape
        if (self.intrinsics.height, self.intrinsics.width) != (h, w):
            raise DepthfixError(f"frame {frame.index} is {w}x{h} but the intrinsics say "
                                f"{self.intrinsics.width}x{self.intrinsics.height}",
                                hint="depth must be aligned to the colour stream the intrinsics describe")
        if len(self.frames) >= self.limits.max_frames:
            raise DepthfixError(f"a sequence holds at most {self.limits.max_frames} frames",
                                hint="use --frames or --every to keep fewer")
        i = len(self.frames)
        name = frame_name(i)
        dest = self.folder / FRAMES_DIR / name
        dest.mkdir()
        self._png.submit(dest / COLOR_FILE, frame.color)  # encoded in threads, written by a later add or close
        self._png.submit(dest / DEPTH_FILE, frame.depth)
        if frame.truth is not None:
            write_json(dest / TRUTH_FILE, frame.truth.to_json())
        self.frames.append(plain({"name": name, "index": frame.index, "timestamp_s": frame.timestamp_s,
                                      **dict(frame.metadata)}))
        return i

    def drop(self, dropped: Dropped) -> None:
        """Record a frame that was not kept."""
        self.dropped.append(dropped)

    def record(self) -> dict[str, Any]:
        """The ``capture.json`` content so far."""
        return plain({"schema": CAPTURE_SCHEMA, **self.info.to_json(),
                          "depth_scale": self.intrinsics.depth_scale, "frames": self.frames,
                          "dropped": [d.to_json() for d in self.dropped], "selection": self.selection})

    def close(self) -> None:
        """Write ``capture.json``; refuse an empty sequence."""
        if not self.frames:
            reasons = {d.reason for d in self.dropped}
            said = (f": all {len(self.dropped)} frames the source delivered were dropped ({next(iter(reasons))})"
                    if len(reasons) == 1 else
                    f": the source delivered {len(self.dropped)} frames, all dropped" if self.dropped else
                    ": the source delivered none")
            raise DepthfixError("no frames were saved" + said,
                                problems=[f"frame {d.index}: {d.reason}" for d in self.dropped[:10]]
                                if len(reasons) > 1 else [],
                                hint="check the recording's streams with depthfix import RECORDING --list")
        self._png.flush()
        write_json(self.folder / CAPTURE_FILE, self.record())
        self.closed = True


@dataclass(frozen=True, eq=False)
class Sequence:
    """A sequence capture on disk; frames are read on demand.

    Attributes
    ----------
    root : Path
    intrinsics : Intrinsics
    record : dict
        ``capture.json``.
    names : tuple of str
        Frame folder names, in order.
    notes : tuple of str
        Where ``capture.json`` and the frames on disk disagree without changing
        a number (a listed frame missing, a frame not listed).
    """

    root: Path
    intrinsics: Intrinsics
    record: Mapping[str, Any]
    names: tuple[str, ...]
    notes: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.names)

    @property
    def info(self) -> CaptureInfo:
        """The record's source, device, streams, options, filters and alignment."""
        return CaptureInfo.from_json(self.record)

    def timestamp_s(self, k: int) -> float | None:
        """The recorded timestamp of frame ``k`` (found by its folder name), seconds."""
        t = self._times.get(self.names[k]) if 0 <= k < len(self.names) else None
        return float(t) if finite_number(t) else None

    @functools.cached_property
    def _times(self) -> dict[str, Any]:
        return {f.get("name"): f.get("timestamp_s") for f in self.record.get("frames") or [] if isinstance(f, Mapping)}

    def frame(self, k: int) -> Capture:
        """Frame ``k`` as a :class:`~depthfix.capture.Capture` (:func:`~depthfix.captureformat.read_frame_folder`)."""
        folder, name = self._frame_folder(k)
        return read_frame_folder(folder, self.intrinsics, name, self.timestamp_s(k))

    def raw_frame(self, k: int, *, overlap: bool = True) -> Frame:
        """Frame ``k`` as decoded, its depth in 16-bit units (:func:`~depthfix.captureformat.read_frame_images`).

        The same checks as :meth:`frame`, without converting the depth to millimetres; ``overlap``: the
        colour PNG decoded in a thread meanwhile (see :func:`~depthfix.captureformat.read_frame_images`).
        """
        folder, name = self._frame_folder(k)
        color, raw, truth = read_frame_images(folder, self.intrinsics, name, overlap=overlap)
        return Frame(color=color, depth=raw, timestamp_s=self.timestamp_s(k), truth=truth)

    def _frame_folder(self, k: int) -> tuple[Path, str]:
        """Frame ``k``'s folder, and how errors name it."""
        if not 0 <= k < len(self.names):
            raise DepthfixError(f"frame {k} is outside the sequence {self.root}, which has {len(self.names)} frames",
                                hint=f"use 0 to {len(self.names) - 1}")
        name = self.names[k]
        return self.root / FRAMES_DIR / name, f"{self.root} frame {name}"

    def __iter__(self) -> Iterator[Capture]:
        for k in range(len(self.names)):
            yield self.frame(k)


def read_sequence(folder: str | Path, depth_scale: float | None = None, limits: Limits = DEFAULT_LIMITS) -> Sequence:
    """Open a sequence capture.

    Parameters
    ----------
    folder : path
    depth_scale : float, optional
        Metres per depth unit, overriding ``intrinsics.json``.
    limits : Limits
        ``max_frames``.

    Raises
    ------
    DepthfixError
        A folder that is no sequence, an unreadable ``capture.json``, an
        unknown schema, a malformed record
        (:func:`~depthfix.capturerecord.validate_record`), or a
        record whose ``depth_scale`` differs from ``intrinsics.json``'s while
        no ``depth_scale`` is given (which one is right decides every depth).
        Frames listed but missing, or present but not listed, become
        :attr:`Sequence.notes`.
    """
    folder = Path(folder)
    names = {p.name for p in folder.iterdir() if p.is_file()} if folder.is_dir() else set()
    if not _sniff(folder, names):
        raise DepthfixError(f"{folder} is not a sequence capture",
                            hint="a sequence holds intrinsics.json, capture.json and frames/NNNNNN/")
    return open_sequence(sequence_files(folder), depth_scale, limits)


def open_sequence(found: CaptureFiles, depth_scale: float | None = None, limits: Limits = DEFAULT_LIMITS) -> Sequence:
    """Open the sequence whose files :func:`sequence_files` found (see :func:`read_sequence`).

    Parameters
    ----------
    found : CaptureFiles
        A ``sequence`` capture's files.
    depth_scale : float, optional
        Metres per depth unit, overriding ``intrinsics.json``.
    limits : Limits
        ``max_frames``.

    Raises
    ------
    DepthfixError
        As :func:`read_sequence`.
    """
    path = found.root / CAPTURE_FILE
    record = read_object(path, "capture record")
    if record.get("schema") != CAPTURE_SCHEMA:
        raise DepthfixError(f"{path} is not a {CAPTURE_SCHEMA} record",
                            hint="write sequences with depthfix import or depthfix capture")
    problems = validate_record(record, limits)
    if problems:
        raise DepthfixError(f"{path} is malformed ({len(problems)} problem{'s' if len(problems) > 1 else ''})",
                            problems=problems, hint=_FIX_RECORD)
    intr = load_intrinsics(found.root / INTRINSICS_FILE)
    notes = disk_disagreement(record, found.frames)
    recorded = float(record["depth_scale"])
    if not math.isclose(recorded, intr.depth_scale, rel_tol=1e-6):
        said = (f"capture.json records depth_scale {recorded:g} m per unit but intrinsics.json says "
                f"{intr.depth_scale:g}")
        if depth_scale is None:
            raise DepthfixError(f"sequence {found.root}: {said}; every depth would be scaled by one of them",
                                hint="pass --depth-scale with the right one, or re-import the recording")
        notes.append(f"{said}; the depth_scale given, {depth_scale:g}, is used")
    if depth_scale is not None:
        intr = replace(intr, depth_scale=load_intrinsics(found.root / INTRINSICS_FILE,
                                                         depth_scale=depth_scale).depth_scale)
    return Sequence(root=found.root, intrinsics=intr, record=record, names=found.frames, notes=tuple(notes))


def _sniff(folder: Path, names: Iterable[str]) -> bool:
    return {CAPTURE_FILE, INTRINSICS_FILE} <= set(names) and (folder / FRAMES_DIR).is_dir()


def _frame_names(folder: Path) -> tuple[str, ...]:
    frames = folder / FRAMES_DIR
    if not frames.is_dir():
        return ()
    return tuple(sorted(p.name for p in frames.iterdir() if p.is_dir() and p.name.isdigit()))


def sequence_files(path: Path, frame: int | None = None, image: Path | None = None,
                   intrinsics: Path | None = None) -> CaptureFiles:
    """The files of the sequence at ``path``: every frame's, or frame ``frame``'s, with the folder's own.

    Parameters
    ----------
    path : Path
        A sequence folder.
    frame : int, optional
        Only this frame's ``color.png``, ``depth.png`` (and ``truth.json``).
    image, intrinsics : None
        The published layout's overrides; the registry's signature.

    Raises
    ------
    DepthfixError
        No frames, ``frame`` out of range, or a frame missing an image.
    """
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


def _read(found: CaptureFiles, depth_scale: float | None) -> Capture:
    seq = open_sequence(found, depth_scale)
    return seq.frame(seq.names.index(found.frame) if found.frame is not None else 0)


SEQUENCE_LAYOUT = CaptureLayout("sequence", _sniff, sequence_files, _read)
"""The sequence layout's entry in :data:`depthfix.capture.LAYOUTS`."""
