"""A whole sequence capture: every frame, the temporal noise, and the temporal-median frame.

A sequence (``frames/NNNNNN/``, :mod:`depthfix.sequence`) of one static pose
is evaluated in three parts (:func:`evaluate_sequence`):

1. **Every frame** goes through the shape stages of the sequence's frame engine
   (:meth:`~depthfix.evaluator.engine.FrameEvaluator.stages`: markers, corners,
   registration, crop, distances, shape metrics; no pattern check) and the
   feature fits. Its
   figures are summarised over the frames as median, 5th and 95th percentile
   (``metrics.per_frame``, :func:`~depthfix.evaluator.metrology.temporal.summarize_frames`),
   and listed frame by frame in ``sequence.series``. The DQT plane metrics
   and the absolute accuracy of each frame are measured too, under the
   sequence's one colour-only pose (that of the temporal-median frame), so
   that they vary with the depth alone. A frame that fails (a marker lost, a
   refused registration, an unreadable file) is counted and noted, and left
   out of everything that follows; only when every frame fails is the
   sequence refused.
2. **The temporal noise** (``metrics.temporal``,
   :func:`~depthfix.evaluator.metrology.temporal.temporal_noise`) over the pattern's
   pixels: those whose ray under the colour-only pose first hits a feature.
3. **The temporal-median frame** (per pixel, the median of the frames'
   depths and colours, :func:`~depthfix.evaluator.metrology.temporal.temporal_median`)
   is evaluated in full by the same engine (pattern check and metrology included). Its figures
   go to ``metrics.systematic`` (the ``metrics`` of a single frame:
   totals, features with their fits, absolute, DQT, spacing, resolved);
   ``registration`` and ``errors.ply`` are its too. The median keeps a
   frame's spatial and systematic error and drops most of its temporal
   noise, so ``metrics.systematic`` is the systematic error left once
   temporal noise is averaged away: it falls as frames are added, and is
   not what one frame shows.

**The headline is what one frame gives** (:mod:`depthfix.evaluator.headline`):
``metrics.totals``, ``metrics.features`` (their fits included),
``metrics.other``, ``metrics.dqt`` and ``metrics.absolute`` hold each
figure's median over the frames evaluated; the temporal-median frame's are
``metrics.systematic``. Verdicts (``--max-rmse``, ``--min-density``) judge
the headline.

Memory: the frames' depth and colour are kept only inside the
image rectangle of the backplate under the first frame's registration (grown
by :data:`RECT_MARGIN`); outside it the median frame takes that frame's
colour and no depth. They are kept compact
(:class:`~depthfix.evaluator.framestack.FrameStack`: raw 16-bit depth units
and 8-bit colour, 5 bytes a pixel, 0.30 MB a frame for a D415 at 610 mm),
and the temporal statistics read them in blocks of rows, without a copy. A
sequence whose kept pixels would exceed ``Limits.max_sequence_bytes`` is
refused. The frames are shared between this process and a forked child,
each taking the next frame when it is free (:mod:`depthfix.evaluator.frameloop`),
with the same figures. Once every frame is evaluated, a thread takes the
temporal noise's pass over the whole stack
(:func:`~depthfix.evaluator.metrology.temporal.temporal_spread`: NumPy's
work, which releases the GIL) while this process takes the temporal-median
frame and evaluates it, work for one core; then each frame's DQT and
absolute figures are measured, the second half of the frames' in a forked
child (:mod:`depthfix.evaluator.frameplanes`), and the temporal noise is
summarised over the pattern's pixels from the spread and the median frame's
depth (the stack's median, taken once).

The fixture must not move during the sequence: each frame's registered pose
is compared with the median frame's at the pattern's centre
(``sequence.max_motion_mm``), with a note above
``Tolerances.sequence_max_motion_mm``.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Mapping
from collections.abc import Sequence as Seq
from concurrent.futures import Future
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from depthfix.bundle import Bundle
from depthfix.capture import Capture
from depthfix.errors import DepthfixError
from depthfix.evaluator.engine import FrameEvaluator
from depthfix.evaluator.frameloop import RECT_MARGIN, FrameOutcome, each_frame
from depthfix.evaluator.frameplanes import per_frame_planes
from depthfix.evaluator.framestack import FrameStack
from depthfix.evaluator.headline import sequence_headline
from depthfix.evaluator.metrology.stage import render_fixture
from depthfix.evaluator.metrology.temporal import (
    TemporalNoise,
    TemporalSpread,
    summarize,
    summarize_frames,
    temporal_noise,
    temporal_spread,
)
from depthfix.evaluator.options import EvaluateOptions
from depthfix.evaluator.references.loading import References
from depthfix.evaluator.result import Result
from depthfix.evaluator.sigmaimage import SIGMA_FILE, SIGMA_NONE, SIGMA_PICTURE, sigma_um
from depthfix.limits import DEFAULT_LIMITS, Limits
from depthfix.progress import ProgressLike, progress_bar
from depthfix.sequence import Sequence

__all__ = ["HEADLINE", "RECT_MARGIN", "SIGMA_FILE", "SIGMA_NONE", "SIGMA_PICTURE", "FrameOutcome",
           "SequenceEvaluation", "evaluate_sequence"]

HEADLINE = ("what one frame gives: metrics.totals, metrics.features (their fits included), metrics.other, "
            "metrics.dqt and metrics.absolute are each figure's median over the frames evaluated (metrics.per_frame "
            "has their median, p5 and p95); metrics.systematic holds the temporal-median frame's full metrics: the "
            "systematic error left once temporal noise is averaged away; metrics.temporal is the frames' noise")
"""How a sequence result reads, as ``result.json``'s ``sequence.headline`` says it."""

