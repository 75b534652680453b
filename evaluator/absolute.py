"""Absolute accuracy: depth against a pose that depth does not enter.

The default registration fits the fixture to 3D corners measured *in the
depth*, so a depth that reads 1 % long is registered 6 mm farther away and
the shape metrics never see it. Here the pose comes from colour alone: PnP
on the refined marker corners (:func:`depthfix.evaluator.registration.pnp_pose`).
Under that pose the reference mesh is ray-cast through every pixel whose ray
hits the pattern's features or the marker stickers, which gives each pixel
its true z, ``z_true``; the capture gives ``z_meas``. Along the pixel's ray
(unit direction, scaled ray ``(x, y, 1)`` of length ``L``) the ranges are
``r = z L``. Then, over the points kept (below), with lengths in mm:

``bias_mm``
    ``median (r_meas - r_true)``: signed range error, + measured too far.
``z_accuracy_pct``
    ``100 * median (z_meas - z_true) / z_true`` (equal to the range ratio,
    both being along one ray). The sign is the DQT's: positive means the
    measured surface lies beyond the true one (``rs-depth-quality.cpp``,
    "Positive value indicates that the Plane Fit is further than the Ground
    Truth"). Unlike the DQT's, the truth is not one plane's distance typed in
    but each pixel's own true depth.
``depth_scale_error_pct``, ``offset_mm``
    ``r_meas ~ a r_true + b`` by ordinary least squares;
    ``depth_scale_error_pct = 100 (a - 1)`` and ``offset_mm = b``, with the
    slope's standard error ``s / sqrt(sum (r_true - mean)^2)``. The fixture
    spans only some tens of mm in range, so the slope and the offset are
    correlated: a pure 1 mm offset at 610 mm is not mistaken for a scale
    error, but the slope's standard error grows as the span shrinks (it is
    reported, with the span).

Points kept: a pixel enters when it has depth and its ray hits a feature or
a sticker. Outliers (edges the colour pose misplaces by a fraction of a
pixel, mixed pixels) are removed iteratively: residuals of the current fit
(first ``a = 1``, ``b = median``) farther than ``max(k * 1.4826 MAD,
floor)`` from their median are dropped (``Tolerances.absolute_outlier_mads``,
``absolute_outlier_floor_mm``) and the fit repeated until the kept set stops
changing (at most 10 rounds).

What it cannot tell: the colour pose has its own error, which enters
one-to-one (a PnP range error of dz mm moves ``bias_mm`` by -dz and
``z_accuracy_pct`` by -100 dz / z); the colour camera's focal length
scales the PnP distance (an fx error of 0.5 % is a range error of 0.5 %);
and the depth-to-colour extrinsic calibration enters as described in
``docs/metrics.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from depthfix.bundle import Bundle
from depthfix.camera import Intrinsics
from depthfix.capture import Capture
from depthfix.errors import DepthfixError
from depthfix.evaluator.markers import Detection
from depthfix.evaluator.registration import pnp_pose
from depthfix.pose import Pose
from depthfix.raycast import hit_window, render_depth
from depthfix.tolerances import DEFAULT_TOLERANCES, Tolerances

__all__ = ["AbsoluteAccuracy", "absolute_accuracy", "absolute_from_detection", "range_fit"]

_MAD_SCALE = 1.4826
_MAX_ROUNDS = 10


@dataclass(frozen=True, eq=False)
class AbsoluteAccuracy:
    """Depth against the colour-only pose (see the module docstring).

    Attributes
    ----------
    pose : Pose
        The colour-only pose used.
    reprojection_rms_px : float or None, px
        Its corner reprojection RMS, when known.
    candidates : int
        Pixels with depth whose ray hits a feature or a sticker.
    points : int
        Those kept after outlier removal.
    pattern_points, sticker_points : int
        Kept points on the features and on the stickers.
    bias_mm : float or None, mm
    z_accuracy_pct : float or None, %
    depth_scale_error_pct : float or None, %
    depth_scale_error_se_pct : float or None, %
        Standard error of ``depth_scale_error_pct``.
    offset_mm : float or None, mm
    range_span_mm : float or None, mm
        5th to 95th percentile of the kept points' true range.
    error_mm : (points,) float, mm
        Range errors of the kept points.
    true_range_mm : (points,) float, mm
    notes : tuple of str
    """

    pose: Pose
    reprojection_rms_px: float | None
    candidates: int
    points: int
    pattern_points: int
    sticker_points: int
    bias_mm: float | None
    z_accuracy_pct: float | None
    depth_scale_error_pct: float | None
    depth_scale_error_se_pct: float | None
    offset_mm: float | None
    range_span_mm: float | None
    error_mm: np.ndarray = field(repr=False)
    true_range_mm: np.ndarray = field(repr=False)
    notes: tuple[str, ...] = ()

    def to_json(self) -> dict[str, Any]:
        """The ``metrics.absolute`` object."""
        return {"pose": self.pose.to_json(), "reprojection_rms_px": self.reprojection_rms_px,
                "candidates": self.candidates, "points": self.points, "pattern_points": self.pattern_points,
                "sticker_points": self.sticker_points, "bias_mm": self.bias_mm,
                "z_accuracy_pct": self.z_accuracy_pct, "depth_scale_error_pct": self.depth_scale_error_pct,
                "depth_scale_error_se_pct": self.depth_scale_error_se_pct, "offset_mm": self.offset_mm,
                "range_span_mm": self.range_span_mm, "notes": list(self.notes)}


def range_fit(true_mm: np.ndarray, measured_mm: np.ndarray, tolerances: Tolerances = DEFAULT_TOLERANCES
              ) -> tuple[float, float, float, np.ndarray]:
    """``measured ~ a * true + b`` by least squares, with iterative outlier removal.

    Parameters
    ----------
    true_mm, measured_mm : (n,) float, mm
        n >= 3.
    tolerances : Tolerances
        ``absolute_outlier_mads``, ``absolute_outlier_floor_mm``.

    Returns
    -------
    a : float
    b : float, mm
    se_a : float
        Standard error of ``a`` (NaN with fewer than 3 points kept).
    kept : (n,) bool

    >>> import numpy as np
    >>> t = np.linspace(600.0, 640.0, 50)
    >>> m = 1.01 * t + 0.5
    >>> m[7] += 40.0  # an outlier
    >>> a, b, se, kept = range_fit(t, m)
    >>> round(a, 9), round(b, 6), int((~kept).sum())
    (1.01, 0.5, 1)
    """
    t = np.asarray(true_mm, dtype=float)
    m = np.asarray(measured_mm, dtype=float)
    if t.shape != m.shape or t.ndim != 1 or len(t) < 3:
        raise ValueError("true_mm and measured_mm must be (n >= 3,) arrays of the same length")
    a, b = 1.0, float(np.median(m - t))
    kept = np.ones(len(t), dtype=bool)
    for _ in range(_MAX_ROUNDS):
        r = m - (a * t + b)
        med = float(np.median(r[kept]))
        mad = float(np.median(np.abs(r[kept] - med)))
        gate = max(tolerances.absolute_outlier_mads * _MAD_SCALE * mad, tolerances.absolute_outlier_floor_mm)
        new = np.abs(r - med) <= gate
        if new.sum() < 3:
            break
        tt, mm = t[new], m[new]
        dt = tt - tt.mean()
        sxx = float(dt @ dt)
        if sxx > 0:
            a = float(dt @ (mm - mm.mean()) / sxx)
            b = float(mm.mean() - a * tt.mean())
        else:
            a, b = 1.0, float(np.mean(mm - tt))
        if np.array_equal(new, kept):
            kept = new
            break
        kept = new
    tt, mm = t[kept], m[kept]
    dt = tt - tt.mean()
    sxx = float(dt @ dt)
    dof = len(tt) - 2
    if dof > 0 and sxx > 0:
        s2 = float(np.sum((mm - (a * tt + b)) ** 2)) / dof
        se = math.sqrt(s2 / sxx)
    else:
        se = float("nan")
    return a, b, se, kept


def absolute_accuracy(depth_mm: np.ndarray, intrinsics: Intrinsics, bundle: Bundle, pose: Pose, *,
                      reprojection_rms_px: float | None = None,
                      rendered: tuple[np.ndarray, np.ndarray] | None = None,
                      tolerances: Tolerances = DEFAULT_TOLERANCES) -> AbsoluteAccuracy:
    """Range errors of the pattern and sticker pixels under a colour-only pose.

    Parameters
    ----------
    depth_mm : (h, w) float, mm
        The capture's depth, aligned to the colour image; 0 or NaN for no data.
    intrinsics : Intrinsics
        The colour camera's.
    bundle : Bundle
    pose : Pose
        The colour-only pose (:func:`~depthfix.evaluator.registration.pnp_pose`).
    reprojection_rms_px : float, optional, px
        The pose's corner reprojection RMS, recorded.
    rendered : ((h, w) float, (h, w) int), optional
        ``depthfix.raycast.render_depth(bundle.reference, intrinsics, R, t)``
        under ``pose``, when the caller has it already (the DQT regions use
        the same rendering); rendered here otherwise.
    tolerances : Tolerances
        ``fit_min_points`` and the outlier gate.

    Returns
    -------
    AbsoluteAccuracy
        Figures are ``None``, with a note, when too few points remain.
    """
    d = np.asarray(depth_mm, dtype=float)
    if d.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(f"depth_mm must have shape {(intrinsics.height, intrinsics.width)}, got {d.shape}")
    true_z, face = rendered if rendered is not None else render_depth(
        bundle.reference, intrinsics, pose.R_camera_from_fixture, pose.t_camera_from_fixture_mm)
    # only the rectangle that holds every hit can hold a candidate (row-major order, as over the image)
    v0, v1, u0, u1 = hit_window(face)
    face, true_z, d = face[v0:v1, u0:u1], true_z[v0:v1, u0:u1], d[v0:v1, u0:u1]
    hit = face >= 0
    labels = np.full(face.shape, -1, dtype=np.int64)
    labels[hit] = bundle.face_labels[face[hit]]
    stickers = [v for k, v in bundle.parts.items() if k.startswith("marker-")]
    on_pattern = np.isin(labels, bundle.feature_face_labels)
    on_sticker = np.isin(labels, stickers)
    sel = (on_pattern | on_sticker) & np.isfinite(d) & (d > 0)
    vv, uu = np.nonzero(sel)
    rays_uv = np.column_stack((uu + u0, vv + v0)).astype(float)
    length = np.linalg.norm(intrinsics.rays(rays_uv), axis=1)
    r_true = true_z[vv, uu] * length
    r_meas = d[vv, uu] * length
    need = max(int(tolerances.fit_min_points), 3)
    empty = np.zeros(0)
    if len(r_true) < need:
        return AbsoluteAccuracy(pose, reprojection_rms_px, len(r_true), 0, 0, 0, None, None, None, None, None,
                                None, empty, empty,
                                (f"too few pattern and sticker pixels with depth under the colour-only pose: "
                                 f"{len(r_true)}, need {need}",))
    a, b, se, kept = range_fit(r_true, r_meas, tolerances)
    err = (r_meas - r_true)[kept]
    rt = r_true[kept]
    notes = []
    if kept.sum() < need:
        notes.append(f"only {int(kept.sum())} points survive the outlier gate; need {need}")
        return AbsoluteAccuracy(pose, reprojection_rms_px, len(r_true), int(kept.sum()), 0, 0, None, None, None,
                                None, None, None, err, rt, tuple(notes))
    p5, p95 = np.percentile(rt, [5, 95])
    return AbsoluteAccuracy(
        pose=pose, reprojection_rms_px=reprojection_rms_px, candidates=len(r_true), points=int(kept.sum()),
        pattern_points=int((on_pattern[vv, uu] & kept).sum()), sticker_points=int((on_sticker[vv, uu] & kept).sum()),
        bias_mm=float(np.median(err)), z_accuracy_pct=100.0 * float(np.median(err / rt)),
        depth_scale_error_pct=100.0 * (a - 1.0), depth_scale_error_se_pct=100.0 * se if math.isfinite(se) else None,
        offset_mm=b, range_span_mm=float(p95 - p5), error_mm=err, true_range_mm=rt, notes=tuple(notes))


def absolute_from_detection(capture: Capture, detection: Detection, bundle: Bundle,
                            tolerances: Tolerances = DEFAULT_TOLERANCES) -> AbsoluteAccuracy:
    """:func:`absolute_accuracy` under the PnP pose of a detection.

    Parameters
    ----------
    capture : Capture
        With a depth image.
    detection : Detection
        The refined marker corners (:func:`~depthfix.evaluator.markers.detect_markers`).
    bundle : Bundle
    tolerances : Tolerances

    Raises
    ------
    DepthfixError
        A capture without a depth image, or no markers.
    """
    if capture.depth_mm is None:
        raise DepthfixError("absolute accuracy needs a depth image aligned to the colour image",
                            hint="a published point cloud has no pixel grid to compare along")
    pose, reproj = pnp_pose(detection, bundle, capture.intrinsics)
    rms = float(np.sqrt(np.mean(reproj**2))) if len(reproj) else None
    return absolute_accuracy(capture.depth_mm, capture.intrinsics, bundle, pose, reprojection_rms_px=rms,
                             tolerances=tolerances)
