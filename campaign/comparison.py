"""Comparison tables: fixtures x metrics x groups, the median over samples, the best marked.

The paper's Table I is one of these: rows are a fixture and a metric, columns
the values of one group field (``--by camera``), each cell the median of the
metric over the cell's samples. Per row the best cell is marked; which is best
depends on the metric's direction in the metric registry
(:mod:`depthfix.evaluator.catalog`, the one definition of every metric and of
where its value lives in ``result.json``): lowest ``rmse_mm``, highest
``density_px_per_mm2``, smallest ``|bias_mm|``; neutral metrics (counts,
areas) mark nothing.

Rules, all visible in the tables:

- The median is taken over the samples whose evaluation succeeded and whose
  metric is not null (an even count takes the mean of the middle two).
- A row's expected samples are every sample name seen in that row under any
  column (succeeded or failed). A cell with fewer shows ``(k/n)``, and
  ``f failed`` when some of its samples failed; a cell with no value shows
  ``failed`` or ``-``.
- Cells whose medians agree to the displayed precision (``digits``
  significant digits) tie and are all marked. Nothing is marked in a row with
  fewer than two values.
- Group fields other than ``--by``, ``fixture`` and ``sample`` (e.g. a
  distance level in ``campaign.toml``) become part of the row key.

``--features`` adds per-feature rows: the same metrics of each feature of each
fixture (cylinder radius, sphere diameter, plate angle), for metrics that
exist per feature (``fit.size_error_mm``...), and per-pair rows for metrics
of sphere pairs (``spacing.error_mm``). Capture-level metrics (registration,
truth, ``temporal.*``, ``absolute.*``...) have fixture rows only.

``--by device`` and ``--by preset`` group by the camera each result names
(``result.json``'s ``device``: name and serial) and by its depth preset
(``settings.preset``), when the results folder has no group field of that
name; a result that names none falls in the column ``unknown``. The CSV has a
``device`` and a ``preset`` column: the distinct values of the cell's samples.

Results of schema ``depthfix.result/1``, ``/2`` and ``/3`` are read alike; a
metric a result lacks (a ``/1`` result has no ``fit.*``) is a missing value,
never 0. A ``/1`` or ``/2`` sequence result, whose headline was the
temporal-median frame's, is read with its per-frame medians as the headline
(:func:`~depthfix.evaluator.headline.upgrade_headline`), as ``/3`` writes it.

Each column whose captures lie at three or more distances also gets its depth
scale, measured against true range over them (:mod:`depthfix.campaign.depthscale`).
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from depthfix.campaign.depthscale import DepthScaleFit, depth_scale_fits
from depthfix.campaign.results import Record
from depthfix.errors import DepthfixError
from depthfix.evaluator import catalog

__all__ = [
    "DEFAULT_METRICS",
    "RESULT_FIELDS",
    "UNKNOWN",
    "Cell",
    "CompareOptions",
    "Comparison",
    "Row",
    "compare",
    "feature_size",
    "format_value",
    "parse_metrics",
]

DEFAULT_METRICS = ("rmse_mm", "density_px_per_mm2")

RESULT_FIELDS = ("device", "preset")
"""``--by`` fields read from each result (:attr:`Record.device`, :attr:`Record.preset`) rather than its folder."""
UNKNOWN = "unknown"
"""The column of a result that names no device (or preset)."""


def parse_metrics(spec: str | Sequence[str] | None) -> tuple[str, ...]:
    """Metric names from ``"a,b"`` or a sequence, checked against the registry.

    A group name of the registry (``absolute``, ``fit``...) stands for all of
    its metrics.

    >>> parse_metrics("rmse_mm,absolute")[:3]
    ('rmse_mm', 'absolute.bias_mm', 'absolute.z_accuracy_pct')

    Raises
    ------
    DepthfixError
        For an unknown or empty metric list.
    """
    if spec is None:
        return DEFAULT_METRICS
    names = [s.strip() for s in (spec.split(",") if isinstance(spec, str) else spec) if s.strip()]
    if not names:
        raise DepthfixError("--metrics is empty", hint="e.g. --metrics rmse_mm,density_px_per_mm2")
    known = catalog.directions()
    out: list[str] = []
    unknown = []
    for n in names:
        if n in known:
            out.append(n)
        elif n in catalog.GROUPS:
            out += [m.name for m in catalog.metrics(group=n)]
        else:
            unknown.append(n)
    if unknown:
        raise DepthfixError(f"unknown metric{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))}",
                            hint="known metrics: " + ", ".join(known) + "; or a group: " + ", ".join(catalog.GROUPS))
    return tuple(dict.fromkeys(out))


@dataclass(frozen=True)
class CompareOptions:
    """What to compare.

    Attributes
    ----------
    by : str or None
        Group field whose values form the columns; default ``camera`` if
        present, else the first group field other than fixture and sample.
    metrics : tuple of str
        Metric names of the registry (:mod:`depthfix.evaluator.catalog`).
    features : bool
        Add per-feature rows.
    digits : int
        Significant digits shown, and the precision at which medians tie.
    """

    by: str | None = None
    metrics: tuple[str, ...] = DEFAULT_METRICS
    features: bool = False
    digits: int = 4

    def __post_init__(self) -> None:
        parse_metrics(self.metrics)
        if not (isinstance(self.digits, int) and 1 <= self.digits <= 15):
            raise DepthfixError(f"--digits {self.digits!r} must be 1 to 15")


@dataclass(frozen=True)
class Cell:
    """One column of one row.

    Attributes
    ----------
    median : float or None
        Median over ``values``; ``None`` when there is none.
    values : tuple of float
        The metric of each succeeded sample with a value, in sample order.
    samples : tuple of str
        Those samples' names.
    failed : tuple of str
        Samples whose evaluation failed.
    missing : tuple of str
        Expected samples (seen elsewhere in the row) absent from this column.
    expected : int
        Samples expected in the row.
    best : bool
        The median is the row's best (ties included).
    devices, presets : tuple of str
        The distinct devices and presets of ``samples`` (``""``: not named).
    sample_devices, sample_presets : tuple of str
        The device and preset of each of ``samples``, in its order.
    """

    median: float | None
    values: tuple[float, ...] = ()
    samples: tuple[str, ...] = ()
    failed: tuple[str, ...] = ()
    missing: tuple[str, ...] = ()
    expected: int = 0
    best: bool = False
    devices: tuple[str, ...] = ()
    presets: tuple[str, ...] = ()
    sample_devices: tuple[str, ...] = ()
    sample_presets: tuple[str, ...] = ()


@dataclass(frozen=True)
class Row:
    """A fixture and a metric (and, for feature rows, a feature).

    Attributes
    ----------
    fixture : str
    metric : str
    direction : str
        ``min``, ``max``, ``absmin`` or ``none``.
    extra : tuple of (str, str)
        Other group fields that are part of the row key.
    feature : str or None
        Feature label for per-feature rows.
    size_name : str or None
        ``radius_mm``, ``diameter_mm`` or ``angle_deg``.
    size_value : float or None
    cells : mapping
        ``{column value: Cell}`` for every column.
    """

    fixture: str
    metric: str
    direction: str
    extra: tuple[tuple[str, str], ...] = ()
    feature: str | None = None
    size_name: str | None = None
    size_value: float | None = None
    cells: Mapping[str, Cell] = field(default_factory=dict)

    @property
    def label(self) -> str:
        """The row's fixture, extra fields and feature as one string."""
        parts = [self.fixture] + [f"{k}={v}" for k, v in self.extra]
        return " ".join(parts)

    @property
    def feature_text(self) -> str:
        """The feature and its size, e.g. ``cyl-r3 (r = 3 mm)``."""
        if self.feature is None:
            return ""
        return f"{self.feature} ({_size_text(self.size_name, self.size_value)})" if self.size_name else self.feature