_MAX_PROBLEMS = 10


@dataclass(frozen=True, eq=False)
class SequenceEvaluation:
    """What a whole sequence adds to the result of its temporal-median frame.

    Attributes
    ----------
    root : Path
    frames : tuple of FrameOutcome
    temporal : TemporalNoise or None
        Over the pattern's pixels of the frames evaluated (``None`` with
        fewer than two).
    sigma_mm : (h, w) float or None, mm
        Per-pixel temporal sigma over the kept rectangle (every pixel with
        enough frames, not only the pattern's); NaN without a value.
    rect : (u0, v0, u1, v1)
        The kept rectangle, pixels.
    max_motion_mm : float or None, mm
    notes : tuple of str
    """

    root: Path
    frames: tuple[FrameOutcome, ...]
    temporal: TemporalNoise | None
    sigma_mm: np.ndarray | None = field(repr=False)
    rect: tuple[int, int, int, int]
    max_motion_mm: float | None
    notes: tuple[str, ...] = ()

    @property
    def evaluated(self) -> tuple[FrameOutcome, ...]:
        """The frames that were evaluated."""
        return tuple(f for f in self.frames if f.ok)

    def per_frame_json(self, kinds: Mapping[str, str] | None = None) -> dict[str, Any]:
        """``metrics.per_frame``: median, p5 and p95 of each figure over the frames evaluated.

        ``features`` is a list in the shape of ``metrics.features``: one
        ``{label, kind, <metric>: {median, p5, p95, frames}}`` per feature
        (``kind`` from ``kinds``, by label, when given).
        """
        ok = self.evaluated
        labels = list(dict.fromkeys(lab for f in ok for lab in f.metrics.get("features", {})))
        regions = list(dict.fromkeys(r for f in ok for r in f.metrics.get("dqt", {})))
        kinds = kinds or {}
        features = []
        for lab in labels:
            rows = [f.metrics["features"].get(lab, {}) for f in ok]
            fits = [r["fit"] for r in rows if isinstance(r.get("fit"), Mapping)]
            features.append({"label": lab, **({"kind": kinds[lab]} if lab in kinds else {}), **summarize_frames(rows),
                             **({"fit": summarize_frames(fits)} if fits else {})})
        return {"frames": len(ok),
                "totals": summarize_frames([f.metrics["totals"] for f in ok]),
                "features": features,
                "other": summarize_frames([f.metrics.get("other", {}) for f in ok]),
                "dqt": {r: summarize_frames([f.metrics.get("dqt", {}).get(r, {}) for f in ok]) for r in regions},
                "absolute": summarize_frames([f.metrics.get("absolute", {}) for f in ok]),
                "spacing_max_abs_error_mm": summarize(f.metrics.get("spacing", {}).get("spacing_max_abs_error_mm")
                                                      for f in ok),
                "registration_rms_mm": summarize_frames([{"v": f.registration_rms_mm} for f in ok])["v"]}

    def headline_json(self, systematic: Mapping[str, Any]) -> dict[str, Any]:
        """``result.json``'s ``metrics`` of a sequence (:func:`~depthfix.evaluator.headline.sequence_headline`).

        Parameters
        ----------
        systematic : mapping
            The temporal-median frame's ``metrics`` (what a single frame's
            result holds): the template of the headline, and ``metrics.systematic``.
        """
        feats = [f for f in systematic.get("features", []) if isinstance(f, Mapping)]
        per_frame = self.per_frame_json({str(f["label"]): str(f.get("kind", "")) for f in feats})
        return sequence_headline([f.metrics for f in self.evaluated], systematic, per_frame,
                                 self.metrics_json()["temporal"])

    def metrics_json(self) -> dict[str, Any]:
        """The entries a sequence adds to ``metrics``: ``temporal`` and ``per_frame``."""
        temporal = (self.temporal.to_json() if self.temporal is not None
                    else {"frames": len(self.evaluated), "noise_median_mm": None, "noise_relative_pct": None,
                          "valid_fraction": None, "notes": ["temporal noise needs at least 2 frames evaluated"]})
        temporal["pixels_are"] = "pattern pixels: the ray under the colour-only pose first hits a feature"
        return {"temporal": temporal, "per_frame": self.per_frame_json()}

    def to_json(self) -> dict[str, Any]:
        """``result.json``'s ``sequence``."""
        failed = [{"index": f.index, "frame": f.name, "error": f.error} for f in self.frames if not f.ok]
        return {"frames": len(self.frames), "evaluated": len(self.evaluated), "failed": failed,
                "headline": HEADLINE, "max_motion_mm": self.max_motion_mm,
                "kept_rect_px": list(self.rect),
                "sigma_map": None if self.sigma_mm is None else {"file": SIGMA_FILE, "rect_px": list(self.rect),
                                                                 "unit": "um", "no_value": SIGMA_NONE,
                                                                 "picture": SIGMA_PICTURE},
                "series": [f.series_json() for f in self.frames]}

    def sigma_png(self) -> np.ndarray | None:
        """(h, w) uint16: :attr:`sigma_mm` in micrometres (:data:`SIGMA_NONE`: no value), as :data:`SIGMA_FILE`."""
        return None if self.sigma_mm is None else sigma_um(self.sigma_mm)


