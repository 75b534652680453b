"""The stages one frame goes through, shared by single-frame and sequence evaluation.

:func:`shape_stages` runs detection, 3D corners, registration, crop,
distances, the pattern check and the shape metrics; :func:`evaluate_frame`
adds the metrology stage (:mod:`depthfix.evaluator.metrology.stage`) and returns a
:class:`~depthfix.evaluator.result.Result`. :func:`depthfix.evaluator.pipeline.evaluate`
is the entry point that loads inputs and calls these.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from depthfix.bundle import Bundle
from depthfix.capture import Capture
from depthfix.errors import DepthfixError
from depthfix.evaluator.cloud import PixelCloud
from depthfix.evaluator.corners import corner_points
from depthfix.evaluator.cropping import Crop, CropBox, crop, crop_box
from depthfix.evaluator.markers import detect_markers
from depthfix.evaluator.matching import PatternCheck, PatternMismatchError, check_pattern
from depthfix.evaluator.metrics import Metrics, expected_pixels, measure
from depthfix.evaluator.metrology.stage import measure_metrology
from depthfix.evaluator.options import EvaluateOptions
from depthfix.evaluator.references.distance import Distances, signed_distances
from depthfix.evaluator.references.loading import References
from depthfix.evaluator.registration import RegistrationResult, register
from depthfix.evaluator.result import Result

__all__ = ["Clock", "FrameStages", "evaluate_frame", "shape_stages"]


class Clock:
    """Seconds per stage: :meth:`lap` records the time since the previous lap under a name."""

    def __init__(self) -> None:
        self.timings: dict[str, float] = {}
        self._t = time.perf_counter()

    def lap(self, name: str) -> None:
        """Record the seconds since the previous lap (or the start) as ``name``."""
        now = time.perf_counter()
        self.timings[name] = now - self._t
        self._t = now

    def add(self, timings: Mapping[str, float]) -> None:
        """Record stages timed elsewhere, and restart the lap."""
        self.timings.update(timings)
        self._t = time.perf_counter()


@dataclass(frozen=True, eq=False)
class FrameStages:
    """What :func:`shape_stages` found in one frame.

    Attributes
    ----------
    cloud : PixelCloud
    registration : RegistrationResult
    box : CropBox
    crop : Crop
    distances : Distances
        To the reference (:attr:`References.distance_reference`).
    pattern_check : PatternCheck or None
        ``None`` when not asked for.
    expected_per_label : dict
        ``{face label: pixels}`` expected from the registered pose.
    metrics : Metrics
    """

    cloud: PixelCloud = field(repr=False)
    registration: RegistrationResult
    box: CropBox
    crop: Crop = field(repr=False)
    distances: Distances = field(repr=False)
    pattern_check: PatternCheck | None
    expected_per_label: dict[int, int]
    metrics: Metrics = field(repr=False)


def _cloud(capture: Capture) -> PixelCloud:
    if capture.depth_mm is not None:
        return PixelCloud.from_depth(capture.depth_mm, capture.intrinsics)
    if capture.points_mm is not None:
        return PixelCloud.from_points(capture.points_mm, capture.intrinsics)
    raise DepthfixError("the capture has neither a depth image nor a point cloud")


def shape_stages(capture: Capture, bundle: Bundle, refs: References, options: EvaluateOptions, clock: Clock, *,
                 check: bool = True) -> FrameStages:
    """Markers, 3D corners, registration, crop, distances, the pattern check and the shape metrics.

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
        Too few markers, a failed registration or an empty crop.
    PatternMismatchError
        See :func:`~depthfix.evaluator.pipeline.evaluate`.
    """
    tol = options.tolerances
    detection = detect_markers(capture.color, bundle, tol, intrinsics=capture.intrinsics)
    clock.lap("detect")
    cloud = _cloud(capture)
    corners = corner_points(detection, cloud, options.corners, options.seed, tol)
    clock.lap("corners")
    reg = register(detection, corners, bundle, capture.intrinsics, options.register, tol,
                   marker_corners=refs.marker_corners)
    clock.lap("register")
    box = crop_box(bundle, options.crop_mm)
    cropped = crop(cloud, reg.pose, box)
    clock.lap("crop")
    dist = signed_distances(cropped.points_mm, refs.distance_reference, box=box)
    clock.lap("distance")
    pattern = _check(bundle, reg, cloud, dist.abs_mm, options, cropped.pixels) if check else None
    clock.lap("check")
    _, per_label, _ = expected_pixels(bundle, reg.pose, capture.intrinsics, box, cropped.rect)
    clock.lap("raycast")
    metrics = measure(dist, bundle, reg.pose, per_label, options.t_mm, tol)
    clock.lap("metrics")
    return FrameStages(cloud, reg, box, cropped, dist, pattern, per_label, metrics)


def _check(bundle: Bundle, reg: RegistrationResult, cloud: PixelCloud, abs_mm: np.ndarray,
           opt: EvaluateOptions, pixels: np.ndarray) -> PatternCheck:
    """The pattern check; a mismatch raises unless the options allow it."""
    check = check_pattern(bundle, reg.pose, cloud, abs_mm, opt.match_limits, pixels)
    if check.mismatch:
        if not opt.allow_mismatch:
            raise PatternMismatchError(check, bundle.name)
        check = check.allow()
    return check


def _check_notes(check: PatternCheck) -> tuple[str, ...]:
    if check.skipped is not None:
        return (check.describe(),)
    if check.allowed:
        return (f"evaluated although the capture does not look like this fixture (allow_mismatch): "
                f"{check.describe()}",)
    return ()


def evaluate_frame(capture: Capture, bundle: Bundle, refs: References, options: EvaluateOptions,
                   inputs: Mapping[str, Mapping[str, str]], notes: tuple[str, ...] = (),
                   clock: Clock | None = None) -> Result:
    """Evaluate one frame in full: the shape stages, the pattern check and the metrology stage.

    Parameters
    ----------
    capture : Capture
    bundle : Bundle
    refs : References
    options : EvaluateOptions
    inputs : mapping
        ``{role: {path, sha256}}`` recorded in the result.
    notes : tuple of str
        Notes of the loading, first in the result's.
    clock : Clock, optional
        Continues the timing of the caller.

    Returns
    -------
    Result
    """
    clock = clock or Clock()
    s = shape_stages(capture, bundle, refs, options, clock)
    assert s.pattern_check is not None
    laps: dict[str, float] = {}
    metrology = measure_metrology(capture, bundle, s.registration, s.crop.points_mm, s.distances,
                                  s.expected_per_label, refs, options, timings=laps)
    clock.add(laps)
    reg = s.registration
    notes = (*notes, *reg.detection.notes(), *(f"marker {k} {v}" for k, v in reg.corners.unusable.items()),
             *reg.diagnosis, *_check_notes(s.pattern_check), *metrology.notes, *metrology.fit_notes())
    timings = {**clock.timings, "total": sum(clock.timings.values())}
    truth = capture.truth.pose if capture.truth is not None else None
    return Result(fixture=bundle.name, inputs=inputs, options=options, registration=reg, crop=s.crop,
                  distances=s.distances, measurements=s.metrics, pattern_check=s.pattern_check, notes=notes,
                  truth=truth, timings_s=timings, references=refs, metrology=metrology)
