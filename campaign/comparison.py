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

Results of schema ``depthfix.result/1`` and ``/2`` are read alike; a metric a
result lacks (a ``/1`` result has no ``fit.*``) is a missing value, never 0.

Each column whose captures lie at three or more distances also gets its depth
scale, measured against true range over them (:mod:`depthfix.campaign.depthscale`).
"""

from __future__ import annotations

import csv
import html
import io
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from depthfix.campaign.depthscale import DepthScaleFit, depth_scale_fits, html_section, markdown_lines
from depthfix.campaign.results import Record
from depthfix.errors import DepthfixError
from depthfix.evaluator import catalog

__all__ = [
    "DEFAULT_METRICS",
    "FORMULA_TRIGGERS",
    "TABLE_CSS",
    "Cell",
    "CompareOptions",
    "Comparison",
    "Row",
    "compare",
    "feature_size",
    "format_value",
    "html_tables",
    "parse_metrics",
    "spreadsheet_text",
    "to_csv",
    "to_html",
    "to_markdown",
]

DEFAULT_METRICS = ("rmse_mm", "density_px_per_mm2")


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
    """

    median: float | None
    values: tuple[float, ...] = ()
    samples: tuple[str, ...] = ()
    failed: tuple[str, ...] = ()
    missing: tuple[str, ...] = ()
    expected: int = 0
    best: bool = False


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
        values, samples = [], []
        for rec, where in pairs:
            if not rec.ok:
                continue
            v = _metric_value(rec, metric, where)
            if v is not None:
                values.append(v)
                samples.append(rec.sample)
        cells[col] = Cell(median=float(np.median(values)) if values else None, values=tuple(values),
                          samples=tuple(samples), failed=tuple(r.sample for r, _ in pairs if not r.ok),
                          missing=tuple(s for s in expected if s not in seen), expected=len(expected))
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


def _cell_text(cell: Cell, digits: int) -> tuple[str, str]:
    """(value text, annotation) of a cell."""
    if cell.median is None:
        value = "failed" if cell.failed else "-"
    else:
        value = format_value(cell.median, digits)
    notes = []
    if cell.median is not None and len(cell.values) < cell.expected:
        notes.append(f"{len(cell.values)}/{cell.expected}")
    if cell.failed:
        notes.append(f"{len(cell.failed)} failed")
    return value, ", ".join(notes)


def _metric_head(row: Row) -> str:
    return f"{row.metric} {catalog.arrow(row.direction)}".rstrip()


def _legend(c: Comparison) -> str:
    return (f"Median over samples; best per row in bold (↓ lower is better, ↑ higher, →0 closest to zero; "
            f"ties at {c.digits} significant digits all marked); (k/n): k of the row's n samples have a value.")


def _md(text: str) -> str:
    """A Markdown table cell: a ``|`` in a name would end the cell."""
    return text.replace("|", "\\|")


def to_markdown(c: Comparison) -> str:
    """The comparison as GitHub Markdown tables (fixture rows, then feature rows)."""
    def table(rows: Sequence[Row], with_feature: bool) -> list[str]:
        head = ["fixture"] + (["feature"] if with_feature else []) + ["metric"] + list(c.columns)
        out = ["| " + " | ".join(_md(h) for h in head) + " |", "|" + "|".join(["---"] * (len(head) - len(c.columns))
                                                            + ["---:"] * len(c.columns)) + "|"]
        for r in rows:
            cells = []
            for col in c.columns:
                value, note = _cell_text(r.cells[col], c.digits)
                text = f"**{value}**" if r.cells[col].best else value
                cells.append(f"{text} ({note})" if note else text)
            lead = [r.label] + ([r.feature_text] if with_feature else []) + [_metric_head(r)]
            out.append("| " + " | ".join(_md(x) for x in lead + cells) + " |")
        return out

    lines = [f"Comparison by {c.by}", "", *table(c.rows, False)]
    if c.feature_rows:
        lines += ["", "Per feature", "", *table(c.feature_rows, True)]
    if c.depth_scale:
        lines += ["", *markdown_lines(c.depth_scale, c.by)]
    lines += ["", _legend(c)]
    if c.failures:
        lines += ["", f"Failed captures ({len(c.failures)}):"]
        lines += [f"- {folder}: {msg}" for folder, msg in c.failures]
    return "\n".join(lines) + "\n"


FORMULA_TRIGGERS = ("=", "+", "-", "@", "\t", "\r")
"""First characters that make a spreadsheet read a CSV cell as a formula."""


