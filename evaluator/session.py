"""Evaluate frame after frame against one bundle: the live path.

:class:`FrameEvaluator` does what :func:`~depthfix.evaluator.pipeline.evaluate`
does to each frame, with the same stage functions and so the same metrics,
but pays once per session for everything that does not change between
frames:

- the bundle is loaded and its files' hashes verified once; no input is
  hashed per frame;
- the crop box, the closed-form features, the AABB trees, the pseudonormals
  and the lower bounds of the distance to the mesh-only faces are prepared
  once (:func:`~depthfix.evaluator.references.distance.reference_surfaces`), and the
  ray-casting structure on first use;
- markers are tracked (:class:`~depthfix.evaluator.tracking.MarkerTracker`):
  searched near the last frame's, the whole frame only when one is lost;
- a raw 16-bit depth frame is turned into millimetres only where it is read:
  inside the markers for the 3D corners and inside the crop's pixel
  rectangle, never the whole frame;
- the pattern check (:func:`~depthfix.evaluator.matching.check_pattern`: does
  the capture show this bundle's pattern, or is it the wrong ``--fixture``?)
  runs on the first frame evaluated, as :func:`~depthfix.evaluator.pipeline.evaluate`
  runs it on every capture: the camera and the fixture do not change within a
  session.

>>> from depthfix.capture import read_capture
>>> session = FrameEvaluator(bundle_path)
>>> capture = read_capture(capture_path)
>>> r = session.evaluate(capture)
>>> round(r.metrics["totals"]["rmse_mm"], 2), r.tracking.full_frame
(0.02, True)
>>> session.evaluate(capture).tracking.full_frame
False
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from depthfix.bundle import Bundle, load_bundle
from depthfix.camera import Intrinsics
from depthfix.capture import Capture, depth_to_mm
from depthfix.errors import DepthfixError
from depthfix.evaluator.cloud import PixelCloud, Rect
from depthfix.evaluator.corners import PAPER_WINDOW_PX, corner_points
from depthfix.evaluator.cropping import crop, crop_box, projected_rect
from depthfix.evaluator.matching import PatternCheck, PatternMismatchError, check_pattern
from depthfix.evaluator.metrics import expected_pixels, measure
from depthfix.evaluator.metrology.resolution import measure_resolution
from depthfix.evaluator.options import EvaluateOptions
from depthfix.evaluator.references.distance import DISTANCE_METHODS, reference_surfaces, signed_distances
from depthfix.evaluator.registration import register
from depthfix.evaluator.tracking import MarkerTracker, TrackingStep
from depthfix.jsonio import plain
from depthfix.pose import Pose
from depthfix.sequence import Frame

__all__ = ["STAGES", "FrameEvaluator", "FrameRefused", "FrameResult"]

STAGES = ("input", "markers", "corners", "registration", "crop", "distance", "metrics")
"""The stages of a frame's evaluation, in order; a refused frame names the one that refused it."""

_DIGITS = 9  # as result.json


