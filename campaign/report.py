"""Self-contained HTML reports: one capture's result, or a whole campaign.

The file embeds every image as a base64 PNG and its style inline; it has no
script and loads nothing, so it opens from disk offline and can be mailed.

One capture (a folder with ``result.json`` and ``errors.ply``):

- the colour image with the detected markers (green, id at corner 0), the
  bundle's marker squares reprojected with the registered pose (magenta), the
  backplate and window (orange) and each pattern feature's outline (blue);
- the signed-error map over the image: every cropped point, mapped back with
  the registered pose and projected with the intrinsics, lands on the pixel
  its depth came from; the colours saturate at
  :data:`~depthfix.campaign.figures.ERROR_MAP_LIMIT_MM`, as errors.ply's do;
- the error histogram over +-the 99.5th percentile of |error|, saying how
  many points lie beyond and are not drawn; per-feature bars; the metrics in
  total and per feature, with tolerance and pass/fail columns only when
  ``max_rmse_mm`` or ``min_density_px_per_mm2`` is given;
- the metrology (:mod:`depthfix.campaign.metrology_tables`): absolute
  accuracy, the DQT's plane metrics, each feature's fit, sphere spacings and
  the smallest feature resolved; for a whole sequence also its per-frame and
  temporal figures, a strip of RMSE per frame and a map of temporal sigma.

The capture may be of any kind (frame, sequence, published): its image and
intrinsics are found from the roles recorded in ``result.json``
(:mod:`depthfix.campaign.evidence`).

A campaign (a results folder of ``depthfix evaluate-batch``): the comparison
tables, each metric against the group and against feature size or angle, the
metrology metrics the results hold, compared the same way, the
horizontal-versus-vertical cylinder study when both orientations are present,
and every capture with its status.

The report is never written over a file it reads (a ``result.json``, an
``errors.ply``, the capture's files, the bundle), even with ``force``.

Numbers in tables carry their full value in ``data-value`` and show
``digits`` significant digits.
"""

from __future__ import annotations

import base64
import html
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from depthfix.atomic import atomic_write_bytes, check_target
from depthfix.campaign.campaign_plots import distance_section, group_plots, size_plots
from depthfix.campaign.comparison import (
    DEFAULT_METRICS,
    CompareOptions,
    compare,
    feature_size,
    format_value,
    parse_metrics,
)
from depthfix.campaign.evidence import CaptureReport, load_capture_report
from depthfix.campaign.metrology_tables import campaign_sections, capture_sections
from depthfix.campaign.orientation import orientation_records
from depthfix.campaign.results import ERRORS_FILE, RESULT_FILE, Record, load_records, printable, result_files
from depthfix.campaign.tables import TABLE_CSS, html_tables
from depthfix.errors import DepthfixError
from depthfix.evaluator import catalog
from depthfix.evaluator.catalog import report_columns
from depthfix.evaluator.verdict import Acceptance
from depthfix.progress import ProgressLike, progress_bar

__all__ = ["REPORT_FILE", "ReportOptions", "campaign_report_html", "capture_report_html",
           "render_capture_report", "write_report"]

REPORT_FILE = "report.html"
_CSS = TABLE_CSS + """
h2 { margin-top: 1.6em; border-bottom: 1px solid #ddd; }
img { max-width: 100%; height: auto; display: block; margin: .6em 0; }
.pass { color: #1e7b34; font-weight: 600; } .fail { color: #b3261e; font-weight: 600; }
.verdict { font-size: 120%; padding: .4em .8em; display: inline-block; border-radius: 4px; background: #f3f3f3; }
.key span { display: inline-block; width: 1.4em; height: .4em; margin: 0 .3em 0 1em; vertical-align: middle; }
"""


