"""Frames evaluated in worker processes, several at once, results handed back in frame order.

One evaluation runs on one core (NumPy, libigl and Embree here are single
threaded, and the GIL serialises the rest), so on a machine with two cores
:class:`EvaluatorPool` runs ``workers`` processes, each with its own
:class:`~depthfix.evaluator.engine.FrameEvaluator` (bundle loaded and
verified once per worker), and gives frame ``k`` to worker ``k mod
workers``. Frames travel through one shared-memory slot per worker (a copy,
no pickling of the images: an anonymous ``memfd`` on Linux, elsewhere an
unlinked temporary file, mapped by both processes and freed with the last of
them, however they end); the frame's header and the results go pickled over
the worker's pipes (:mod:`depthfix.workerprocess`, the worker core the
campaign's workers use too), and are yielded in the order the frames were
taken, whichever worker finished first. ``multiprocessing.shared_memory`` is
not used: on Python 3.11 a process that attaches a segment it did not create
starts a resource tracker that unlinks the segment when that process exits.

The numbers are those of one evaluator: each worker tracks the markers from
the last frame it saw (two frames back with two workers, a few pixels), and a
windowed search finds the full-frame search's corners (see
:mod:`depthfix.evaluator.tracking`). Each worker sees the same frames in
every run, so a recording gives the same bytes every time (a frame waits for
its worker rather than go to another that is idle). Workers ignore Ctrl-C,
which the parent handles: it stops them and releases the shared memory
however the run ends; they die with it. A worker that dies while it
evaluates a frame (a crash in native code, a ``kill -9``) costs that frame
alone: it is refused at stage ``worker``, the message naming the frame and
how the worker ended, a new worker takes the slot (loading the bundle again)
and the run goes on.

Workers help only where cores are free: two workers and the parent's feed
thread need about two cores, and on a shared machine they only add start-up
(about 2 s to import and verify the bundle in each) and contention.
:func:`choose_workers` is what ``depthfix live --workers auto`` (the default)
runs: two workers when at least :data:`AUTO_FREE_CORES` of the cores this
process may use are free by the 1-minute load average (``/proc/loadavg``),
otherwise one process. ``benchmarks/live.py`` measures both and says which
wins on the machine it runs on.

>>> choose_workers("auto", cores=2, load=0.2).workers
2
>>> choose_workers("auto", cores=2, load=3.5).reason
'auto: one process (2 cores, load average 3.50: 0.0 free; two workers need 1.5 free)'
"""

from __future__ import annotations

import mmap
import os
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from depthfix.camera import Intrinsics
from depthfix.errors import DepthfixError
from depthfix.evaluator.engine import FrameEvaluator, FrameRefused
from depthfix.evaluator.options import EvaluateOptions
from depthfix.evaluator.result import Result
from depthfix.live.feed import FeedTimes, FrameFeed
from depthfix.sequence import Frame
from depthfix.workerprocess import Finished, WorkerPool, WorkerSpec

__all__ = ["AUTO_FREE_CORES", "AUTO_WORKERS", "WORKER_STAGE", "EvaluatorPool", "Outcome", "WorkerChoice",
           "choose_workers", "free_cores"]

Outcome = tuple[Frame, FeedTimes | None, Result | None, FrameRefused | None, float]
"""A frame, how it was read, its result or refusal, and the evaluation's wall time (s)."""

_START_TIMEOUT_S = 120.0
WORKER_STAGE = "worker"
"""The stage a frame is refused at when its worker died while evaluating it (the run goes on)."""

AUTO_WORKERS = 2
"""Workers ``auto`` starts when the cores are free (more than two only add start-up: one process keeps pace
with a 30 frames/s camera, and the parent's reading is the next bottleneck)."""
AUTO_FREE_CORES = 1.5
"""Free cores (cores less the 1-minute load average) at which ``auto`` starts :data:`AUTO_WORKERS` workers."""


@dataclass(frozen=True)
class WorkerChoice:
    """How many processes evaluate, and why (recorded in the live summary).

    Attributes
    ----------
    workers : int
        1: in this process.
    reason : str
    """

    workers: int
    reason: str


