"""The parameters of an evaluation, checked once at the boundary.

>>> EvaluateOptions(crop_tolerance_mm=5).crop_mm
5.0
>>> EvaluateOptions(crop_tolerance_mm=1e308)
Traceback (most recent call last):
...
depthfix.errors.ParameterError: crop_tolerance_mm = 1e+308 must be between 0 and 25
  hint: the crop grows the pattern's box by this much; the published default is 3 mm
>>> EvaluateOptions(corners="subpixel")
Traceback (most recent call last):
...
depthfix.errors.ParameterError: corners = 'subpixel' must be one of default, joint, paper
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field
from typing import Any

from depthfix.bounds import check_int, check_number
from depthfix.errors import ParameterError
from depthfix.tolerances import DEFAULT_TOLERANCES, Tolerances

__all__ = ["CORNER_METHODS", "DEFAULT_FOOTPRINTS_PX", "MAX_CROP_TOLERANCE_MM", "REGISTER_METHODS", "EvaluateOptions",
           "MatchLimits"]

CORNER_METHODS = ("default", "joint", "paper")
"""The 3D corner methods (:mod:`depthfix.evaluator.corners`)."""

REGISTER_METHODS = ("umeyama", "pnp")
"""The registration methods (:mod:`depthfix.evaluator.registration`)."""

MAX_CROP_TOLERANCE_MM = 25.0
"""Largest growth of the pattern's box, mm.

