"""A distance campaign: each metric against the camera's distance in mm, and the fitted noise model σ(z) = a + b z².

Captures of one camera (a column of ``compare``, ``--by``) and one fixture
at several distances form one series. The distance of a capture is read from
its own result (``registration.distance_mm``: the camera centre to the
backplate's front face along the optical axis, under the registered pose),
never from a folder label, so ``d610`` and ``610mm`` and a capture taken at
605 mm all land where they were taken.

The noise model is fitted to each series' per-capture headline ``rmse_mm``
(a sequence's: the median over its frames, what one frame gives):

``rmse(z) ≈ a + b z²``
    ordinary least squares of ``rmse_mm`` on ``x = z²``
    (:func:`depthfix.evaluator.metrology.absolute.line_fit`), ``z`` in mm, so ``a`` is
    in mm and ``b`` in 1/mm. ``a`` is the floor a close camera cannot beat
    (the systematic error left in the RMSE); ``b z²`` is a stereo camera's
    disparity noise, which grows with the square of the range.
standard errors
    from the scatter about the fit, ``n - 2`` degrees of freedom (the
    per-capture RMSE has no standard error of its own to carry).
rules
    a series is fitted when it has captures at
    :data:`~depthfix.campaign.depthscale.MIN_DISTANCES` or more distinct
    distances (as the depth-scale fit: more than ``DISTINCT_FRACTION`` apart),
    which leaves at least one degree of freedom; :func:`noise_fit` called on
    two captures gives the coefficients with null standard errors and a note.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from depthfix.campaign.comparison import RESULT_FIELDS, UNKNOWN
from depthfix.campaign.depthscale import DISTINCT_FRACTION, MIN_DISTANCES
from depthfix.campaign.results import Record
from depthfix.evaluator import catalog
from depthfix.evaluator.metrology.absolute import line_fit

__all__ = ["DISTANCE_METRICS", "NOISE_METRIC", "DistanceSeries", "NoiseFit", "distance_of", "distance_png",
           "distance_series", "has_distances", "html_table", "lines_for", "noise_fit"]

DISTANCE_METRICS = ("rmse_mm", "bias_mm", "density_px_per_mm2")
"""The metrics plotted against distance (names of :mod:`depthfix.evaluator.catalog`)."""
NOISE_METRIC = "rmse_mm"
"""The per-capture figure σ(z) = a + b z² is fitted to."""


@dataclass(frozen=True)
class NoiseFit:
    """``rmse_mm(z) ≈ a + b z²`` over one series (see the module docstring).

    Attributes
    ----------
    a_mm, b_per_mm : float
        The coefficients (``z`` in mm).
    a_se_mm, b_se_per_mm : float or None
        Their standard errors (``n - 2`` dof); null with no degree of freedom.
    n : int
        Captures fitted.
    note : str or None
    """

    a_mm: float
    b_per_mm: float
    a_se_mm: float | None
    b_se_per_mm: float | None
    n: int
    note: str | None = None

    def at(self, z_mm: np.ndarray) -> np.ndarray:
        """The model at distances ``z_mm`` (any shape, mm), mm."""
        z = np.asarray(z_mm, dtype=float)
        return self.a_mm + self.b_per_mm * z * z

    def to_json(self) -> dict[str, Any]:
        """The fit as a JSON object."""
        return {"metric": NOISE_METRIC, "model": "a + b z^2", "a_mm": self.a_mm, "a_se_mm": self.a_se_mm,
                "b_per_mm": self.b_per_mm, "b_se_per_mm": self.b_se_per_mm, "n": self.n, "note": self.note}


@dataclass(frozen=True)
class DistanceSeries:
    """One column's captures of one fixture, in distance order.

    Attributes
    ----------
    column : str
        The ``--by`` value (a camera...).
    fixture : str
    samples : tuple of str
    distance_mm : (n,) tuple of float, mm
    values : mapping
        ``{metric: (n,) tuple of float or None}`` for each of :data:`DISTANCE_METRICS`.
    distances : int
        Distinct distances (ranges more than ``DISTINCT_FRACTION`` apart).
    fit : NoiseFit or None
        None with fewer than ``MIN_DISTANCES`` distinct distances.
    """

    column: str
    fixture: str
    samples: tuple[str, ...]
    distance_mm: tuple[float, ...]
    values: Mapping[str, tuple[float | None, ...]]
    distances: int
    fit: NoiseFit | None


def distance_of(record: Record) -> float | None:
    """A result's camera distance, mm (``registration.distance_mm``), or None."""
    reg = record.data.get("registration") if record.ok else None
    v = reg.get("distance_mm") if isinstance(reg, Mapping) else None
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) else None


