"""Frames evaluated in worker processes, several at once, results handed back in frame order.

One evaluation runs on one core (NumPy, libigl and Embree here are single
threaded, and the GIL serialises the rest), so on a machine with two cores
:class:`EvaluatorPool` runs ``workers`` processes, each with its own
:class:`~depthfix.evaluator.stages.FrameEvaluator` (bundle loaded and
verified once per worker), and gives each frame to the next idle one. Frames
travel through one shared-memory slot per worker (a copy, no pickling of the
images); results come back pickled, and are yielded in the order the frames
were taken, whichever worker finished first.

The numbers are those of one evaluator: each worker tracks the markers from
the last frame it saw (two frames back with two workers, a few pixels), and a
windowed search finds the full-frame search's corners (see
:mod:`depthfix.evaluator.tracking`). Workers ignore Ctrl-C, which the parent
handles: it stops them and releases the shared memory however the run ends.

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

import multiprocessing
import os
import signal
import time
from collections.abc import Iterator
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from multiprocessing.shared_memory import SharedMemory
from pathlib import Path
from typing import Any

import numpy as np

from depthfix.camera import Intrinsics
from depthfix.errors import DepthfixError
from depthfix.evaluator.options import EvaluateOptions
from depthfix.evaluator.result import Result
from depthfix.evaluator.stages import FrameEvaluator, FrameRefused
from depthfix.live.feed import FeedTimes, FrameFeed
from depthfix.sequence import Frame

__all__ = ["AUTO_FREE_CORES", "AUTO_WORKERS", "EvaluatorPool", "Outcome", "WorkerChoice", "choose_workers",
           "free_cores"]

Outcome = tuple[Frame, FeedTimes | None, Result | None, FrameRefused | None, float]
"""A frame, how it was read, its result or refusal, and the evaluation's wall time (s)."""

_START_TIMEOUT_S = 120.0
_STOP_TIMEOUT_S = 10.0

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


