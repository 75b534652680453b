"""The one frame engine: :class:`FrameEvaluator` evaluates frame after frame against one bundle.

Every evaluation of a frame goes through it: :func:`~depthfix.evaluator.pipeline.evaluate`
(one capture), :func:`~depthfix.evaluator.sequences.evaluate_sequence` (each
frame and the temporal-median frame), the batch (through ``evaluate``) and
``depthfix live`` (:mod:`depthfix.live.loop`, in this process or in each worker
of :mod:`depthfix.live.pool`). A frame goes through the stages of
:data:`STAGES`:

1. the shape stages (:meth:`FrameEvaluator.stages`): markers, 3D corners,
   registration, crop, distances, the pattern check and the shape metrics
   (:mod:`depthfix.evaluator.metrics`);
2. the metrology stage (:mod:`depthfix.evaluator.metrology.stage`: the
   colour-only pose, absolute accuracy, the DQT plane metrics, the feature
   fits), unless the evaluator is made with ``metrology=False`` (``depthfix
   live`` without ``--metrology``: then only a Siemens star's depth MTF is
   added);

and :meth:`FrameEvaluator.evaluate` returns the one typed result,
:class:`~depthfix.evaluator.result.Result`. What does not change between
frames is paid once per evaluator:

- the bundle is loaded and its files' hashes verified, and the references
  (as-built values, a registered scan) loaded, once;
- the crop box, the closed-form features, the AABB trees and the lower bounds
  of the distance to the mesh-only faces are prepared once
  (:func:`~depthfix.evaluator.references.distance.reference_surfaces`);
- with ``track`` the markers are tracked (:class:`~depthfix.evaluator.tracking.MarkerTracker`):
  searched near the last frame's, the whole frame only when one is lost;
- a raw 16-bit depth frame (:class:`~depthfix.sequence.Frame`) is turned
  into millimetres only where the shape stages read it
  (:class:`~depthfix.evaluator.rawdepth.RawDepth`), unless the metrology stage
  runs, which reads the whole frame;
- the pattern check (does the capture show this bundle's pattern, or is it
  the wrong ``--fixture``?) runs on the first frame evaluated, whose check
  every later result carries: the camera and the fixture do not change
  within a session. An evaluator made for one capture checks that capture.

>>> from depthfix.capture import read_capture
>>> engine = FrameEvaluator(bundle_path, metrology=False)
>>> capture = read_capture(capture_path)
>>> r = engine.evaluate(capture)
>>> round(r.totals["rmse_mm"], 2), r.tracking.full_frame, r.metrology is None
(0.02, True, True)
>>> engine.evaluate(capture).tracking.full_frame
False
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

import numpy as np

from depthfix.bundle import Bundle, load_bundle
from depthfix.camera import Intrinsics
from depthfix.capture import Capture, depth_to_mm
from depthfix.errors import DepthfixError, ParameterError
from depthfix.evaluator.cloud import PixelCloud
from depthfix.evaluator.corners import PAPER_WINDOW_PX, corner_points
from depthfix.evaluator.cropping import Crop, CropBox, crop, crop_box, projected_rect
from depthfix.evaluator.markers import MarkerSearch, detect_markers
from depthfix.evaluator.matching import PatternCheck, PatternMismatchError, check_pattern
from depthfix.evaluator.metrics import Metrics, expected_pixels, measure
from depthfix.evaluator.metrology.resolution import Resolution, measure_resolution
from depthfix.evaluator.metrology.stage import Metrology, measure_metrology
from depthfix.evaluator.options import EvaluateOptions
from depthfix.evaluator.rawdepth import RawDepth, marker_rect
from depthfix.evaluator.references.distance import DISTANCE_METHODS, Distances, signed_distances
from depthfix.evaluator.references.loading import References, load_references
from depthfix.evaluator.registration import RegistrationResult, register
from depthfix.evaluator.result import Result
from depthfix.evaluator.tracking import MarkerTracker, TrackingStep
from depthfix.sequence import Frame

__all__ = ["STAGES", "Clock", "FrameEvaluator", "FrameRefused", "FrameStages", "shape_stages"]

STAGES = ("input", "markers", "corners", "registration", "crop", "distance", "metrics", "metrology")
"""The stages of a frame's evaluation, in order; a refused frame names the one that refused it."""