def _motion(outcomes: list[FrameOutcome], result: Result, bundle: Bundle,
            options: EvaluateOptions) -> tuple[list[FrameOutcome], float | None, list[str]]:
    """Each frame's motion of the pattern's centre from the temporal-median frame's pose; the largest; its note."""
    centre = _centre(bundle)
    at = result.pose.to_camera(centre[None])[0]
    outcomes = [replace(o, motion_mm=float(np.linalg.norm(o.pose.to_camera(centre[None])[0] - at)))
                if o.pose is not None else o for o in outcomes]
    motion = max((o.motion_mm for o in outcomes if o.motion_mm is not None), default=None)
    extra: list[str] = []
    limit = options.tolerances.sequence_max_motion_mm
    if motion is not None and motion > limit:
        extra.append(f"the registered pose moves the pattern's centre up to {motion:.2f} mm between frames (more "
                     f"than {limit:g} mm): the fixture or the camera may have moved, and the temporal noise then "
                     "includes the motion")
    return outcomes, motion, extra


def _centre(bundle: Bundle) -> np.ndarray:
    lo, hi = bundle.roi_mm
    return (np.asarray(lo, float) + np.asarray(hi, float)) / 2


class _SpreadMeanwhile:
    """The temporal noise's pass over the whole stack, in a thread while this process goes on.

    The thread computes :func:`temporal_spread` (every pixel's count and deviations: NumPy's work over
    blocks of the stack, which releases the GIL) while this process takes the temporal-median frame and
    evaluates it, which uses one core. A thread, not a forked child: at 10 frames a child cost more than
    it saved (4.5 ms of CPU a frame against this thread, both run at once), the copy-on-write faults on
    the pages this process writes after a fork the likely cause.
    It is a daemon: abandoned (the median frame failed), it never holds the process's exit.
    """

    def __init__(self, stack: FrameStack, options: EvaluateOptions) -> None:
        raw = stack.kept_raw  # the stack packed first, here: it is only read from now on
        self._future: Future[TemporalSpread] = Future()
        self._thread = threading.Thread(target=self._run, args=(raw, options, stack.scale_mm),
                                        name="depthfix-temporal", daemon=True)
        self._thread.start()

    def _run(self, raw: np.ndarray, options: EvaluateOptions, scale_mm: float) -> None:
        try:
            self._future.set_result(temporal_spread(raw, options.tolerances, scale_mm=scale_mm))
        except BaseException as exc:  # raised where the spread is asked for
            self._future.set_exception(exc)

    def result(self) -> TemporalSpread:
        """The spread, once the thread has ended (so that no thread runs across a fork after)."""
        self._thread.join()
        return self._future.result()


