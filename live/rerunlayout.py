"""The Rerun layout of a live run or of ``depthfix view``: the blueprint, legends and label placement.

:func:`live_blueprint` is the one layout every ``.rrd`` depthfix writes
carries (sent by :class:`~depthfix.live.rerunview.RerunSink`): the colour
image with its overlays large, below it the depth, signed-error and
temporal-sigma images; on the right the 3D
view of the fixture, one plot of every feature's RMSE (with tabs for bias,
density and completeness by feature) and the totals, one small plot each.
The entity paths it shows are the ones :mod:`depthfix.live.rerunview` logs
(see there).

Rerun draws no colour bar for an image, so each colour-mapped pane carries
a legend (:func:`legend_points`): a column of labelled points in the image's
own coordinates, coloured as the map colours those values. Labels of the
features are placed with :func:`place_labels` so that no two label boxes
overlap (:func:`label_box`: a label of ``n`` characters is ``(0.6 n + 0.5) h``
wide and ``h`` high, ``h`` its height with padding in image pixels).

>>> centres = place_labels([(10.0, 10.0), (12.0, 10.0)], ["cyl-r1", "cyl-r2"], 8.0)
>>> [(round(x), round(y)) for x, y in centres]
[(10, 10), (12, 18)]
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["FEATURE_PALETTE", "LABEL_WIDTH_PER_CHAR", "TOTALS", "colormap_rgb", "feature_color", "label_box",
           "legend_points", "live_blueprint", "place_labels"]

TOTALS = (("rmse_mm", "total RMSE (mm)"), ("bias_mm", "total bias (mm)"),
          ("density_px_per_mm2", "density (1/mm²)"), ("fill_rate", "fill rate"),
          ("registration_rms_mm", "registration RMS (mm)"), ("temporal_sigma_mm", "temporal σ (mm)"))
"""The totals plotted, ``(entity name under metrics/total, pane title)``."""

BY_FEATURE = (("rmse_mm", "RMSE by feature (mm)"), ("bias_mm", "bias by feature (mm)"),
              ("density_px_per_mm2", "density by feature (1/mm²)"), ("completeness", "completeness by feature"))

FEATURE_PALETTE = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
                   (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207))
"""Matplotlib's ``tab10``: one colour a feature, the same in the plots and the image labels."""

LABEL_WIDTH_PER_CHAR = 0.6
"""A label's width per character, in units of the font height (a sans-serif font's advance)."""


def feature_color(i: int) -> tuple[int, int, int]:
    """The ``i``-th feature's colour (``FEATURE_PALETTE``, cycled)."""
    return FEATURE_PALETTE[i % len(FEATURE_PALETTE)]


def colormap_rgb(t: np.ndarray, name: str) -> np.ndarray:
    """(n, 3) uint8 RGB of OpenCV's colour map ``name`` (``"turbo"``, ``"viridis"``) at t in [0, 1]."""
    import cv2

    code = {"turbo": cv2.COLORMAP_TURBO, "viridis": cv2.COLORMAP_VIRIDIS}[name]
    idx = np.rint(np.clip(np.asarray(t, float).ravel(), 0.0, 1.0) * 255).astype(np.uint8)
    return cv2.applyColorMap(idx.reshape(-1, 1), code).reshape(-1, 3)[:, ::-1].copy()


def label_box(x: float, y: float, text: str, height: float) -> tuple[float, float, float, float]:
    """``(x0, y0, x1, y1)`` of a label centred on ``(x, y)``, as Rerun draws a point's label.

    ``height`` is the label's height with its background's padding; the width
    is ``LABEL_WIDTH_PER_CHAR * height`` a character plus half a height of padding.
    """
    w = LABEL_WIDTH_PER_CHAR * height * len(text) + height / 2
    return x - w / 2, y - height / 2, x + w / 2, y + height / 2


