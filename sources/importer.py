"""``depthfix import``: a recording (or a live source) saved as a sequence capture.

>>> import_recording("no/such.bag", "out/x")
Traceback (most recent call last):
...
depthfix.errors.DepthfixError: recording no/such.bag not found
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from depthfix.atomic import atomic_directory, check_target
from depthfix.bounds import check_int
from depthfix.errors import DepthfixError
from depthfix.progress import ProgressLike, progress_bar
from depthfix.sequence import SequenceWriter
from depthfix.sources.base import Source
from depthfix.sources.registry import open_recording

__all__ = ["ImportSummary", "Selection", "import_recording", "save_source"]


@dataclass(frozen=True)
class Selection:
    """Which of a source's usable frames to keep.

    Attributes
    ----------
    frames : int or None
        How many to keep (None: all from ``start``).
    start : int
        Usable frames to skip first.
    every : int
        Keep every ``every``-th frame from ``start``.
    """

    frames: int | None = None
    start: int = 0
    every: int = 1

    def __post_init__(self) -> None:
        if self.frames is not None:
            check_int("frames", self.frames, low=1)
        check_int("start", self.start, low=0)
        check_int("every", self.every, low=1)

    def keeps(self, position: int) -> bool:
        """Whether the ``position``-th usable frame is kept."""
        return position >= self.start and (position - self.start) % self.every == 0

    def to_json(self) -> dict[str, int | None]:
        """The ``capture.json`` ``selection`` record."""
        return {"frames": self.frames, "start": self.start, "every": self.every}


@dataclass(frozen=True)
class ImportSummary:
    """What an import wrote.

    Attributes
    ----------
    out : Path
    frames : int
        Frames saved.
    usable : int
        Usable frames the source delivered (up to the last one needed).
    dropped : int
        Frames the source delivered that were not usable.
    kind : str
        The source's kind.
    """

    out: Path
    frames: int
    usable: int
    dropped: int
    kind: str


def save_source(source: Source, out: str | Path, selection: Selection | None = None, *, force: bool = False,
                inputs: tuple[str | Path, ...] = (), progress: ProgressLike = False) -> ImportSummary:
    """Save a source's frames as a sequence capture, atomically.

    Parameters
    ----------
    source : Source
    out : path
        The sequence folder to create.
    selection : Selection, optional
    force : bool
        Replace an existing depthfix output at ``out``.
    inputs : tuple of path
        The recording, which ``out`` must not replace.
    progress : bool or callable
        Report each frame saved, against the frames the selection and the
        recording's index give (:mod:`depthfix.progress`).

    Raises
    ------
    DepthfixError
        No usable frame, or fewer than ``selection.frames``: refused before
        any frame is decoded when the source's index says so
        (:attr:`~depthfix.sources.base.Source.image_counts`).
    """
    sel = selection or Selection()
    counts = source.image_counts
    if sel.frames is not None and counts is not None:  # refused from the index, before any frame is decoded
        reachable = len(range(sel.start, min(counts), sel.every))
        if reachable < sel.frames:
            raise _beyond(sel, f"it holds {min(counts)} frames ({counts[0]} colour and {counts[1]} depth images)",
                          reachable)
    kept = usable = 0
    with progress_bar(progress, _expected(sel, counts), "import", "frame") as bar:
        with atomic_directory(out, force=force, inputs=inputs) as tmp:
            writer = SequenceWriter(tmp, source.intrinsics, source.info, sel.to_json())
            for frame in source.frames():
                if sel.keeps(usable):
                    writer.add(frame)
                    kept += 1
                    bar.update()
                usable += 1
                if sel.frames is not None and kept == sel.frames:
                    break
            for d in source.dropped:
                writer.drop(d)
            if sel.frames is not None and kept < sel.frames:
                raise _beyond(sel, f"it has {usable} usable frames", kept)
            writer.close()
    return ImportSummary(Path(out), kept, usable, len(source.dropped), source.kind)


def _expected(sel: Selection, counts: tuple[int, int] | None) -> int | None:
    """The frames an import keeps: ``--frames``, or what the index holds from ``--start`` every ``--every``.

    From the index it is an upper bound (frames with empty depth are dropped); None when neither says.
    """
    if sel.frames is not None:
        return sel.frames
    return None if counts is None else len(range(sel.start, min(counts), sel.every))


def _beyond(sel: Selection, holds: str, reachable: int) -> DepthfixError:
    """The refusal of a ``--frames`` the recording cannot give: what it ``holds``, and how many are ``reachable``."""
    return DepthfixError(f"--frames {sel.frames} is beyond the recording: {holds}, {reachable} of them from "
                         f"--start {sel.start} every {sel.every}",
                         hint=f"use --frames {reachable} or fewer" if reachable else "lower --start")


def import_recording(recording: str | Path, out: str | Path, selection: Selection | None = None, *,
                     topics: tuple[str, str] | None = None, alignment: str | None = None, force: bool = False,
                     progress: ProgressLike = False) -> ImportSummary:
    """Read a recording of any registered format and save it as a sequence capture.

    Parameters
    ----------
    recording : path
        A RealSense ``.bag`` / ``.db3``, a ROS 1 ``.bag``, a ROS 2 bag folder
        or file (``.db3``, ``.mcap``), an Azure Kinect ``.mkv``, or a depthfix
        capture folder.
    out : path
        The sequence folder to create (never inside or over the recording).
    selection : Selection, optional
    topics : (color, depth), optional
        ROS bags: the topics to read instead of the automatic choice.
    alignment : str, optional
        How unaligned depth is aligned to colour (see
        :func:`depthfix.sources.registry.open_recording`); None: the format's default.
    force : bool
        Replace an existing depthfix output at ``out``.
    progress : bool or callable
        Report each frame saved, against the frames the selection and the
        recording's index give (:mod:`depthfix.progress`).
    """
    check_target(out, force, inputs=(recording,))
    with open_recording(recording, topics=topics, alignment=alignment) as source:
        return save_source(source, out, selection, force=force, inputs=(recording,), progress=progress)