Far beyond any camera's error at close range (the published default is 3 mm),
and far short of what stands behind a fixture: the box never grows past the
window in x and y, and 25 mm in z stays inside the backplate's depth range
plus a margin, well in front of a wall (the simulator's is 150 mm behind).
"""

DEFAULT_FOOTPRINTS_PX = ((0, 0), (1, 1), (2, 2), (3, 3), (5, 5), (8, 8), (3, 12), (3, 24), (3, 48))
"""The pattern check's footprints, ``(rx, ry)`` half-widths in pixels (:mod:`depthfix.evaluator.alternatives`).

Squares up to 17 px wide (a 3 px Gaussian's reach; box, median and bilateral
filters; a 7-11 px matching window); and 7 px wide boxes up to 97 px tall, the
lock of a horizontal-baseline matcher along the column on horizontal
structure (the ``window`` noise model's 90 px feature spacing lands within
48 px of most pixels; the largest was preferred on its horizontal cylinders).
"""


@dataclass(frozen=True)
class MatchLimits:
    """Thresholds of the pattern check (:mod:`depthfix.evaluator.matching` gives the measurements).

    Attributes
    ----------
    control_quantile : float
        Quantile of the backplate's ``|error|`` that measures the camera here
        (the median: robust to the odd bad pixel at an edge or a hole).
    control_factor : float
        A pattern point is unexplained beyond this many times that quantile...
    floor_mm : float, mm
        ...plus this floor, so sub-millimetre geometry (a mesh's sag, depth
        quantisation) is never evidence against a bundle.
    max_unexplained_fraction : float
        With the alternatives weighed: refuse when more than this share of the
        cropped points is unexplained however the claimed bundle compares
        (nothing explains the capture). 0.75: the worst right bundle measured
        leaves 55 % (the calibrated ``window`` model's horizontal cylinders,
        D415), which the sharp check's 15 % refused.
    max_unexplained_fraction_alone : float
        Without them (a point cloud, no depth image): refuse beyond this share.
        15 % is 1.4 times the worst right bundle simulated under the sharp
        check (10.7 %) and 1/1.46 of the least wrong bundle under
        ``none``/``stereo`` noise (21.9 %).
    min_control_pixels : int
        Fewer backplate pixels with depth than this and the check is skipped
        (and says so): the camera's error cannot be measured.
    max_rays : int
        Rays cast over the backplate at most (a regular grid; speed only).
    max_edge_spread_px : float, pixels
        Widest lateral blur (a Gaussian's sigma) the check models: the
        reference's depth is blurred by each spread from 0 to this, in steps
        of ``edge_spread_step_px``, and the spread that explains most points is
        the camera's measured edge spread (:mod:`depthfix.evaluator.matching`).
        0 turns the model off (the sharp reference only).
    edge_spread_step_px : float, pixels
        Step of that search.
    spread_cap_factor : float
        The search stops at this many times the filter width the backplate's
        noise correlation shows (:func:`~depthfix.evaluator.backplate.spatial_spread_px`),
        when the camera's median error exceeds a tenth of ``floor_mm``.
    weigh_alternatives : bool
        Score the capture against the other built-in patterns and a flat
        plate too, and refuse when one explains it about as well as the
        claimed bundle or better (:mod:`depthfix.evaluator.alternatives`).
    footprints_px : tuple of (int, int), pixels
        The footprints searched (:data:`DEFAULT_FOOTPRINTS_PX`).
    noise_floor_mm : float, mm
        Added in quadrature to the backplate's noise in the likelihood (a
        mesh's sag, depth quantisation, a noise-free capture).
    cost_cap_nats : float, nats
        The most one point can cost (4: a misfit beyond 2.8 standard deviations).
    min_margin_nats : float, nats per point
        Refuse when another built-in pattern scores more than this below the
        claimed bundle (explains the capture better); within it either way
        the capture cannot tell the two apart, which is said, not refused.
        0.05: under half of the closest separations measured, +0.119 for a
        right bundle and -0.125 for a wrong one (the Siemens star and the
        horizontal cylinders under the D435's ``window`` model; see
        :mod:`depthfix.evaluator.matching`).
    weigh_margin_mm : float, mm
        The points weighed: those over the pattern's box, grown by this in x
        and y, from this behind the front face to this above the highest
        reference (the same points whichever bundle is claimed).
    fill_cost_nats : float, nats
        What a point costs beyond its misfit where the reference has an
        opening and the camera reports a surface in front of the back face (a
        stereo matcher's fill of a gap, a hole-filling filter). 0.15: a solid
        pattern (the star's base plate) then explains a capture of it clearly
        better than the horizontal cylinders with their gaps do under the
        D435's ``window`` model (+0.12 and -0.13 nats, 0.06 without), while a
        D435 whose SGBM fills every gap of the vertical cylinders (backplate
        errors of 2.25 mm) is not refused for it (-0.01 against the star,
        -0.46 with a cost of 1).
    """

    control_quantile: float = 0.5
    control_factor: float = 5.0
    floor_mm: float = 0.5
    max_unexplained_fraction: float = 0.75
    max_unexplained_fraction_alone: float = 0.15
    min_control_pixels: int = 200
    max_rays: int = 4000
    max_edge_spread_px: float = 4.0
    edge_spread_step_px: float = 0.25
    spread_cap_factor: float = 1.5
    weigh_alternatives: bool = True
    footprints_px: tuple[tuple[int, int], ...] = DEFAULT_FOOTPRINTS_PX
    noise_floor_mm: float = 0.25
    cost_cap_nats: float = 4.0
    min_margin_nats: float = 0.05
    weigh_margin_mm: float = 3.0
    fill_cost_nats: float = 0.15

    def __post_init__(self) -> None:
        """Check the edge-spread search, the footprints and the likelihood's numbers at the boundary."""
        object.__setattr__(self, "max_edge_spread_px", check_number(
            "max_edge_spread_px", self.max_edge_spread_px, low=0.0, high=20.0))
        object.__setattr__(self, "edge_spread_step_px", check_number(
            "edge_spread_step_px", self.edge_spread_step_px, low=0.05, high=20.0))
        for name in ("max_unexplained_fraction", "max_unexplained_fraction_alone"):
            object.__setattr__(self, name, check_number(name, getattr(self, name), low=0.0, high=1.0))
        object.__setattr__(self, "noise_floor_mm", check_number("noise_floor_mm", self.noise_floor_mm,
                                                                low=1e-3, high=100.0))
        object.__setattr__(self, "cost_cap_nats", check_number("cost_cap_nats", self.cost_cap_nats,
                                                               low=0.1, high=100.0))
        object.__setattr__(self, "min_margin_nats", check_number("min_margin_nats", self.min_margin_nats,
                                                                 low=0.0, high=100.0))
        object.__setattr__(self, "fill_cost_nats", check_number("fill_cost_nats", self.fill_cost_nats,
                                                                low=0.0, high=100.0))
        object.__setattr__(self, "weigh_margin_mm", check_number("weigh_margin_mm", self.weigh_margin_mm,
                                                                 low=0.0, high=25.0))
        feet = tuple((check_int("footprints_px", rx, low=0, high=200), check_int("footprints_px", ry, low=0, high=200))
                     for rx, ry in self.footprints_px)
        if not feet:
            raise ParameterError("footprints_px", self.footprints_px, "must name at least one footprint",
                                 hint="e.g. ((0, 0),), the sharp reference only")
        object.__setattr__(self, "footprints_px", feet)


@dataclass(frozen=True)
class EvaluateOptions:
    """Parameters of an evaluation.

    Every value is checked on construction; a bad one raises
    :class:`~depthfix.errors.ParameterError` naming the parameter.

    Attributes
    ----------
    corners : str
        ``"default"`` (plane fit per marker, subpixel rays), ``"joint"`` (one
        plane through all the markers) or ``"paper"`` (the published +-3 px
        average at truncated corners).
    register : str
        ``"umeyama"`` (rigid fit to the 3D corners) or ``"pnp"`` (colour only).
    tolerance_mm : float or None, mm
        Inlier tolerance t for density, completeness and inlier fraction, > 0;
        default ``tolerances.density_tolerance_mm`` (2 mm, as published).
    crop_tolerance_mm : float or None, mm
        Growth of the pattern's box, 0 to :data:`MAX_CROP_TOLERANCE_MM`;
        default ``tolerances.crop_tolerance_mm`` (3 mm, as published).
    seed : int
        Seed of the plane fits' RANSAC samples, 0 or more.
    allow_mismatch : bool
        Evaluate even when the capture does not look like the bundle's pattern
        (:mod:`depthfix.evaluator.matching`); recorded in ``result.json``.
    tolerances : Tolerances
    match_limits : MatchLimits
        Thresholds of the pattern check (recorded in ``result.json``'s
        ``pattern_check``).
    as_built : tuple of str
        As-built TOML files (caliper or CMM values), each ``PATH`` or
        ``FIXTURE=PATH`` (:mod:`depthfix.evaluator.references.loading`); a single
        path is taken as a one-element tuple.
    reference : tuple of str
        Metrology scans of the printed part (``.stl`` or ``.ply``), each
        ``PATH`` or ``FIXTURE=PATH``: distances are measured to the scan.
    """

    corners: str = "default"
    register: str = "umeyama"
    tolerance_mm: float | None = None
    crop_tolerance_mm: float | None = None
    seed: int = 0
    allow_mismatch: bool = False
    tolerances: Tolerances = field(default=DEFAULT_TOLERANCES)
    match_limits: MatchLimits = field(default_factory=MatchLimits)
    as_built: tuple[str, ...] = ()
    reference: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        for name, allowed in (("corners", CORNER_METHODS), ("register", REGISTER_METHODS)):
            value = getattr(self, name)
            if value not in allowed:
                raise ParameterError(name, value, f"must be one of {', '.join(allowed)}")
        if self.tolerance_mm is not None:
            object.__setattr__(self, "tolerance_mm", check_number("tolerance_mm", self.tolerance_mm, low=0,
                                                                  low_open=True))
        if self.crop_tolerance_mm is not None:
            object.__setattr__(self, "crop_tolerance_mm", check_number(
                "crop_tolerance_mm", self.crop_tolerance_mm, low=0, high=MAX_CROP_TOLERANCE_MM,
                hint="the crop grows the pattern's box by this much; the published default is 3 mm"))
        object.__setattr__(self, "seed", check_int("seed", self.seed, low=0))
        if not isinstance(self.allow_mismatch, bool):
            raise ParameterError("allow_mismatch", self.allow_mismatch, "must be True or False")
        for name in ("as_built", "reference"):
            value = getattr(self, name)
            items = (value,) if isinstance(value, str | os.PathLike) else value
            if not isinstance(items, tuple | list) or not all(isinstance(v, str | os.PathLike) and str(v)
                                                              for v in items):
                raise ParameterError(name, value, "must be a path or a sequence of paths (PATH or FIXTURE=PATH)")
            object.__setattr__(self, name, tuple(os.fspath(v) for v in items))

    @property
    def t_mm(self) -> float:
        """The inlier tolerance in effect, mm."""
        return self.tolerance_mm if self.tolerance_mm is not None else self.tolerances.density_tolerance_mm

    @property
    def crop_mm(self) -> float:
        """The crop tolerance in effect, mm."""
        return (self.crop_tolerance_mm if self.crop_tolerance_mm is not None
                else self.tolerances.crop_tolerance_mm)

    def to_json(self) -> dict[str, Any]:
        """The parameters as recorded in ``result.json``."""
        return {"corners": self.corners, "register": self.register, "tolerance_mm": self.t_mm,
                "crop_tolerance_mm": self.crop_mm, "seed": self.seed, "allow_mismatch": self.allow_mismatch,
                "tolerances": asdict(self.tolerances), "as_built": list(self.as_built),
                "reference": list(self.reference)}
