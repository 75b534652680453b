"""The report's pictures, as PNG bytes: overlays drawn with OpenCV, plots with matplotlib (Agg).

Nothing here reads files; :mod:`depthfix.campaign.report` gathers the inputs.
Pixel coordinates follow OpenCV (integer pixels are pixel centres). The drawings
on the image itself (:func:`project`, :class:`View`, :func:`view_for`,
:func:`overlay_png`, :func:`error_raster`) live in :mod:`depthfix.campaign.overlays`
and are exported here too.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from depthfix.campaign.depthscale import DepthScaleFit
from depthfix.campaign.overlays import View, error_raster, overlay_png, project, view_for
from depthfix.evaluator import catalog
from depthfix.evaluator.errorsply import ERROR_COLOUR_LIMIT_MM

__all__ = [
    "ERROR_MAP_LIMIT_MM",
    "HISTOGRAM_PERCENTILE",
    "Histogram",
    "View",
    "axis_label",
    "depth_scale_png",
    "error_map_png",
    "error_raster",
    "feature_bars_png",
    "frame_strip_png",
    "histogram",
    "histogram_png",
    "img_tag",
    "metric_vs_group_png",
    "metric_vs_size_png",
    "mtf_png",
    "overlay_png",
    "png_bytes",
    "project",
    "pyplot",
    "sigma_map_png",
    "view_for",
]

ERROR_MAP_LIMIT_MM = ERROR_COLOUR_LIMIT_MM
"""Where the signed-error colours saturate, mm: errors.ply's own limit, so the report's map and the cloud in
CloudCompare agree."""
HISTOGRAM_PERCENTILE = 99.5
"""The error histogram spans +-this percentile of |error|; the points beyond are counted, not drawn."""


def pyplot():
    """The pyplot module of matplotlib on the Agg backend (imported on first use: the report's plots only)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def axis_label(metric: str) -> str:
    """A plot axis for a registry metric: its name and the registry's unit, ``density_px_per_mm2, 1/mm²``."""
    return f"{metric}, {catalog.metric(metric).unit}"


def png_bytes(fig) -> bytes:
    """A matplotlib figure as PNG bytes (100 dpi, tight), the figure closed."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    pyplot().close(fig)
    return buf.getvalue()


def img_tag(png: bytes, alt: str) -> str:
    """An HTML ``<img>`` holding ``png`` inline (base64), with ``alt`` text."""
    import base64
    import html

    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{base64.b64encode(png).decode("ascii")}">'


def _overlay_png(color: np.ndarray, values: np.ndarray, view: View, *, cmap: str, vmin: float, vmax: float,
                 extend: str, label: str) -> bytes:
    """A per-pixel map laid over the (grey) image, cropped to ``view``, with a colour bar."""
    plt = pyplot()
    gray = color if color.ndim == 2 else cv2.cvtColor(color, cv2.COLOR_RGB2GRAY)
    part = gray[view.y0:view.y1, view.x0:view.x1]
    extent = (view.x0 - 0.5, view.x1 - 0.5, view.y1 - 0.5, view.y0 - 0.5)
    aspect = (view.y1 - view.y0) / max(1, view.x1 - view.x0)
    fig, ax = plt.subplots(figsize=(9, 9 * aspect + 0.4))
    ax.imshow(part, cmap="gray", vmin=0, vmax=255, extent=extent, interpolation="nearest", alpha=0.6)
    im = ax.imshow(np.ma.masked_invalid(values), cmap=cmap, vmin=vmin, vmax=vmax, extent=extent,
                   interpolation="nearest")
    cb = fig.colorbar(im, ax=ax, fraction=0.04, pad=0.02, extend=extend)
    cb.set_label(label)
    ax.set_xlabel("u, px")
    ax.set_ylabel("v, px")
    return png_bytes(fig)


def error_map_png(color: np.ndarray, raster_mm: np.ndarray, view: View, limit_mm: float) -> bytes:
    """The signed-error map laid over the (grey) image, with a colour bar in mm."""
    return _overlay_png(color, raster_mm[view.y0:view.y1, view.x0:view.x1], view, cmap="RdBu_r", vmin=-limit_mm,
                        vmax=limit_mm, extend="both", label="signed error, mm (+ in front of the surface)")


@dataclass(frozen=True)
class Histogram:
    """The binned signed errors the report draws.

    Attributes
    ----------
    edges_mm : (bins + 1,) float, mm
        Symmetric about 0, spanning ``+-limit_mm``.
    counts : (bins,) int
        Points per bin; points beyond the span are in no bin.
    limit_mm : float, mm
        The span: the ``percentile`` of |error| (at least 0.001 mm).
    below, above : int
        Points beyond ``-limit_mm`` and ``+limit_mm``, not drawn.
    percentile : float
    """

    edges_mm: np.ndarray
    counts: np.ndarray
    limit_mm: float
    below: int
    above: int
    percentile: float

    @property
    def clipped(self) -> int:
        """Points beyond the span on either side."""
        return self.below + self.above

    def note(self) -> str:
        """What the plot leaves out, in words (empty when nothing is left out).

        >>> h = histogram(np.array([-5.0, -0.1, 0.0, 0.1, 0.2, 7.0]), bins=4, percentile=50.0)
        >>> round(h.limit_mm, 9), h.below, h.above, int(h.counts.sum())
        (0.15, 1, 2, 3)
        >>> h.note()
        '3 of 6 points (50%) lie beyond ±0.15 mm (the 50th percentile of |error|) and are not drawn: 1 below, 2 above'
        """
        n = int(self.counts.sum()) + self.clipped
        if not self.clipped:
            return ""
        return (f"{self.clipped} of {n} points ({100 * self.clipped / n:.2g}%) lie beyond ±{self.limit_mm:.3g} mm "
                f"(the {self.percentile:g}th percentile of |error|) and are not drawn: {self.below} below, "
                f"{self.above} above")


def histogram(signed_mm: np.ndarray, bins: int = 81, percentile: float = HISTOGRAM_PERCENTILE) -> Histogram:
    """Bin the finite signed errors over +-the ``percentile`` of |error|, counting the points beyond.

    Parameters
    ----------
    signed_mm : (n,) float, mm
    bins : int
    percentile : float
        In (0, 100].

    Returns
    -------
    Histogram
    """
    e = np.asarray(signed_mm, float)
    e = e[np.isfinite(e)]
    lim = max(float(np.percentile(np.abs(e), percentile)), 1e-3) if len(e) else 1.0
    counts, edges = np.histogram(e[np.abs(e) <= lim], bins=bins, range=(-lim, lim))
    return Histogram(edges_mm=edges, counts=counts, limit_mm=lim, below=int(np.count_nonzero(e < -lim)),
                     above=int(np.count_nonzero(e > lim)), percentile=percentile)


def histogram_png(hist: Histogram, rmse_mm: float | None, bias_mm: float | None) -> bytes:
    """The histogram of signed errors, with the bias and +-RMSE marked and the points left out stated on it."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.6))
    ax.stairs(hist.counts, hist.edges_mm, fill=True, color="#4a7ab5")
    if bias_mm is not None:
        ax.axvline(bias_mm, color="k", lw=1.2, label=f"bias {bias_mm:.3f} mm")
    if rmse_mm is not None:
        for s in (-1, 1):
            ax.axvline(s * rmse_mm, color="#c0392b", lw=1, ls="--", label=f"±RMSE {rmse_mm:.3f} mm" if s > 0 else None)
    ax.set_xlim(-hist.limit_mm, hist.limit_mm)
    ax.set_xlabel("signed error, mm (+ in front of the surface)")
    ax.set_ylabel("points")
    if hist.clipped:
        ax.set_title(f"not drawn: {hist.below} points below -{hist.limit_mm:.3g} mm, {hist.above} above "
                     f"+{hist.limit_mm:.3g} mm ({hist.percentile:g}th percentile of |error|)", fontsize=8)
    ax.legend(loc="upper right", fontsize=8)
    return png_bytes(fig)


def mtf_png(period_mm: Sequence[float], modulation: Sequence[float], modulation_se: Sequence[float],
            mtf50_period_mm: float | None, nyquist_period_mm: float | None) -> bytes:
    """The Siemens star's depth MTF: modulation against period, the 0.5 line, the MTF50 and Nyquist periods."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.6))
    p, m, se = (np.asarray(v, float) for v in (period_mm, modulation, modulation_se))
    ax.errorbar(p, m, yerr=se, fmt="o-", ms=3, lw=1, color="#2e86c1", label="M(period), ± standard error")
    ax.axhline(0.5, color="k", lw=0.8, ls=":")
    if mtf50_period_mm is not None:
        ax.axvline(mtf50_period_mm, color="#c0392b", lw=1.2, label=f"MTF50 period {mtf50_period_mm:.2f} mm")
    if nyquist_period_mm is not None:
        ax.axvline(nyquist_period_mm, color="#7f8c8d", lw=1, ls="--", label=f"Nyquist 2z/f {nyquist_period_mm:.2f} mm")
    ax.set_xlim(left=0)
    ax.set_ylim(min(-0.05, float(np.nanmin(m, initial=0.0)) - 0.05), 1.15)
    ax.set_xlabel("period 2πr/N, mm (the sector width is half)")
    ax.set_ylabel("modulation M = A / (2h/π)")
    ax.legend(loc="lower right", fontsize=8)
    return png_bytes(fig)


def feature_bars_png(labels: Sequence[str], rmse_mm: Sequence[float | None],
                     density: Sequence[float | None]) -> bytes:
    """Per-feature bars of ``rmse_mm`` and ``density_px_per_mm2`` (units from the registry)."""
    plt = pyplot()
    x = np.arange(len(labels))
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, values, title, color in ((axes[0], rmse_mm, axis_label("rmse_mm"), "#c0392b"),
                                     (axes[1], density, axis_label("density_px_per_mm2"), "#2e86c1")):
        v = np.array([np.nan if a is None else a for a in values], float)
        ax.bar(x, np.nan_to_num(v), color=color)
        ax.set_xticks(x, labels, rotation=30, ha="right", fontsize=8)
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return png_bytes(fig)


def metric_vs_group_png(metric: str, fixtures: Sequence[str], columns: Sequence[str],
                        medians: Mapping[tuple[str, str], float | None],
                        spreads: Mapping[tuple[str, str], tuple[float, float]]) -> bytes:
    """Grouped bars: one group of bars per fixture, one bar per column, whiskers from min to max sample."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(max(6, 1.6 * len(fixtures) + 2), 3.8))
    width = 0.8 / max(1, len(columns))
    x = np.arange(len(fixtures))
    for j, col in enumerate(columns):
        med = np.array([np.nan if medians.get((f, col)) is None else medians[(f, col)] for f in fixtures], float)
        lo = np.array([spreads.get((f, col), (np.nan, np.nan))[0] for f in fixtures], float)
        hi = np.array([spreads.get((f, col), (np.nan, np.nan))[1] for f in fixtures], float)
        err = np.vstack((np.nan_to_num(med - lo), np.nan_to_num(hi - med)))
        ax.bar(x + (j - (len(columns) - 1) / 2) * width, np.nan_to_num(med), width, yerr=err, capsize=3, label=col)
    ax.set_xticks(x, fixtures, fontsize=9)
    ax.set_ylabel(axis_label(metric))
    ax.set_title(f"{metric}: median over samples (whiskers: min to max)", fontsize=10)
    ax.legend(fontsize=8)
    return png_bytes(fig)


def metric_vs_size_png(metric: str, panels: Sequence[tuple[str, str, Mapping[str, tuple[list[float], list[float]]]]]
                       ) -> bytes:
    """One panel per fixture: the metric's median against feature size or angle, one line per column.

    Parameters
    ----------
    metric : str
    panels : sequence of (fixture, size name, {column: (sizes, medians)})
    """
    plt = pyplot()
    n = max(1, len(panels))
    fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 3.6), squeeze=False)
    for ax, (fixture, size_name, lines) in zip(axes[0], panels, strict=False):
        for col, (xs, ys) in lines.items():
            ax.plot(xs, ys, marker="o", label=col)
        ax.set_xlabel({"radius_mm": "cylinder radius, mm", "diameter_mm": "sphere diameter, mm",
                       "angle_deg": "plate angle, degrees"}.get(size_name, size_name))
        ax.set_ylabel(axis_label(metric))
        ax.set_title(fixture, fontsize=10)
        ax.legend(fontsize=8)
    fig.tight_layout()
    return png_bytes(fig)


