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
    ``depth_scale_error_pct = 100 (a - 1)`` and ``offset_mm = b``. The fixture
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

Standard errors (``bias_se_mm``, ``z_accuracy_se_pct``,
``depth_scale_error_se_pct``) are ``sqrt(fit^2 + pose^2)``: the points'
scatter (a median's ``1.2533 * 1.4826 MAD / sqrt(n)``; the slope's
``s / sqrt(Sxx)`` with ``n - 2`` degrees of freedom) and the colour pose's
own uncertainty, its PnP covariance carried through the median and the fit
(:mod:`depthfix.evaluator.metrology.poseuncertainty`). A PnP range error of dz mm moves
``bias_mm`` by -dz and ``z_accuracy_pct`` by -100 dz / z; a rotation tilts
the true ranges across the fixture, which is what limits one frame's slope
(0.5 to 0.8 % at 610 mm). A figure whose standard error exceeds
``Tolerances.absolute_max_se_pct`` (0.25 %; of the range for ``bias_mm``)
is withheld: null, with a note giving the standard error and the value it
would have had. The campaign measures the slope over distance instead
(:mod:`depthfix.campaign.depthscale`).

What it cannot tell: the colour camera's focal length scales the PnP
distance (an fx error of 0.5 % is a range error of 0.5 %), and the
depth-to-colour extrinsic calibration enters as described in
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
from depthfix.evaluator.metrology.poseuncertainty import PoseCovariance, pnp_covariance
from depthfix.evaluator.metrology.rangegeometry import RangeGeometry, range_geometry
from depthfix.evaluator.quantiles import median, percentiles
from depthfix.evaluator.registration import pnp_pose
from depthfix.pose import Pose
from depthfix.tolerances import DEFAULT_TOLERANCES, Tolerances

__all__ = ["AbsoluteAccuracy", "absolute_accuracy", "absolute_from_detection", "line_fit", "range_fit", "row_medians"]

_MAD_SCALE = 1.4826
_MAX_ROUNDS = 10
_MEDIAN_EFFICIENCY = math.sqrt(math.pi / 2.0)  # a median's standard error over the mean's, normal errors
_SAMPLE_STRIDE = 16
""":func:`row_medians` brackets each row's median by the quantiles of every 16th of its values..."""
_SAMPLE_MARGIN = 5.0
"""... widened by this many standard deviations of a sample median's rank (a miss costs time, not bits)."""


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
        Standard error of ``depth_scale_error_pct``, the pose's included
        (given also when the figure is withheld).
    offset_mm : float or None, mm
        Null when the scale is withheld (the two are one fit).
    range_span_mm : float or None, mm
        5th to 95th percentile of the kept points' true range.
    error_mm : (points,) float, mm
        Range errors of the kept points.
    true_range_mm : (points,) float, mm
    notes : tuple of str
    pose_covariance : PoseCovariance or None
        The colour pose's covariance the standard errors include.
    bias_se_mm : float or None, mm
        Standard error of ``bias_mm``, the pose's included.
    z_accuracy_se_pct : float or None, %
        Standard error of ``z_accuracy_pct``, the pose's included.
    range_mm : float or None, mm
        Median true range of the kept points (the campaign's depth-scale fit
        reads it with ``bias_mm``, :mod:`depthfix.campaign.depthscale`).
    offset_se_mm : float or None, mm
        Standard error of ``offset_mm``, the pose's included.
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
    pose_covariance: PoseCovariance | None = None
    bias_se_mm: float | None = None
    z_accuracy_se_pct: float | None = None
    range_mm: float | None = None
    offset_se_mm: float | None = None

    def to_json(self) -> dict[str, Any]:
        """The ``metrics.absolute`` object."""
        return {"pose": self.pose.to_json(), "reprojection_rms_px": self.reprojection_rms_px,
                "candidates": self.candidates, "points": self.points, "pattern_points": self.pattern_points,
                "sticker_points": self.sticker_points, "bias_mm": self.bias_mm,
                "z_accuracy_pct": self.z_accuracy_pct, "depth_scale_error_pct": self.depth_scale_error_pct,
                "depth_scale_error_se_pct": self.depth_scale_error_se_pct, "offset_mm": self.offset_mm,
                "range_span_mm": self.range_span_mm, "bias_se_mm": self.bias_se_mm,
                "z_accuracy_se_pct": self.z_accuracy_se_pct, "range_mm": self.range_mm,
                "offset_se_mm": self.offset_se_mm,
                "pose_uncertainty": None if self.pose_covariance is None else self.pose_covariance.to_json(),
                "notes": list(self.notes)}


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
    a, b = 1.0, median(m - t)
    kept = np.ones(len(t), dtype=bool)
    for _ in range(_MAX_ROUNDS):
        r = m - (a * t + b)
        med = median(r[kept])
        mad = median(np.abs(r[kept] - med))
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
    if kept.sum() >= 3 and np.ptp(t[kept]) > 0:
        a, b, se, _ = line_fit(t[kept], m[kept])
    else:
        se = float("nan")
    return a, b, se, kept