@dataclass(frozen=True)
class Comparison:
    """The comparison of a result set.

    Attributes
    ----------
    by : str
        The column field.
    columns : tuple of str
    metrics : tuple of str
    rows : tuple of Row
        Fixture rows.
    feature_rows : tuple of Row
        Per-feature rows (empty unless requested).
    digits : int
    failures : tuple of (str, str)
        ``(capture folder, error message)`` of every failed capture.
    depth_scale : tuple of DepthScaleFit
        Each column's measured against true range over its captures' distances
        (:mod:`depthfix.campaign.depthscale`).
    """

    by: str
    columns: tuple[str, ...]
    metrics: tuple[str, ...]
    rows: tuple[Row, ...]
    feature_rows: tuple[Row, ...] = ()
    digits: int = 4
    failures: tuple[tuple[str, str], ...] = ()
    depth_scale: tuple[DepthScaleFit, ...] = ()

    def row(self, fixture: str, metric: str, feature: str | None = None) -> Row:
        """The row of ``fixture`` and ``metric`` (and ``feature``)."""
        for r in self.feature_rows if feature is not None else self.rows:
            if r.fixture == fixture and r.metric == metric and r.feature == feature:
                return r
        raise KeyError((fixture, metric, feature))


def _natural_key(text: str) -> tuple[Any, ...]:
    return tuple(int(p) if p.isdigit() else p.lower() for p in re.split(r"(\d+)", text))