def depth_scale_png(fits: Sequence[DepthScaleFit], by: str) -> bytes:
    """Range error against true range, one series per column, with its fitted line (:mod:`.depthscale`).

    The error ``r_meas - r_true`` is drawn rather than ``r_meas`` itself, so a
    1 % slope is visible: the line is ``(a - 1) r + b``; whiskers are each
    capture's ``bias_se_mm``.
    """
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    for f in fits:
        t, m = np.array(f.true_range_mm), np.array(f.measured_range_mm)
        if f.scale_error_pct is not None and f.offset_mm is not None:
            label = f"{f.column}: {f.scale_error_pct:+.2f} ± {f.scale_error_se_pct:.2f} %"
        else:
            label = f"{f.column}: depth scale withheld" if f.scale_error_se_pct is not None else f.column
        bars = ax.errorbar(t, m - t, yerr=np.array(f.range_se_mm), fmt="o", capsize=3, label=label)
        if f.scale_error_pct is not None and f.offset_mm is not None:
            x = np.linspace(t.min(), t.max(), 2)
            ax.plot(x, f.scale_error_pct / 100.0 * x + f.offset_mm, color=bars[0].get_color(), lw=1)
    ax.axhline(0.0, color="#888", lw=0.6)
    ax.set_xlabel("true range (colour-only pose), mm")
    ax.set_ylabel("measured - true range, mm")
    ax.set_title(f"Depth scale by {by}: range error against range", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return png_bytes(fig)


def sigma_map_png(color: np.ndarray, sigma_mm: np.ndarray, view: View) -> bytes:
    """A sequence's per-pixel temporal sigma laid over the (grey) image, with a colour bar in mm.

    The colours run from 0 to the 99th percentile of the finite values (at least 0.01 mm), saturating above.
    """
    sig = sigma_mm[view.y0:view.y1, view.x0:view.x1]
    finite = sig[np.isfinite(sig)]
    top = max(float(np.percentile(finite, 99)) if len(finite) else 0.0, 0.01)
    return _overlay_png(color, sig, view, cmap="viridis", vmin=0.0, vmax=top, extend="max",
                        label="temporal sigma, mm (per pixel, over the frames)")


def frame_strip_png(index: Sequence[int], rmse_mm: Sequence[float | None], failed: Sequence[int],
                    median_frame_rmse_mm: float | None) -> bytes:
    """RMSE of each frame of a sequence, failed frames marked, the temporal-median frame's RMSE as a line."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(9, 2.6))
    x = np.asarray(index, float)
    y = np.array([np.nan if v is None else v for v in rmse_mm], float)
    ax.plot(x, y, marker="o", ms=3, lw=1, color="#4a7ab5", label="each frame")
    if median_frame_rmse_mm is not None:
        ax.axhline(median_frame_rmse_mm, color="#c0392b", lw=1, ls="--",
                   label=f"temporal-median frame {median_frame_rmse_mm:.3f} mm")
    for k in failed:
        ax.axvline(k, color="#999999", lw=0.8, ls=":")
    if len(failed):
        ax.plot([], [], color="#999999", ls=":", label=f"failed frames ({len(failed)})")
    ax.set_xlabel("frame")
    ax.set_ylabel(axis_label("rmse_mm"))
    ax.legend(fontsize=8, loc="best")
    return png_bytes(fig)
