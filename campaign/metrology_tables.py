"""The report's metrology sections: every figure beyond the shape metrics, as HTML tables from the registry.

For one capture (:func:`capture_sections`): the capture-level groups of the
metric registry (:mod:`depthfix.evaluator.catalog`: per frame, temporal,
absolute, DQT, spacing, resolved, resolution) each as a table of the metrics that have a
value, with unit, direction and standard; each feature's fit (and a plate's
DQT figures); the sphere pairs; a sequence's per-frame figures, its map of
temporal sigma and a strip of RMSE per frame; and the notes that say why a
figure is missing. For a campaign (:func:`campaign_sections`): comparison
tables of those metrics the results hold.

Numbers carry their full value in ``data-value``, as in the rest of the report.
"""

from __future__ import annotations

import base64
import html
from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

from depthfix.campaign.comparison import CompareOptions, compare, format_value
from depthfix.campaign.evidence import CaptureReport
from depthfix.campaign.results import Record
from depthfix.campaign.tables import html_tables
from depthfix.evaluator import catalog

__all__ = ["CAPTURE_GROUPS", "campaign_sections", "capture_sections"]

CAPTURE_GROUPS = ("per_frame", "systematic", "temporal", "absolute", "dqt", "spacing", "resolved", "resolution")
"""The registry's groups shown as capture-level tables, in this order."""

_TITLES = {"per_frame": "Per frame (median over the frames; p5 to p95 in metrics.per_frame)",
           "systematic": "Systematic error left once temporal noise is averaged away (the temporal-median frame; "
                         "not what one frame shows)",
           "temporal": "Temporal noise over the pattern's pixels", "absolute": "Absolute accuracy (colour-only pose)",
           "dqt": "DQT plane metrics, backplate", "spacing": "Sphere spacing (SD)",
           "resolved": "Smallest feature resolved", "resolution": "Lateral resolution (Siemens star)"}


def _e(x: Any) -> str:
    return html.escape(str(x))


def _num(name: str, value: float | None, digits: int) -> str:
    if value is None:
        return f'<td class="num" data-key="{_e(name)}">-</td>'
    return f'<td class="num" data-key="{_e(name)}" data-value="{float(value)!r}">{format_value(value, digits)}</td>'


def _img(png: bytes, alt: str) -> str:
    return f'<img alt="{_e(alt)}" src="data:image/png;base64,{base64.b64encode(png).decode("ascii")}">'


def _group_table(data: Mapping[str, Any], group: str, digits: int) -> str:
    rows = []
    for m in catalog.metrics(group=group, level="capture"):
        v = catalog.value_of(data, m.name)
        if v is None:
            continue
        rows.append(f'<tr data-metric="{_e(m.name)}"><th>{_e(m.name)}</th>{_num(m.name, v, digits)}'
                    f"<td>{_e(m.unit)}</td><td>{_e(catalog.arrow(m.direction))}</td><td>{_e(m.standard)}</td>"
                    f"<td>{_e(m.description)}</td></tr>")
    if not rows:
        return ""
    return (f'<table class="metrics" id="group-{_e(group)}"><caption>{_e(_TITLES.get(group, group))}</caption>'
            "<thead><tr><th>metric</th><th>value</th><th>unit</th><th>better</th><th>standard</th>"
            "<th>what it is</th></tr></thead><tbody>" + "".join(rows) + "</tbody></table>")


def _feature_table(data: Mapping[str, Any], group: str, caption: str, digits: int) -> str:
    chosen = [m for m in catalog.metrics(group=group, level="feature")]
    feats = [f for f in data["metrics"].get("features", []) if isinstance(f.get(group), dict)]
    if not feats:
        return ""
    present = [m for m in chosen if any(catalog.value_of(data, m.name, feature=str(f["label"])) is not None
                                        for f in feats)]
    rows = []
    for f in feats:
        label = str(f["label"])
        status = f[group].get("status", "ok" if group == "dqt" else "")
        notes = "; ".join(map(str, f[group].get("notes", [])))
        rows.append(f'<tr data-feature="{_e(label)}"><td>{_e(label)}</td><td>{_e(f.get("kind", ""))}</td>'
                    f"<td>{_e(status)}</td>"
                    + "".join(_num(m.name, catalog.value_of(data, m.name, feature=label), digits) for m in present)
                    + f"<td>{_e(notes)}</td></tr>")
    heads = "".join(f"<th>{_e(m.name.split('.', 1)[1])} ({_e(m.unit)}) {_e(catalog.arrow(m.direction))}</th>"
                    for m in present)
    return (f'<table class="metrics" id="features-{_e(group)}"><caption>{_e(caption)}</caption><thead><tr>'
            f"<th>feature</th><th>kind</th><th>status</th>{heads}<th>notes</th></tr></thead><tbody>"
            + "".join(rows) + "</tbody></table>")


def _spacing_table(data: Mapping[str, Any], digits: int) -> str:
    entries = [e for e in data["metrics"].get("spacing") or [] if isinstance(e, Mapping)]
    if not entries:
        return ""
    rows = [f'<tr><td>{_e(" to ".join(map(str, e.get("features", []))))}</td>'
            + "".join(_num(k, e.get(k), digits) for k in ("nominal_mm", "measured_mm", "error_mm"))
            + f'<td>{_e(e.get("reference", ""))}</td></tr>' for e in entries]
    return ('<table class="metrics" id="spacing"><caption>Sphere pairs: centre distance (SD = measured - '
            "reference)</caption><thead><tr><th>pair</th><th>reference_mm</th><th>measured_mm</th>"
            "<th>error_mm</th><th>reference from</th></tr></thead><tbody>" + "".join(rows) + "</tbody></table>")