_T = TypeVar("_T")


class Clock:
    """Seconds per stage, wall and this thread's CPU: :meth:`lap` records the time since the previous lap.

    Attributes
    ----------
    timings : dict
        ``{stage: wall seconds}``.
    cpu : dict
        ``{stage: CPU seconds of the calling thread}`` (the wall time less the
        waiting, on a busy machine).
    """

    def __init__(self) -> None:
        self.timings: dict[str, float] = {}
        self.cpu: dict[str, float] = {}
        self._t, self._c = time.perf_counter(), time.thread_time()

    def lap(self, name: str) -> None:
        """Record the seconds since the previous lap (or the start) as ``name``."""
        now, cpu = time.perf_counter(), time.thread_time()
        self.timings[name], self.cpu[name] = now - self._t, cpu - self._c
        self._t, self._c = now, cpu

    def add(self, timings: Mapping[str, float], block: str = "metrology") -> None:
        """Record stages timed elsewhere (wall), their CPU seconds together as ``block``, and restart the lap."""
        self.timings.update(timings)
        cpu = time.thread_time()
        self.cpu[block] = cpu - self._c
        self._t, self._c = time.perf_counter(), cpu


class FrameRefused(DepthfixError):
    """A frame the evaluation refused (too few markers, a refused registration, an empty crop).

    Parameters
    ----------
    stage : str
        One of :data:`STAGES`: where it was refused (or ``"worker"``, which
        live's worker pool gives a frame whose worker process died).
    error : DepthfixError
        The evaluation's own error; its message, hint and problems are kept
        (and it is :attr:`error`, which ``depthfix evaluate`` reports).
    """

    def __init__(self, stage: str, error: DepthfixError) -> None:
        super().__init__(error.message, hint=error.hint, problems=error.problems)
        self.stage = stage
        self.error = error

    @property
    def reason(self) -> str:
        """One line: the stage and the first line of the message."""
        return f"{self.stage}: {self.message.splitlines()[0] if self.message else 'refused'}"


@dataclass(frozen=True, eq=False)
class FrameStages:
    """What the shape stages (:meth:`FrameEvaluator.stages`) found in one frame.

    Attributes
    ----------
    cloud : PixelCloud
    registration : RegistrationResult
    box : CropBox
    crop : Crop
    distances : Distances
        To the reference (:attr:`References.distance_reference`).
    pattern_check : PatternCheck or None
        ``None`` when it did not run on this frame.
    expected_per_label : dict
        ``{face label: pixels}`` expected from the registered pose.
    metrics : Metrics
    tracking : TrackingStep or None
        The markers and whether the whole frame was searched.
    expected_uv : (k, 2) int, px
        The pixels expected to see the fixture inside the crop box
        (:func:`~depthfix.evaluator.metrics.expected_pixels`).
    """

    cloud: PixelCloud = field(repr=False)
    registration: RegistrationResult
    box: CropBox
    crop: Crop = field(repr=False)
    distances: Distances = field(repr=False)
    pattern_check: PatternCheck | None
    expected_per_label: dict[int, int]
    metrics: Metrics = field(repr=False)
    tracking: TrackingStep | None = None
    expected_uv: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64), repr=False)


def _check_notes(check: PatternCheck) -> tuple[str, ...]:
    if check.skipped is not None:
        return (check.describe(),)
    if check.allowed:
        return (f"evaluated although the capture does not look like this fixture (allow_mismatch): "
                f"{check.describe()}",)
    return ()


def _capture_of(frame: Frame, intr: Intrinsics) -> Capture:
    """A raw frame as a capture, its depth converted whole (as ``depthfix evaluate`` reads a recorded frame)."""
    return Capture(color=frame.color, depth_mm=depth_to_mm(frame.depth, intr.depth_scale), intrinsics=intr,
                   truth=frame.truth, timestamp_s=frame.timestamp_s)