def _distinct(z: Sequence[float]) -> int:
    return sum(1 for k, r in enumerate(z) if k == 0 or r - z[k - 1] > DISTINCT_FRACTION * r)


def noise_fit(distance_mm: Sequence[float], rmse_mm: Sequence[float]) -> NoiseFit:
    """Least squares of ``rmse_mm`` on ``distance_mm²``: ``rmse ≈ a + b z²``.

    Parameters
    ----------
    distance_mm, rmse_mm : (n,) float, mm
        n >= 2 with at least two distinct distances.

    Returns
    -------
    NoiseFit

    >>> f = noise_fit([400.0, 600.0, 800.0], [0.1 + 1e-6 * z * z for z in (400.0, 600.0, 800.0)])
    >>> round(f.a_mm, 9), round(f.b_per_mm * 1e6, 9), f.n
    (0.1, 1.0, 3)
    """
    z, y = np.asarray(distance_mm, dtype=float), np.asarray(rmse_mm, dtype=float)
    b, a, se_b, se_a = line_fit(z * z, y)
    if not (math.isfinite(se_a) and math.isfinite(se_b)):
        return NoiseFit(a, b, None, None, len(z), note="no standard error: two captures fix the curve exactly")
    return NoiseFit(a, b, se_a, se_b, len(z))


def _series(column: str, fixture: str, recs: list[Record]) -> DistanceSeries | None:
    pts = sorted(((d, r.sample, r) for r in recs if (d := distance_of(r)) is not None), key=lambda p: p[:2])
    if not pts:
        return None
    z = [p[0] for p in pts]
    values = {m: tuple(catalog.value_of(p[2].data, m) for p in pts) for m in DISTANCE_METRICS}
    distinct = _distinct(z)
    fit = None
    if distinct >= MIN_DISTANCES:
        zs = [zi for zi, v in zip(z, values[NOISE_METRIC], strict=True) if v is not None]
        ys = [v for v in values[NOISE_METRIC] if v is not None]
        if _distinct(zs) >= MIN_DISTANCES:
            fit = noise_fit(zs, ys)
    return DistanceSeries(column=column, fixture=fixture, samples=tuple(p[1] for p in pts), distance_mm=tuple(z),
                          values=values, distances=distinct, fit=fit)


def distance_series(records: Iterable[Record], by: str, columns: Sequence[str] | None = None
                    ) -> tuple[DistanceSeries, ...]:
    """Every (fixture, column) series of the evaluated captures, fixtures in name order, columns in ``columns``'.

    Parameters
    ----------
    records : iterable of Record
    by : str
        The column field (a group field of the records, or ``device``/``preset``
        as :func:`~depthfix.campaign.comparison.compare` adds them).
    columns : sequence of str, optional
        The columns' order (default: sorted).

    Returns
    -------
    tuple of DistanceSeries
        Those with at least one capture that has a distance.
    """
    groups: dict[tuple[str, str], list[Record]] = {}
    for r in records:
        col = (getattr(r, by) or UNKNOWN) if by in RESULT_FIELDS and by not in r.groups else str(r.groups.get(by, ""))
        groups.setdefault((r.fixture, col), []).append(r)
    order = list(columns) if columns is not None else sorted({c for _, c in groups})
    out = []
    for fixture in sorted({f for f, _ in groups}):
        for col in order:
            s = _series(col, fixture, groups.get((fixture, col), []))
            if s is not None:
                out.append(s)
    return tuple(out)


def has_distances(series: Sequence[DistanceSeries]) -> bool:
    """True when some series spans ``MIN_DISTANCES`` or more distinct distances (a distance campaign)."""
    return any(s.distances >= MIN_DISTANCES for s in series)


def lines_for(series: Sequence[DistanceSeries], fixture: str, metric: str
              ) -> dict[str, tuple[list[float], list[float]]]:
    """What the distance plot draws for ``fixture`` and ``metric``: ``{column: (distances mm, values)}``.

    Captures without the value are left out of their line.
    """
    out = {}
    for s in series:
        if s.fixture != fixture:
            continue
        pts = [(z, v) for z, v in zip(s.distance_mm, s.values[metric], strict=True) if v is not None]
        if pts:
            out[s.column] = ([p[0] for p in pts], [p[1] for p in pts])
    return out


