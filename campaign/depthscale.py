"""The campaign's depth scale: measured against true range over captures at several distances.

One frame cannot measure a depth scale error to better than about half a
percent: its slope comes from the fixture's own 16 to 23 mm of range span,
which a 0.2 deg error of the colour pose tilts (``docs/metrics.md``, and
:mod:`depthfix.evaluator.metrology.poseuncertainty`). Captures at several distances
span hundreds of mm, over which the pose's error is a fraction of a mm. So
for each column of ``compare`` (``--by``, e.g. each camera), over every
capture of it whose result has ``metrics.absolute.range_mm`` and ``bias_mm``
(every fixture and every other group field pooled: the distance is read from
the capture itself, not from a label):

``r_true``
    the capture's median true range of the pattern and sticker pixels under
    the colour-only pose (``absolute.range_mm``);
``r_meas``
    ``r_true + bias_mm`` (the median range error added);
fit
    ``r_meas ~ a r_true + b`` by ordinary least squares
    (:func:`depthfix.evaluator.metrology.absolute.line_fit`); ``scale_error_pct =
    100 (a - 1)``, ``offset_mm = b``.

Standard errors: the larger of two estimates of one thing, not their sum.
The scatter about the line (``n - 2`` degrees of freedom) and what the
captures' own ``bias_se_mm`` (which holds the colour pose's uncertainty) give
through the fit's weights, ``se_a^2 = sum w_i^2 se_i^2`` with ``w_i = (r_i -
mean r) / Sxx``. The first is the truth when the captures scatter more than
their poses explain (a camera whose scale drifts), the second when three
captures happen to lie on a line.

Rules: the fit needs captures at :data:`MIN_DISTANCES` or more distinct
distances (ranges more than :data:`DISTINCT_FRACTION` of the range apart);
the scale is withheld (null, with a note) when its standard error exceeds
``Tolerances.absolute_max_se_pct``.
"""

from __future__ import annotations

import html
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from depthfix.campaign.results import Record
from depthfix.evaluator.metrology.absolute import line_fit
from depthfix.tolerances import DEFAULT_TOLERANCES, Tolerances

__all__ = ["DISTINCT_FRACTION", "MIN_DISTANCES", "DepthScaleFit", "depth_scale_fits", "html_section",
           "markdown_lines"]

MIN_DISTANCES = 3
"""Distinct distances a depth-scale fit needs: two fix a line, the third leaves one degree of freedom."""
DISTINCT_FRACTION = 0.05
"""Two captures are at distinct distances when their ranges differ by more than this fraction (30 mm at 600 mm)."""


@dataclass(frozen=True)
class DepthScaleFit:
    """One column's depth-scale fit (see the module docstring).

    Attributes
    ----------
    column : str
        The ``--by`` value (a camera...).
    samples : tuple of str
        ``fixture/sample`` of each capture used, in range order.
    true_range_mm, measured_range_mm, range_se_mm : tuple of float, mm
        Each capture's ``r_true``, ``r_meas`` and ``bias_se_mm``.
    distances : int
        Distinct distances among them.
    scale_error_pct : float or None, %
        ``100 (a - 1)``; null when withheld or not fitted.
    scale_error_se_pct : float or None, %
    offset_mm : float or None, mm
    offset_se_mm : float or None, mm
    residual_se_pct, pose_se_pct : float or None, %
        The two estimates of the slope's standard error (scatter, ``n - 2``
        dof; the captures' own), the larger of which is ``scale_error_se_pct``.
    note : str or None
        Why a figure is missing.
    """

    column: str
    samples: tuple[str, ...]
    true_range_mm: tuple[float, ...]
    measured_range_mm: tuple[float, ...]
    range_se_mm: tuple[float, ...]
    distances: int
    scale_error_pct: float | None = None
    scale_error_se_pct: float | None = None
    offset_mm: float | None = None
    offset_se_mm: float | None = None
    residual_se_pct: float | None = None
    pose_se_pct: float | None = None
    note: str | None = None

    def to_json(self) -> dict[str, Any]:
        """The fit as a JSON object (``compare --json``-style keys)."""
        return {"column": self.column, "samples": list(self.samples), "true_range_mm": list(self.true_range_mm),
                "measured_range_mm": list(self.measured_range_mm), "range_se_mm": list(self.range_se_mm),
                "distances": self.distances, "scale_error_pct": self.scale_error_pct,
                "scale_error_se_pct": self.scale_error_se_pct, "offset_mm": self.offset_mm,
                "offset_se_mm": self.offset_se_mm, "residual_se_pct": self.residual_se_pct,
                "pose_se_pct": self.pose_se_pct, "note": self.note}


def _number(value: Any) -> float | None:
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value) \
        else None


def _points(records: Sequence[Record]) -> list[tuple[float, float, float, str]]:
    """``(r_true, r_meas, se, name)`` of the records that have the three numbers, in range order."""
    out = []
    for r in records:
        a = r.data.get("metrics", {}).get("absolute") if r.ok else None
        if not isinstance(a, Mapping):
            continue
        t, bias, se = _number(a.get("range_mm")), _number(a.get("bias_mm")), _number(a.get("bias_se_mm"))
        if t is not None and bias is not None and se is not None:
            out.append((t, t + bias, se, f"{r.fixture}/{r.sample}" if r.sample else r.fixture))
    return sorted(out)