def _temporal_and_planes(stack: FrameStack, outcomes: list[FrameOutcome], result: Result, median: Capture,
                         bundle: Bundle, options: EvaluateOptions, spread: _SpreadMeanwhile | None
                         ) -> tuple[TemporalNoise | None, tuple[FrameOutcome, ...]]:
    """The temporal noise (with two frames or more) and each frame's DQT and absolute figures.

    ``spread`` (:class:`_SpreadMeanwhile`) is awaited first: no thread may run across the fork of the
    child that measures the second half of the frames' figures (:func:`per_frame_planes`; the first half
    here). The temporal noise is summarised over the pattern's pixels from the spread and the
    temporal-median frame's depth, which is the stack's median.
    """
    spread_done = spread.result() if spread is not None else None
    planes = per_frame_planes(stack, outcomes, result, bundle, options)
    try:
        frames = tuple(planes.finish())
    finally:
        planes.close()
    if spread_done is None:
        return None, frames
    u0, v0, u1, v1 = stack.rect
    mask = _pattern_mask(result, median, bundle)[v0:v1, u0:u1]  # the pattern's noise, every pixel's sigma too
    assert median.depth_mm is not None
    temporal = temporal_noise(stack.kept_raw, mask, options.tolerances, scale_mm=stack.scale_mm,
                              sigma_everywhere=True, spread=spread_done,
                              median_mm=median.depth_mm[v0:v1, u0:u1])
    return temporal, frames


def _pattern_mask(result: Result, capture: Capture, bundle: Bundle) -> np.ndarray:
    """(h, w) bool: pixels whose ray under the colour-only pose (else the registration) first hits a feature."""
    met = result.metrology
    if met is not None and met.rendered is not None:
        face = met.rendered[1]
    else:
        face = render_fixture(bundle, capture.intrinsics, result.pose)[1]
    labels = np.where(face >= 0, bundle.face_labels[np.maximum(face, 0)], -1)
    return np.isin(labels, bundle.feature_face_labels) & (face >= 0)


