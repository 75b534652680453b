"""A source's frames read in a thread of their own, as a camera delivers them.

:class:`FrameFeed` runs the source's frame iterator (decoding a recording's
images, or waiting on a camera) in a producer thread and hands the frames to
the evaluating thread through a one-frame mailbox, so reading the next frame
overlaps evaluating this one. Two modes:

``paced=False`` (a recording played as fast as it can be evaluated)
    The producer waits while the mailbox is full: every frame is evaluated,
    none is dropped, and the loop runs at the evaluation's speed.
``paced=True`` (``--realtime``, and always a live camera)
    The producer never waits for the consumer. A recording's frame ``k`` is
    handed over no earlier than ``t_start + (timestamp_k - timestamp_0)`` on
    the wall clock (a camera's frames come at its own rate). A frame that
    arrives while the previous one still waits in the mailbox replaces it,
    and the replaced frame is counted as dropped, "arrived while evaluating",
    as a camera's one-frame queue drops what nobody read in time.

The producer stops at the end of the source, at :meth:`FrameFeed.stop`, or
at an error (a truncated file, an unplugged camera), which the consumer gets
as :attr:`FrameFeed.error` once the frames read before it are consumed.

>>> import numpy as np
>>> from depthfix.camera import Intrinsics
>>> from depthfix.sequence import CaptureInfo, Frame
>>> from depthfix.sources import Source
>>> class Three(Source):
...     def _frames(self):
...         for i in range(3):
...             yield Frame(np.zeros((2, 2), np.uint8), np.full((2, 2), 600, np.uint16), i / 30, i)
>>> feed = FrameFeed(Three(Intrinsics(2, 2, 1.0, 1.0, 0.5, 0.5), CaptureInfo()))
>>> with feed:
...     print([f.index for f in iter(feed.get, None)], feed.ended)
[0, 1, 2] end of the recording
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

from depthfix.errors import DepthfixError
from depthfix.sequence import Dropped, Frame
from depthfix.sources.base import Source

__all__ = ["ARRIVED_WHILE_EVALUATING", "FeedTimes", "FrameFeed"]

ARRIVED_WHILE_EVALUATING = "arrived while the previous frame was being evaluated"
"""The reason a paced feed gives for a frame it dropped."""

_JOIN_S = 10.0


@dataclass(frozen=True)
class FeedTimes:
    """How long the producer took to read one frame.

    Attributes
    ----------
    wall_s : float, s
        Wall time of the source's ``next()`` (decoding, or waiting on a camera).
    cpu_s : float, s
        CPU time of the producer thread in it.
    due_s : float or None, s
        Paced recordings: the ``clock()`` time the frame was due (its
        recorded time after the first frame's, from the start).
    handed_s : float, s
        The ``clock()`` time it was put in the mailbox.
    """

    wall_s: float
    cpu_s: float
    due_s: float | None = None
    handed_s: float = 0.0


class FrameFeed:
    """Read a source in a producer thread; hand frames over one at a time (see the module docstring).

    Parameters
    ----------
    source : Source
        Opened; the feed iterates it but does not close it.
    paced : bool
        Never wait for the consumer; drop frames it has not taken in time.
    pace_timestamps : bool
        With ``paced``, hold each frame until its recorded time (a
        recording); a camera's frames are paced by the camera.
    limit : int, optional
        Stop after handing over this many frames.
    clock : callable
        Monotonic seconds (``time.monotonic``).

    Attributes
    ----------
    dropped : list of Dropped
        Frames the feed dropped (paced mode), with the reason.
    times : dict
        ``{id(frame): FeedTimes}`` of the frames not yet taken with :meth:`get`
        (:meth:`get` returns them through :attr:`last_times`).
    ended : str or None
        Why the feed stopped: ``"end of the recording"``, ``"stopped"``,
        ``"--frames reached"`` or ``"error"``.
    error : BaseException or None
        The producer's error.
    """

    def __init__(self, source: Source, *, paced: bool = False, pace_timestamps: bool = True,
                 limit: int | None = None, clock=time.monotonic) -> None:
        self.source = source
        self.paced = paced
        self.pace_timestamps = pace_timestamps
        self.limit = limit
        self.clock = clock
        self.dropped: list[Dropped] = []
        self.ended: str | None = None
        self.error: BaseException | None = None
        self.last_times: FeedTimes | None = None
        self.handed = 0
        self._slot: tuple[Frame, FeedTimes] | None = None
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._done = False
        self._thread = threading.Thread(target=self._run, name="depthfix-live-feed", daemon=True)

    # -- producer -----------------------------------------------------------------------------------
    def _due(self, frame: Frame, position: int, start: float, first_ts: float | None) -> float | None:
        """Wall-clock time (``clock``) at which a paced recording's frame is due."""
        if frame.timestamp_s is not None and first_ts is not None:
            return start + (frame.timestamp_s - first_ts)
        fps = self.source.fps
        return start + position / fps if fps else None

    def _run(self) -> None:
        frames: Iterator[Frame] = self.source.frames()
        start = first_ts = None
        produced = 0
        reason = "end of the recording"
        try:
            while not self._stop.is_set():
                if self.limit is not None and produced >= self.limit:
                    reason = "--frames reached"
                    break
                t0, c0 = time.perf_counter(), time.thread_time()
                frame = next(frames, None)
                if frame is None:
                    break
                wall, cpu = time.perf_counter() - t0, time.thread_time() - c0
                due = None
                if self.paced and self.pace_timestamps:
                    if start is None:
                        start, first_ts = self.clock(), frame.timestamp_s
                    due = self._due(frame, produced, start, first_ts)
                    if due is not None:
                        # the stop event doubles as an interruptible sleep
                        while not self._stop.is_set() and (left := due - self.clock()) > 0:
                            self._stop.wait(left)
                if self._stop.is_set():
                    reason = "stopped"
                    break
                self._put(frame, FeedTimes(wall, cpu, due, self.clock()))
                produced += 1
            else:
                reason = "stopped"
        except BaseException as exc:  # a truncated file, an unplugged camera: handed to the consumer
            self.error = exc
            reason = "error"
        finally:
            close = getattr(frames, "close", None)
            if close is not None:
                try:
                    close()
                except Exception as exc:  # a source failing while it stops is reported, never raised here
                    if self.error is None:
                        self.error, reason = exc, "error"
            with self._cond:
                self.ended = self.ended or reason
                self._done = True
                self._cond.notify_all()

    def _put(self, frame: Frame, times: FeedTimes) -> None:
        with self._cond:
            if not self.paced:
                while self._slot is not None and not self._stop.is_set():
                    self._cond.wait(0.1)
                if self._stop.is_set():
                    return
            elif self._slot is not None:
                old = self._slot[0]
                self.dropped.append(Dropped(old.index, old.timestamp_s, ARRIVED_WHILE_EVALUATING))
            self._slot = (frame, times)
            self._cond.notify_all()

    # -- consumer -----------------------------------------------------------------------------------
    def start(self) -> FrameFeed:
        """Start the producer thread."""
        self._thread.start()
        return self

    def get(self, timeout: float | None = None) -> Frame | None:
        """The next frame; ``None`` once the feed has ended (then see :attr:`ended` and :attr:`error`).

        Parameters
        ----------
        timeout : float, optional, s
            Give up waiting after this long, returning ``None`` with
            :attr:`ended` still ``None``.
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while self._slot is None and not self._done:
                wait = 0.1 if deadline is None else min(0.1, deadline - time.monotonic())
                if wait <= 0:
                    return None
                self._cond.wait(wait)  # short waits: Ctrl-C reaches the main thread promptly
            if self._slot is None:
                return None
            frame, self.last_times = self._slot
            self._slot = None
            self.handed += 1
            self._cond.notify_all()
            return frame

    @property
    def exhausted(self) -> bool:
        """The producer has stopped and every frame it read has been taken."""
        with self._cond:
            return self._done and self._slot is None

    def stop(self) -> None:
        """Ask the producer to stop and wait for it (at most 10 s: a camera's read returns sooner)."""
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        if self._thread.is_alive():
            self._thread.join(_JOIN_S)
        if self._thread.is_alive():
            raise DepthfixError("the source did not stop within 10 s", hint="unplug and replug the camera")
        with self._cond:
            if self._slot is not None and self.paced:  # taken by nobody: dropped like any late frame
                old = self._slot[0]
                self.dropped.append(Dropped(old.index, old.timestamp_s, "read but not evaluated before the stop"))
            self._slot = None
            if self.ended is None:
                self.ended = "stopped"

    def __enter__(self) -> FrameFeed:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
