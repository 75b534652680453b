"""Lateral resolution: the depth MTF measured on a 3D Siemens star (``metrics.resolution``).

A ``siemens-star`` feature (``fixtures/siemens_star.py``) has N raised sectors
``h`` above N recessed ones. Read along a circle of radius ``r`` about its
axis, its height is a square wave of period ``p = 2 pi r / N`` whose
fundamental, ``(2 h / pi) cos(N (theta - theta0))``, has the phase ``theta0``
of the first raised sector's centre line, known from ``fixture.json``. A
camera that blurs its depth laterally keeps less of that fundamental where the
period is short (Guidi et al., ISPRS 2016; Boehm 2014).

For one frame, the registered, cropped points in the fixture frame are turned
into the star's own frame (height above its recessed floor along its axis,
angle from the fixture's +x about it) and binned in annuli one pixel's
footprint wide (``z / f`` at the star's depth ``z``). In each annulus a
linear least-squares fit of ``height = c + A cos(N (theta - theta0))`` with
``theta0`` known gives ``A``, which noise does not bias (a free phase would
pick the largest amplitude the noise allows); the modulation is
``M(r) = A / (2 h / pi)``, 1 for a perfect camera. The annuli run from the
larger of the central disc and the radius of the Nyquist period ``2 z / f``
(shorter periods cannot be resolved by the pixels at all) to the outer
radius, each kept three footprints clear of the star's inner and outer edges
(where a blur mixes in the disc or the floor around it).

``lateral_mtf50_period_mm`` is the period where M first falls to 0.5 walking
from the outside in (linear in the period between the two annuli that
bracket it); ``lateral_resolution_mm`` is half of it, the width of the
narrowest sector resolved. Their standard errors come from the two annuli's
fit standard errors; the pose's own uncertainty (a centre off by ``d`` mm
lowers M by about ``1 - J0(N d / r)``, under 1 % for 0.1 mm at r = 10 mm) is
not included. When M never falls to 0.5 the figure is withheld and its upper
bound (the shortest period measured) is given instead; when M is below 0.5
already at the outer radius it is withheld too. Under a Gaussian blur of
sigma mm at the star the modulation is ``exp(-2 pi^2 sigma^2 / p^2)``, so the
MTF50 period is ``pi sigma sqrt(2 / ln 2) = 5.336 sigma``
(``tests/test_resolution.py``).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from depthfix.bundle import FeatureSpec
from depthfix.camera import Intrinsics
from depthfix.pose import Pose

__all__ = ["EDGE_CLEARANCE_PX", "MIN_COVERAGE_BINS", "MtfPoint", "Resolution", "measure_resolution",
           "star_frame"]

EDGE_CLEARANCE_PX = 3.0
"""Annuli stay this many pixel footprints inside the star's inner and outer radius."""

MIN_COVERAGE_BINS = 16
"""An annulus counts as seen whole when each of this many equal angular bins holds a point."""

_HALF = 0.5


@dataclass(frozen=True)
class MtfPoint:
    """The modulation measured in one annulus.

    Attributes
    ----------
    radius_mm : float, mm
        The annulus's mid radius.
    period_mm : float, mm
        ``2 pi r / N``.
    modulation : float
        ``A / (2 h / pi)``.
    modulation_se : float
        Its standard error from the fit.
    points : int
        Points in the annulus.
    """

    radius_mm: float
    period_mm: float
    modulation: float
    modulation_se: float
    points: int

    def to_json(self) -> dict[str, Any]:
        """One entry of ``metrics.resolution.mtf``."""
        return {"radius_mm": round(self.radius_mm, 4), "period_mm": round(self.period_mm, 4),
                "modulation": round(self.modulation, 5), "modulation_se": round(self.modulation_se, 5),
                "points": self.points}