def line_fit(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float, float]:
    """Ordinary least squares ``y ~ a x + b`` with the standard errors of ``a`` and ``b``.

    The residual variance is ``s^2 = sum (y - a x - b)^2 / (n - 2)`` (two
    parameters fitted), ``se_a = s / sqrt(Sxx)`` and
    ``se_b = s sqrt(1 / n + mean(x)^2 / Sxx)``, ``Sxx = sum (x - mean x)^2``.

    Parameters
    ----------
    x, y : (n,) float
        n >= 2, ``x`` not constant.

    Returns
    -------
    a, b, se_a, se_b : float
        The standard errors are NaN for n = 2 (no degree of freedom left).

    >>> import numpy as np
    >>> a, b, se_a, se_b = line_fit(np.array([0.0, 1.0, 2.0, 3.0]), np.array([1.0, 3.1, 4.9, 7.0]))
    >>> round(a, 6), round(b, 6), round(se_a, 6)
    (1.98, 1.03, 0.042426)
    """
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    dx = x - x.mean()
    sxx = float(dx @ dx)
    if x.shape != y.shape or x.ndim != 1 or len(x) < 2 or not sxx > 0:
        raise ValueError("x and y must be (n >= 2,) arrays of the same length, x not constant")
    a = float(dx @ (y - y.mean()) / sxx)
    b = float(y.mean() - a * x.mean())
    dof = len(x) - 2
    if dof == 0:
        return a, b, float("nan"), float("nan")
    s2 = float(np.sum((y - (a * x + b)) ** 2)) / dof
    return a, b, math.sqrt(s2 / sxx), math.sqrt(s2 * (1.0 / len(x) + x.mean() ** 2 / sxx))


def _median_se(values: np.ndarray, centre: float) -> float:
    """Standard error of a median ``centre`` of ``values``: ``1.2533 * 1.4826 MAD / sqrt(n)`` (normal efficiency)."""
    mad = median(np.abs(values - centre))
    return _MEDIAN_EFFICIENCY * _MAD_SCALE * mad / math.sqrt(len(values))


