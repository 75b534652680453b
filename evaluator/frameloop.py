"""Each frame of a sequence evaluated alone, by this process and a forked child, whichever is free.

:func:`each_frame` is step 1 of :func:`~depthfix.evaluator.sequences.evaluate_sequence`.
The frames are evaluated in order until one is (the first evaluated frame's
registration sets the rectangle of the image the sequence keeps, its
:class:`~depthfix.evaluator.framestack.FrameStack`); the frames after it are
then shared between this process and a child forked from it
(:func:`depthfix.forkhalf.fork_half`: the evaluation is mostly small NumPy
and Python work under the GIL, which a thread cannot take to the second
core). Each takes the next frame not yet taken as soon as it is free
(:class:`depthfix.claims.Claims`), so both end together although this
process has more to do meanwhile (it hashes the inputs and draws the
progress bar; fixed halves left the child idle for a tenth of the loop).

Each process reads its frames in line, one after the other: the two
processes keep both cores busy, and a read-ahead thread beside each would
only add the GIL's hand-offs between three threads on two cores (a tenth
more CPU a frame, for no less wall time). Where one process evaluates every
frame (too few frames for a child, or no fork), they are decoded ahead in a
thread (:func:`~depthfix.readahead.read_ahead`), which then has a core of its
own, and the frame's markers are searched there too.

The child writes its frames' depth and colour into the stack, which is
shared memory, and sends back its frames' outcomes; it reports each frame
done through a shared tally, which the progress bar counts and which tells
this process that the child is not hung.

The figures are those of one process evaluating the frames in order: the
child runs the same code on the same memory (nothing the evaluation of one
frame leaves behind is read by the next). Whatever goes wrong in the child
(an exception, a crash, no frame done for ``timeout_s``) is repaired by
evaluating the frames it took here (:mod:`depthfix.forkhalf`). Below
:data:`~depthfix.forkhalf.DEFAULT_MIN_ITEMS` frames, and off Linux, every
frame is evaluated here.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from depthfix.bundle import Bundle
from depthfix.camera import Intrinsics
from depthfix.claims import Claims
from depthfix.errors import DepthfixError
from depthfix.evaluator.engine import FrameEvaluator
from depthfix.evaluator.framestack import FrameStack
from depthfix.evaluator.headline import frame_metrics
from depthfix.evaluator.markers import MarkerSearch, search_markers
from depthfix.forkhalf import DEFAULT_MIN_ITEMS, fork_half, shared_zeros
from depthfix.limits import Limits
from depthfix.pose import Pose
from depthfix.progress import Bar
from depthfix.readahead import read_ahead
from depthfix.sequence import Frame, Sequence

__all__ = ["RECT_MARGIN", "FrameOutcome", "each_frame"]

RECT_MARGIN = 0.1
"""The kept rectangle is the backplate's projection grown by this share of its size on every side."""

_SERIES_KEYS = ("rmse_mm", "bias_mm", "std_mm", "density_px_per_mm2", "completeness", "points")


@dataclass(frozen=True)
class FrameOutcome:
    """One frame of a sequence.

    Attributes
    ----------
    index : int
        Position in the sequence (0-based).
    name : str
        Its folder, ``frames/<name>/``.
    timestamp_s : float or None
    error : str or None
        Why it failed; ``None`` when it was evaluated.
    metrics : dict
        ``totals``, ``features`` (by label, each with its ``fit``'s numbers)
        and ``other`` as in ``result.json``, ``spacing``; plus
        ``dqt`` (by region) and ``absolute`` under the sequence's colour pose.
    registration_rms_mm : float or None, mm
    pose : Pose or None
        Its registration.
    pose_error_mm : float or None, mm
        Against its ``truth.json`` (synthetic frames).
    motion_mm : float or None, mm
        How far its registered pose puts the pattern's centre from where the
        median frame's does.
    """

    index: int
    name: str
    timestamp_s: float | None = None
    error: str | None = None
    metrics: dict[str, Any] = field(default_factory=dict, repr=False)
    registration_rms_mm: float | None = None
    pose: Pose | None = field(default=None, repr=False)
    pose_error_mm: float | None = None
    motion_mm: float | None = None

    @property
    def ok(self) -> bool:
        """The frame was evaluated."""
        return self.error is None

    def series_json(self) -> dict[str, Any]:
        """The frame's entry of ``sequence.series``."""
        totals = self.metrics.get("totals", {})
        out: dict[str, Any] = {"index": self.index, "frame": self.name, "timestamp_s": self.timestamp_s,
                               "status": "ok" if self.ok else "failed"}
        if self.ok:
            out.update({k: totals.get(k) for k in _SERIES_KEYS})
            out.update({"registration_rms_mm": self.registration_rms_mm, "motion_mm": self.motion_mm,
                        "pose_error_mm": self.pose_error_mm})
        else:
            out["error"] = self.error
        return out