def free_cores(cores: int | None = None, load: float | None = None) -> tuple[int, float, float]:
    """``(cores, load, free)``: the cores this process may use, the 1-minute load average, and their difference.

    Parameters
    ----------
    cores, load : optional
        Given instead of read (``os.sched_getaffinity``, ``/proc/loadavg``).
    """
    if cores is None:
        try:
            cores = len(os.sched_getaffinity(0))
        except (AttributeError, OSError):
            cores = os.cpu_count() or 1
    if load is None:
        try:
            load = os.getloadavg()[0]  # /proc/loadavg on Linux
        except (AttributeError, OSError):
            load = float(cores)  # unknown: assume busy, so auto stays at one process
    return cores, load, max(0.0, cores - load)


def choose_workers(requested: int | str = "auto", *, cores: int | None = None,
                   load: float | None = None) -> WorkerChoice:
    """The worker count for ``--workers``: a number as given, or ``"auto"``'s choice from the free cores.

    Parameters
    ----------
    requested : int or "auto"
    cores, load : optional
        See :func:`free_cores`.

    Raises
    ------
    DepthfixError
        For anything but ``auto`` or a whole number from 1 to 64.
    """
    if requested != "auto":
        if isinstance(requested, bool) or not isinstance(requested, int) or not 1 <= requested <= 64:
            raise DepthfixError(f"--workers {requested!r} must be auto or a whole number from 1 to 64")
        return WorkerChoice(requested, f"--workers {requested}")
    n, avg, free = free_cores(cores, load)
    if n >= AUTO_WORKERS and free >= AUTO_FREE_CORES:
        return WorkerChoice(AUTO_WORKERS, f"auto: {AUTO_WORKERS} workers ({n} cores, load average {avg:.2f}: "
                                          f"{free:.1f} free)")
    return WorkerChoice(1, f"auto: one process ({n} core{'s' if n != 1 else ''}, load average {avg:.2f}: "
                           f"{free:.1f} free; two workers need {AUTO_FREE_CORES} free)")


def _frame_evaluator(bundle_root: str, intrinsics: Intrinsics, options: EvaluateOptions,
                     distance: str, metrology: bool) -> FrameEvaluator:
    """The worker's evaluator (bundle loaded and verified once)."""
    return FrameEvaluator(Path(bundle_root), intrinsics, options, distance=distance, metrology=metrology)


def _evaluate(evaluator: FrameEvaluator, frame: Frame) -> tuple[Any, ...]:
    """One frame's evaluation in a worker, as the message the parent reads (:meth:`EvaluatorPool._outcome`)."""
    first = evaluator.pattern_check is None
    try:
        result = evaluator.evaluate(frame).portable()  # without what does not pickle (the ray-tracing scene)
        check = evaluator.pattern_check.describe() if first and evaluator.pattern_check else None
        return ("ok", result, check)
    except FrameRefused as exc:
        return ("refused", exc.stage, exc.message, exc.hint, exc.problems)
    except DepthfixError as exc:
        return ("error", exc.message, exc.hint, exc.problems)
    except Exception as exc:
        return ("error", f"the evaluation failed: {type(exc).__name__}: {exc}", None, [])


def _start_worker(fd: int, size: int, bundle_root: str, intrinsics: Intrinsics, options: EvaluateOptions,
                  distance: str, metrology: bool) -> Callable[[tuple[Any, ...]], tuple[Any, ...]]:
    """A worker's start: map its slot, make its evaluator; return what evaluates the frame in the slot."""
    slot = mmap.mmap(fd, size)
    evaluator = _frame_evaluator(bundle_root, intrinsics, options, distance, metrology)

    def handle(header: tuple[Any, ...]) -> tuple[Any, ...]:
        cshape, ts, index, truth = header
        color = np.ndarray(cshape, np.uint8, slot, 0)
        depth = np.ndarray((intrinsics.height, intrinsics.width), np.uint16, slot, color.nbytes)
        return _evaluate(evaluator, Frame(color, depth, ts, index, truth=truth))

    return handle


def _shared_slot(size: int) -> tuple[int, mmap.mmap]:
    """``(fd, mapping)`` of ``size`` bytes of memory a worker maps too (see the module docstring)."""
    if hasattr(os, "memfd_create"):
        fd = os.memfd_create("depthfix-live-frame")
    else:
        fd, path = tempfile.mkstemp(prefix="depthfix-live-frame-")
        os.unlink(path)
    try:
        os.ftruncate(fd, size)
        return fd, mmap.mmap(fd, size)
    except BaseException:
        os.close(fd)
        raise