@dataclass(frozen=True)
class Resolution:
    """The depth MTF of one Siemens star in one frame.

    Attributes
    ----------
    feature : str
        The star's label.
    mtf : tuple of MtfPoint
        From the outer radius inward.
    annulus_width_mm : float, mm
        One pixel's footprint at the star.
    nyquist_period_mm : float, mm
        ``2 z / f``.
    lateral_mtf50_period_mm, lateral_mtf50_period_se_mm : float or None, mm
        Where M first falls to 0.5 from the outside in, and its standard error.
    lateral_resolution_mm, lateral_resolution_se_mm : float or None, mm
        Half the MTF50 period.
    mtf50_period_bound_mm : float or None, mm
        When M never falls to 0.5: the shortest period measured, which the
        MTF50 period is at most.
    notes : tuple of str
    """

    feature: str
    mtf: tuple[MtfPoint, ...]
    annulus_width_mm: float
    nyquist_period_mm: float
    lateral_mtf50_period_mm: float | None
    lateral_mtf50_period_se_mm: float | None
    mtf50_period_bound_mm: float | None
    notes: tuple[str, ...] = ()

    @property
    def lateral_resolution_mm(self) -> float | None:
        """Half the MTF50 period: the narrowest sector resolved, mm."""
        return None if self.lateral_mtf50_period_mm is None else self.lateral_mtf50_period_mm / 2

    @property
    def lateral_resolution_se_mm(self) -> float | None:
        """Its standard error, mm."""
        return None if self.lateral_mtf50_period_se_mm is None else self.lateral_mtf50_period_se_mm / 2

    def to_json(self) -> dict[str, Any]:
        """``metrics.resolution``."""
        def r(x: float | None) -> float | None:
            return None if x is None else round(float(x), 5)

        return {"feature": self.feature, "mtf": [m.to_json() for m in self.mtf],
                "annulus_width_mm": r(self.annulus_width_mm), "nyquist_period_mm": r(self.nyquist_period_mm),
                "lateral_mtf50_period_mm": r(self.lateral_mtf50_period_mm),
                "lateral_mtf50_period_se_mm": r(self.lateral_mtf50_period_se_mm),
                "lateral_resolution_mm": r(self.lateral_resolution_mm),
                "lateral_resolution_se_mm": r(self.lateral_resolution_se_mm),
                "mtf50_period_bound_mm": r(self.mtf50_period_bound_mm), "notes": list(self.notes)}