def _rect(bundle: Bundle, pose: Pose, intr: Intrinsics) -> tuple[int, int, int, int]:
    """The backplate's image rectangle under ``pose``, grown by :data:`RECT_MARGIN`, clipped to the image."""
    params = bundle.meta.get("parameters", {})
    w, h = float(params.get("plate_width_mm", 0.0)) / 2, float(params.get("plate_height_mm", 0.0)) / 2
    if not (w > 0 and h > 0):
        return 0, 0, intr.width, intr.height
    z = bundle.front_z_mm
    corners = np.array([[x, y, zz] for x in (-w, w) for y in (-h, h) for zz in (0.0, z)])
    cam = pose.to_camera(corners)
    if np.any(cam[:, 2] <= 0):
        return 0, 0, intr.width, intr.height
    uv = intr.project(cam)
    if not np.isfinite(uv).all():
        return 0, 0, intr.width, intr.height
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    grow = RECT_MARGIN * (hi - lo)
    u0, v0 = np.floor(lo - grow).astype(int)
    u1, v1 = np.ceil(hi + grow).astype(int) + 1
    return max(0, int(u0)), max(0, int(v0)), min(intr.width, int(u1)), min(intr.height, int(v1))


_Read = tuple[Frame, MarkerSearch]


def _read_frame(sequence: Sequence, bundle: Bundle, k: int, overlap: bool = True) -> _Read:
    """Frame ``k``, its depth in 16-bit units, and the search of its image for the markers.

    The engine converts the depth to millimetres only where the shape stages read it
    (:mod:`depthfix.evaluator.rawdepth`), with the arithmetic of a whole frame's conversion.
    ``overlap``: its two PNGs decoded at once (:meth:`~depthfix.sequence.Sequence.raw_frame`).
    """
    frame = sequence.raw_frame(k, overlap=overlap)
    return frame, search_markers(frame.color, bundle)


def _evaluate_one(k: int, sequence: Sequence, read: Callable[[], _Read],
                  engine: FrameEvaluator) -> tuple[FrameOutcome, Frame | None]:
    """Frame ``k``'s figures, and the frame (None if it failed).

    A failure, its reading's too, is charged to this frame alone.
    """
    name, ts = sequence.names[k], sequence.timestamp_s(k)
    try:
        frame, search = read()
        st = engine.stages(frame, check=False, search=search)
        figures = frame_metrics(st, engine.bundle, engine.references, engine.options)
    except DepthfixError as exc:
        return FrameOutcome(k, name, ts, error=exc.message.splitlines()[0]), None
    reg = st.registration
    pose_error = reg.pose.error_to(frame.truth.pose)[0] if frame.truth is not None else None
    return FrameOutcome(k, name, ts, metrics=figures, registration_rms_mm=reg.rms_mm, pose=reg.pose,
                        pose_error_mm=pose_error), frame


class _Tally:
    """Frames done and failed by each half, in shared memory: the child's count reaches the progress bar here."""

    def __init__(self, bar: Bar, before: tuple[int, int]) -> None:
        self._counts = shared_zeros((2, 2), np.int64)  # [half, (done, failed)]
        self._bar, self._before, self._owner = bar, before, os.getpid()
        self._failed = before[1]

    def restart(self, half: int) -> None:
        self._counts[half] = 0  # a half repaired here counts again from its start

    def count(self, half: int, failed: bool) -> None:
        self._counts[half, 0] += 1  # one writer a half: the process computing it
        self._counts[half, 1] += failed
        if os.getpid() == self._owner:
            self.show()

    def show(self) -> int:
        """Bring the bar up to the frames done by both halves; that count (the child's heartbeat)."""
        done = self._before[0] + int(self._counts[:, 0].sum())
        failed = self._before[1] + int(self._counts[:, 1].sum())
        if failed != self._failed:
            self._bar.set_note(f"failed {failed}")
            self._failed = failed
        if done > self._bar.done:
            self._bar.update(done - self._bar.done)
        return int(self._counts[1, 0])