def _overlaps(a: Sequence[float], b: Sequence[float]) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def place_labels(anchors: Sequence[tuple[float, float]], texts: Sequence[str], height: float,
                 taken: Sequence[Sequence[float]] = ()) -> list[tuple[float, float]]:
    """Positions for labels near their anchors such that no two boxes (:func:`label_box`) overlap.

    Each label, in the order given, takes the first free position of its
    anchor shifted by 0, +1, -1, +2, -2... label heights vertically.
    Positions are label centres (:func:`label_box`).

    Parameters
    ----------
    anchors : (n, 2) float, px
        Where each label would like to be (its centre).
    texts : n str
    height : float, px
        The font height in image pixels.
    taken : boxes, optional
        ``(x0, y0, x1, y1)`` already occupied (the marker ids).

    Returns
    -------
    list of (x, y)
        Centres.
    """
    boxes = [tuple(b) for b in taken]
    out = []
    for (x, y), text in zip(anchors, texts, strict=True):
        for k in range(4 * len(texts) + 4):
            step = (k + 1) // 2 * (1 if k % 2 else -1) if k else 0
            box = label_box(x, y + step * height, text, height)
            if not any(_overlaps(box, b) for b in boxes):
                break
        boxes.append(box)
        out.append((x, y + step * height))
    return out


def legend_points(values: Sequence[float], t: Sequence[float], colormap: str | None, x: float, y0: float,
                  y1: float, unit: str, rgb: np.ndarray | None = None) -> dict[str, Any]:
    """A colour legend: labelled points from ``y0`` (first value) to ``y1`` (last) at column ``x``.

    Parameters
    ----------
    values : sequence of float
        The values named (``600``, ``650``...).
    t : sequence of float
        Where each value falls on the colour map, 0..1.
    colormap : str or None
        :func:`colormap_rgb`'s name; or None with ``rgb``.
    x, y0, y1 : float, px
    unit : str
        Appended to each label (``"mm"``).
    rgb : (n, 3) uint8, optional
        The colours, when not from ``colormap``.

    Returns
    -------
    dict
        ``positions``, ``colors``, ``labels``: the arguments of ``rr.Points2D``.
    """
    n = len(values)
    ys = np.linspace(y0, y1, n) if n > 1 else np.array([y0])
    colors = rgb if rgb is not None else colormap_rgb(np.asarray(t), colormap or "turbo")
    return {"positions": np.column_stack((np.full(n, x), ys)), "colors": np.asarray(colors, np.uint8),
            "labels": [f"{v:+g} {unit}" if values[0] < 0 else f"{v:g} {unit}" for v in values]}


def live_blueprint(rrb: Any, features: Sequence[str], bounds: tuple[float, float, float, float] | None = None,
                   extra: Sequence[Any] = ()) -> Any:
    """The layout (``rerun.blueprint.Blueprint``) of a live run or a viewed result.

    Parameters
    ----------
    rrb : module
        ``rerun.blueprint``.
    features : sequence of str
        The bundle's feature labels (in the plots' legends).
    bounds : (x0, y0, x1, y1), optional, px
        The image panes' visible region (the fixture and its legend); the
        whole image when None.
    extra : sequence of views
        More views (a caller's hook), added below the totals.

    Returns
    -------
    rerun.blueprint.Blueprint
    """
    vb = None if bounds is None else rrb.VisualBounds2D(x_range=(bounds[0], bounds[2]), y_range=(bounds[1], bounds[3]))

    def image(origin: str, name: str) -> Any:
        return rrb.Spatial2DView(origin=origin, name=name, visual_bounds=vb)

    images = rrb.Vertical(image("camera/image", "colour: marker ids, feature outlines"),
                          rrb.Horizontal(image("camera/depth", "depth (mm)"),
                                         image("camera/error", "signed error (±2 mm, as errors.ply)"),
                                         image("camera/temporal_sigma", "temporal σ (mm, from 3 frames)")),
                          row_shares=[2, 1])
    legend = rrb.PlotLegend(corner=rrb.Corner2D.LeftTop, visible=True)
    per_feature = rrb.Tabs(*(rrb.TimeSeriesView(origin=f"metrics/by_feature/{m}", name=title, plot_legend=legend)
                             for m, title in BY_FEATURE), name=f"by feature ({len(features)})")
    totals = rrb.Grid(*(rrb.TimeSeriesView(origin=f"metrics/total/{m}", name=title,
                                           plot_legend=rrb.PlotLegend(visible=False)) for m, title in TOTALS),
                      grid_columns=3)
    right = rrb.Vertical(rrb.Spatial3DView(origin="fixture", name="3D: reference, error-coloured cloud, camera"),
                         per_feature, totals, *extra, row_shares=[3, 3, 2, *([2] * len(extra))])
    return rrb.Blueprint(rrb.Horizontal(images, right, column_shares=[3, 2]), collapse_panels=True)
