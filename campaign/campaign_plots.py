"""The campaign report's plot sections: each metric by group, against feature size, and against distance.

Each function returns HTML fragments (``<h2>``, ``<img>`` with the PNG
inline, tables) for :func:`depthfix.campaign.report.campaign_report_html`.
"""

from __future__ import annotations

import html
import math
from collections.abc import Sequence
from typing import Any

from depthfix.campaign.comparison import Comparison
from depthfix.campaign.results import Record

__all__ = ["distance_lines", "distance_section", "group_plots", "size_panels", "size_plots"]


def _spread(cell_values: Sequence[float]) -> tuple[float, float]:
    return (min(cell_values), max(cell_values)) if cell_values else (math.nan, math.nan)


def group_plots(c: Comparison) -> list[str]:
    """One bar plot per metric: the median of each fixture (row) by column, whiskers from min to max sample."""
    out = []
    fixtures = list(dict.fromkeys(r.label for r in c.rows))
    for metric in c.metrics:
        rows = [r for r in c.rows if r.metric == metric]
        med = {(r.label, col): r.cells[col].median for r in rows for col in c.columns}
        spr = {(r.label, col): _spread(r.cells[col].values) for r in rows for col in c.columns}
        from depthfix.campaign import figures

        png = figures.metric_vs_group_png(metric, fixtures, c.columns, med, spr)
        out.append(figures.img_tag(png, f"{metric} by {c.by}"))
    return out


def size_panels(c: Comparison, metric: str) -> list[tuple[str, str, dict[str, tuple[list[float], list[float]]]]]:
    """What the size plot of ``metric`` draws: ``[(fixture, size name, {column: (sizes, medians)})]``.

    One panel per fixture and kind of size (spheres by diameter, cylinders by
    radius, plates by angle) with two or more distinct sizes, so the spheres
    fixture's spheres are drawn although its two rods are cylinders.
    """
    panels = []
    for fixture in dict.fromkeys(r.label for r in c.feature_rows):
        rows = [r for r in c.feature_rows if r.label == fixture and r.metric == metric and r.size_name]
        for name in dict.fromkeys(r.size_name for r in rows):
            of = [r for r in rows if r.size_name == name and r.size_value is not None]
            if len({r.size_value for r in of}) < 2:
                continue
            lines = {}
            for col in c.columns:
                pts = sorted((r.size_value, r.cells[col].median) for r in of if r.cells[col].median is not None)
                if pts:
                    lines[col] = ([p[0] for p in pts], [p[1] for p in pts])
            panels.append((fixture, str(name), lines))
    return panels


def size_plots(c: Comparison) -> list[str]:
    """One figure per metric with a panel of each :func:`size_panels` (empty when there is none)."""
    from depthfix.campaign import figures

    return [figures.img_tag(figures.metric_vs_size_png(m, p), f"{m} against feature size") for m in c.metrics
            if (p := size_panels(c, m))]


def distance_lines(recs: Sequence[Record], c: Comparison) -> tuple[str, tuple[Any, ...]]:
    """``(field, series)`` the distance plot draws: a line per ``--by`` column, or per camera.

    Per camera when the columns' lines hold fewer than three distances each
    (``--by distance``): by the results' ``camera`` group field, else by the
    device each result names.
    """
    from depthfix.campaign import distances

    series = distances.distance_series(recs, c.by, c.columns)
    if not distances.has_distances(series):
        alt = "camera" if any("camera" in r.groups for r in recs) else "device"
        if alt != c.by and distances.has_distances(other := distances.distance_series(recs, alt)):
            return alt, other
    return c.by, series


def distance_section(recs: Sequence[Record], c: Comparison) -> list[str]:
    """RMSE, bias and density against distance with the noise model, then the depth scale (a distance campaign)."""
    from depthfix.campaign import distances, figures

    by, series = distance_lines(recs, c)
    out = []
    if distances.has_distances(series):
        out += ['<h2 id="distance">Against distance</h2>',
                f"<p>Each capture at its registered distance (camera centre to the backplate's front face), one line "
                f"per {html.escape(by)}; dashed: rmse_mm(z) = a + b·z² fitted to the captures' rmse_mm "
                "(least squares, standard errors from the scatter, n − 2 degrees of freedom).</p>",
                figures.img_tag(distances.distance_png(series), "rmse_mm, bias_mm and density against distance"),
                distances.html_table(series, by)]
    if any(f.scale_error_se_pct is not None for f in c.depth_scale):
        out += ["<h2>Depth scale over distance</h2>" if not out else "<h3>Depth scale over distance</h3>",
                "<p>Measured against true range over the same captures; the fit's table is under Comparison.</p>",
                figures.img_tag(figures.depth_scale_png(c.depth_scale, c.by), f"range error against range by {c.by}")]
    return out
