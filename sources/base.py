"""The source interface: anything that yields frames, depth aligned to colour.

A :class:`Source` is what ``depthfix import``, ``depthfix capture`` and
``depthfix live`` read from: a live camera, a recording (RealSense ``.bag`` /
``.db3``, a ROS 1 or ROS 2 bag from any driver, an Azure Kinect ``.mkv``) or a
depthfix sequence folder. Each yields :class:`~depthfix.sequence.Frame`
objects (colour, raw depth aligned to colour, timestamp, per-frame metadata)
and describes itself with

``intrinsics``
    The colour camera's :class:`~depthfix.camera.Intrinsics`, with the depth
    scale of the frames' raw depth.
``info``
    A :class:`~depthfix.sequence.CaptureInfo`: device, streams, every sensor
    option the source exposes, the post-processing filters applied and how
    depth was aligned; it becomes the sequence's ``capture.json``.
``dropped``
    The frames delivered but not usable, each with the reason.

Live capture is a thin layer over the same code path that plays files: the
camera source and the file source differ only in how the pipeline is started.

>>> from depthfix.sequence import Frame
>>> import numpy as np
>>> class Two(Source):
...     kind = "example"
...     def _frames(self):
...         for i in range(2):
...             yield Frame(np.zeros((2, 2), np.uint8), np.full((2, 2), 600, np.uint16), i / 30, i)
>>> from depthfix.camera import Intrinsics
>>> with Two(Intrinsics(2, 2, 100.0, 100.0, 0.5, 0.5), CaptureInfo()) as src:
...     [f.index for f in src.frames()]
[0, 1]
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

from depthfix.camera import Intrinsics
from depthfix.sequence import CaptureInfo, Dropped, Frame

__all__ = ["Listing", "Source", "Stream"]


@dataclass(frozen=True)
class Stream:
    """A stream or topic found in a source.

    Attributes
    ----------
    name : str
        Stream or topic name (``/camera/camera/color/image_raw``, ``color``).
    kind : str
        ``color``, ``infrared`` (an 8-bit infrared image, usable for the markers),
        ``depth``, ``camera_info``, ``tf`` or ``other`` (an image whose encoding
        depthfix does not read, or a topic of another type).
    encoding : str
        Pixel format or message type (``rgb8``, ``16UC1``, ``z16``...).
    width, height : int or None
    fps : float or None
    count : int or None
        Messages or frames in the recording.
    """

    name: str
    kind: str
    encoding: str = ""
    width: int | None = None
    height: int | None = None
    fps: float | None = None
    count: int | None = None

    def to_json(self) -> dict[str, Any]:
        """The ``capture.json`` ``streams`` entry."""
        return {"name": self.name, "kind": self.kind, "format": self.encoding, "width": self.width,
                "height": self.height, "fps": self.fps, "count": self.count}


@dataclass(frozen=True)
class Listing:
    """What ``depthfix import RECORDING --list`` prints: the streams found and the choice made.

    Attributes
    ----------
    kind : str
        The source format (``realsense-db3``, ``ros2``, ``kinect-mkv``...).
    streams : tuple of Stream
    chosen : dict
        ``{role: stream name}`` for ``color`` and ``depth`` (and ``camera_info``...).
    notes : tuple of str
        Why the choice was made, and anything doubtful.
    """

    kind: str
    streams: tuple[Stream, ...]
    chosen: dict[str, str | None] = field(default_factory=dict)
    notes: tuple[str, ...] = ()

    def to_text(self) -> str:
        """A readable table."""
        head = f"{'stream':<56} {'kind':<12} {'format':<22} {'size':>11} {'fps':>6} {'count':>6}"
        lines = [f"source: {self.kind}", "", head, "-" * len(head)]
        picked = {v: k for k, v in self.chosen.items() if v}
        for s in self.streams:
            size = f"{s.width}x{s.height}" if s.width and s.height else ""
            fps = f"{s.fps:.4g}" if s.fps else ""
            mark = f"  <- {picked[s.name]}" if s.name in picked else ""
            lines.append(f"{s.name:<56} {s.kind:<12} {s.encoding:<22} {size:>11} {fps:>6} "
                         f"{'' if s.count is None else s.count:>6}{mark}")
        lines.append("")
        lines += [f"{role}: {name or '(none)'}" for role, name in self.chosen.items()]
        lines += [f"note: {n}" for n in self.notes]
        return "\n".join(lines)


class Source:
    """Base class of every source: a context manager that yields frames.

    Parameters
    ----------
    intrinsics : Intrinsics
        Of the colour stream; ``depth_scale`` is that of ``Frame.depth``.
    info : CaptureInfo

    Subclasses set :attr:`kind`, implement :meth:`_frames` and, when they
    hold resources, :meth:`close`.
    """

    kind: str = "source"

    def __init__(self, intrinsics: Intrinsics, info: CaptureInfo) -> None:
        self.intrinsics = intrinsics
        self.info = info
        self.dropped: list[Dropped] = []

    @property
    def fps(self) -> float | None:
        """The colour stream's nominal rate, frames per second (None when unknown)."""
        for s in self.info.streams:
            if s.get("kind", s.get("name")) == "color" and s.get("fps"):
                return float(s["fps"])
        return None

    @property
    def image_counts(self) -> tuple[int, int] | None:
        """``(colour, depth)`` images the recording's index lists (None when unknown, as for a camera).

        A source delivers at most the fewer of the two frames (each pairs one of each); read from the
        ``count`` of the colour and depth ``streams`` records, without decoding anything.
        """
        counts = {s.get("kind", s.get("name")): s.get("count") for s in self.info.streams}
        pair = (counts.get("color"), counts.get("depth"))
        if not all(isinstance(c, int) and not isinstance(c, bool) and c > 0 for c in pair):
            return None
        return pair  # type: ignore[return-value]

    def frames(self) -> Iterator[Frame]:
        """The frames, in order; unusable ones are added to :attr:`dropped` instead.

        A frame whose (aligned) depth is empty, every pixel 0 (an all-NaN
        float image, or depth the alignment put nowhere in the colour image),
        is dropped with that reason: it holds nothing to measure.
        """
        for frame in self._frames():
            if frame.depth.any():
                yield frame
            else:
                self.drop(frame.index, frame.timestamp_s, "its depth aligned to colour is empty (no pixel has depth)")

    def _frames(self) -> Iterator[Frame]:
        raise NotImplementedError

    def drop(self, index: int | None, timestamp_s: float | None, reason: str) -> None:
        """Record a frame that cannot be used."""
        self.dropped.append(Dropped(index, timestamp_s, reason))

    def close(self) -> None:
        """Release the source's files or device."""

    def __enter__(self) -> Source:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
