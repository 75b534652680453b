"""Sequence captures: many frames of one camera, with the record of how they were taken.

A sequence folder holds ``intrinsics.json`` (the colour camera; depth is
aligned to colour), ``capture.json`` and one folder per frame,
``frames/000000/color.png`` and ``depth.png`` (and ``truth.json`` for a
synthetic frame). :func:`depthfix.capture.capture_files` says which files that
is; this module writes and reads them.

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

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from depthfix.camera import Intrinsics, load_intrinsics
from depthfix.capture import (
    CAPTURE_FILE,
    COLOR_FILE,
    DEPTH_FILE,
    FRAMES_DIR,
    INTRINSICS_FILE,
    TRUTH_FILE,
    Capture,
    capture_files,
    read_frame_folder,
)
from depthfix.errors import DepthfixError
from depthfix.jsonio import plain, read_object, write_json
from depthfix.limits import DEFAULT_LIMITS, Limits
from depthfix.pngwriter import PngWriter
from depthfix.pose import Truth

__all__ = ["CAPTURE_SCHEMA", "CaptureInfo", "Dropped", "Frame", "Sequence", "SequenceWriter", "frame_name",
           "read_sequence"]

CAPTURE_SCHEMA = "depthfix.capture/1"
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
        from depthfix.capture import depth_to_mm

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
            raise DepthfixError("no frames were saved",
                                problems=[f"frame {d.index}: {d.reason}" for d in self.dropped[:10]],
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
    """

    root: Path
    intrinsics: Intrinsics
    record: Mapping[str, Any]
    names: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.names)

    @property
    def info(self) -> CaptureInfo:
        """The record's source, device, streams, options, filters and alignment."""
        return CaptureInfo.from_json(self.record)

    def timestamp_s(self, k: int) -> float | None:
        """The recorded timestamp of frame ``k``, seconds."""
        frames = self.record.get("frames") or []
        if k < len(frames) and isinstance(frames[k], Mapping):
            t = frames[k].get("timestamp_s")
            return float(t) if isinstance(t, int | float) else None
        return None

    def frame(self, k: int) -> Capture:
        """Frame ``k`` as a :class:`~depthfix.capture.Capture`."""
        if not 0 <= k < len(self.names):
            raise DepthfixError(f"frame {k} is outside the sequence {self.root}, which has {len(self.names)} frames",
                                hint=f"use 0 to {len(self.names) - 1}")
        name = self.names[k]
        return read_frame_folder(self.root / FRAMES_DIR / name, self.intrinsics, f"{self.root} frame {name}",
                                 self.timestamp_s(k))

    def __iter__(self) -> Iterator[Capture]:
        for k in range(len(self.names)):
            yield self.frame(k)


def read_sequence(folder: str | Path, depth_scale: float | None = None) -> Sequence:
    """Open a sequence capture.

    Parameters
    ----------
    folder : path
    depth_scale : float, optional
        Metres per depth unit, overriding ``intrinsics.json``.

    Raises
    ------
    DepthfixError
        A folder that is no sequence, an unreadable ``capture.json`` or an
        unknown schema.
    """
    found = capture_files(folder)
    if found.kind != "sequence":
        raise DepthfixError(f"{folder} is a {found.kind} capture, not a sequence")
    path = found.root / CAPTURE_FILE
    record = read_object(path, "capture record")
    if record.get("schema") != CAPTURE_SCHEMA:
        raise DepthfixError(f"{path} is not a {CAPTURE_SCHEMA} record",
                            hint="write sequences with depthfix import or depthfix capture")
    intr = load_intrinsics(found.root / INTRINSICS_FILE, depth_scale=depth_scale)
    return Sequence(root=found.root, intrinsics=intr, record=record, names=found.frames)