def _distinct(ranges: Sequence[float]) -> int:
    """Clusters of sorted ranges: a new one where the gap exceeds DISTINCT_FRACTION of the range."""
    return sum(1 for k, r in enumerate(ranges) if k == 0 or r - ranges[k - 1] > DISTINCT_FRACTION * r)


def _fit(column: str, pts: list[tuple[float, float, float, str]], tolerances: Tolerances) -> DepthScaleFit:
    t = np.array([p[0] for p in pts])
    m = np.array([p[1] for p in pts])
    se = np.array([p[2] for p in pts])
    base = DepthScaleFit(column=column, samples=tuple(p[3] for p in pts), true_range_mm=tuple(t.tolist()),
                         measured_range_mm=tuple(m.tolist()), range_se_mm=tuple(se.tolist()),
                         distances=_distinct(t.tolist()))
    if base.distances < MIN_DISTANCES:
        return replace(base, note=f"no depth scale: it needs captures at {MIN_DISTANCES} or more distances (ranges "
                                  f"more than {100 * DISTINCT_FRACTION:g} % apart); {base.distances} found")
    a, b, res_a, res_b = line_fit(t, m)
    w = (t - t.mean()) / float(np.sum((t - t.mean()) ** 2))
    c = 1.0 / len(t) - t.mean() * w
    pose_a, pose_b = float(np.sqrt(np.sum(w**2 * se**2))), float(np.sqrt(np.sum(c**2 * se**2)))
    se_a = max(res_a, pose_a)  # one dof: the scatter alone can be small by chance
    se_b = max(res_b, pose_b)
    scale, note = 100.0 * (a - 1.0), None
    bound = float(tolerances.absolute_max_se_pct)
    if not 100.0 * se_a <= bound:
        note = (f"depth scale withheld: its standard error is {100 * se_a:.3g} %, above {bound:g} % (it would read "
                f"{scale:+.3g} %); capture over a wider range of distances")
    return replace(base, scale_error_pct=scale if note is None else None, scale_error_se_pct=100.0 * se_a,
                   offset_mm=b if note is None else None, offset_se_mm=se_b, residual_se_pct=100.0 * res_a,
                   pose_se_pct=100.0 * pose_a, note=note)


def depth_scale_fits(records: Iterable[Record], by: str, columns: Sequence[str] | None = None,
                     tolerances: Tolerances = DEFAULT_TOLERANCES) -> tuple[DepthScaleFit, ...]:
    """The depth-scale fit of each value of the group field ``by`` that has absolute figures.

    Parameters
    ----------
    records : iterable of Record
    by : str
        The column field of the comparison.
    columns : sequence of str, optional
        The order of the columns (the comparison's); sorted otherwise.
    tolerances : Tolerances
        ``absolute_max_se_pct``.

    Returns
    -------
    tuple of DepthScaleFit
        In the columns' order; columns without a single capture with absolute
        figures are left out.
    """
    groups: dict[str, list[Record]] = {}
    for r in records:
        groups.setdefault(str(r.groups.get(by, "")), []).append(r)
    out = []
    for col in (list(columns) if columns is not None else sorted(groups)):
        pts = _points(groups.get(col, []))
        if pts:
            out.append(_fit(col, pts, tolerances))
    return tuple(out)


def _text(value: float | None, se: float | None, unit: str) -> str:
    if value is None:
        return "withheld" if se is not None else "-"
    return f"{value:+.3f} ± {se:.3f}{unit}"


def markdown_lines(fits: Sequence[DepthScaleFit], by: str) -> list[str]:
    """The fits as a Markdown section (empty when there are none)."""
    if not fits:
        return []
    out = ["Depth scale over distance (measured against true range, least squares)", "",
           f"| {by} | captures | distances | range, mm | depth_scale_error_pct | offset_mm | note |",
           "|---|---:|---:|---|---:|---:|---|"]
    for f in fits:
        span = f"{min(f.true_range_mm):.0f} to {max(f.true_range_mm):.0f}"
        out.append(f"| {f.column.replace('|', chr(92) + '|')} | {len(f.samples)} | {f.distances} | {span} | "
                   f"{_text(f.scale_error_pct, f.scale_error_se_pct, ' %')} | "
                   f"{_text(f.offset_mm, f.offset_se_mm, ' mm')} | {f.note or ''} |")
    return out


def html_section(fits: Sequence[DepthScaleFit], by: str) -> str:
    """The fits as an HTML table (empty when there are none)."""
    if not fits:
        return ""
    e = html.escape
    rows = "".join(
        f"<tr><td>{e(f.column)}</td><td>{len(f.samples)}</td><td>{f.distances}</td>"
        f"<td>{min(f.true_range_mm):.0f} to {max(f.true_range_mm):.0f}</td>"
        f"<td>{e(_text(f.scale_error_pct, f.scale_error_se_pct, ' %'))}</td>"
        f"<td>{e(_text(f.offset_mm, f.offset_se_mm, ' mm'))}</td><td>{e(f.note or '')}</td></tr>" for f in fits)
    return (f'<table class="compare" id="depth-scale"><caption>Depth scale over distance (measured against true '
            f"range, least squares)</caption><thead><tr><th>{e(by)}</th><th>captures</th><th>distances</th>"
            f"<th>range, mm</th><th>depth_scale_error_pct</th><th>offset_mm</th><th>note</th></tr></thead>"
            f"<tbody>{rows}</tbody></table>")