def _fit_label(column: str, f: NoiseFit) -> str:
    if f.a_se_mm is None or f.b_se_per_mm is None:
        return f"{column}: a = {f.a_mm:.3g} mm, b = {f.b_per_mm:.3g} 1/mm"
    return (f"{column}: a = {f.a_mm:.3g} ± {f.a_se_mm:.2g} mm, "
            f"b = {f.b_per_mm:.3g} ± {f.b_se_per_mm:.2g} 1/mm")


def distance_png(series: Sequence[DistanceSeries]) -> bytes:
    """One row of panels per fixture: each of :data:`DISTANCE_METRICS` against distance (mm), a line per column.

    The ``rmse_mm`` panel also draws each column's fitted ``a + b z²`` (dashed), its coefficients in the legend.
    """
    from depthfix.campaign.figures import axis_label, png_bytes, pyplot

    plt = pyplot()
    fixtures = list(dict.fromkeys(s.fixture for s in series))
    fig, axes = plt.subplots(len(fixtures), len(DISTANCE_METRICS), figsize=(5.0 * len(DISTANCE_METRICS),
                             3.6 * len(fixtures)), squeeze=False)
    for row, fixture in zip(axes, fixtures, strict=True):
        for ax, metric in zip(row, DISTANCE_METRICS, strict=True):
            for k, (col, (xs, ys)) in enumerate(lines_for(series, fixture, metric).items()):
                colour = f"C{k % 10}"
                fit = next((s.fit for s in series if s.fixture == fixture and s.column == col), None)
                fitted = metric == NOISE_METRIC and fit is not None
                ax.plot(xs, ys, marker="o", ls="none" if fitted else "-", color=colour, label=col)
                if fitted:
                    z = np.linspace(min(xs), max(xs), 50)
                    ax.plot(z, fit.at(z), ls="--", lw=1, color=colour, label=_fit_label(col, fit))
            if metric == NOISE_METRIC:  # room above the lines for the legend with the coefficients
                lo, hi = ax.get_ylim()
                ax.set_ylim(lo, hi + 0.5 * (hi - lo))
            if metric == "bias_mm":
                ax.axhline(0.0, color="#888", lw=0.6)
            ax.set_xlabel("distance, mm (registered pose)")
            ax.set_ylabel(axis_label(metric))
            ax.set_title(f"{fixture}: {metric}", fontsize=10)
            ax.legend(fontsize=7, loc="upper left" if metric == NOISE_METRIC else "best")
    fig.tight_layout()
    return png_bytes(fig)


def _se(value: float | None, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}g}"


def html_table(series: Sequence[DistanceSeries], by: str) -> str:
    """The noise-model fits as an HTML table (``id="noise-model"``), one row per series with a fit."""
    import html

    e = html.escape
    rows = "".join(
        f'<tr data-column="{e(s.column)}" data-fixture="{e(s.fixture)}"><td>{e(s.column)}</td><td>{e(s.fixture)}</td>'
        f"<td>{s.fit.n}</td><td>{s.distances}</td><td>{min(s.distance_mm):.0f} to {max(s.distance_mm):.0f}</td>"
        f'<td class="num" data-value="{s.fit.a_mm!r}">{s.fit.a_mm:.4g}</td><td class="num">{_se(s.fit.a_se_mm)}</td>'
        f'<td class="num" data-value="{s.fit.b_per_mm!r}">{s.fit.b_per_mm:.4g}</td>'
        f'<td class="num">{_se(s.fit.b_se_per_mm)}</td><td>{e(s.fit.note or "")}</td></tr>'
        for s in series if s.fit is not None)
    return ('<table class="metrics" id="noise-model"><caption>Noise model rmse_mm(z) = a + b·z², least squares on '
            "each capture's rmse_mm, z the registered distance in mm</caption><thead><tr>"
            f"<th>{e(by)}</th><th>fixture</th><th>captures</th><th>distances</th><th>distance, mm</th>"
            "<th>a, mm</th><th>se(a), mm</th><th>b, 1/mm</th><th>se(b), 1/mm</th><th>note</th></tr></thead>"
            f"<tbody>{rows}</tbody></table>")