def _figures(r_true: np.ndarray, r_meas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The kept points' (n,) four figures and their scatter's standard errors (inf where too few points).

    Returns
    -------
    figures : (4,) float
        bias_mm, z_accuracy_pct, depth_scale_error_pct and offset_mm.
    se : (4,) float
        Their standard errors from the points' scatter (a median's, the line's).
    """
    e = r_meas - r_true
    ratio = e / r_true
    a, b, se_a, se_b = line_fit(r_true, r_meas)
    bias, rel = median(e), median(ratio)
    se = np.array([_median_se(e, bias), 100.0 * _median_se(ratio, rel), 100.0 * se_a, se_b])
    return np.array([bias, 100.0 * rel, 100.0 * (a - 1.0), b]), np.where(np.isfinite(se), se, np.inf)


def row_medians(rows: np.ndarray) -> np.ndarray:
    """``np.median(rows, axis=1)`` bit for bit, for rows (k, n), in a third of its time for long rows.

    Each row's middle order statistics are bracketed by those of every
    :data:`_SAMPLE_STRIDE`-th value of it, widened by :data:`_SAMPLE_MARGIN`
    sampling deviations; the values below the bracket are counted, and only
    those inside it are partitioned. A bracket the counts do not confirm (the
    middle is not inside it, or the row holds NaN) gives way to the row's
    whole median.

    >>> rows = np.array([[3.0, 1.0, 2.0, 5.0], [0.5, np.nan, 0.1, 0.2]])
    >>> row_medians(rows).tolist()
    [2.5, nan]
    """
    n = rows.shape[1]
    lo, hi = (n - 1) // 2, n // 2
    sample = rows[:, ::_SAMPLE_STRIDE]
    m = sample.shape[1]
    reach = math.ceil(_SAMPLE_MARGIN * math.sqrt(m) / 2.0) + 1  # a median's rank sd in m samples: sqrt(m) / 2
    ends = (max(0, (m - 1) // 2 - reach), min(m - 1, m // 2 + reach))
    part = np.partition(sample, ends, axis=1)
    low, high = part[:, ends[0], None], part[:, ends[1], None]
    below = rows < low
    band = ~below & (rows <= high)
    counts, inside = below.sum(axis=1), band.sum(axis=1)
    bad = np.isnan(rows).any(axis=1) | (counts > lo) | (counts + inside <= hi)
    out = np.empty(len(rows))
    for k, row in enumerate(rows):
        if bad[k]:
            out[k] = median(row)  # NaN, or a bracket that missed the middle
            continue
        i, j = lo - counts[k], hi - counts[k]
        pb = np.partition(np.compress(band[k], row), (i, j))
        out[k] = 0.0 + pb[j] if i == j else (0.0 + pb[i] + pb[j]) / 2.0  # np.median's mean of the middle
    return out


def _pose_se(r_true: np.ndarray, r_meas: np.ndarray, jac: np.ndarray, cov: PoseCovariance) -> np.ndarray:
    """(4,) float: the pose's standard errors of the four figures of :func:`_figures`.

    Central differences one standard deviation along each principal axis of
    the pose covariance, with the kept points' true ranges (n,) moved by the
    range Jacobian ``jac`` (n, 6) and their median and fit recomputed (the
    medians through :func:`row_medians`). The outlier gate is held: a one-sd
    move (0.1 to 0.5 mm at 600 mm) lies inside its 1 mm floor.
    """
    dr = np.array([jac @ step for step in cov.steps().T])
    moved = np.concatenate((r_true + dr, r_true - dr))  # (12, n): each step forth, then each back
    e = r_meas - moved
    ym = r_meas.mean()
    dy = r_meas - ym
    fits = []
    for t in moved:  # line_fit's slope and intercept, their arithmetic (r_meas's side once)
        tm = t.mean()
        dt = t - tm
        slope = float(dt @ dy / float(dt @ dt))
        fits.append((slope, float(ym - slope * tm)))
    fits = np.array(fits)
    figs = np.column_stack((row_medians(e), 100.0 * row_medians(e / moved),
                            100.0 * (fits[:, 0] - 1.0), fits[:, 1]))
    var = np.zeros(4)
    for k in range(len(dr)):
        var += ((figs[k] - figs[len(dr) + k]) / 2.0) ** 2
    return np.sqrt(var)


def _withheld(value: float, se: float, bound: float, name: str, unit: str) -> tuple[float | None, list[str]]:
    if se <= bound:
        return value, []
    return None, [f"{name} withheld: its standard error, the colour pose's included, is {se:.3g}{unit}, above "
                  f"{bound:g}{unit} (it would read {value:+.3g}{unit})"]


def _candidates(d: np.ndarray, g: RangeGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Which of ``g``'s pixels have depth (indices into them, row-major), and their measured range, mm."""
    v0, v1, u0, u1 = g.window
    dv = d[v0:v1, u0:u1][g.vv, g.uu]
    idx = np.flatnonzero(np.isfinite(dv) & (dv > 0))
    return idx, dv[idx] * g.length[idx]


def absolute_accuracy(depth_mm: np.ndarray, intrinsics: Intrinsics, bundle: Bundle, pose: Pose, *,
                      pose_covariance: PoseCovariance | None,
                      reprojection_rms_px: float | None = None,
                      rendered: tuple[np.ndarray, np.ndarray] | None = None,
                      tolerances: Tolerances = DEFAULT_TOLERANCES,
                      geometry: RangeGeometry | None = None) -> AbsoluteAccuracy:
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
    pose_covariance : PoseCovariance or None
        Its covariance (:func:`~depthfix.evaluator.metrology.poseuncertainty.pnp_covariance`),
        carried into every standard error; ``None`` only for a pose known
        exactly (a simulation's truth), and then a note says so.
    reprojection_rms_px : float, optional, px
        The pose's corner reprojection RMS, recorded.
    rendered : ((h, w) float, (h, w) int), optional
        ``depthfix.raycast.render_depth(bundle.mesh, intrinsics, pose)``
        under ``pose``, when the caller has it already (the DQT regions use
        the same rendering); rendered here otherwise.
    tolerances : Tolerances
        ``fit_min_points``, the outlier gate and ``absolute_max_se_pct``.
    geometry : RangeGeometry, optional
        ``range_geometry(intrinsics, bundle, pose, rendered)`` (:mod:`~depthfix.evaluator.metrology.rangegeometry`),
        when the caller has it already (a sequence's frames share the colour pose).

    Returns
    -------
    AbsoluteAccuracy
        Figures are ``None``, with a note, when too few points remain or
        when their standard error exceeds ``absolute_max_se_pct``.
    """
    d = np.asarray(depth_mm, dtype=float)
    if d.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(f"depth_mm must have shape {(intrinsics.height, intrinsics.width)}, got {d.shape}")
    g = geometry if geometry is not None else range_geometry(intrinsics, bundle, pose, rendered)
    idx, r_meas = _candidates(d, g)
    r_true = g.true_range_mm[idx]
    need = max(int(tolerances.fit_min_points), 3)
    empty = np.zeros(0)
    none6 = (None,) * 6
    if len(r_true) < need:
        return AbsoluteAccuracy(pose, reprojection_rms_px, len(r_true), 0, 0, 0, *none6, empty, empty,
                                (f"too few pattern and sticker pixels with depth under the colour-only pose: "
                                 f"{len(r_true)}, need {need}",), pose_covariance)
    _, _, _, kept = range_fit(r_true, r_meas, tolerances)
    err, rt = (r_meas - r_true)[kept], r_true[kept]
    if kept.sum() < need:
        return AbsoluteAccuracy(pose, reprojection_rms_px, len(r_true), int(kept.sum()), 0, 0, *none6, err, rt,
                                (f"only {int(kept.sum())} points survive the outlier gate; need {need}",),
                                pose_covariance)
    notes: list[str] = []
    (bias, z_acc, scale, offset), se = _figures(rt, r_meas[kept])
    if pose_covariance is None:
        notes.append("the standard errors leave out the pose's own uncertainty: the pose was given as exact")
    else:
        se = np.hypot(se, _pose_se(rt, r_meas[kept], g.jacobian[idx[kept]], pose_covariance))
    range_mm = median(rt)
    bound = float(tolerances.absolute_max_se_pct)
    scale_out, why_scale = _withheld(scale, float(se[2]), bound, "depth_scale_error_pct", " %")
    z_out, why_z = _withheld(z_acc, float(se[1]), bound, "z_accuracy_pct", " %")
    bias_out, why_bias = _withheld(bias, float(se[0]), bound * range_mm / 100.0, "bias_mm", " mm")
    p5, p95 = percentiles(rt, (5, 95))
    return AbsoluteAccuracy(
        pose=pose, reprojection_rms_px=reprojection_rms_px, candidates=len(r_true), points=int(kept.sum()),
        pattern_points=int((g.pattern[idx] & kept).sum()), sticker_points=int((g.sticker[idx] & kept).sum()),
        bias_mm=bias_out, z_accuracy_pct=z_out, depth_scale_error_pct=scale_out,
        depth_scale_error_se_pct=_finite(se[2]), offset_mm=offset if scale_out is not None else None,
        range_span_mm=float(p95 - p5), error_mm=err, true_range_mm=rt,
        notes=tuple(notes + why_scale + why_z + why_bias), pose_covariance=pose_covariance,
        bias_se_mm=_finite(se[0]), z_accuracy_se_pct=_finite(se[1]), range_mm=range_mm,
        offset_se_mm=_finite(se[3]))


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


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
    cov = pnp_covariance(detection, bundle, capture.intrinsics, pose, tolerances=tolerances)
    return absolute_accuracy(capture.depth_mm, capture.intrinsics, bundle, pose, pose_covariance=cov,
                             reprojection_rms_px=rms, tolerances=tolerances)
