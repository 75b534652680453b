"""The metric registry: every metric depthfix reports, defined once.

Each :class:`Metric` carries its name, unit, the direction that is better,
its group, its formula, the standard it follows and a one-line description,
and where its value lives in ``result.json``. ``result.json``, the CLI table,
``compare`` (directions and best marks), ``report``, CSV and the README's
metric table all read this registry; adding a metric is one entry in
:data:`METRICS`.

Directions: ``min`` (lower is better), ``max`` (higher is better),
``absmin`` (closer to zero is better) and ``none`` (no best: counts, areas).

>>> metric("rmse_mm").direction
'min'
>>> directions()["absolute.z_accuracy_pct"]
'absmin'
>>> value_of({"metrics": {"totals": {"rmse_mm": 0.5}}}, "rmse_mm")
0.5
>>> value_of({"metrics": {"features": [{"label": "s", "fit": {"size_error_mm": 0.2}}]}},
...          "fit.size_error_mm", feature="s")
0.2
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from depthfix.errors import DepthfixError

__all__ = ["DIRECTIONS", "GROUPS", "METRICS", "Metric", "arrow", "cli_columns", "csv_table", "describe", "directions",
           "markdown_table", "metric", "metrics", "report_columns", "value_of"]

DIRECTIONS = ("min", "max", "absmin", "none")
"""The directions a metric can have; ``absmin``: closest to zero is best."""

GROUPS = ("shape", "density", "count", "registration", "truth", "temporal", "per_frame", "systematic", "absolute",
          "dqt", "fit", "spacing", "resolved", "resolution")
"""The metric groups, in table order."""

_ARROWS = {"min": "↓", "max": "↑", "absmin": "→0", "none": ""}


@dataclass(frozen=True)
class Metric:
    """One metric.

    Attributes
    ----------
    name : str
        Unique name, used by ``--metrics`` and in CSV. New groups are
        prefixed with the group (``temporal.noise_median_mm``), whose last
        part is the key in ``result.json``.
    unit : str
        ``mm``, ``px``, ``deg``, ``%``, ``1/mm²``, ``mm²``, ``fraction`` or
        ``count``.
    direction : {"min", "max", "absmin", "none"}
    group : str
        One of :data:`GROUPS`.
    formula : str
        The formula, in the notation of ``docs/metrics.md``.
    description : str
        One line.
    standard : str
        The definition followed: ``paper`` (Pratusevich et al.), ``DQT``
        (RealSense Depth Quality Tool), ``VDI/VDE 2634-2`` or ``depthfix``.
    capture_path : tuple of str or None
        Keys of the capture-level value in ``result.json``.
    feature_path : tuple of str or None
        Keys of the per-feature value inside a ``metrics.features[i]`` entry.
    pair_path : tuple of str or None
        Keys inside a ``metrics.spacing[i]`` entry (sphere pairs).
    cli_column : str or None
        The header of the metric's column in ``depthfix evaluate``'s per-feature
        table (:func:`cli_columns`); None: not a column.
    cli_format : str
        The column's format spec (its width first: ``7.3f``, ``7d``).
    report_column : bool
        A row of the report's table of totals (:func:`report_columns`).
    """

    name: str
    unit: str
    direction: str
    group: str
    formula: str
    description: str
    standard: str = "depthfix"
    capture_path: tuple[str, ...] | None = None
    feature_path: tuple[str, ...] | None = None
    pair_path: tuple[str, ...] | None = None
    cli_column: str | None = None
    cli_format: str = "7.3f"
    report_column: bool = False

    def __post_init__(self) -> None:
        if self.direction not in DIRECTIONS:
            raise ValueError(f"metric {self.name}: direction {self.direction!r} is not one of {DIRECTIONS}")
        if self.group not in GROUPS:
            raise ValueError(f"metric {self.name}: group {self.group!r} is not one of {GROUPS}")
        if self.capture_path is None and self.feature_path is None and self.pair_path is None:
            raise ValueError(f"metric {self.name} has no place in result.json")

    @property
    def levels(self) -> tuple[str, ...]:
        """Where the metric exists: ``capture``, ``feature`` and/or ``pair``."""
        return tuple(lvl for lvl, p in (("capture", self.capture_path), ("feature", self.feature_path),
                                        ("pair", self.pair_path)) if p is not None)

    def to_json(self) -> dict[str, Any]:
        """The metric's definition as written into ``result.json``."""
        return {"name": self.name, "unit": self.unit, "direction": self.direction, "group": self.group,
                "formula": self.formula, "description": self.description, "standard": self.standard,
                "levels": list(self.levels)}


