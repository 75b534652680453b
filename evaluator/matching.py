"""Is this the bundle that was captured? The pattern check.

Every built-in fixture carries the same four marker ids (the published ones,
which people own printed copies of), so the markers cannot tell a capture of
the angled plates from one of the vertical cylinders: evaluated against the
wrong bundle, a capture registers perfectly and returns an RMSE of a few
millimetres that looks like a bad camera. This module catches that, in two
parts.

**The camera's error on the backplate** (:mod:`depthfix.evaluator.backplate`).
Rays are cast from the registered camera over the backplate's flat front face,
which every fixture shares and the markers place; the measured points'
distances from it are this camera's error, registration included. Let ``c``
be their median ``|error|``. A cropped pattern point is *unexplained* when its
``|error|`` exceeds ``control_factor * c + floor_mm`` (5 c + 0.5 mm) and the
reference blurred by the capture's measured edge spread
(:mod:`depthfix.evaluator.smoothing`: a Gaussian of 0 to 4 px, capped by the
correlation of neighbouring backplate errors, ``edge_spread_px`` in
``result.json``) does not explain it either; a pixel that sees the room
through a part the bundle says is solid counts as unexplained too.

**Weighed against the alternatives** (:mod:`depthfix.evaluator.alternatives`,
:mod:`depthfix.evaluator.patternmeshes`). That share alone cannot tell a wrong
fixture from a camera that measures edges badly: the calibrated ``window``
model (a stereo matcher's window locking on to features up to 48 px away along
the column on horizontal structure) leaves up to 55 % of the right horizontal
cylinders' points unexplained, and a real D415 with the paper's 3.43 mm RMSE
there would too. So the claimed bundle is scored against every other built-in
pattern and a flat plate, set in the same backplate at the same registration,
on the same points, with the same model of a smoothing camera (the depth at a
pixel is a value of the reference over a footprint, plus the backplate's
noise; a capped Gaussian likelihood, in nats per point, the footprint that
fits best), and the capture is refused when

- another built-in pattern scores more than ``min_margin_nats`` (0.05) below
  the claimed bundle (``another pattern explains it better``), or
- more than ``max_unexplained_fraction`` (75 %) of its points are
  unexplained however it compares (``nothing explains it``: a wrong reference
  still gives no confident wrong answer).

Within 0.05 either way the capture cannot tell the two patterns apart, and a
flat plate that explains it as well means it barely resolves any relief: both
are said in :meth:`PatternCheck.describe`, not refused (the figures of a
camera that resolves little are what it is measured for).

Without a depth image (a point cloud) or the points' pixels the alternatives
cannot be weighed, and the share alone decides, at
``max_unexplained_fraction_alone`` (15 %: 1.4 times the worst right bundle of
260 simulated evaluations under ``none``, ``stereo`` and ``sgbm`` noise, 10.7 %,
and 1/1.46 of the least wrong one, 21.9 %). ``result.json``'s ``pattern_check``
records the claimed bundle's score (``own``), every alternative's
(``alternatives``, best first, each with its footprint and see-through
pixels), ``margin_nats`` and the ``decision``.

Measured (1,000 checks, every capture read as each of the five built-ins;
margins against the best other pattern): the calibrated presets D415, D435
and ZED Mini under ``window`` noise, tilt 0 and 10 deg, seeds 1-3 (450): every
right bundle accepted, by at least +0.119 nats per point (the Siemens star
under the D435 against the horizontal cylinders), every wrong one refused, at
-0.125 at most (the converse) -- where the 15 % band alone refused 56 of the
90 right bundles and accepted 64 of the 360 wrong ones; Gaussian blur 0.5, 1.5
and 3 px with 0 and 1 mm of noise at 0 and 10 deg (D415, 300): right at least
+0.32, at most 6.6 % unexplained, wrong at most -0.25; OpenCV's box (5 px),
Gaussian (2 px), bilateral and median (5 px) filters on D415 ``stereo`` depth
(200): right at least +1.22, wrong at most -1.15; D415 ``sgbm`` and D435
``stereo`` (50): right at least +0.59 (SGBM's vertical cylinders, whose gaps it
fills, against the star), wrong at most -0.61 (the sharp check's known miss,
those cylinders read as horizontal ones, at -0.73). No margin fell within
+-0.05. One outside these grids does: a D435 with SGBM on the vertical
cylinders (seed 3, joint corners; backplate errors of 2.25 mm), -0.01 against
the star, accepted, not confirmed. A check costs about 60 ms of CPU on a
1280 x 720 D415 frame (half of a frame's evaluation), against 5-7 ms for the
sharp check alone (``benchmarks/patterncheck.py``, medians of 7, a 2-core
EPYC under a load average of 5-9).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from depthfix.bundle import Bundle
from depthfix.errors import DepthfixError
from depthfix.evaluator.alternatives import Explanation, explain_all, noise_variance_mm2
from depthfix.evaluator.backplate import backplate_errors, spatial_spread_px
from depthfix.evaluator.cloud import PixelCloud
from depthfix.evaluator.options import MatchLimits
from depthfix.evaluator.patternmeshes import FLAT_PLATE, alternative_layers
from depthfix.evaluator.smoothing import blurred_depth_residuals, see_through_pixels
from depthfix.pose import Pose
from depthfix.raycast import Spheres

if TYPE_CHECKING:
    from depthfix.evaluator.smoothing import Reference

__all__ = ["PatternCheck", "PatternMismatchError", "check_pattern"]


@dataclass(frozen=True)
class PatternCheck:
    """The outcome of :func:`check_pattern`.

    Attributes
    ----------
    limits : MatchLimits
    control_pixels : int
        Backplate pixels whose error was measured.
    control_mm : float, mm
        The ``control_quantile`` of their ``|error|`` (NaN when unchecked).
    points : int
        Cropped pattern points.
    unexplained : int
        Of those, the points beyond :attr:`threshold_mm`.
    allowed : bool
        The caller accepted a mismatch (``allow_mismatch``).
    skipped : str or None
        Why the check could not be made, if it could not.
    edge_spread_px : float, pixels
        The lateral blur (a Gaussian's sigma) of the reference that explains
        the most points: the camera's measured edge spread (0: sharp).
    own : Explanation or None
        How well the claimed bundle explains the capture
        (:mod:`depthfix.evaluator.alternatives`); None when the alternatives
        were not weighed (no depth image, no pixels, or turned off).
    alternatives : tuple of Explanation
        The same for each alternative pattern, best first.
    """

    limits: MatchLimits
    control_pixels: int
    control_mm: float
    points: int
    unexplained: int
    allowed: bool = False
    skipped: str | None = None
    edge_spread_px: float = 0.0
    own: Explanation | None = None
    alternatives: tuple[Explanation, ...] = ()

    @property
    def threshold_mm(self) -> float:
        """``|error|`` beyond which a pattern point is unexplained, mm."""
        return self.limits.control_factor * self.control_mm + self.limits.floor_mm

    @property
    def unexplained_fraction(self) -> float:
        """Share of the cropped points that are unexplained (NaN when unchecked)."""
        return self.unexplained / self.points if self.points and self.skipped is None else float("nan")

    @property
    def weighed(self) -> bool:
        """Whether the claimed bundle was compared with alternatives."""
        return self.own is not None and bool(self.alternatives)

    @property
    def rival(self) -> Explanation | None:
        """The best-scoring alternative *pattern* (the flat plate aside); None when unweighed."""
        return next((e for e in self.alternatives if e.name != FLAT_PLATE), None)

    @property
    def margin_nats(self) -> float:
        """How much better the claimed bundle scores than the best other pattern, nats per point (NaN: unweighed)."""
        if not self.weighed or self.rival is None:
            return float("nan")
        assert self.own is not None
        return self.rival.score_nats - self.own.score_nats

    @property
    def flat_margin_nats(self) -> float:
        """How much better the claimed bundle scores than a flat plate, nats per point (NaN: unweighed).

        Below ``min_margin_nats`` the capture barely resolves the pattern's
        relief: said in :meth:`describe`, not refused (a camera that resolves
        no relief is measured, and its figures say so).
        """
        flat = next((e for e in self.alternatives if e.name == FLAT_PLATE), None)
        if self.own is None or flat is None:
            return float("nan")
        return flat.score_nats - self.own.score_nats

    @property
    def max_fraction(self) -> float:
        """The unexplained share beyond which the capture is refused."""
        lim = self.limits
        return lim.max_unexplained_fraction if self.weighed else lim.max_unexplained_fraction_alone

    @property
    def decision(self) -> str:
        """``accepted``, ``another pattern explains it better``, ``nothing explains it`` or ``skipped``."""
        if self.skipped is not None:
            return "skipped"
        if self.unexplained_fraction > self.max_fraction:
            return "nothing explains it"
        if self.weighed and self.rival is not None and not self.margin_nats >= -self.limits.min_margin_nats:
            return "another pattern explains it better"
        return "accepted"

    @property
    def mismatch(self) -> bool:
        """Whether the capture does not look like the bundle's pattern."""
        return self.decision not in ("accepted", "skipped")

    def allow(self) -> PatternCheck:
        """The same check, with the mismatch accepted by the caller."""
        return dataclasses.replace(self, allowed=True)

    def describe(self) -> str:
        """One sentence with the numbers."""
        if self.skipped is not None:
            return f"the pattern check was skipped: {self.skipped}"
        text = (f"{100 * self.unexplained_fraction:.1f} % of the {self.points:,} cropped points lie farther than "
                f"{self.threshold_mm:.2f} mm from the pattern{self._spread_text()} ({self.limits.control_factor:g} x "
                f"{self.control_mm:.2f} mm, the camera's {_quantile_name(self.limits.control_quantile)} error "
                f"on the backplate, + {self.limits.floor_mm:g} mm); the limit is {100 * self.max_fraction:g} %")
        if not self.weighed:
            return text
        assert self.own is not None
        best, need = self.rival, self.limits.min_margin_nats
        if best is None:
            return text
        if self.margin_nats < -need:
            return (f"{text}; the pattern {best.name!r} explains it better: {best.score_nats:.3f} nats per point "
                    f"against this bundle's {self.own.score_nats:.3f} (refused when another pattern scores more than "
                    f"{need:g} lower)")
        if self.margin_nats < need:
            return (f"{text}; the capture does not tell this pattern from {best.name!r} ({best.score_nats:.3f} nats "
                    f"per point against {self.own.score_nats:.3f}, within {need:g}): accepted, not confirmed")
        flat = (f"; a flat plate explains it about as well ({self.flat_margin_nats:+.3f}): the capture barely "
                f"resolves the pattern's relief" if self.flat_margin_nats < need else "")
        return (f"{text}; it scores {self.own.score_nats:.3f} nats per point, {self.margin_nats:.3f} lower than the "
                f"best other pattern, {best.name!r} (at least {need:g} needed){flat}")

    def _spread_text(self) -> str:
        return (f" blurred by {self.edge_spread_px:g} px, the capture's measured edge spread,"
                if self.edge_spread_px > 0 else "")

    def to_json(self) -> dict[str, Any]:
        """The ``pattern_check`` entry of ``result.json``."""
        def r(x: float) -> float | None:
            return round(float(x), 6) if math.isfinite(x) else None

        return {"checked": self.skipped is None, "skipped": self.skipped, "control_pixels": self.control_pixels,
                "control_mm": r(self.control_mm), "threshold_mm": r(self.threshold_mm), "points": self.points,
                "unexplained": self.unexplained, "unexplained_fraction": r(self.unexplained_fraction),
                "mismatch": self.mismatch, "decision": self.decision, "allowed_mismatch": self.allowed,
                "limits": asdict(self.limits), "edge_spread_px": self.edge_spread_px,
                "own": self.own.to_json() if self.own is not None else None,
                "alternatives": [e.to_json() for e in self.alternatives], "margin_nats": r(self.margin_nats),
                "flat_plate_margin_nats": r(self.flat_margin_nats)}


def _quantile_name(q: float) -> str:
    return "median" if q == 0.5 else f"{100 * q:g}th-percentile"


class PatternMismatchError(DepthfixError):
    """The capture does not show the bundle's pattern (most likely the wrong ``--fixture``).

    Parameters
    ----------
    check : PatternCheck
    fixture : str
        The bundle's name.
    """

    def __init__(self, check: PatternCheck, fixture: str):
        self.check = check
        self.fixture = fixture
        super().__init__(
            f"the capture does not look like fixture {fixture!r}: {check.describe()}",
            hint="is --fixture the bundle of the fixture in the picture? every built-in carries the same marker "
                 "ids, so the markers cannot tell them apart; if it is the right one, --allow-mismatch "
                 "(allow_mismatch=True) evaluates anyway and records it in result.json")


def _spreads(lim: MatchLimits) -> np.ndarray:
    """The edge spreads searched, pixels: 0, step, 2 step, ... up to ``max_edge_spread_px``."""
    k = math.floor(lim.max_edge_spread_px / lim.edge_spread_step_px + 1e-9)
    return np.arange(k + 1) * lim.edge_spread_step_px


def check_pattern(bundle: Bundle, pose: Pose, cloud: PixelCloud, abs_errors_mm: np.ndarray,
                  limits: MatchLimits | None = None, pixels: np.ndarray | None = None) -> PatternCheck:
    """Compare the pattern's errors with the camera's error on the backplate, and the bundle with the alternatives.

    Parameters
    ----------
    bundle : Bundle
    pose : Pose
        The registration.
    cloud : PixelCloud
        The observed depth.
    abs_errors_mm : (n,) float, mm
        ``|signed distance|`` of each cropped point to the reference mesh.
    limits : MatchLimits, optional
    pixels : (n, 2) int, optional
        The cropped points' pixels, in the order of ``abs_errors_mm``. With
        them (and a depth image), a point is also explained by the reference
        blurred by the camera's measured edge spread, and the bundle is
        weighed against the alternative patterns; without, the sharp mesh
        alone decides (``max_unexplained_fraction_alone``).

    Returns
    -------
    PatternCheck
        :attr:`PatternCheck.mismatch` says whether to refuse.

    Examples
    --------
    The right bundle explains its capture; a wrong pattern does not:

    >>> from depthfix.bundle import load_bundle
    >>> from depthfix.capture import read_capture
    >>> bundle, capture = load_bundle(bundle_path), read_capture(capture_path)
    >>> cloud = PixelCloud.from_depth(capture.depth_mm, capture.intrinsics)
    >>> check_pattern(bundle, capture.truth.pose, cloud, np.full(1000, 0.02)).mismatch
    False
    >>> wrong = check_pattern(bundle, capture.truth.pose, cloud, np.r_[np.full(600, 0.02), np.full(400, 3.0)])
    >>> wrong.mismatch, wrong.unexplained_fraction
    (True, 0.4)
    """
    lim = limits or MatchLimits()
    a = np.asarray(abs_errors_mm, dtype=float)
    control = np.abs(backplate_errors(bundle, pose, cloud, lim.max_rays))
    if len(control) < lim.min_control_pixels:
        return PatternCheck(lim, len(control), float("nan"), len(a), 0,
                            skipped=f"only {len(control)} pixels of the backplate have depth "
                                    f"(need {lim.min_control_pixels}) to measure the camera's error")
    c = float(np.quantile(control, lim.control_quantile))
    threshold = PatternCheck(lim, len(control), c, len(a), 0).threshold_mm
    spreads = _searched_spreads(bundle, pose, cloud, c, lim)
    beyond = a > threshold
    residuals = None
    if pixels is not None and len(spreads) > 1:
        residuals = blurred_depth_residuals(bundle.mesh, pose, cloud, pixels, spreads)
    if residuals is None:
        unexplained, best = np.array([np.count_nonzero(beyond)]), 0
    else:
        with np.errstate(invalid="ignore"):
            unexplained = np.count_nonzero(beyond[None, :] & ~(np.abs(residuals) <= threshold), axis=1)
        best = int(np.argmin(unexplained))  # the first, i.e. the smallest spread, among equals
    if pixels is None:
        return PatternCheck(lim, len(control), c, len(a), int(unexplained[best]))
    # Where the bundle is solid far from its openings, the room seen through the pattern is unexplained too.
    through = see_through_pixels(bundle.mesh, pose, cloud, pixels, float(spreads[-1]), threshold)
    own, alternatives = _weigh(bundle, pose, cloud, pixels, c, threshold, lim)
    return PatternCheck(lim, len(control), c, len(a) + through, int(unexplained[best]) + through,
                        edge_spread_px=float(spreads[best]), own=own, alternatives=alternatives)


def _searched_spreads(bundle: Bundle, pose: Pose, cloud: PixelCloud, c: float, lim: MatchLimits) -> np.ndarray:
    """The edge spreads searched, pixels.

    A camera's spatial filter correlates its noise as it spreads its edges:
    the spread modelled is capped at what the backplate's neighbouring errors
    show (when noise, not quantisation, dominates them).
    """
    spreads = _spreads(lim)
    step_mm = cloud.intrinsics.depth_scale * 1000.0 if cloud.depth_mm is not None else 0.0
    if c > lim.floor_mm / 10:
        pairs = backplate_errors(bundle, pose, cloud, lim.max_rays, pair=True)
        cap = lim.spread_cap_factor * spatial_spread_px(pairs, step_mm**2 / 12)
        spreads = spreads[spreads <= cap + 1e-9]
    return spreads


def _weigh(bundle: Bundle, pose: Pose, cloud: PixelCloud, pixels: np.ndarray, c: float, threshold: float,
           lim: MatchLimits) -> tuple[Explanation | None, tuple[Explanation, ...]]:
    """The claimed bundle's explanation of the capture and each alternative's, best first."""
    pix = np.asarray(pixels, dtype=np.int64).reshape(-1, 2)
    if not lim.weigh_alternatives or cloud.depth_mm is None or len(pix) == 0:
        return None, ()
    alternatives = alternative_layers(bundle)
    references: dict[str, Reference] = {bundle.name: bundle.mesh, **alternatives}
    layers = [bundle.mesh, *(layer for ref in alternatives.values() for layer in ref[1:])]
    common = _common_pixels(bundle, pose, cloud, layers, lim.weigh_margin_mm)
    if len(common) == 0:
        return None, ()
    var0 = noise_variance_mm2(c, lim)
    own, *others = explain_all(references, pose, cloud, common, var0, threshold, lim)
    return own, tuple(sorted(others, key=lambda e: (e.score_nats, e.name)))


def _common_pixels(bundle: Bundle, pose: Pose, cloud: PixelCloud, meshes: Any, margin_mm: float) -> np.ndarray:
    """(n, 2) int: the pixels every reference is weighed on, whichever is claimed.

    Those whose measured point lies over the pattern (the bundle's box in x
    and y, grown by ``margin_mm``), from ``margin_mm`` behind the front face to
    ``margin_mm`` above the highest reference: a claimed bundle's own crop
    would leave out what a taller pattern puts above it.
    """
    lo, hi = (np.array(v, dtype=float) for v in bundle.roi_mm)
    top = max(float(hi[2]), *(m.top_z_mm if isinstance(m, Spheres) else float(np.asarray(m.vertices)[:, 2].max())
                              for m in meshes))
    lo = np.array([lo[0] - margin_mm, lo[1] - margin_mm, bundle.front_z_mm - margin_mm])
    hi = np.array([hi[0] + margin_mm, hi[1] + margin_mm, top + margin_mm])
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    cam = pose.to_camera(corners)
    if np.any(cam[:, 2] <= 0):
        return np.zeros((0, 2), dtype=np.int64)
    uv = cloud.intrinsics.project(cam)
    u0, v0, u1, v1 = cloud.clip((int(np.floor(uv[:, 0].min())), int(np.floor(uv[:, 1].min())),
                                 int(np.ceil(uv[:, 0].max())) + 1, int(np.ceil(uv[:, 1].max())) + 1))
    if u1 <= u0 or v1 <= v0:
        return np.zeros((0, 2), dtype=np.int64)
    vv, uu = np.mgrid[v0:v1, u0:u1]
    pix = np.column_stack((uu.ravel(), vv.ravel()))
    points = cloud.points_at(pix)
    good = np.isfinite(points).all(axis=1)
    pix, points = np.compress(good, pix, axis=0), pose.to_fixture(np.compress(good, points, axis=0))
    inside = np.all((points >= lo) & (points <= hi), axis=1)
    return np.compress(inside, pix, axis=0)  # compress: the rows pix[inside] selects, faster
