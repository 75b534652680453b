"""``--out DIR`` and ``--record DIR``: what a live run leaves on disk, each folder whole or not at all.

:class:`OutSink` writes ``live.jsonl`` (one JSON line per frame taken:
:meth:`~depthfix.live.loop.LiveFrame.to_json`) and ``summary.json`` (schema
``depthfix.live-summary/1``: frames, frames/s, dropped and refused with their
reasons, the medians, the last window's temporal noise, and the source's
record). The lines are streamed into the output's temporary folder as they
come and the folder is moved into place when the run ends, however it ends
(the source's end, Ctrl-C, a truncated recording), so a run leaves a complete
folder or, if it cannot write one, nothing.

:class:`RecordSink` saves the frames taken, raw, as a sequence capture
(:class:`~depthfix.sequence.SequenceWriter`) that ``depthfix evaluate --frame
K`` evaluates in full later. PNG encoding runs in a writer thread with a
bounded queue; when the disk is slower than the camera the loop waits for it
(and a camera's frames arriving meanwhile are dropped and counted), so every
frame evaluated is also recorded.
"""

from __future__ import annotations

import contextlib
import queue
import threading
from pathlib import Path
from typing import IO, Any

from depthfix.atomic import atomic_directory, check_target
from depthfix.errors import DepthfixError
from depthfix.jsonio import dumps, plain
from depthfix.live.loop import LiveContext, LiveFrame, LiveRun, Sink
from depthfix.live.summary import LiveSummary
from depthfix.sequence import Frame, SequenceWriter

__all__ = ["LIVE_FILE", "RECORD_QUEUE_FRAMES", "SUMMARY_FILE", "OutSink", "RecordSink"]

LIVE_FILE = "live.jsonl"
SUMMARY_FILE = "summary.json"
RECORD_QUEUE_FRAMES = 32
"""Frames the recorder may hold before the loop waits for the disk (about 1 s of a 30 frames/s camera)."""


def _one_line(obj: Any) -> str:
    import json

    return json.dumps(plain(obj), sort_keys=True, allow_nan=False, separators=(",", ":")) + "\n"


class OutSink(Sink):
    """``live.jsonl`` and ``summary.json`` in a new folder (see the module docstring).

    Parameters
    ----------
    out : path
        The folder to create.
    force : bool
        Replace an existing depthfix output there.
    inputs : tuple of path
        The recording and the bundle, which the output must not replace.
    """

    def __init__(self, out: str | Path, *, force: bool = False, inputs: tuple[str | Path, ...] = ()) -> None:
        self.out = Path(out)
        self.force = force
        self.inputs = inputs
        check_target(self.out, force, inputs)
        self._stack = contextlib.ExitStack()
        self._lines: IO[str] | None = None
        self._tmp: Path | None = None
        self._context: LiveContext | None = None
        self.written: list[Path] = []

    def start(self, context: LiveContext) -> None:
        """Open the temporary folder and ``live.jsonl`` in it."""
        self._context = context
        self._tmp = self._stack.enter_context(atomic_directory(self.out, self.force, self.inputs, kind="live"))
        self._lines = self._stack.enter_context(open(self._tmp / LIVE_FILE, "w", encoding="utf-8"))

    def frame(self, item: LiveFrame, run: LiveRun) -> None:
        """Append the frame's line."""
        assert self._lines is not None
        self._lines.write(_one_line(item.to_json()))

    def close(self, summary: LiveSummary, interrupted: bool) -> None:
        """Write ``summary.json`` and move the folder into place."""
        if self._tmp is None:  # never started, or a signal came between the folder's making and its naming here
            self._stack.__exit__(DepthfixError, DepthfixError("not started"), None)
            return
        if summary.frames == 0 and not interrupted:  # a wrong bundle, an empty source: nothing is written
            self._stack.__exit__(DepthfixError, DepthfixError("no frames"), None)
            self._tmp = None
            return
        ctx = self._context
        assert ctx is not None
        data = summary.to_json()
        data.update(interrupted=interrupted, fixture=ctx.bundle.name, options=ctx.options.to_json(),
                    source={"kind": ctx.source_kind, **ctx.info.to_json()}, intrinsics=ctx.intrinsics.to_json())
        try:
            assert self._lines is not None
            self._lines.flush()
            (self._tmp / SUMMARY_FILE).write_text(dumps(data), encoding="utf-8")
        except BaseException as exc:
            self._stack.__exit__(type(exc), exc, exc.__traceback__)
            raise
        self._stack.close()
        self._tmp = None
        self.written = [self.out / LIVE_FILE, self.out / SUMMARY_FILE]


class RecordSink(Sink):
    """The frames taken, saved as a sequence capture (see the module docstring).

    Parameters
    ----------
    out : path
        The sequence folder to create.
    force : bool
    inputs : tuple of path
    queue_frames : int
        Frames held for the writer thread before the loop waits.
    """

    def __init__(self, out: str | Path, *, force: bool = False, inputs: tuple[str | Path, ...] = (),
                 queue_frames: int = RECORD_QUEUE_FRAMES) -> None:
        self.out = Path(out)
        self.force = force
        self.inputs = inputs
        check_target(self.out, force, inputs)
        self._queue: queue.Queue[Frame | None] = queue.Queue(maxsize=queue_frames)
        self._stack = contextlib.ExitStack()
        self._writer: SequenceWriter | None = None
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._run: LiveRun | None = None
        self.frames = 0
        self.written: list[Path] = []

    def start(self, context: LiveContext) -> None:
        """Open the temporary sequence folder and start the writer thread."""
        tmp = self._stack.enter_context(atomic_directory(self.out, self.force, self.inputs, kind="sequence"))
        info = context.info
        source = {**dict(info.source), "recorded_by": "depthfix live"}
        self._writer = SequenceWriter(tmp, context.intrinsics, type(info)(
            source=source, device=info.device, streams=info.streams, options=info.options, filters=info.filters,
            alignment=info.alignment), {"frames": context.options.frames, "start": 0, "every": 1})
        self._thread = threading.Thread(target=self._write, name="depthfix-live-record", daemon=True)
        self._thread.start()

    def _write(self) -> None:
        assert self._writer is not None
        while (frame := self._queue.get()) is not None:
            if self._error is None:
                try:
                    self._writer.add(frame)
                except BaseException as exc:  # a full disk: reported at close, the loop goes on
                    self._error = exc

    def frame(self, item: LiveFrame, run: LiveRun) -> None:
        """Queue the frame for the writer (waiting while the queue is full)."""
        self._run = run
        if self._error is None:
            self._queue.put(item.frame)
            self.frames += 1

    def close(self, summary: LiveSummary, interrupted: bool) -> None:
        """Write the queued frames and ``capture.json`` (with every dropped frame), then move it into place."""
        if self._thread is None:  # never started, or its start failed midway: remove what it made
            self._stack.__exit__(DepthfixError, DepthfixError("not started"), None)
            return
        self._queue.put(None)
        self._thread.join()
        self._thread = None
        assert self._writer is not None
        if summary.frames == 0:  # nothing to record: a sequence has at least one frame, so none is written
            self._stack.__exit__(DepthfixError, DepthfixError("no frames"), None)
            return
        try:
            if self._error is not None:
                raise self._error
            for d in self._run.dropped() if self._run is not None else []:
                self._writer.drop(d)
            self._writer.close()
        except BaseException as exc:
            self._stack.__exit__(type(exc), exc, exc.__traceback__)
            raise
        self._stack.close()
        self.written = [self.out]