@dataclass(frozen=True)
class ReportOptions:
    """What a report checks and shows.

    Attributes
    ----------
    max_rmse_mm : float or None, mm
        A capture passes only with ``rmse_mm`` (its headline: a sequence's
        median over its frames) at most this.
    min_density_px_per_mm2 : float or None, 1/mm²
        A capture passes only with ``density_px_per_mm2`` at least this.
    by : str or None
        Campaign: the column field (see :class:`~depthfix.campaign.comparison.CompareOptions`).
    metrics : tuple of str
        Campaign: the metrics compared and plotted.
    digits : int
        Significant digits shown.
    """

    max_rmse_mm: float | None = None
    min_density_px_per_mm2: float | None = None
    by: str | None = None
    metrics: tuple[str, ...] = DEFAULT_METRICS
    digits: int = 4

    def __post_init__(self) -> None:
        Acceptance(max_rmse_mm=self.max_rmse_mm, min_density_px_per_mm2=self.min_density_px_per_mm2)  # checks them
        parse_metrics(self.metrics)

    @property
    def acceptance(self) -> Acceptance:
        """The limits as the verdict's :class:`~depthfix.evaluator.verdict.Acceptance` (checked there)."""
        return Acceptance(max_rmse_mm=self.max_rmse_mm, min_density_px_per_mm2=self.min_density_px_per_mm2)

    def checks(self, totals: Mapping[str, Any]) -> dict[str, bool | None]:
        """``{metric: passed}`` for each tolerance given; ``None`` when the metric is missing.

        ``totals`` is the headline (``metrics.totals``: a sequence's median over its frames).
        """
        return {c.metric: (None if c.value is None else c.passed) for c in self.acceptance.judge(totals).checks}

    def limit_text(self, metric: str) -> str:
        """The tolerance of ``metric`` as text, or ``""``."""
        if metric == "rmse_mm" and self.max_rmse_mm is not None:
            return f"≤ {self.max_rmse_mm:g}"
        if metric == "density_px_per_mm2" and self.min_density_px_per_mm2 is not None:
            return f"≥ {self.min_density_px_per_mm2:g}"
        return ""


def _img(png: bytes, alt: str) -> str:
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{base64.b64encode(png).decode("ascii")}">'


def _num(key: str, value: Any, digits: int) -> str:
    if value is None:
        return f'<td class="num" data-key="{key}">-</td>'
    if isinstance(value, int) and not isinstance(value, bool):
        return f'<td class="num" data-key="{key}" data-value="{value}">{value}</td>'
    return f'<td class="num" data-key="{key}" data-value="{float(value)!r}">{format_value(float(value), digits)}</td>'


def _verdict_cell(ok: bool | None) -> str:
    if ok is None:
        return "<td>-</td>"
    return '<td class="pass">pass</td>' if ok else '<td class="fail">fail</td>'


def _page(title: str, body: Sequence[str]) -> str:
    return ('<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>\n"
            f"<h1>{html.escape(title)}</h1>\n" + "\n".join(body) + "\n</body></html>\n")


def _metrics_table(totals: Mapping[str, Any], opt: ReportOptions) -> str:
    checks = opt.checks(totals)
    judged = bool(checks)  # tolerance and verdict columns only when a tolerance was given
    rows = []
    for key in (m.name for m in report_columns()):  # the catalog's Metric.report_column
        if key not in totals:
            continue
        extra = ""
        if judged:
            extra = (f"<td>{html.escape(opt.limit_text(key))}</td>"
                     + (_verdict_cell(checks[key]) if key in checks else "<td></td>"))
        rows.append(f"<tr><th>{key}</th>{_num(key, totals[key], opt.digits)}"
                    f"<td>{html.escape(catalog.metric(key).unit)}</td>{extra}</tr>")
    heads = "<th>metric</th><th>value</th><th>unit</th>" + ("<th>tolerance</th><th>verdict</th>" if judged else "")
    return ('<table class="metrics" id="totals"><caption>Metrics over every cropped point (units from the metric '
            f"registry)</caption><thead><tr>{heads}</tr></thead><tbody>"
            + "".join(rows) + "</tbody></table>")


def _feature_table(features: Sequence[Mapping[str, Any]], digits: int) -> str:
    keys = ("points", "rmse_mm", "bias_mm", "std_mm", "p95_abs_mm", "density_px_per_mm2", "completeness")
    rows = []
    for f in features:
        name, value = feature_size(f)
        size = "" if name is None or value is None else (f"{value:g} mm" if name != "angle_deg" else f"{value:+g}°")
        rows.append(f'<tr data-feature="{html.escape(str(f["label"]))}"><td>{html.escape(str(f["label"]))}</td>'
                    f"<td>{html.escape(str(f.get('kind', '')))}</td><td>{html.escape(size)}</td>"
                    + "".join(_num(k, f.get(k), digits) for k in keys) + "</tr>")
    heads = "".join(f"<th>{k}, {html.escape(catalog.metric(k).unit)}</th>" for k in keys)
    return ('<table class="metrics" id="features"><caption>Per feature</caption><thead><tr><th>feature</th>'
            f"<th>kind</th><th>size</th>{heads}</tr></thead><tbody>" + "".join(rows) + "</tbody></table>")


def _fmt(value: Any) -> str:
    return format_value(float(value)) if isinstance(value, int | float) and not isinstance(value, bool) else "-"