def _sequence_figures(r: CaptureReport, view: Any) -> list[str]:
    from depthfix.campaign import figures

    seq = r.data.get("sequence")
    if not isinstance(seq, dict):
        return []
    series = [s for s in seq.get("series", []) if isinstance(s, Mapping)]
    out = ["<h2>Sequence</h2>",
           f'<p id="sequence-headline">{_e(seq.get("frames"))} frames, {_e(seq.get("evaluated"))} evaluated. '
           f'{_e(seq.get("headline", ""))}.</p>']
    if series:
        ok = [s for s in series if s.get("status") == "ok"]
        failed = [int(s["index"]) for s in series if s.get("status") != "ok" and isinstance(s.get("index"), int)]
        system = r.data["metrics"].get("systematic")
        median_frame = system if isinstance(system, Mapping) else r.data["metrics"]  # schema /2: the headline
        median = median_frame.get("totals", {}).get("rmse_mm")
        out.append(_img(figures.frame_strip_png([int(s["index"]) for s in ok], [s.get("rmse_mm") for s in ok],
                                                failed, median), "RMSE per frame"))
    if r.sigma_mm is not None:
        out += ['<p id="sigma-map">Temporal sigma of each pixel over the frames evaluated (every pixel with '
                "enough frames of depth; metrics.temporal summarises the pattern's).</p>",
                _img(figures.sigma_map_png(r.color, r.sigma_mm, view), "temporal sigma map")]
    return out


def _mtf_figure(data: Mapping[str, Any]) -> list[str]:
    """The Siemens star's MTF curve (``metrics.resolution.mtf``), when the result has one."""
    from depthfix.campaign import figures

    res = data.get("metrics", {}).get("resolution")
    if not isinstance(res, Mapping) or not res.get("mtf"):
        return []
    mtf = [m for m in res["mtf"] if isinstance(m, Mapping)]
    png = figures.mtf_png([m["period_mm"] for m in mtf], [m["modulation"] for m in mtf],
                          [m.get("modulation_se") or 0.0 for m in mtf], res.get("lateral_mtf50_period_mm"),
                          res.get("nyquist_period_mm"))
    lat = res.get("lateral_resolution_mm")
    text = (f"lateral resolution {lat:.2f} mm (half the MTF50 period)" if isinstance(lat, int | float)
            else "; ".join(str(n) for n in res.get("notes", [])) or "no MTF50 period")
    return ["<h2>Depth MTF on the Siemens star</h2>",
            f'<p id="mtf">Modulation of the star\'s fundamental per annulus (docs/metrics.md); {_e(text)}.</p>',
            _img(png, "depth MTF")]


def capture_sections(r: CaptureReport, view: Any, digits: int) -> list[str]:
    """The metrology sections of one capture's report (empty for a ``/1`` result without them)."""
    data = r.data
    tables = [t for t in (_group_table(data, g, digits) for g in CAPTURE_GROUPS) if t]
    seq = isinstance(data["metrics"].get("systematic"), Mapping)
    fits = _feature_table(data, "fit", "VDI/VDE 2634-2 style fits per feature (reference values in result.json"
                          + ("; each figure's median over the frames" if seq else "") + ")", digits)
    plates = _feature_table(data, "dqt", "DQT plane metrics per plate feature", digits)
    spacing = _spacing_table(data, digits)
    body = _sequence_figures(r, view) + _mtf_figure(data)
    if tables or fits or plates or spacing:
        refs = data.get("references") if isinstance(data.get("references"), dict) else {}
        body += ["<h2>Metrology</h2>",
                 f'<p id="references">Distances measured to {_e(refs.get("distances", "the nominal bundle"))}; '
                 f'size, spacing and angle references: {_e("as built" if refs.get("as_built") else "nominal")}; '
                 "definitions in docs/metrics.md.</p>", *tables, fits, plates, spacing]
    return [b for b in body if b]


def campaign_sections(records: Sequence[Record], by: str | None, digits: int) -> list[str]:
    """Comparison tables of the registry's metrology metrics that the results hold (empty when none)."""
    names = [m.name for m in catalog.METRICS if m.group in (*CAPTURE_GROUPS, "fit")]
    held = [n for n in names if any(r.ok and _holds(r.data, n) for r in records)]
    if not held:
        return []
    c = compare(records, CompareOptions(by=by, metrics=tuple(held), features=True, digits=digits))

    def some(rows: Sequence[Any]) -> tuple[Any, ...]:
        return tuple(row for row in rows if any(cell.median is not None for cell in row.cells.values()))

    c = replace(c, rows=some(c.rows), feature_rows=some(c.feature_rows))
    return ["<h2>Metrology</h2>", "<p>The registry's metrics beyond the shape metrics (docs/metrics.md), where "
                                  "the results hold them: absolute accuracy, DQT, fits per feature, spacing and "
                                  "the smallest feature resolved; sequences add temporal and per-frame figures.</p>",
            html_tables(c)]


def _holds(data: Mapping[str, Any], name: str) -> bool:
    if catalog.value_of(data, name) is not None:
        return True
    m = catalog.metric(name)
    if m.feature_path is not None:
        return any(catalog.value_of(data, name, feature=str(f.get("label"))) is not None
                   for f in data.get("metrics", {}).get("features", []))
    return False
