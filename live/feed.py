"""A source's frames read in a thread of their own, as a camera delivers them.

:class:`FrameFeed` runs the source's frame iterator (decoding a recording's
images, or waiting on a camera) in a producer thread and hands the frames to
the evaluating thread through a one-frame mailbox, so reading the next frame
overlaps evaluating this one. Two modes:

``paced=False`` (a recording played as fast as it can be evaluated)
    The producer waits while the mailbox is full: every frame is evaluated,
    none is dropped, and the loop runs at the evaluation's speed.
``paced=True`` (``--realtime``, and always a live camera)
    Frames arrive on a schedule, whatever the evaluation does: a recording's
    frame ``k`` arrives at ``t_start + (timestamp_k - timestamp_0)`` on the
    feed's clock (without timestamps, at the recording's frame rate); a
    camera's frame when the camera delivers it. Each time the consumer asks
    (the evaluator is free), it gets the newest frame that has arrived, or
    waits for the next one; every older frame it was not given is dropped
    and counted, "arrived while the previous frame was being evaluated", as a
    camera's one-frame queue drops what nobody read in time. Which frames are
    dropped therefore follows from the arrival times and the instants the
    consumer asks alone, not from how fast the recording is decoded: the
    producer reads up to ``lookahead`` frames ahead (it must read a frame
    to know its timestamp), and the consumer waits for it when it lags. A
    recording that decodes slower than its frame rate (42 ms a 640 x 360
    frame on a machine with a load of 23 on 2 cores, against 33 ms at
    30 frames/s) therefore plays slower than real time; the drops still
    follow the timestamps.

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
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace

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
        Paced: the ``clock()`` time the frame arrived (a recording: its
        recorded time after the first frame's, from the start; a camera: when
        it was read).
    handed_s : float, s
        The ``clock()`` time the consumer was given it (paced: never before
        ``due_s``).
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
        Frames arrive on their schedule; the consumer gets the newest arrived,
        the older ones are dropped.
    pace_timestamps : bool
        With ``paced``, frames arrive at their recorded times (a recording);
        without, when read (a camera, which paces itself).
    limit : int, optional
        Stop after reading this many frames from the source.
    clock : callable
        Monotonic seconds (``time.monotonic``).
    sleep : callable, optional
        ``sleep(seconds)``: how the consumer waits for the next frame's
        arrival (default: an interruptible wait on the wall clock). Pass one
        that advances ``clock`` to run a schedule without waiting.
    lookahead : int
        Frames a paced recording is read ahead of the consumer (at least 2).

    Attributes
    ----------
    dropped : list of Dropped
        Frames the feed dropped (paced mode), with the reason.
    last_times : FeedTimes or None
        The times of the frame :meth:`get` returned last.
    ended : str or None
        Why the feed stopped: ``"end of the recording"``, ``"stopped"``,
        ``"--frames reached"`` or ``"error"``.
    error : BaseException or None
        The producer's error.
    """

    def __init__(self, source: Source, *, paced: bool = False, pace_timestamps: bool = True,
                 limit: int | None = None, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], object] | None = None, lookahead: int = 4) -> None:
        self.source = source
        self.paced = paced
        self.pace_timestamps = pace_timestamps
        self.limit = limit
        self.clock = clock
        self.sleep = sleep
        # two at least: the consumer may wait for the frame after the newest arrived one to be read
        self.capacity = max(2, int(lookahead)) if paced else 1
        self.dropped: list[Dropped] = []
        self.ended: str | None = None
        self.error: BaseException | None = None
        self.last_times: FeedTimes | None = None
        self.handed = 0
        self._queue: deque[tuple[Frame, FeedTimes]] = deque()
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._done = False
        self._thread = threading.Thread(target=self._run, name="depthfix-live-feed", daemon=True)

    # -- producer -----------------------------------------------------------------------------------
    def _due(self, frame: Frame, position: int, start: float, first_ts: float | None) -> float | None:
        """Clock time (``clock``) at which a paced recording's frame arrives."""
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
                read_at = self.clock()
                due = None
                if self.paced:
                    if self.pace_timestamps:
                        if start is None:
                            start, first_ts = read_at, frame.timestamp_s
                        due = self._due(frame, produced, start, first_ts)
                    due = read_at if due is None else due  # a camera's frame arrives when it is read
                if self._stop.is_set():
                    reason = "stopped"
                    break
                self._put(frame, FeedTimes(wall, cpu, due, read_at))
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
            if self.paced and not self.pace_timestamps:
                if len(self._queue) >= self.capacity:  # a camera never waits: its oldest unread frame is lost
                    self._drop(self._queue.popleft()[0], ARRIVED_WHILE_EVALUATING)
            else:
                while len(self._queue) >= self.capacity and not self._stop.is_set():
                    self._cond.wait(0.1)
                if self._stop.is_set():
                    return
            self._queue.append((frame, times))
            self._cond.notify_all()

    def _drop(self, frame: Frame, reason: str) -> None:
        self.dropped.append(Dropped(frame.index, frame.timestamp_s, reason))

    # -- consumer -----------------------------------------------------------------------------------
    def start(self) -> FrameFeed:
        """Start the producer thread."""
        self._thread.start()
        return self

    def get(self, timeout: float | None = None) -> Frame | None:
        """The next frame; ``None`` once the feed has ended (then see :attr:`ended` and :attr:`error`).

        Paced, the newest frame that has arrived by now (the frames before it
        that were never handed over are dropped), or the next to arrive.

        Parameters
        ----------
        timeout : float, optional, s
            Give up waiting after this long, returning ``None`` with
            :attr:`ended` still ``None``.
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        now = self.clock()  # the instant the consumer is free
        while True:
            with self._cond:
                while True:
                    if self._stop.is_set():
                        return None
                    picked, due = self._pick(now)
                    if picked is not None:
                        return self._hand(picked, now)
                    if due is not None or (self._done and not self._queue):
                        break
                    wait = 0.1 if deadline is None else min(0.1, deadline - time.monotonic())
                    if wait <= 0:
                        return None
                    self._cond.wait(wait)  # short waits: Ctrl-C reaches the main thread promptly
            if due is None:
                return None
            if not self._idle_until(due, deadline):
                return None
            now = max(now, due)

    def _pick(self, now: float) -> tuple[tuple[Frame, FeedTimes] | None, float | None]:
        """The frame to hand over at ``now``; or when the next one arrives (lock held)."""
        q = self._queue
        if not self.paced:
            return (q.popleft() if q else None), None
        while len(q) >= 2 and q[1][1].due_s <= now:  # type: ignore[operator]
            self._drop(q.popleft()[0], ARRIVED_WHILE_EVALUATING)
        if not q:
            return None, None
        due = q[0][1].due_s
        assert due is not None
        if due > now:
            return None, due
        # arrived; the newest only if the next frame is known not to have arrived yet
        if len(q) >= 2 or self._done or not self.pace_timestamps:
            return q.popleft(), None
        return None, None  # the producer is behind the schedule: wait for it to read the next frame

    def _hand(self, picked: tuple[Frame, FeedTimes], now: float) -> Frame:
        frame, times = picked
        self.last_times = replace(times, handed_s=now if self.paced else self.clock())
        self.handed += 1
        self._cond.notify_all()
        return frame

    def _idle_until(self, due: float, deadline: float | None) -> bool:
        """Wait (outside the lock) until ``due`` on the feed's clock; False if stopped or past ``deadline``."""
        while not self._stop.is_set() and (left := due - self.clock()) > 0:
            if deadline is not None:
                if time.monotonic() >= deadline:
                    return False
                left = min(left, deadline - time.monotonic())
            if self.sleep is not None:
                self.sleep(left)
            else:
                self._stop.wait(min(left, 0.1))  # the stop event doubles as an interruptible sleep
        return not self._stop.is_set()

    @property
    def exhausted(self) -> bool:
        """The producer has stopped and every frame it read has been taken."""
        with self._cond:
            return self._done and not self._queue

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
            now = self.clock()
            for frame, times in self._queue:  # arrived, taken by nobody: dropped like any late frame
                if self.paced and times.due_s is not None and times.due_s <= now:
                    self._drop(frame, "read but not evaluated before the stop")
            self._queue.clear()
            if self.ended is None:
                self.ended = "stopped"

    def __enter__(self) -> FrameFeed:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