def _reads(frames: Iterable[int], sequence: Sequence, bundle: Bundle,
           ahead: bool) -> Iterator[tuple[int, Callable[[], _Read]]]:
    """Each frame and its read, in order: its future's ``result`` when decoded ahead in a thread, else the read."""
    if not ahead:
        for k in frames:  # taken as the one before is done (a Claims' take)
            yield k, lambda k=k: _read_frame(sequence, bundle, k, overlap=False)
        return
    ks = list(frames)
    futures = read_ahead(lambda i: _read_frame(sequence, bundle, ks[i]), len(ks))
    try:
        for k, future in zip(ks, futures, strict=True):
            yield k, future.result
    finally:
        futures.close()  # the frames not started are cancelled, the one being read is waited for


def _half(frames: Iterable[int], half: int, sequence: Sequence, engine: FrameEvaluator, stack: FrameStack,
          tally: _Tally, ahead: bool) -> list[FrameOutcome]:
    """Evaluate ``frames`` in order into ``stack``: their outcomes (``ahead``: decoded ahead in a thread)."""
    tally.restart(half)
    outcomes: list[FrameOutcome] = []
    reads = _reads(frames, sequence, engine.bundle, ahead)
    try:
        for k, read in reads:
            outcome, frame = _evaluate_one(k, sequence, read, engine)
            if frame is not None:
                stack.add(k, frame)
            outcomes.append(outcome)
            tally.count(half, not outcome.ok)
    finally:
        reads.close()
    return outcomes


def _shared(frames: range, sequence: Sequence, engine: FrameEvaluator, stack: FrameStack,
            tally: _Tally) -> list[FrameOutcome]:
    """Evaluate ``frames`` here and in a forked child, each taking the next frame when free: the outcomes, in order."""
    claims = Claims(len(frames))
    alone = [False]  # the child reads in line; so does this process, unless the fork failed

    def work(worker: int) -> list[FrameOutcome]:
        taken = (frames[i] for i in claims.take(worker))
        if alone[0]:  # no child: every frame here, decoded ahead in a thread, which has a core of its own
            return _half(list(taken), worker, sequence, engine, stack, tally, ahead=True)
        return _half(taken, worker, sequence, engine, stack, tally, ahead=False)

    try:
        forked = fork_half(work, [0, 1], min_items=2, heartbeat=tally.show)
        alone[0] = forked.pid is None
        parts = forked.results()
    finally:
        claims.close()
    return sorted((o for part in parts for o in part), key=lambda o: o.index)


def each_frame(sequence: Sequence, engine: FrameEvaluator, limits: Limits,
               bar: Bar) -> tuple[list[FrameOutcome], FrameStack | None]:
    """Evaluate each frame alone (see the module docstring): the outcomes, and the stack of the evaluated frames.

    Parameters
    ----------
    sequence : Sequence
    engine : FrameEvaluator
        The sequence's (``track=False``: each frame detected whole; ``intrinsics``: the sequence's, for its raw
        frames).
    limits : Limits
        ``max_sequence_bytes``, checked once the first frame sets the kept rectangle.
    bar : Bar
        Counts each frame done (the child's too) and notes the frames failed.

    Returns
    -------
    outcomes : list of FrameOutcome
        Every frame's, in order.
    stack : FrameStack or None
        The evaluated frames' (None when none was).
    """
    n = len(sequence)
    outcomes: list[FrameOutcome] = []
    stack: FrameStack | None = None
    k = 0
    while stack is None and k < n:  # in order until one is evaluated, no thread yet: its pose sets the rectangle
        outcome, frame = _evaluate_one(k, sequence, lambda k=k: _read_frame(sequence, engine.bundle, k), engine)
        outcomes.append(outcome)
        if frame is not None:
            intr = sequence.intrinsics
            stack = FrameStack(n, _rect(engine.bundle, outcome.pose, intr),  # type: ignore[arg-type]
                               frame.to_capture(intr), limits)
            stack.add(k, frame)
        else:
            bar.set_note(f"failed {k + 1}")
        bar.update()
        k += 1
    if stack is None or k == n:
        return outcomes, stack
    tally = _Tally(bar, (bar.done, k - len(stack.kept)))
    if n - k < DEFAULT_MIN_ITEMS:  # too few to be worth a child
        outcomes.extend(_half(range(k, n), 0, sequence, engine, stack, tally, ahead=True))
        return outcomes, stack
    outcomes.extend(_shared(range(k, n), sequence, engine, stack, tally))
    for o in outcomes:
        if o.ok:
            stack.adopt(o.index)  # the child's frames, written into the shared stack
    tally.show()
    return outcomes, stack