def feature_size(feature: Mapping[str, Any]) -> tuple[str | None, float | None]:
    """The size a feature is plotted against: ``(name, value)``.

    Cylinders give ``radius_mm``, spheres ``diameter_mm``, plates
    ``angle_deg``; other kinds ``(None, None)``.
    """
    kind, params = feature.get("kind"), feature.get("params") or {}
    try:
        if kind == "cylinder" and "radius_mm" in params:
            return "radius_mm", float(params["radius_mm"])
        if kind == "sphere" and "radius_mm" in params:
            return "diameter_mm", 2.0 * float(params["radius_mm"])
        if kind == "plate" and "angle_deg" in params:
            return "angle_deg", float(params["angle_deg"])
    except (TypeError, ValueError):
        pass
    return None, None


def _size_text(name: str | None, value: float | None) -> str:
    if name is None or value is None:
        return ""
    if name == "radius_mm":
        return f"r = {value:g} mm"
    if name == "diameter_mm":
        return f"d = {value:g} mm"
    return f"{value:+g}°"


def format_value(value: float | None, digits: int = 4) -> str:
    """A median as shown in the tables (``digits`` significant digits)."""
    if value is None:
        return "-"
    return f"{value:.{digits}g}"


def _rounded(value: float, digits: int) -> float:
    return float(f"{value:.{digits}g}")


_Where = tuple[str, Any] | None
"""Which value of a record a row reads: ``None`` (the capture's), ``("feature", label)`` or ``("pair", (a, b))``."""


def _metric_value(record: Record, metric: str, where: _Where) -> float | None:
    if where is None:
        return catalog.value_of(record.data, metric)
    if where[0] == "feature":
        return catalog.value_of(record.data, metric, feature=where[1])
    return catalog.value_of(record.data, metric, pair=where[1])


def _mark_best(cells: dict[str, Cell], direction: str, digits: int) -> dict[str, Cell]:
    scored = {c: cell.median for c, cell in cells.items() if cell.median is not None}
    if direction == "none" or len(scored) < 2:
        return cells
    key = {c: _rounded(abs(v) if direction == "absmin" else v, digits) for c, v in scored.items()}
    best = min(key.values()) if direction in ("min", "absmin") else max(key.values())
    return {c: (replace(cell, best=True) if key.get(c) == best else cell) for c, cell in cells.items()}


def _build_row(fixture: str, metric: str, extra: tuple[tuple[str, str], ...], columns: Sequence[str],
               members: Mapping[str, list[tuple[Record, _Where]]], digits: int,
               feature: str | None = None, size: tuple[str | None, float | None] = (None, None)) -> Row:
    expected = sorted({rec.sample for pairs in members.values() for rec, _ in pairs}, key=_natural_key)
    direction = catalog.metric(metric).direction
    cells: dict[str, Cell] = {}
    for col in columns:
        pairs = sorted(members.get(col, []), key=lambda p: _natural_key(p[0].sample))
        seen = {rec.sample for rec, _ in pairs}
        values, samples, used = [], [], []
        for rec, where in pairs:
            if not rec.ok:
                continue
            v = _metric_value(rec, metric, where)
            if v is not None:
                values.append(v)
                samples.append(rec.sample)
                used.append(rec)
        cells[col] = Cell(median=float(np.median(values)) if values else None, values=tuple(values),
                          samples=tuple(samples), failed=tuple(r.sample for r, _ in pairs if not r.ok),
                          missing=tuple(s for s in expected if s not in seen), expected=len(expected),
                          devices=tuple(dict.fromkeys(r.device for r in used)),
                          presets=tuple(dict.fromkeys(r.preset for r in used)),
                          sample_devices=tuple(r.device for r in used), sample_presets=tuple(r.preset for r in used))
    return Row(fixture=fixture, metric=metric, direction=direction, extra=extra, feature=feature,
               size_name=size[0], size_value=size[1], cells=_mark_best(cells, direction, digits))