def _facts(r: CaptureReport) -> list[str]:
    data, reg, e = r.data, r.data["registration"], html.escape
    totals = data["metrics"]["totals"]
    params = data["parameters"] if isinstance(data.get("parameters"), dict) else {}

    def ids(key: str) -> str:
        v = reg.get(key)
        return ", ".join(e(str(x)) for x in v) if isinstance(v, list) else ""

    facts = [
        f"fixture <b>{e(str(data.get('fixture')))}</b>; capture <code>{e(str(r.capture))}</code>",
        f"markers used {ids('markers_used')}" + (f"; missing {ids('markers_missing')}" if ids("markers_missing")
                                                  else ""),
        f"registration ({e(str(reg.get('method')))}) corner RMS {_fmt(reg.get('rms_mm'))} mm, reprojection "
        f"{_fmt(reg.get('reprojection_rms_px'))} px",
        f"inlier tolerance t = {_fmt(params.get('tolerance_mm'))} mm; {_fmt(totals.get('points'))} cropped points",
    ]
    facts += _camera_facts(data)
    truth = data.get("truth")
    if isinstance(truth, dict):
        facts.append(f"pose error against truth.json: {_fmt(truth.get('pose_error_mm'))} mm, "
                     f"{_fmt(truth.get('pose_error_deg'))}°")
    notes = data["notes"] if isinstance(data.get("notes"), list) else []
    return facts + [f"note: {e(str(n))}" for n in [*notes, *r.notes]]


def _camera_facts(data: Mapping[str, Any]) -> list[str]:
    """The header's camera and settings (``result.json``'s ``device`` and ``settings``) and what the headline is."""
    e, out = html.escape, []
    dev, st = data.get("device"), data.get("settings")
    if isinstance(dev, Mapping) and dev.get("name"):
        out.append(f'<span id="device">camera <b>{e(str(dev["name"]))}</b>'
                   + "".join(f", {label} {e(str(dev[k]))}" for k, label in (("serial", "serial"),
                             ("firmware", "firmware"), ("sdk", "SDK")) if dev.get(k)) + "</span>")
    elif data.get("schema") == "depthfix.result/3":
        out.append('<span id="device">camera: the capture does not say (no capture.json)</span>')
    reg = data.get("registration") if isinstance(data.get("registration"), Mapping) else {}
    out.append(f'<span id="distance" data-value="{reg.get("distance_mm")!r}">distance <b>{_fmt(reg.get("distance_mm"))}'
               f" mm</b> (camera centre to the backplate's front face, registered pose), viewing angle "
               f'{_fmt(reg.get("viewing_angle_deg"))}°</span>')
    if isinstance(st, Mapping):
        filters = [str(f.get("name")) for f in st.get("filters") or [] if isinstance(f, Mapping)]
        align = st.get("alignment") if isinstance(st.get("alignment"), Mapping) else {}
        out.append(f'<span id="settings">settings: {e(str(st.get("resolution") or "-"))} at '
                   f'{_fmt(st.get("fps"))} frames/s, preset {e(str(st.get("preset") or "-"))}, filters '
                   f'{e(", ".join(filters) or "none")}, alignment {e(str(align.get("method", "-")))}</span>')
    if isinstance(data.get("sequence"), Mapping):
        system = isinstance(data["metrics"].get("systematic"), Mapping)
        out.append("headline: " + ("each figure's median over the frames, what one frame gives; the temporal-median "
                                   "frame's are under Systematic error" if system else
                                   "the temporal-median frame's (a result of an earlier depthfix)")
                   + (f" (read from {e(str(data['headline_from']))})" if data.get("headline_from") else ""))
    return out


def _histogram_text(hist: Any) -> str:
    text = f"The histogram spans ±{hist.limit_mm:.3g} mm, the {hist.percentile:g}th percentile of |error|"
    if not hist.clipped:
        return text + "; every point is drawn."
    return text + f"; {hist.clipped} points lie beyond it and are not drawn ({hist.below} below, {hist.above} above)."