def _totals(name: str, unit: str, direction: str, group: str, formula: str, description: str,
            standard: str = "depthfix", **columns: Any) -> Metric:
    """A metric of ``metrics.totals`` that every feature also has (``columns``: the table flags of :class:`Metric`)."""
    return Metric(name, unit, direction, group, formula, description, standard,
                  capture_path=("metrics", "totals", name), feature_path=(name,), **columns)


def _section(section: str, key: str, unit: str, direction: str, group: str, formula: str, description: str,
             standard: str = "depthfix", feature: bool = False) -> Metric:
    """A capture-level metric of ``metrics.<section>`` (and ``features[i].<section>`` when ``feature``)."""
    return Metric(f"{section}.{key}", unit, direction, group, formula, description, standard,
                  capture_path=("metrics", section, key), feature_path=(section, key) if feature else None)


def _fit(key: str, unit: str, direction: str, formula: str, description: str,
         standard: str = "VDI/VDE 2634-2") -> Metric:
    return Metric(f"fit.{key}", unit, direction, "fit", formula, description, standard, feature_path=("fit", key))


_DQT = "dqt"
_REGION = "backplate"

METRICS: tuple[Metric, ...] = (
    # the paper and the shape statistics (metrics.totals and every features[i])
    _totals("rmse_mm", "mm", "min", "shape", "√(mean eᵢ²)",
            "root-mean-square signed distance of the cropped points to the reference (paper Eq. 1)", "paper",
            cli_column="rmse", report_column=True),
    _totals("density_px_per_mm2", "1/mm²", "max", "density", "#{|eᵢ| < t} / A_facing",
            "points within the tolerance t per mm² of camera-facing pattern area (paper Eq. 2, 3)", "paper",
            cli_column="density", cli_format="8.3f", report_column=True),
    _totals("bias_mm", "mm", "absmin", "shape", "mean eᵢ",
            "mean signed distance; + in front of the surface (toward the camera)",
            cli_column="bias", report_column=True),
    _totals("std_mm", "mm", "min", "shape", "√(mean (eᵢ − ē)²)", "standard deviation of the signed distances",
            cli_column="std", report_column=True),
    _totals("p50_abs_mm", "mm", "min", "shape", "median |eᵢ|", "median absolute distance",
            report_column=True),
    _totals("p95_abs_mm", "mm", "min", "shape", "95th percentile of |eᵢ|", "95th percentile absolute distance",
            cli_column="p95", report_column=True),
    _totals("max_abs_mm", "mm", "min", "shape", "max |eᵢ|", "largest absolute distance",
            report_column=True),
    _totals("inlier_fraction", "fraction", "max", "density", "#{|eᵢ| < t} / n", "share of points within t",
            report_column=True),
    _totals("completeness", "fraction", "max", "density", "#{|eᵢ| < t, on the pattern} / N_expected",
            "points within t over the pixels that should see the pattern (ray cast, occlusion-aware)",
            cli_column="compl", cli_format="6.3f", report_column=True),
    _totals("points", "count", "none", "count", "n", "cropped points",
            cli_column="points", cli_format="7d", report_column=True),
    _totals("within_tolerance", "count", "none", "count", "#{|eᵢ| < t}", "points within t"),
    _totals("expected_pixels", "count", "none", "count", "N_expected",
            "pixels whose ray from the registered camera hits the pattern"),
    _totals("facing_area_mm2", "mm²", "none", "count", "A_facing",
            "pattern area whose normal faces the camera (paper Eq. 3)", "paper"),
    Metric("points_in_roi", "count", "none", "count", "n", "cropped points (the paper's name)", "paper",
           capture_path=("metrics", "totals", "points_in_roi")),
    # capture-level diagnostics
    Metric("registration_rms_mm", "mm", "min", "registration", "√(mean ‖R cⱼ + t − ĉⱼ‖²)",
           "RMS distance between the bundle's marker corners, posed, and the measured 3D corners",
           capture_path=("registration", "rms_mm")),
    Metric("pose_error_mm", "mm", "min", "truth", "‖t − t_true‖ at the fixture origin",
           "registered pose against truth.json (synthetic captures)", capture_path=("truth", "pose_error_mm")),
    Metric("pose_error_deg", "deg", "min", "truth", "angle of R R_trueᵀ",
           "registered rotation against truth.json (synthetic captures)", capture_path=("truth", "pose_error_deg")),
    # sequences (metrics.temporal)
    _section("temporal", "frames", "count", "none", "temporal", "N", "frames of the sequence"),
    _section("temporal", "noise_median_mm", "mm", "min", "temporal",
             "median over pixels p of s_p, s_p = √(Σₖ (z_pk − z̄_p)² / (n_p − 1))",
             "median over the pattern's pixels of each pixel's temporal standard deviation (ddof = 1)"),
    _section("temporal", "noise_relative_pct", "%", "min", "temporal",
             "100 · median over p of σ_p / median_k z_pk, σ_p with ddof = 0",
             "the DQT's temporal noise: median of per-pixel σ over per-pixel median depth", "DQT"),
    _section("temporal", "valid_fraction", "fraction", "max", "temporal", "Σ_p n_p / (P · N)",
             "share of (pixel, frame) samples of the pattern with depth"),
    # a sequence's frames one by one (metrics.per_frame: median, p5 and p95 over the frames)
    Metric("per_frame.rmse_mm", "mm", "min", "per_frame", "median over frames k of rmse_mm(k)",
           "what one frame shows: the median over the frames of each frame's RMSE (a sequence's headline rmse_mm "
           "is this value)", capture_path=("metrics", "per_frame", "totals", "rmse_mm", "median")),
    Metric("per_frame.density_px_per_mm2", "1/mm²", "max", "per_frame", "median over frames k of density(k)",
           "the median over the frames of each frame's density", "paper",
           capture_path=("metrics", "per_frame", "totals", "density_px_per_mm2", "median")),
    Metric("per_frame.dqt.plane_fit_rms_mm", "mm", "min", "per_frame",
           "median over frames k of plane_fit_rms_mm(k), backplate",
           "the DQT's plane-fit RMS as its live view shows it: the median over the frames of each frame's", "DQT",
           capture_path=("metrics", "per_frame", "dqt", _REGION, "plane_fit_rms_mm", "median")),
    # a sequence's temporal-median frame (metrics.systematic): the error averaging frames does not remove
    *(Metric(f"systematic.{key}", unit, direction, "systematic", f"{key} of the temporal-median frame",
             f"{what} of the temporal-median frame, temporal noise averaged away: the systematic part, which "
             "changes as frames are added and is not what one frame shows", standard,
             capture_path=("metrics", "systematic", "totals", key))
      for key, unit, direction, what, standard in (
          ("rmse_mm", "mm", "min", "RMSE", "depthfix"), ("bias_mm", "mm", "absmin", "mean signed distance", "depthfix"),
          ("density_px_per_mm2", "1/mm²", "max", "density", "depthfix"))),
    # absolute accuracy under a colour-only pose (metrics.absolute)
    _section("absolute", "bias_mm", "mm", "absmin", "absolute", "median (r_meas − r_true) along each pixel's ray",
             "signed range error of the pattern and sticker points under the colour-only (PnP) pose; + too far"),
    _section("absolute", "z_accuracy_pct", "%", "absmin", "absolute", "100 · median (z_meas − z_true) / z_true",
             "the DQT's Z accuracy on every pattern and sticker pixel; + means measured beyond the truth", "DQT"),
    _section("absolute", "depth_scale_error_pct", "%", "absmin", "absolute",
             "100 · (a − 1), r_meas ≈ a · r_true + b (least squares, outliers removed)",
             "slope of measured against true range, minus one"),
    _section("absolute", "offset_mm", "mm", "absmin", "absolute", "b of r_meas ≈ a · r_true + b",
             "intercept of the range fit (a constant range offset)"),
    _section("absolute", "bias_se_mm", "mm", "none", "absolute",
             "√(fit² + pose²): 1.2533 · 1.4826 MAD / √n and the PnP covariance carried through",
             "standard error of bias_mm, the colour pose's own uncertainty included"),
    _section("absolute", "z_accuracy_se_pct", "%", "none", "absolute",
             "√(fit² + pose²), as bias_se_mm on 100 (z_meas − z_true) / z_true",
             "standard error of z_accuracy_pct, the colour pose's own uncertainty included"),
    _section("absolute", "depth_scale_error_se_pct", "%", "none", "absolute",
             "√(fit² + pose²): 100 · s / √Sxx (n − 2 dof) and the PnP covariance carried through",
             "standard error of depth_scale_error_pct (the figure is withheld above 0.25 %)"),
    _section("absolute", "offset_se_mm", "mm", "none", "absolute",
             "√(fit² + pose²): s · √(1/n + mean(r_true)² / Sxx) and the PnP covariance carried through",
             "standard error of offset_mm (withheld with the scale)"),
    _section("absolute", "range_mm", "mm", "none", "absolute", "median r_true of the kept points",
             "the capture's true range under the colour-only pose (the campaign's depth-scale fit reads it)"),
    # the DQT's plane metrics (metrics.dqt.backplate; plate features in features[i].dqt)
    *(Metric(f"{_DQT}.{key}", unit, direction, "dqt", formula, description, "DQT",
             capture_path=("metrics", _DQT, _REGION, key), feature_path=(_DQT, key))
      for key, unit, direction, formula, description in (
          ("fill_rate_pct", "%", "max", "100 · valid pixels / ROI pixels",
           "pixels with depth in the flat region (backplate front face without the stickers; plate features)"),
          ("plane_fit_rms_mm", "mm", "min", "√(mean dᵢ²) after the 0.5 % trim at each end in z",
           "RMS distance to the plane fitted to the region's points"),
          ("plane_fit_rms_pct", "%", "min", "100 · plane_fit_rms_mm / D, D the plane's distance from the camera",
           "the plane-fit RMS as a percentage of distance"),
          ("z_accuracy_pct", "%", "absmin", "100 · median(z_fit(centre ray) − GT + dᵢ) / GT",
           "offset of the fitted plane from the fixture's true plane; + beyond the truth"),
          ("subpixel_rms_px", "px", "min", "√(mean (B f/‖pᵢ‖ − B f/‖pᵢ − dᵢ n‖)²)",
           "the disparity-domain RMS of the plane residuals (needs the stereo baseline)"))),
    # VDI/VDE 2634-2 style fits (metrics.features[i].fit)
    _fit("size_error_mm", "mm", "absmin", "2 r_fit − D_ref",
         "probing error, size (PS): fitted diameter minus the reference diameter (sphere, cylinder)"),
    _fit("form_error_mm", "mm", "min", "max ρᵢ − min ρᵢ, up to 0.3 % of the worst points excluded",
         "probing error, form (PF): range of the radial residuals to the fitted sphere or cylinder"),
    _fit("center_error_mm", "mm", "min", "‖c_fit − c_ref‖; cylinder: distance of c_ref from the fitted axis",
         "how far the fitted sphere centre (cylinder axis) lies from the reference", "depthfix"),
    _fit("axis_angle_error_deg", "deg", "min", "∠(a_fit, a_ref)", "angle between fitted and reference cylinder axes",
         "depthfix"),
    _fit("angle_error_deg", "deg", "absmin", "θ_fit − θ_ref about the plate's turn axis",
         "plate angle measured minus reference"),
    _fit("flatness_mm", "mm", "min", "max dᵢ − min dᵢ to the least-squares plane, up to 0.3 % excluded",
         "flatness measurement error (F) of a plate's face"),
    _fit("plane_fit_rms_mm", "mm", "min", "√(mean dᵢ²) to the least-squares plane", "RMS of the plate's plane fit",
         "depthfix"),
    _fit("excluded_points", "count", "none", "⌊0.003 n⌋", "points left out of form and flatness (the worst 0.3 %)"),
    # sphere spacing (metrics.spacing[i])
    Metric("spacing.error_mm", "mm", "absmin", "spacing", "‖c_a − c_b‖ − L_ref",
           "sphere-spacing error (SD) of one pair of spheres", "VDI/VDE 2634-2",
           pair_path=("error_mm",)),
    Metric("spacing.max_abs_error_mm", "mm", "min", "spacing", "max over pairs |SD|",
           "largest sphere-spacing error of the capture", "VDI/VDE 2634-2",
           capture_path=("metrics", "spacing_max_abs_error_mm")),
    # the smallest feature resolved (metrics.resolved)
    Metric("resolved.sphere_diameter_mm", "mm", "min", "resolved", "min D such that the fit converged and |PS| ≤ k·D",
           "smallest sphere whose fit converged with its size error under the bound",
           capture_path=("metrics", "resolved", "sphere", "diameter_mm")),
    Metric("resolved.cylinder_diameter_mm", "mm", "min", "resolved",
           "min D such that the fit converged and |PS| ≤ k·D",
           "smallest cylinder (a cable) whose fit converged with its size error under the bound",
           capture_path=("metrics", "resolved", "cylinder", "diameter_mm")),
    # lateral resolution on a Siemens star (metrics.resolution)
    Metric("resolution.lateral_mtf50_period_mm", "mm", "min", "resolution",
           "p where M(p) = A(p) / (2h/π) first falls to 0.5 from the outside in",
           "the star's period whose depth modulation the camera halves (the depth MTF50)",
           capture_path=("metrics", "resolution", "lateral_mtf50_period_mm")),
    Metric("resolution.lateral_resolution_mm", "mm", "min", "resolution", "p₅₀ / 2",
           "width of the narrowest sector of the star the camera resolves",
           capture_path=("metrics", "resolution", "lateral_resolution_mm")),
)
"""Every metric, in table order."""