def _worker(conn: Connection, shm_name: str, bundle_root: str, intrinsics: Intrinsics, options: EvaluateOptions,
            distance: str, metrology: bool = False) -> None:
    """A worker process: evaluate the frames put in its slot until told to stop."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent stops the workers
    try:
        shm = SharedMemory(shm_name)
        evaluator = FrameEvaluator(Path(bundle_root), intrinsics, options, distance=distance, metrology=metrology)
    except BaseException as exc:
        conn.send(("failed", str(exc)))
        return
    conn.send(("ready", None))
    try:
        while (msg := conn.recv())[0] == "frame":
            _, seq, cshape, ts, index, truth = msg
            color = np.ndarray(cshape, np.uint8, shm.buf, 0)
            depth = np.ndarray((intrinsics.height, intrinsics.width), np.uint16, shm.buf, color.nbytes)
            first = evaluator.pattern_check is None
            try:
                result = evaluator.evaluate(Frame(color, depth, ts, index, truth=truth)).portable()
                check = evaluator.pattern_check.describe() if first and evaluator.pattern_check else None
                out: tuple[Any, ...] = ("ok", seq, result, check)
            except FrameRefused as exc:
                out = ("refused", seq, exc.stage, exc.message, exc.hint, exc.problems)
            except DepthfixError as exc:
                out = ("error", seq, exc.message, exc.hint, exc.problems)
            except Exception as exc:
                out = ("error", seq, f"the evaluation failed: {type(exc).__name__}: {exc}", None, [])
            del color, depth
            conn.send(out)
    except (EOFError, OSError):  # the parent went away
        pass
    finally:
        shm.close()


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
    """

    def __init__(self, bundle_root: str | Path, intrinsics: Intrinsics, options: EvaluateOptions, distance: str,
                 workers: int, *, metrology: bool = False) -> None:
        self.intrinsics = intrinsics
        self.pattern_check: str | None = None
        ctx = multiprocessing.get_context("spawn")  # never fork a process that holds OpenCV's or a feed's threads
        k = intrinsics
        self._slot_bytes = k.width * k.height * (3 + 2)
        self._shms: list[SharedMemory] = []
        self._conns: list[Connection] = []
        self._procs: list[Any] = []
        try:
            for _ in range(workers):
                shm = SharedMemory(create=True, size=self._slot_bytes)
                self._shms.append(shm)
                parent, child = ctx.Pipe()
                proc = ctx.Process(target=_worker, args=(child, shm.name, str(bundle_root), intrinsics, options,
                                                         distance, metrology), daemon=True, name="depthfix-live-worker")
                proc.start()
                child.close()
                self._conns.append(parent)
                self._procs.append(proc)
            for conn in self._conns:
                if not conn.poll(_START_TIMEOUT_S):
                    raise DepthfixError("a worker process did not start", hint="use --workers 1")
                try:
                    status, text = conn.recv()
                except EOFError:  # it exited first: typically a script without a __main__ guard, re-run by spawn
                    raise DepthfixError("a worker process exited while starting",
                                        hint="call run_live with workers > 1 under `if __name__ == \"__main__\":` "
                                             "in a script, or use --workers 1") from None
                if status != "ready":
                    raise DepthfixError(f"a worker process could not start: {text}", hint="use --workers 1")
        except BaseException:
            self.close()
            raise

    def _send(self, w: int, seq: int, frame: Frame) -> None:
        color, depth = np.ascontiguousarray(frame.color), np.ascontiguousarray(frame.depth)
        buf = self._shms[w].buf
        np.ndarray(color.shape, np.uint8, buf, 0)[...] = color
        np.ndarray(depth.shape, np.uint16, buf, color.nbytes)[...] = depth
        self._conns[w].send(("frame", seq, color.shape, frame.timestamp_s, frame.index, frame.truth))

    def outcomes(self, feed: FrameFeed) -> Iterator[Outcome]:
        """Evaluate the feed's frames; yield each frame's outcome in the order the frames were taken."""
        idle = list(range(len(self._conns)))
        inflight: dict[int, tuple[int, Frame, FeedTimes | None, float]] = {}
        done: dict[int, Outcome] = {}
        taken = emitted = 0
        exhausted = False
        while True:
            while idle and not exhausted:
                frame = feed.get(timeout=None if not inflight else 0.002)
                if frame is None:
                    exhausted = feed.exhausted
                    break
                w = idle.pop(0)
                self._send(w, taken, frame)
                inflight[w] = (taken, frame, feed.last_times, time.perf_counter())
                taken += 1
            if not inflight:
                if exhausted:
                    return
                continue
            ready = wait([self._conns[w] for w in inflight], timeout=0.002 if idle and not exhausted else 0.1)
            for conn in ready:
                w = self._conns.index(conn)  # type: ignore[arg-type]
                try:
                    msg = conn.recv()  # type: ignore[union-attr]
                except EOFError:
                    raise DepthfixError("a worker process stopped unexpectedly", hint="use --workers 1") from None
                seq, frame, read, t0 = inflight.pop(w)
                idle.append(w)
                done[seq] = self._outcome(msg, frame, read, time.perf_counter() - t0)
            while emitted in done:
                yield done.pop(emitted)
                emitted += 1

    def _outcome(self, msg: tuple[Any, ...], frame: Frame, read: FeedTimes | None, seconds: float) -> Outcome:
        if msg[0] == "ok":
            if msg[3] is not None and self.pattern_check is None:
                self.pattern_check = msg[3]
            return frame, read, msg[2], None, seconds
        if msg[0] == "refused":
            _, _, stage, message, hint, problems = msg
            return frame, read, None, FrameRefused(stage, DepthfixError(message, hint, problems)), seconds
        _, _, message, hint, problems = msg
        raise DepthfixError(message, hint=hint, problems=problems)

    def close(self) -> None:
        """Stop the workers and release the shared memory."""
        for conn in self._conns:
            try:
                conn.send(("stop",))
            except (OSError, ValueError):
                pass
        deadline = time.monotonic() + _STOP_TIMEOUT_S
        for proc in self._procs:
            proc.join(max(0.0, deadline - time.monotonic()))
            if proc.is_alive():
                proc.terminate()
                proc.join(1.0)
        for conn in self._conns:
            conn.close()
        for shm in self._shms:
            shm.close()
            shm.unlink()
        self._conns, self._procs, self._shms = [], [], []