def star_frame(points_mm: np.ndarray, params: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Radius, angle and height of fixture-frame points about a star's axis.

    Parameters
    ----------
    points_mm : (n, 3) float, mm
        Fixture frame.
    params : dict
        The star's ``fixture.json`` params (``center_mm``, ``axis``).

    Returns
    -------
    r : (n,) float, mm
    theta : (n,) float, rad
        From the fixture's +x (projected onto the star's plane), counter-clockwise about the axis.
    height : (n,) float, mm
        Above the recessed floor, along the axis.

    Examples
    --------
    >>> r, t, h = star_frame(np.array([[0.0, 2.0, 13.35]]), {"center_mm": [0, 0, 8.35], "axis": [0, 0, 1]})
    >>> float(r[0]), round(float(np.degrees(t[0])), 6), float(h[0])
    (2.0, 90.0, 5.0)
    """
    c = np.asarray(params["center_mm"], dtype=float)
    n = np.asarray(params["axis"], dtype=float)
    n = n / np.linalg.norm(n)
    ex = np.array([1.0, 0.0, 0.0]) - n[0] * n
    if np.linalg.norm(ex) < 1e-6:
        ex = np.array([0.0, 1.0, 0.0]) - n[1] * n
    ex /= np.linalg.norm(ex)
    ey = np.cross(n, ex)
    d = np.asarray(points_mm, dtype=float) - c
    x, y = d @ ex, d @ ey
    return np.hypot(x, y), np.arctan2(y, x), d @ n


def _fit(theta: np.ndarray, height: np.ndarray, n: int, theta0: float) -> tuple[float, float]:
    """``(A, se(A))`` of ``height = c + A cos(n (theta - theta0))`` by linear least squares."""
    design = np.column_stack((np.ones(len(theta)), np.cos(n * (theta - theta0))))
    coef, *_ = np.linalg.lstsq(design, height, rcond=None)
    resid = height - design @ coef
    dof = max(len(theta) - 2, 1)
    cov = np.linalg.inv(design.T @ design) * float(resid @ resid) / dof
    return float(coef[1]), float(math.sqrt(max(cov[1, 1], 0.0)))


def _mtf50(mtf: list[MtfPoint]) -> tuple[float | None, float | None, int | None]:
    """The first fall of M to 0.5 from the outside in: ``(period, se, index of the inner annulus)``."""
    for i in range(1, len(mtf)):
        a, b = mtf[i - 1], mtf[i]
        if a.modulation >= _HALF > b.modulation:
            t = (a.modulation - _HALF) / (a.modulation - b.modulation)
            slope = (b.period_mm - a.period_mm) / (b.modulation - a.modulation)
            p = a.period_mm + t * (b.period_mm - a.period_mm)
            se = abs(slope) * math.hypot((1 - t) * a.modulation_se, t * b.modulation_se)
            return p, se, i
    return None, None, None


def measure_resolution(points_mm: np.ndarray, feature: FeatureSpec, pose: Pose,
                       intrinsics: Intrinsics) -> Resolution:
    """The depth MTF of one star from the registered, cropped points of a frame.

    Parameters
    ----------
    points_mm : (n, 3) float, mm
        Registered, cropped points, fixture frame.
    feature : FeatureSpec
        A ``siemens-star`` feature of the bundle.
    pose : Pose
        The registration (the star's depth gives the pixel footprint).
    intrinsics : Intrinsics
        ``fx``, ``fy`` (their mean is the focal length, px).

    Returns
    -------
    Resolution
    """
    p = dict(feature.params)
    n, h = int(p["sectors"]), float(p["step_height_mm"])
    theta0 = math.radians(float(p["phase_deg"]))
    z = float(pose.to_camera(np.asarray(p["center_mm"], dtype=float)[None, :])[0, 2])
    f_px = (intrinsics.fx + intrinsics.fy) / 2
    width = z / f_px
    nyquist = 2 * width
    r_nyq = n * nyquist / (2 * math.pi)
    r_in, r_out = float(p["inner_radius_mm"]), float(p["outer_radius_mm"])
    lo = max(r_in + EDGE_CLEARANCE_PX * width, r_nyq)
    hi = r_out - EDGE_CLEARANCE_PX * width
    notes: list[str] = []
    if hi - lo < width:
        return Resolution(feature.label, (), width, nyquist, None, None, None,
                          (f"resolution: the star's radii the pixels can resolve ({lo:.1f} to {hi:.1f} mm) hold no "
                           f"annulus {width:.2f} mm wide; come closer",))
    r, theta, height = star_frame(points_mm, p)
    edges = np.arange(hi, lo - 1e-9, -width)
    fundamental = 2 * h / math.pi
    mtf: list[MtfPoint] = []
    partial = 0
    for outer, inner in itertools.pairwise(edges):
        sel = (r >= inner) & (r < outer)
        k = int(np.count_nonzero(sel))
        bins = np.unique(np.floor((theta[sel] + math.pi) / (2 * math.pi) * MIN_COVERAGE_BINS).astype(int))
        if k < 2 * n or len(bins) < MIN_COVERAGE_BINS:
            partial += 1
            continue
        amp, se = _fit(theta[sel], height[sel], n, theta0)
        mid = (outer + inner) / 2
        mtf.append(MtfPoint(mid, 2 * math.pi * mid / n, amp / fundamental, se / fundamental, k))
    if partial:
        notes.append(f"resolution: the star is not seen whole: {partial} of {len(edges) - 1} annuli lack points "
                     f"in part of the circle (or have fewer than 2 N = {2 * n})")
    period, period_se, _ = _mtf50(mtf)
    bound = None
    if period is None and mtf:
        if mtf[0].modulation < _HALF:
            notes.append(f"resolution: M is {mtf[0].modulation:.2f} already at the outermost annulus "
                         f"(period {mtf[0].period_mm:.2f} mm): the MTF50 period is longer than the star measures")
        else:
            bound = mtf[-1].period_mm
            notes.append(f"resolution: M stays at or above 0.5 down to the shortest period measured, "
                         f"{bound:.2f} mm ({'the Nyquist period' if lo == r_nyq else 'at the central disc'}): "
                         f"the MTF50 period is at most that")
    elif not mtf:
        notes.append("resolution: no annulus of the star has enough points to fit")
    return Resolution(feature.label, tuple(mtf), width, nyquist, period, period_se, bound, tuple(notes))