@dataclass(frozen=True, eq=False)
class FrameResult:
    """One frame's evaluation.

    Attributes
    ----------
    metrics : dict
        ``totals``, ``features`` and ``other``, as in ``result.json``.
    registration : dict
        ``method``, ``rms_mm``, ``reprojection_rms_px``, ``markers_used``,
        ``markers_missing``.
    tracking : TrackingStep
        The markers and whether the whole frame was searched.
    pose : Pose
    timestamp_s : float or None
    index : int or None
        The source's frame number.
    truth : dict or None
        ``pose_error_mm`` and ``pose_error_deg`` for a synthetic frame.
    points_mm : (n, 3) float, mm
        Cropped, registered points, fixture frame.
    signed_mm : (n,) float, mm
    labels : (n,) int
    expected_uv : (k, 2) int, px
        The pixels whose ray from the registered camera hits the reference
        mesh inside the crop box (:func:`~depthfix.evaluator.metrics.expected_pixels`):
        the pattern as this frame's pose sees it.
    timings_s : dict
        Seconds per stage.
    cpu_s : dict
        CPU seconds of the calling thread per stage (the wall time less the
        waiting, on a busy machine).
    """

    metrics: dict[str, Any]
    registration: dict[str, Any]
    tracking: TrackingStep
    pose: Pose
    timestamp_s: float | None = None
    index: int | None = None
    truth: dict[str, float] | None = None
    points_mm: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)
    signed_mm: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    labels: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64), repr=False)
    expected_uv: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64), repr=False)
    timings_s: dict[str, float] = field(default_factory=dict)
    cpu_s: dict[str, float] = field(default_factory=dict)

    @property
    def totals(self) -> dict[str, Any]:
        """The metrics over every cropped point."""
        return self.metrics["totals"]

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready record: frame, timestamp, metrics, registration, markers, truth."""
        return plain({"index": self.index, "timestamp_s": self.timestamp_s, "metrics": self.metrics,
                      "registration": self.registration, "full_frame_search": self.tracking.full_frame,
                      "search_reason": self.tracking.reason, "truth": self.truth}, _DIGITS)


class FrameRefused(DepthfixError):
    """A frame the evaluation refused (too few markers, a refused registration, an empty crop).

    Parameters
    ----------
    stage : str
        One of :data:`STAGES`: where it was refused.
    error : DepthfixError
        The evaluation's own error; its message, hint and problems are kept.
    """

    def __init__(self, stage: str, error: DepthfixError) -> None:
        super().__init__(error.message, hint=error.hint, problems=error.problems)
        self.stage = stage

    @property
    def reason(self) -> str:
        """One line: the stage and the first line of the message."""
        return f"{self.stage}: {self.message.splitlines()[0] if self.message else 'refused'}"


class _Laps:
    """Seconds (wall and this thread's CPU) since the previous call, recorded under each stage's name."""

    def __init__(self, wall: dict[str, float], cpu: dict[str, float]) -> None:
        self.wall, self.cpu = wall, cpu
        self.clock, self.cpu_clock = time.perf_counter(), time.thread_time()

    def __call__(self, name: str) -> None:
        now, cpu = time.perf_counter(), time.thread_time()
        self.wall[name], self.cpu[name] = now - self.clock, cpu - self.cpu_clock
        self.clock, self.cpu_clock = now, cpu


class _DepthBuffer:
    """A raw depth frame in mm, converted rectangle by rectangle into one reused buffer (NaN elsewhere)."""

    def __init__(self) -> None:
        self.mm: np.ndarray | None = None
        self.written: list[Rect] = []

    def start(self, raw: np.ndarray, scale_mm: float) -> np.ndarray:
        if self.mm is None or self.mm.shape != raw.shape:
            self.mm = np.full(raw.shape, np.nan)
        else:
            for u0, v0, u1, v1 in self.written:
                self.mm[v0:v1, u0:u1] = np.nan
        self.written = []
        self.raw, self.scale_mm = raw, scale_mm
        return self.mm

    def fill(self, rect: Rect) -> None:
        h, w = self.raw.shape
        u0, v0, u1, v1 = max(0, rect[0]), max(0, rect[1]), min(w, rect[2]), min(h, rect[3])
        if u1 <= u0 or v1 <= v0:
            return
        r = self.raw[v0:v1, u0:u1]
        assert self.mm is not None
        # the same arithmetic as depthfix.capture.depth_to_mm, so the same millimetres
        self.mm[v0:v1, u0:u1] = np.where(r > 0, r.astype(np.float64) * self.scale_mm, np.nan)
        self.written.append((u0, v0, u1, v1))


class FrameEvaluator:
    """Evaluate the frames of one camera against one bundle (see the module docstring).

    Parameters
    ----------
    bundle : Bundle or path
        A loaded bundle, or its folder (loaded and verified here, once).
    intrinsics : Intrinsics, optional
        The camera's, for raw :class:`~depthfix.sequence.Frame` input (a
        :class:`~depthfix.capture.Capture` carries its own).
    options : EvaluateOptions, optional
        As for :func:`~depthfix.evaluator.pipeline.evaluate`.
    distance : {"analytic", "mesh"}
        See :func:`~depthfix.evaluator.references.distance.signed_distances`.
    track : bool
        Track the markers between frames (else detect every frame whole).
    """

    def __init__(self, bundle: Bundle | str | Path, intrinsics: Intrinsics | None = None,
                 options: EvaluateOptions | None = None, *, distance: str = "analytic", track: bool = True) -> None:
        if distance not in DISTANCE_METHODS:
            raise DepthfixError(f"distance method {distance!r} is unknown", hint=f"use one of {DISTANCE_METHODS}")
        self.bundle = bundle if isinstance(bundle, Bundle) else load_bundle(bundle)
        self.intrinsics = intrinsics
        self.options = options or EvaluateOptions()
        self.distance = distance
        self.box = crop_box(self.bundle, self.options.crop_mm)
        self.surfaces = reference_surfaces(self.bundle)
        self.tracker = MarkerTracker(self.bundle, self.options.tolerances)
        self.track = track
        self._depth = _DepthBuffer()
        self.frames = 0
        self.pattern_check: PatternCheck | None = None

    def _cloud(self, frame: Frame | Capture, intr: Intrinsics) -> tuple[PixelCloud, bool]:
        """The frame's cloud, and whether it is a raw frame converted rectangle by rectangle."""
        if isinstance(frame, Frame):
            if frame.depth.shape != (intr.height, intr.width):
                raise DepthfixError(f"depth frame is {frame.depth.shape[1]}x{frame.depth.shape[0]} but the "
                                    f"intrinsics say {intr.width}x{intr.height}")
            mm = self._depth.start(frame.depth, intr.depth_scale * 1000.0)
            return PixelCloud(intrinsics=intr, depth_mm=mm), True
        if frame.depth_mm is not None:
            return PixelCloud.from_depth(frame.depth_mm, intr), False
        if frame.points_mm is not None:
            return PixelCloud.from_points(frame.points_mm, intr), False
        raise DepthfixError("the capture has neither a depth image nor a point cloud")

    def _check(self, frame: Frame | Capture, cloud: PixelCloud, lazy: bool, pose: Pose, abs_mm: np.ndarray,
               intr: Intrinsics, pixels: np.ndarray) -> PatternCheck:
        """The pattern check on the whole frame (the backplate lies outside the rectangles converted)."""
        if lazy:
            assert isinstance(frame, Frame)
            cloud = PixelCloud.from_depth(depth_to_mm(frame.depth, intr.depth_scale), intr)
        check = check_pattern(self.bundle, pose, cloud, abs_mm, self.options.match_limits, pixels)
        if check.mismatch:
            if not self.options.allow_mismatch:
                raise PatternMismatchError(check, self.bundle.name)
            check = check.allow()
        return check

    def evaluate(self, frame: Frame | Capture) -> FrameResult:
        """Evaluate one frame.

        Parameters
        ----------
        frame : Frame or Capture
            A raw frame (16-bit depth aligned to colour, with the evaluator's
            ``intrinsics``) or a capture.

        Returns
        -------
        FrameResult

        Raises
        ------
        FrameRefused
            Too few markers, a refused registration or an empty crop, as
            :func:`~depthfix.evaluator.pipeline.evaluate` raises them, or a
            frame of the wrong size; ``stage`` says which.
        PatternMismatchError
            The first frame evaluated does not show the bundle's pattern (the
            wrong bundle), unless ``options.allow_mismatch``.
        DepthfixError
            A raw frame without intrinsics.
        """
        intr = frame.intrinsics if isinstance(frame, Capture) else self.intrinsics
        if intr is None:
            raise DepthfixError("a raw frame needs the camera's intrinsics", hint="pass intrinsics= to FrameEvaluator")
        stage = ["input"]
        try:
            return self._evaluate(frame, intr, stage)
        except (FrameRefused, PatternMismatchError):
            raise
        except DepthfixError as exc:
            raise FrameRefused(stage[0], exc) from exc

    def _evaluate(self, frame: Frame | Capture, intr: Intrinsics, stage: list[str]) -> FrameResult:
        opt, tol = self.options, self.options.tolerances
        timings: dict[str, float] = {}
        cpu: dict[str, float] = {}
        lap = _Laps(timings, cpu)
        if not self.track:
            self.tracker.reset()
        cloud, lazy = self._cloud(frame, intr)
        stage[0] = "markers"
        step = self.tracker.track(frame.color, intrinsics=intr)
        detection = step.detection
        lap("detect")
        if lazy:  # the pixels the corner methods read: inside each marker, and +-3 px around its corners
            g = PAPER_WINDOW_PX + 1
            for m in detection.markers:
                q = m.corners_px
                self._depth.fill((int(np.floor(q[:, 0].min())) - g, int(np.floor(q[:, 1].min())) - g,
                                  int(np.ceil(q[:, 0].max())) + 1 + g, int(np.ceil(q[:, 1].max())) + 1 + g))
        stage[0] = "corners"
        corners = corner_points(detection, cloud, opt.corners, opt.seed, tol)
        lap("corners")
        stage[0] = "registration"
        reg = register(detection, corners, self.bundle, intr, opt.register, tol)
        pose = reg.pose
        lap("register")
        if lazy:
            self._depth.fill(projected_rect(self.box, pose, intr))
        stage[0] = "crop"
        cropped = crop(cloud, pose, self.box)
        lap("crop")
        stage[0] = "distance"
        dist = signed_distances(cropped.points_mm, self.surfaces, box=self.box, method=self.distance)
        lap("distance")
        if self.pattern_check is None:
            self.pattern_check = self._check(frame, cloud, lazy, pose, dist.abs_mm, intr, cropped.pixels)
            lap("check")
        stage[0] = "metrics"
        _, per_label, expected_uv = expected_pixels(self.bundle, pose, intr, self.box, cropped.rect)
        lap("raycast")
        metrics = measure(dist, self.bundle, pose, per_label, opt.t_mm, tol).to_json()  # rounded as result.json
        star = next((f for f in self.bundle.features if f.kind == "siemens-star"), None)
        if star is not None:  # the depth MTF, as metrics.resolution of result.json
            metrics["resolution"] = measure_resolution(cropped.points_mm, star, pose, intr).to_json()
        registration = {"method": reg.method, "rms_mm": reg.rms_mm, "reprojection_rms_px": reg.reprojection_rms_px,
                        "markers_used": list(reg.markers_used), "markers_missing": list(detection.missing_ids)}
        truth = frame.truth
        truth_json = None
        if truth is not None:
            dt, dr = pose.error_to(truth.pose)
            truth_json = {"pose_error_mm": dt, "pose_error_deg": dr}
        lap("metrics")
        timings["total"] = sum(timings.values())
        cpu["total"] = sum(cpu.values())
        self.frames += 1
        index = frame.index if isinstance(frame, Frame) else None
        return FrameResult(metrics=metrics, registration=plain(registration, _DIGITS), tracking=step, pose=pose,
                           timestamp_s=frame.timestamp_s, index=index, truth=truth_json,
                           points_mm=cropped.points_mm, signed_mm=dist.signed_mm, labels=dist.label,
                           expected_uv=expected_uv, timings_s=timings, cpu_s=cpu)