def render_capture_report(r: CaptureReport, options: ReportOptions | None = None) -> str:
    """The HTML of one capture's report (see the module docstring)."""
    from depthfix.campaign import figures

    opt = options or ReportOptions()
    totals, feats = r.data["metrics"]["totals"], r.data["metrics"].get("features", [])
    R, t = r.pose.R_camera_from_fixture, r.pose.t_camera_from_fixture_mm
    view = figures.view_for(r.bundle, R, t, r.intrinsics)
    raster = figures.error_raster(r.points_mm, r.signed_mm, R, t, r.intrinsics)
    hist = figures.histogram(r.signed_mm)
    limit = figures.ERROR_MAP_LIMIT_MM
    checks = opt.checks(totals)
    verdict = ""
    if checks:
        word = "pass" if all(v is True for v in checks.values()) else "fail"
        verdict = f'<p class="verdict" id="verdict">verdict: <span class="{word}">{word}</span></p>'
    body = [
        verdict,
        "<ul>" + "".join(f"<li>{f}</li>" for f in _facts(r)) + "</ul>",
        _metrics_table(totals, opt),
        "<h2>Markers and the reprojected fixture</h2>",
        '<p class="key"><span style="background:#28c828"></span>detected markers (id at corner 0)'
        '<span style="background:#ff00ff"></span>bundle markers, reprojected'
        '<span style="background:#ffc800"></span>backplate and window'
        '<span style="background:#00a0ff"></span>pattern features, reprojected</p>',
        _img(figures.overlay_png(r.color, r.bundle, R, t, r.intrinsics, r.detected, view),
             "colour image with markers and outline"),
        "<h2>Signed error over the image</h2>",
        '<p id="map-scale">Each cropped point at the pixel it was measured at; red: in front of the reference '
        f"surface, blue: behind it; the colour scale saturates at ±{limit:g} mm, as errors.ply's colours do.</p>",
        _img(figures.error_map_png(r.color, raster, view, limit), "signed error map"),
        "<h2>Error histogram</h2>",
        f'<p id="histogram-span" data-clipped="{hist.clipped}">{html.escape(_histogram_text(hist))}</p>',
        _img(figures.histogram_png(hist, totals.get("rmse_mm"), totals.get("bias_mm")), "error histogram"),
    ]
    if feats:
        labels = [str(f["label"]) for f in feats]
        body += ["<h2>Per feature</h2>",
                 _img(figures.feature_bars_png(labels, [f.get("rmse_mm") for f in feats],
                                               [f.get("density_px_per_mm2") for f in feats]), "per-feature bars"),
                 _feature_table(feats, opt.digits)]
    body += capture_sections(r, view, opt.digits)
    return _page(f"depthfix report: {r.data.get('fixture')}", body)


def capture_report_html(result_dir: str | Path, options: ReportOptions | None = None, *,
                        capture: str | Path | None = None, fixture: str | Path | None = None) -> str:
    """The HTML report of one evaluated capture: :func:`load_capture_report`, then :func:`render_capture_report`.

    Parameters
    ----------
    result_dir : path
        A folder with ``result.json`` and ``errors.ply``.
    options : ReportOptions, optional
    capture : path, optional
        The capture folder (default: where ``result.json`` says it was).
    fixture : path, optional
        The bundle folder (default: where ``result.json`` says it was).

    Raises
    ------
    DepthfixError
        For an unreadable result, or a capture or bundle that cannot be found.
    """
    return render_capture_report(load_capture_report(result_dir, capture=capture, fixture=fixture), options)


def _captures_table(records: Sequence[Record], opt: ReportOptions, fields: Sequence[str]) -> str:
    judged = opt.max_rmse_mm is not None or opt.min_density_px_per_mm2 is not None
    heads = [*fields, "device", "distance_mm", "status", "rmse_mm", "density_px_per_mm2",
             *(["verdict"] if judged else []), "error"]
    rows = []
    for r in records:
        cells = "".join(f"<td>{html.escape(r.groups.get(f, ''))}</td>" for f in fields)
        verdict = ""
        if judged:
            checks = opt.checks(r.totals) if r.ok else {}
            word = ("pass" if all(v is True for v in checks.values()) else "fail") if checks else ""
            verdict = f'<td class="{word}">{word}</td>' if word else "<td></td>"
        reg = r.data.get("registration") if r.ok and isinstance(r.data.get("registration"), Mapping) else {}
        rows.append(f"<tr>{cells}<td>{html.escape(r.device)}</td>{_num('distance_mm', reg.get('distance_mm'), 4)}"
                    f"<td>{r.status}</td>{_num('rmse_mm', r.totals.get('rmse_mm'), opt.digits)}"
                    f"{_num('density_px_per_mm2', r.totals.get('density_px_per_mm2'), opt.digits)}"
                    f"{verdict}<td>{html.escape(r.error_message)}</td></tr>")
    return ('<table class="metrics" id="captures"><caption>Every capture</caption><thead><tr>'
            + "".join(f"<th>{h}</th>" for h in heads) + "</tr></thead><tbody>" + "".join(rows) + "</tbody></table>")