class EvaluatorPool:
    """Worker processes evaluating frames in parallel (see the module docstring).

    Parameters
    ----------
    bundle_root : path
        The bundle folder (each worker loads and verifies it).
    intrinsics : Intrinsics
        The source's, with the raw depth's scale.
    options : EvaluateOptions
    distance : {"analytic", "mesh"}
    workers : int
        Processes (2 or more).
    metrology : bool
        Run the metrology stage too (``LiveOptions.metrology``).

    Attributes
    ----------
    pattern_check : str or None
        The first worker's pattern check on its first frame, described.

    Raises
    ------
    DepthfixError
        A worker's evaluator could not be made (its error, as one process
        would give it), or the workers did not start.
    """

    def __init__(self, bundle_root: str | Path, intrinsics: Intrinsics, options: EvaluateOptions, distance: str,
                 workers: int, *, metrology: bool = False) -> None:
        self.intrinsics = intrinsics
        self.pattern_check: str | None = None
        k = intrinsics
        size = k.width * k.height * (3 + 2)
        self._slots: list[tuple[int, mmap.mmap]] = []
        self._pool: WorkerPool | None = None
        try:
            for _ in range(workers):
                self._slots.append(_shared_slot(size))
            self._pool = WorkerPool([WorkerSpec(_start_worker, (fd, size, str(bundle_root), intrinsics, options,
                                                                distance, metrology), fds=(fd,))
                                     for fd, _ in self._slots],
                                    attempts=1)  # a frame that crashed its worker is not run again
            self._pool.wait_ready(_START_TIMEOUT_S)
        except BaseException:
            self.close()
            raise

    @property
    def pids(self) -> list[int | None]:
        """Each worker's process id now."""
        return self._pool.pids if self._pool is not None else []

    def _send(self, slot: int, seq: int, frame: Frame) -> None:
        color, depth = np.ascontiguousarray(frame.color), np.ascontiguousarray(frame.depth)
        buf = self._slots[slot][1]
        np.ndarray(color.shape, np.uint8, buf, 0)[...] = color
        np.ndarray(depth.shape, np.uint16, buf, color.nbytes)[...] = depth
        assert self._pool is not None
        self._pool.give(slot, seq, (color.shape, frame.timestamp_s, frame.index, frame.truth))

    def outcomes(self, feed: FrameFeed) -> Iterator[Outcome]:
        """Evaluate the feed's frames; yield each frame's outcome in the order the frames were taken."""
        assert self._pool is not None
        n = len(self._slots)
        idle = set(range(n))
        inflight: dict[int, tuple[Frame, FeedTimes | None, float]] = {}
        done: dict[int, Outcome] = {}
        taken = emitted = 0
        exhausted = False
        while True:
            while taken % n in idle and not exhausted:  # frame k to worker k mod n: each tracks the same frames
                frame = feed.get(timeout=None if not inflight else 0.002)
                if frame is None:
                    exhausted = feed.exhausted
                    break
                self._send(taken % n, taken, frame)
                idle.discard(taken % n)
                inflight[taken] = (frame, feed.last_times, time.perf_counter())
                taken += 1
            if not inflight:
                if exhausted:
                    return
                continue
            for item in self._pool.wait(timeout=0.002 if taken % n in idle and not exhausted else 0.1):
                frame, read, t0 = inflight.pop(item.key)
                idle.add(item.slot)
                done[item.key] = self._outcome(item, frame, read, time.perf_counter() - t0)
            while emitted in done:
                yield done.pop(emitted)
                emitted += 1

    def _outcome(self, item: Finished, frame: Frame, read: FeedTimes | None, seconds: float) -> Outcome:
        if item.status == "lost":
            why = DepthfixError(f"frame {frame.index}: {item.value}", hint="a new worker took its place; if it "
                                "happens again, use --workers 1 to see the crash")
            return frame, read, None, FrameRefused(WORKER_STAGE, why), seconds
        if item.status == "raised":
            raise DepthfixError(f"the evaluation failed: {item.value.splitlines()[0]}")
        msg = item.value
        if msg[0] == "ok":
            if msg[2] is not None and self.pattern_check is None:
                self.pattern_check = msg[2]
            return frame, read, msg[1], None, seconds
        if msg[0] == "refused":
            _, stage, message, hint, problems = msg
            return frame, read, None, FrameRefused(stage, DepthfixError(message, hint, problems)), seconds
        _, message, hint, problems = msg
        raise DepthfixError(message, hint=hint, problems=problems)

    def close(self) -> None:
        """Stop the workers and release the shared memory."""
        if self._pool is not None:
            self._pool.close()
        for fd, mapping in self._slots:
            mapping.close()
            os.close(fd)
        self._pool, self._slots = None, []