def _feature_rows(fixture: str, extra: tuple[tuple[str, str], ...], group: Sequence[Record], by: str,
                  columns: Sequence[str], opt: CompareOptions) -> list[Row]:
    """The per-feature rows (metrics with a feature level) and per-pair rows (sphere spacings) of one fixture."""
    out: list[Row] = []
    catalogue: dict[str, Mapping[str, Any]] = {}
    for r in group:
        for f in r.features:
            catalogue.setdefault(str(f.get("label")), f)
    ordered = sorted(catalogue, key=lambda lab: (feature_size(catalogue[lab])[0] or "~",
                                                 feature_size(catalogue[lab])[1] or 0.0, _natural_key(lab)))
    feature_metrics = [m for m in opt.metrics if catalog.metric(m).feature_path is not None]
    for label in ordered:
        members: dict[str, list[tuple[Record, _Where]]] = {}
        for r in group:
            if r.ok and not any(str(f.get("label")) == label for f in r.features):
                continue
            members.setdefault(r.groups.get(by, ""), []).append((r, ("feature", label)))
        for metric in feature_metrics:
            out.append(_build_row(fixture, metric, extra, columns, members, opt.digits, feature=label,
                                  size=feature_size(catalogue[label])))
    pair_metrics = [m for m in opt.metrics if catalog.metric(m).pair_path is not None]
    if pair_metrics:
        pairs: dict[tuple[str, str], None] = {}
        for r in group:
            for e in (r.data.get("metrics", {}).get("spacing") or []) if r.ok else []:
                if isinstance(e, Mapping) and len(e.get("features", ())) == 2:
                    pairs.setdefault(tuple(str(x) for x in e["features"]), None)  # type: ignore[arg-type]
        for pair in pairs:
            members = {}
            for r in group:
                members.setdefault(r.groups.get(by, ""), []).append((r, ("pair", pair)))
            for metric in pair_metrics:
                out.append(_build_row(fixture, metric, extra, columns, members, opt.digits,
                                      feature=f"{pair[0]} to {pair[1]}"))
    return out


def compare(records: Iterable[Record], options: CompareOptions | None = None) -> Comparison:
    """Build the comparison of a result set.

    Parameters
    ----------
    records : iterable of Record
        From :func:`depthfix.campaign.results.load_records`.
    options : CompareOptions, optional

    Returns
    -------
    Comparison

    Raises
    ------
    DepthfixError
        If there are no records, or ``by`` is not a group field of them.
    """
    opt = options or CompareOptions()
    recs = list(records)
    if not recs:
        raise DepthfixError("there are no results to compare", hint="run depthfix evaluate-batch first")
    fields = list(dict.fromkeys(k for r in recs for k in r.groups if k not in ("fixture", "sample")))
    if opt.by in RESULT_FIELDS and opt.by not in fields:  # the camera each result names
        recs = [Record(folder=r.folder, groups={**r.groups, opt.by: getattr(r, opt.by) or UNKNOWN}, status=r.status,
                       data=r.data) for r in recs]
        fields.append(opt.by)
    by = opt.by or ("camera" if "camera" in fields else (fields[0] if fields else None))
    if by is None:
        by = "fixture_group"
        recs = [Record(folder=r.folder, groups={**r.groups, by: "all"}, status=r.status, data=r.data) for r in recs]
        fields = [by]
    if by not in fields:
        raise DepthfixError(f"--by {by!r} is not a group field of these results",
                            hint="group fields: " + (", ".join(fields) or "(none)"))
    extra_fields = [f for f in fields if f != by]
    columns = tuple(sorted({r.groups.get(by, "") for r in recs}, key=_natural_key))
    keyed: dict[tuple[str, tuple[tuple[str, str], ...]], list[Record]] = {}
    for r in recs:
        extra = tuple((f, r.groups.get(f, "")) for f in extra_fields)
        keyed.setdefault((r.fixture, extra), []).append(r)
    rows: list[Row] = []
    frows: list[Row] = []
    for (fixture, extra) in sorted(keyed, key=lambda k: (_natural_key(k[0]), [_natural_key(v) for _, v in k[1]])):
        group = keyed[(fixture, extra)]
        members: dict[str, list[tuple[Record, _Where]]] = {}
        for r in group:
            members.setdefault(r.groups.get(by, ""), []).append((r, None))
        for metric in opt.metrics:
            rows.append(_build_row(fixture, metric, extra, columns, members, opt.digits))
        if opt.features:
            frows += _feature_rows(fixture, extra, group, by, columns, opt)
    failures = tuple((str(r.folder), r.error_message) for r in recs if not r.ok)
    return Comparison(by=by, columns=columns, metrics=opt.metrics, rows=tuple(rows), feature_rows=tuple(frows),
                      digits=opt.digits, failures=failures, depth_scale=depth_scale_fits(recs, by, columns))