class FrameEvaluator:
    """The prepared evaluator of one bundle's frames (see the module docstring).

    Parameters
    ----------
    bundle : Bundle or path
        A loaded bundle, or its folder (loaded and verified here, once).
    intrinsics : Intrinsics, optional
        The camera's, for raw :class:`~depthfix.sequence.Frame` input (a
        :class:`~depthfix.capture.Capture` carries its own).
    options : EvaluateOptions, optional
        As for :func:`~depthfix.evaluator.pipeline.evaluate`.
    references : References, optional
        Loaded already (:func:`~depthfix.evaluator.references.loading.load_references`);
        by default loaded here from ``options``, once.
    distance : {"analytic", "mesh"}
        See :func:`~depthfix.evaluator.references.distance.signed_distances`.
    track : bool
        Track the markers between frames (else detect every frame whole).
    metrology : bool
        Run the metrology stage on every frame :meth:`evaluate` evaluates.

    Attributes
    ----------
    frames : int
        Frames evaluated.
    pattern_check : PatternCheck or None
        The first evaluated frame's pattern check.
    """

    def __init__(self, bundle: Bundle | str | Path, intrinsics: Intrinsics | None = None,
                 options: EvaluateOptions | None = None, *, references: References | None = None,
                 distance: str = "analytic", track: bool = True, metrology: bool = True) -> None:
        if distance not in DISTANCE_METHODS:
            raise DepthfixError(f"distance method {distance!r} is unknown", hint=f"use one of {DISTANCE_METHODS}")
        self.bundle = bundle if isinstance(bundle, Bundle) else load_bundle(bundle)
        self.intrinsics = intrinsics
        self.options = options or EvaluateOptions()
        if references is not None and references.bundle is not self.bundle:
            raise ParameterError("references", references.bundle.name, "must be the references of this bundle")
        self.references = references if references is not None else load_references(self.bundle, self.options)
        self.distance = distance
        self.metrology = metrology
        self.box = crop_box(self.bundle, self.options.crop_mm)
        self.tracker = MarkerTracker(self.bundle, self.options.tolerances) if track else None
        self._depth = RawDepth()
        self.frames = 0
        self.pattern_check: PatternCheck | None = None

    def _intrinsics(self, frame: Frame | Capture) -> Intrinsics:
        intr = frame.intrinsics if isinstance(frame, Capture) else self.intrinsics
        if intr is None:
            raise DepthfixError("a raw frame needs the camera's intrinsics", hint="pass intrinsics= to FrameEvaluator")
        if isinstance(frame, Frame) and frame.depth.shape != (intr.height, intr.width):
            raise FrameRefused("input", DepthfixError(f"depth frame is {frame.depth.shape[1]}x{frame.depth.shape[0]} "
                                                      f"but the intrinsics say {intr.width}x{intr.height}"))
        return intr

    def _cloud(self, frame: Frame | Capture, intr: Intrinsics) -> tuple[PixelCloud, bool]:
        """The frame's cloud, and whether it is a raw frame converted rectangle by rectangle."""
        if isinstance(frame, Frame):
            mm = self._depth.start(frame.depth, intr.depth_scale * 1000.0)
            return PixelCloud(intrinsics=intr, depth_mm=mm), True
        if frame.depth_mm is not None:
            return PixelCloud.from_depth(frame.depth_mm, intr), False
        if frame.points_mm is not None:
            return PixelCloud.from_points(frame.points_mm, intr), False
        raise DepthfixError("the capture has neither a depth image nor a point cloud")

    def _detect(self, frame: Frame | Capture, intr: Intrinsics, search: MarkerSearch | None) -> TrackingStep:
        if self.tracker is None:
            det = detect_markers(frame.color, self.bundle, self.options.tolerances, intrinsics=intr, search=search)
            return TrackingStep(det, full_frame=True, reason="every frame is searched whole (track=False)")
        return self.tracker.track(frame.color, intrinsics=intr)

    def _check(self, frame: Frame | Capture, cloud: PixelCloud, lazy: bool, reg: RegistrationResult,
               abs_mm: np.ndarray, intr: Intrinsics, pixels: np.ndarray) -> PatternCheck:
        """The pattern check on the whole frame (the backplate lies outside the rectangles converted)."""
        if lazy:
            assert isinstance(frame, Frame)
            cloud = PixelCloud.from_depth(depth_to_mm(frame.depth, intr.depth_scale), intr)
        check = check_pattern(self.bundle, reg.pose, cloud, abs_mm, self.options.match_limits, pixels)
        if check.mismatch:
            if not self.options.allow_mismatch:
                raise PatternMismatchError(check, self.bundle.name)
            check = check.allow()
        return check

    def _shape(self, frame: Frame | Capture, intr: Intrinsics, check: bool, clock: Clock,
               stage: list[str], search: MarkerSearch | None = None) -> FrameStages:
        """The shape stages; ``stage[0]`` names the one running."""
        opt, tol = self.options, self.options.tolerances
        cloud, lazy = self._cloud(frame, intr)
        stage[0] = "markers"
        step = self._detect(frame, intr, search)
        detection = step.detection
        clock.lap("detect")
        if lazy:  # the pixels the corner methods read: inside each marker, and +-3 px around its corners
            for m in detection.markers:
                self._depth.fill(marker_rect(m.corners_px, PAPER_WINDOW_PX + 1))
        stage[0] = "corners"
        corners = corner_points(detection, cloud, opt.corners, opt.seed, tol)
        clock.lap("corners")
        stage[0] = "registration"
        reg = register(detection, corners, self.bundle, intr, opt.register, tol,
                       marker_corners=self.references.marker_corners)
        clock.lap("register")
        if lazy:
            self._depth.fill(projected_rect(self.box, reg.pose, intr))
        stage[0] = "crop"
        cropped = crop(cloud, reg.pose, self.box)
        clock.lap("crop")
        stage[0] = "distance"
        dist = signed_distances(cropped.points_mm, self.references.distance_reference, box=self.box,
                                method=self.distance)
        clock.lap("distance")
        pattern = None
        if check:
            pattern = self._check(frame, cloud, lazy, reg, dist.abs_mm, intr, cropped.pixels)
            clock.lap("check")
        stage[0] = "metrics"
        _, per_label, expected_uv = expected_pixels(self.bundle, reg.pose, intr, self.box, cropped.rect)
        clock.lap("raycast")
        metrics = measure(dist, self.bundle, reg.pose, per_label, opt.t_mm, tol)
        clock.lap("metrics")
        return FrameStages(cloud, reg, self.box, cropped, dist, pattern, per_label, metrics, step, expected_uv)

    def _refusing(self, frame: Frame | Capture, run: Callable[[Frame | Capture, Intrinsics, list[str]], _T]) -> _T:
        """``run(frame, intrinsics, stage)``, a refusal raised as :class:`FrameRefused` naming its stage."""
        intr = self._intrinsics(frame)
        stage = ["input"]
        try:
            return run(frame, intr, stage)
        except (FrameRefused, PatternMismatchError):
            raise
        except DepthfixError as exc:
            raise FrameRefused(stage[0], exc) from exc

    def stages(self, frame: Frame | Capture, *, check: bool = False, clock: Clock | None = None,
               search: MarkerSearch | None = None) -> FrameStages:
        """The shape stages of one frame, without the metrology stage or a result.

        Parameters
        ----------
        frame : Frame or Capture
        check : bool
            Run the pattern check on this frame (a mismatch raises unless
            ``options.allow_mismatch``); it is not kept as the session's.
        clock : Clock, optional
            Stages are timed on it.
        search : MarkerSearch, optional
            :func:`~depthfix.evaluator.markers.search_markers` of this frame's
            image, made beforehand (a sequence's read-ahead makes it); used
            by an evaluator that searches every frame whole (``track=False``).

        Raises
        ------
        FrameRefused
            As :meth:`evaluate`.
        PatternMismatchError
            With ``check``.
        """
        c = clock or Clock()
        return self._refusing(frame, lambda f, intr, stage: self._shape(f, intr, check, c, stage, search))

    def evaluate(self, frame: Frame | Capture, *, inputs: Mapping[str, Mapping[str, str]] | None = None,
                 notes: tuple[str, ...] = (), clock: Clock | None = None) -> Result:
        """Evaluate one frame: the shape stages, the pattern check (first frame) and the metrology stage.

        Parameters
        ----------
        frame : Frame or Capture
            A raw frame (16-bit depth aligned to colour, with the evaluator's
            ``intrinsics``) or a capture.
        inputs : mapping, optional
            ``{role: {path, sha256}}`` recorded in the result.
        notes : tuple of str
            Notes of the loading, first in the result's.
        clock : Clock, optional
            Continues the timing of the caller.

        Returns
        -------
        Result
            With ``tracking`` and ``expected_uv``; ``metrology`` is ``None``
            when the evaluator was made without it.

        Raises
        ------
        FrameRefused
            Too few markers, a refused registration or an empty crop, as
            :func:`~depthfix.evaluator.pipeline.evaluate` raises them (the
            error itself is :attr:`FrameRefused.error`), or a frame of the
            wrong size; ``stage`` says which.
        PatternMismatchError
            The first frame evaluated does not show the bundle's pattern (the
            wrong bundle), unless ``options.allow_mismatch``.
        DepthfixError
            A raw frame without intrinsics.
        """
        c = clock or Clock()
        return self._refusing(frame, lambda f, intr, stage: self._evaluate(f, intr, stage, inputs or {}, notes, c))

    def _evaluate(self, frame: Frame | Capture, intr: Intrinsics, stage: list[str],
                  inputs: Mapping[str, Mapping[str, str]], notes: tuple[str, ...], clock: Clock) -> Result:
        if isinstance(frame, Frame) and self.metrology:  # the metrology stage reads the whole depth image
            frame = _capture_of(frame, intr)
        first = self.pattern_check is None
        s = self._shape(frame, intr, first, clock, stage)
        if first:
            self.pattern_check = s.pattern_check
        check = self.pattern_check
        assert check is not None
        stage[0] = "metrology"
        metrology, resolution = self._metrology(frame, s, clock)
        reg = s.registration
        notes = (*notes, *reg.detection.notes(), *(f"marker {k} {v}" for k, v in reg.corners.unusable.items()),
                 *reg.diagnosis, *_check_notes(check),
                 *((*metrology.notes, *metrology.fit_notes()) if metrology is not None else ()))
        timings = {**clock.timings, "total": sum(clock.timings.values())}
        cpu = {**clock.cpu, "total": sum(clock.cpu.values())}
        truth = frame.truth.pose if frame.truth is not None else None
        self.frames += 1
        return Result(fixture=self.bundle.name, inputs=inputs, options=self.options, registration=reg, crop=s.crop,
                      distances=s.distances, measurements=s.metrics, pattern_check=check, notes=notes, truth=truth,
                      timings_s=timings, references=self.references, metrology=metrology, tracking=s.tracking,
                      expected_uv=s.expected_uv, cpu_s=cpu, resolution=resolution)

    def _metrology(self, frame: Frame | Capture, s: FrameStages,
                   clock: Clock) -> tuple[Metrology | None, Resolution | None]:
        """The metrology stage, or without it a Siemens star's depth MTF alone (``(None, resolution)``)."""
        if self.metrology:
            assert isinstance(frame, Capture)
            laps: dict[str, float] = {}
            met = measure_metrology(frame, self.bundle, s.registration, s.crop.points_mm, s.distances,
                                    s.expected_per_label, self.references, self.options, timings=laps)
            clock.add(laps)
            return met, None
        star = next((f for f in self.bundle.features if f.kind == "siemens-star"), None)
        resolution = None
        if star is not None:  # the depth MTF, as metrics.resolution of result.json
            resolution = measure_resolution(s.crop.points_mm, star, s.registration.pose, s.cloud.intrinsics)
            clock.lap("resolution")
        return None, resolution


def shape_stages(capture: Capture, bundle: Bundle, refs: References, options: EvaluateOptions, clock: Clock, *,
                 check: bool = True) -> FrameStages:
    """The shape stages of one capture, nothing tracked: :meth:`FrameEvaluator.stages` of a new evaluator.

    Parameters
    ----------
    capture : Capture
    bundle : Bundle
    refs : References
        Distances go to ``refs.distance_reference``; the poses use
        ``refs.marker_corners``.
    options : EvaluateOptions
    clock : Clock
        Stages are timed on it.
    check : bool
        Run the pattern check (a mismatch raises unless
        ``options.allow_mismatch``).

    Raises
    ------
    DepthfixError
        Too few markers, a failed registration or an empty crop (the stage's
        own error).
    PatternMismatchError
        See :func:`~depthfix.evaluator.pipeline.evaluate`.
    """
    engine = FrameEvaluator(bundle, options=options, references=refs, track=False, metrology=False)
    try:
        return engine.stages(capture, check=check, clock=clock)
    except FrameRefused as exc:
        raise exc.error from exc.error.__cause__