_BY_NAME: dict[str, Metric] = {}
for _m in METRICS:
    if _m.name in _BY_NAME:
        raise ValueError(f"metric {_m.name} is defined twice")
    _BY_NAME[_m.name] = _m


def metric(name: str) -> Metric:
    """The metric called ``name``.

    Raises
    ------
    DepthfixError
        For an unknown name, listing the known ones.
    """
    try:
        return _BY_NAME[name]
    except KeyError:
        raise DepthfixError(f"unknown metric {name!r}", hint="known metrics: " + ", ".join(_BY_NAME)) from None


def metrics(names: Iterable[str] | None = None, *, group: str | None = None,
            level: str | None = None) -> tuple[Metric, ...]:
    """Metrics by name (in the order given), or all of a group and/or level, in table order.

    Parameters
    ----------
    names : iterable of str, optional
    group : str, optional
        One of :data:`GROUPS`.
    level : {"capture", "feature", "pair"}, optional
    """
    chosen = tuple(metric(n) for n in names) if names is not None else METRICS
    if group is not None:
        if group not in GROUPS:
            raise DepthfixError(f"unknown metric group {group!r}", hint="groups: " + ", ".join(GROUPS))
        chosen = tuple(m for m in chosen if m.group == group)
    if level is not None:
        chosen = tuple(m for m in chosen if level in m.levels)
    return chosen


