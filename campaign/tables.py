"""A :class:`~depthfix.campaign.comparison.Comparison` written out: Markdown, CSV and HTML tables.

The CSV is safe to open in a spreadsheet (:func:`spreadsheet_text`), the HTML
self-contained (:data:`TABLE_CSS`).
"""

from __future__ import annotations

import csv
import html
import io
from collections.abc import Sequence

from depthfix.campaign.comparison import Cell, Comparison, Row, format_value
from depthfix.campaign.depthscale import html_section, markdown_lines
from depthfix.evaluator import catalog

__all__ = ["CSV_NO_VALUE", "FORMULA_TRIGGERS", "TABLE_CSS", "html_tables", "spreadsheet_text", "to_csv", "to_html",
           "to_markdown"]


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


CSV_NO_VALUE = "no value"
"""``status`` of the one CSV line of a cell none of whose samples has the metric (nor failed nor is missing)."""


def _sample_lines(cell: Cell) -> list[tuple[str, str, str, str, str]]:
    """``(sample, status, value, device, preset)`` of each sample of a cell: ok, failed, then missing."""
    n = len(cell.samples)
    devices, presets = cell.sample_devices or ("",) * n, cell.sample_presets or ("",) * n
    out = [(s, "ok", repr(v), d, p) for s, v, d, p in zip(cell.samples, cell.values, devices, presets, strict=True)]
    out += [(s, "failed", "", "", "") for s in cell.failed]
    out += [(s, "missing", "", "", "") for s in cell.missing]
    return out or [("", CSV_NO_VALUE, "", "", "")]


def to_csv(c: Comparison) -> str:
    """The comparison as a tidy CSV: one line per sample of each row and column, one value per cell.

    Columns: ``fixture``, the other group fields, ``feature``, ``size_name``,
    ``size_value``, ``metric``, ``unit`` (the metric registry's), ``direction``,
    the ``--by`` field, then the cell's ``median``, ``best``, ``n_values``,
    ``n_failed``, ``n_missing`` and ``n_expected`` (repeated on each of its
    lines, so a spreadsheet filter or ``pandas.read_csv`` plus
    ``drop_duplicates`` gives one line per cell), then the sample's own
    ``sample``, ``status`` (``ok``, ``failed``, ``missing``; :data:`CSV_NO_VALUE`
    for the one line of a cell without any), ``value``, ``device`` and ``preset``.

    Numbers are written as Python writes them (``repr``); every text cell
    (names of fixtures, features, groups and samples) goes through
    :func:`spreadsheet_text`, so a folder named ``=1+1`` cannot become a formula.
    Lines end in CRLF (RFC 4180), so a name holding a CR or LF is quoted.
    """
    extra_fields = list(dict.fromkeys(k for r in c.rows for k, _ in r.extra))
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\r\n")
    t = spreadsheet_text
    w.writerow([t(h) for h in ("fixture", *extra_fields, "feature", "size_name", "size_value", "metric", "unit",
                               "direction", c.by, "median", "best", "n_values", "n_failed", "n_missing", "n_expected",
                               "sample", "status", "value", "device", "preset")])
    for r in (*c.rows, *c.feature_rows):
        extra = dict(r.extra)
        lead = [t(r.fixture), *[t(extra.get(f, "")) for f in extra_fields], t(r.feature or ""), r.size_name or "",
                "" if r.size_value is None else repr(r.size_value), r.metric, catalog.metric(r.metric).unit,
                r.direction]
        for col in c.columns:
            cell = r.cells[col]
            stats = [t(col), "" if cell.median is None else repr(cell.median), int(cell.best), len(cell.values),
                     len(cell.failed), len(cell.missing), cell.expected]
            for sample, status, value, device, preset in _sample_lines(cell):
                w.writerow([*lead, *stats, t(sample), status, value, t(device), t(preset)])
    return buf.getvalue()


def html_tables(c: Comparison) -> str:
    """The comparison as HTML ``<table>`` elements (no page around them)."""
    def table(rows: Sequence[Row], with_feature: bool, caption: str) -> str:
        e = html.escape
        head = ["fixture"] + (["feature"] if with_feature else []) + ["metric", "unit"] + list(c.columns)
        out = [f'<table class="compare"><caption>{e(caption)}</caption><thead><tr>'
               + "".join(f"<th>{e(h)}</th>" for h in head) + "</tr></thead><tbody>"]
        for r in rows:
            tds = [f"<td>{e(r.label)}</td>"] + ([f"<td>{e(r.feature_text)}</td>"] if with_feature else [])
            tds.append(f"<td>{e(_metric_head(r))}</td><td>{e(catalog.metric(r.metric).unit)}</td>")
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