def evaluate_sequence(sequence: Sequence, bundle: Bundle, refs: References, options: EvaluateOptions,
                      inputs: Mapping[str, Mapping[str, str]] | Future[dict[str, dict[str, str]]],
                      notes: Seq[str] = (),
                      limits: Limits = DEFAULT_LIMITS, progress: ProgressLike = False) -> Result:
    """Evaluate every frame of a sequence, its temporal noise and its temporal-median frame.

    The work is shared with forked children where that is possible (see the module docstring).

    Parameters
    ----------
    sequence : Sequence
    bundle : Bundle
    refs : References
    options : EvaluateOptions
    inputs : mapping or Future
        ``{role: {path, sha256}}`` recorded in the result (every frame's files), or its future: the
        files are then hashed in another thread while the frames are evaluated.
    notes : sequence of str
        Notes of the loading.
    limits : Limits
        ``max_sequence_bytes``.
    progress : bool or callable
        Report each frame evaluated (:mod:`depthfix.progress`).

    Returns
    -------
    Result
        The temporal-median frame's, with :attr:`~depthfix.evaluator.result.Result.sequence`.

    Raises
    ------
    DepthfixError
        When no frame can be evaluated (the problems name the first few), the
        kept pixels exceed the limit, or the temporal-median frame fails.
    """
    n = len(sequence)
    engine = FrameEvaluator(bundle, sequence.intrinsics, options, references=refs,
                            track=False)  # each frame detected whole, from its raw depth
    with progress_bar(progress, n, "evaluate", "frame") as bar:
        outcomes, stack = each_frame(sequence, engine, limits, bar)
    failed = [o for o in outcomes if not o.ok]
    if stack is None:
        raise DepthfixError(f"no frame of the {n}-frame sequence {sequence.root} could be evaluated",
                            problems=[f"frame {o.name}: {o.error}" for o in failed[:_MAX_PROBLEMS]],
                            hint="check that the fixture is in view in every frame; --frame K evaluates one frame")
    spread = _SpreadMeanwhile(stack, options) if len(stack.kept) >= 2 else None
    median = stack.median_capture(options)
    seq_notes = [f"sequence of {n} frames: {len(stack.kept)} evaluated one by one, their temporal-median frame in "
                 "full; the headline metrics are each figure's median over the frames, the temporal-median frame's are "
                 "metrics.systematic (see sequence.headline)"]
    if failed:
        seq_notes.append(f"{len(failed)} of {n} frames failed and are left out of every figure: "
                         + "; ".join(f"frame {o.name}: {o.error}" for o in failed[:_MAX_PROBLEMS])
                         + ("; ..." if len(failed) > _MAX_PROBLEMS else ""))
    try:
        hashed = inputs.result() if isinstance(inputs, Future) else inputs
        result = engine.evaluate(median, inputs=hashed, notes=(*notes, *seq_notes))
    except DepthfixError as exc:
        raise DepthfixError(f"the temporal-median frame of the sequence {sequence.root} failed: {exc.message}",
                            problems=exc.problems, hint=exc.hint) from None
    outcomes, motion, extra = _motion(outcomes, result, bundle, options)
    temporal, frames = _temporal_and_planes(stack, outcomes, result, median, bundle, options, spread)
    if temporal is None:
        extra.append("only one frame was evaluated: no temporal metrics")
    seq = SequenceEvaluation(root=sequence.root, frames=frames, temporal=temporal, rect=stack.rect,
                             sigma_mm=None if temporal is None else temporal.sigma_all_mm,
                             max_motion_mm=None if motion is None or not math.isfinite(motion) else motion,
                             notes=tuple(extra))
    return replace(result, notes=(*result.notes, *extra), sequence=seq)