def cli_columns() -> tuple[Metric, ...]:
    """The columns of ``depthfix evaluate``'s per-feature table (``Metric.cli_column``), in table order."""
    return tuple(m for m in METRICS if m.cli_column is not None)


def report_columns() -> tuple[Metric, ...]:
    """The rows of the report's table of totals (``Metric.report_column``), in table order."""
    return tuple(m for m in METRICS if m.report_column)


def directions() -> dict[str, str]:
    """``{name: direction}`` of every metric (what ``compare`` marks the best by)."""
    return {m.name: m.direction for m in METRICS}


def arrow(direction: str) -> str:
    """The arrow shown beside a direction: ``↓``, ``↑``, ``→0`` or nothing."""
    return _ARROWS[direction]


def describe(names: Iterable[str] | None = None) -> dict[str, dict[str, Any]]:
    """``{name: definition}`` for ``result.json`` (all metrics by default)."""
    return {m.name: m.to_json() for m in metrics(names)}


def _dig(obj: Any, path: tuple[str, ...]) -> Any:
    for key in path:
        if not isinstance(obj, Mapping) or key not in obj:
            return None
        obj = obj[key]
    return obj


def _number(v: Any) -> float | None:
    if v is None or isinstance(v, bool):
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def value_of(data: Mapping[str, Any], name: str, *, feature: str | None = None,
             pair: tuple[str, str] | None = None) -> float | None:
    """A metric's value in a ``result.json`` object.

    Parameters
    ----------
    data : mapping
        The ``result.json`` content.
    name : str
        The metric.
    feature : str, optional
        A feature label: the feature's value (``metrics.features[i]``).
    pair : (str, str), optional
        Two sphere labels: that pair's ``metrics.spacing`` value.

    Returns
    -------
    float or None
        ``None`` when the result lacks it (or it is null, non-numeric or
        non-finite).
    """
    m = metric(name)
    if pair is not None:
        if m.pair_path is None:
            return None
        for entry in _dig(data, ("metrics", "spacing")) or []:
            if isinstance(entry, Mapping) and sorted(entry.get("features", [])) == sorted(pair):
                return _number(_dig(entry, m.pair_path))
        return None
    if feature is not None:
        if m.feature_path is None:
            return None
        for entry in _dig(data, ("metrics", "features")) or []:
            if isinstance(entry, Mapping) and entry.get("label") == feature:
                return _number(_dig(entry, m.feature_path))
        return None
    return None if m.capture_path is None else _number(_dig(data, m.capture_path))


def _md_cell(text: str) -> str:
    return text.replace("|", "\\|")


def markdown_table(chosen: Iterable[Metric] | None = None) -> str:
    """The README's metric table, one row per metric.

    Columns: metric, unit, better (``↓`` lower, ``↑`` higher, ``→0``
    closest to zero), group, standard, formula, description.
    """
    rows = ["| metric | unit | better | group | standard | formula | description |",
            "|---|---|---|---|---|---|---|"]
    for m in (METRICS if chosen is None else tuple(chosen)):
        rows.append("| " + " | ".join(_md_cell(s) for s in (
            f"`{m.name}`", m.unit, arrow(m.direction), m.group, m.standard, m.formula, m.description)) + " |")
    return "\n".join(rows) + "\n"


def csv_table(chosen: Iterable[Metric] | None = None) -> str:
    """The registry as CSV: name, unit, direction, group, standard, levels, formula, description."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["name", "unit", "direction", "group", "standard", "levels", "formula", "description"])
    for m in (METRICS if chosen is None else tuple(chosen)):
        w.writerow([m.name, m.unit, m.direction, m.group, m.standard, " ".join(m.levels), m.formula, m.description])
    return buf.getvalue()