def campaign_report_html(results: str | Path, options: ReportOptions | None = None, *,
                         records: Sequence[Record] | None = None, intro: str = "",
                         orientation_from: Sequence[Record] | None = None, progress: ProgressLike = False) -> str:
    """The HTML report of a campaign's results folder.

    Parameters
    ----------
    results : path
        The results folder of ``depthfix evaluate-batch``.
    options : ReportOptions, optional
    records : sequence of Record, optional
        Already loaded records (default: :func:`load_records` ``results``).
    intro : str
        HTML placed under the title (the demo's description).
    orientation_from : sequence of Record, optional
        Records for the horizontal-versus-vertical section (default: the
        campaign's own), e.g. a study with another noise model.
    progress : bool or callable
        Report each part made: the comparison, the plots by group, the size plots, the orientation
        section (:mod:`depthfix.progress`).
    """
    opt = options or ReportOptions()
    recs = list(records) if records is not None else load_records(results, progress=progress)
    bar = progress_bar(progress, 4, "report", "part")  # its last update ends it; an error leaves it as it was
    c = compare(recs, CompareOptions(by=opt.by, metrics=opt.metrics, features=True, digits=opt.digits))
    bar.update()
    fields = list(dict.fromkeys(k for r in recs for k in r.groups))
    ok = sum(r.ok for r in recs)
    body = [intro, f"<p>{len(recs)} captures: {ok} evaluated, {len(recs) - ok} failed; results in "
                   f"<code>{html.escape(str(results))}</code>.</p>",
            "<h2>Comparison</h2>", html_tables(c), "<h2>Metric by group</h2>", *group_plots(c),
            *campaign_sections(recs, c.by, opt.digits)]
    bar.update()
    body += distance_section(recs, c)
    sizes = size_plots(c)
    bar.update()
    if sizes:
        body += ["<h2>Metric against feature size and angle</h2>", *sizes]
    orient = orientation_records(recs if orientation_from is None else orientation_from)
    if orient:
        oc = compare(orient, CompareOptions(by=c.by, metrics=opt.metrics, digits=opt.digits))
        body += ["<h2>Horizontal versus vertical cylinders</h2>",
                 "<p>The cylinder fixtures grouped by the direction of their cylinder axes (stereo matching runs "
                 "along horizontal epipolar lines, so horizontal edges are harder).</p>", html_tables(oc)]
    bar.update()
    bar.close()
    body += ["<h2>Captures</h2>", _captures_table(recs, opt, fields)]
    return _page("depthfix campaign report", body)


def write_report(path: str | Path, out: str | Path | None = None, options: ReportOptions | None = None, *,
                 capture: str | Path | None = None, fixture: str | Path | None = None, force: bool = False,
                 intro: str = "", progress: ProgressLike = False) -> Path:
    """Write the report of a result folder or of a results folder.

    Parameters
    ----------
    path : path
        A folder with ``result.json`` (one capture) or a results folder.
    out : path, optional
        The HTML file; default ``path/report.html``. Never one of the files the
        report reads (a ``result.json``, an ``errors.ply``, the capture's
        files, the bundle), even with ``force``.
    options : ReportOptions, optional
    capture, fixture : path, optional
        One capture: where its capture and bundle are now, if they moved.
    force : bool
        Replace an existing report (or another file that is not an input).
    intro : str
        Campaign: HTML under the title.
    progress : bool or callable
        Campaign: report each part of the page made (:mod:`depthfix.progress`).

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    DepthfixError
        For a missing or malformed result, an ``out`` that exists (without
        ``force``) or is an input.
    """
    src = Path(path)
    if not src.is_dir():
        raise DepthfixError(f"{src} not found", hint="pass a result folder or the --out of depthfix evaluate-batch")
    target = Path(out) if out is not None else src / REPORT_FILE
    check_target(target, force, [src / RESULT_FILE, src / ERRORS_FILE])
    if (src / RESULT_FILE).is_file():
        loaded = load_capture_report(src, capture=capture, fixture=fixture)
        check_target(target, force, loaded.inputs)
        text = render_capture_report(loaded, options)
    else:
        records = load_records(src)  # before any progress: the checks come first
        check_target(target, force, result_files(src, records))
        text = campaign_report_html(src, options, records=records, intro=intro, progress=progress)
    atomic_write_bytes(target, printable(text).encode("utf-8"))
    return target