def spreadsheet_text(text: str) -> str:
    """A text cell that no spreadsheet runs: one starting with ``= + - @``, a tab or CR gets a leading ``'``.

    >>> spreadsheet_text("=1+1"), spreadsheet_text("D415")
    ("'=1+1", 'D415')
    """
    return "'" + text if text.startswith(FORMULA_TRIGGERS) else text


def to_csv(c: Comparison) -> str:
    """The comparison in long form: one CSV line per row and column, full precision.

    Numbers are written as Python writes them (``repr``); every text cell
    (names of fixtures, features, groups and samples) goes through
    :func:`spreadsheet_text`, so a folder named ``=1+1`` cannot become a formula.
    Lines end in CRLF (RFC 4180), so a name holding a CR or LF is quoted.
    """
    extra_fields = list(dict.fromkeys(k for r in c.rows for k, _ in r.extra))
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\r\n")
    t = spreadsheet_text
    w.writerow([t(h) for h in ("fixture", *extra_fields, "feature", "size_name", "size_value", "metric", "direction",
                               c.by, "median", "best", "n_values", "n_failed", "n_missing", "n_expected", "samples",
                               "values")])
    for r in (*c.rows, *c.feature_rows):
        extra = dict(r.extra)
        for col in c.columns:
            cell = r.cells[col]
            w.writerow([t(r.fixture), *[t(extra.get(f, "")) for f in extra_fields], t(r.feature or ""),
                        r.size_name or "", "" if r.size_value is None else repr(r.size_value), r.metric, r.direction,
                        t(col), "" if cell.median is None else repr(cell.median), int(cell.best), len(cell.values),
                        len(cell.failed), len(cell.missing), cell.expected, t(";".join(cell.samples)),
                        ";".join(repr(v) for v in cell.values)])
    return buf.getvalue()


def html_tables(c: Comparison) -> str:
    """The comparison as HTML ``<table>`` elements (no page around them)."""
    def table(rows: Sequence[Row], with_feature: bool, caption: str) -> str:
        e = html.escape
        head = ["fixture"] + (["feature"] if with_feature else []) + ["metric"] + list(c.columns)
        out = [f'<table class="compare"><caption>{e(caption)}</caption><thead><tr>'
               + "".join(f"<th>{e(h)}</th>" for h in head) + "</tr></thead><tbody>"]
        for r in rows:
            tds = [f"<td>{e(r.label)}</td>"] + ([f"<td>{e(r.feature_text)}</td>"] if with_feature else [])
            tds.append(f"<td>{e(_metric_head(r))}</td>")
            for col in c.columns:
                cell = r.cells[col]
                value, note = _cell_text(cell, c.digits)
                cls = ' class="best"' if cell.best else ""
                data = "" if cell.median is None else f' data-median="{cell.median!r}"'
                body = f"<strong>{e(value)}</strong>" if cell.best else e(value)
                if note:
                    body += f' <span class="note">({e(note)})</span>'
                tds.append(f'<td{cls}{data} data-column="{e(col)}">{body}</td>')
            out.append("<tr>" + "".join(tds) + "</tr>")
        out.append("</tbody></table>")
        return "".join(out)

    parts = [table(c.rows, False, f"Median over samples by {c.by}")]
    if c.feature_rows:
        parts.append(table(c.feature_rows, True, f"Per feature, median over samples by {c.by}"))
    if c.depth_scale:
        parts.append(html_section(c.depth_scale, c.by))
    parts.append(f'<p class="legend">{html.escape(_legend(c))}</p>')
    if c.failures:
        parts.append("<p>Failed captures:</p><ul>" + "".join(
            f"<li><code>{html.escape(f)}</code>: {html.escape(m)}</li>" for f, m in c.failures) + "</ul>")
    return "\n".join(parts)


TABLE_CSS = """
body { font-family: system-ui, sans-serif; margin: 2em; color: #222; }
table.compare, table.metrics { border-collapse: collapse; margin: 1em 0; }
table.compare caption, table.metrics caption { text-align: left; font-weight: 600; padding-bottom: .4em; }
table.compare th, table.compare td, table.metrics th, table.metrics td {
  border: 1px solid #ccc; padding: .25em .6em; }
table.compare td[data-column], table.metrics td.num { text-align: right; font-variant-numeric: tabular-nums; }
td.best { background: #e4f4e4; }
span.note { color: #777; font-size: 85%; }
p.legend { color: #555; font-size: 90%; }
"""


def to_html(c: Comparison, title: str = "depthfix comparison") -> str:
    """The comparison as a complete, self-contained HTML page."""
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>'
            f"<style>{TABLE_CSS}</style></head><body><h1>{html.escape(title)}</h1>\n{html_tables(c)}\n"
            "</body></html>\n")
