"""A sequence's per-pixel temporal sigma as two files: the data in micrometres, and a picture to look at.

``temporal_sigma_um.png`` (:data:`SIGMA_FILE`)
    16-bit grey, one pixel per pixel of the kept rectangle
    (``result.json``'s ``sequence.sigma_map.rect_px``): sigma in whole
    micrometres (rounded to nearest), clipped to ``0 .. 65534``;
    :data:`SIGMA_NONE` (65535) where the pixel has no sigma (fewer than two
    frames with depth). It is for programs: an image viewer shows it nearly
    black.
``temporal_sigma.png`` (:data:`SIGMA_PICTURE`)
    8-bit colour: the same map in the ``viridis`` colours from 0 to the 99th
    percentile of the finite values, a colour bar in µm beside it, the pixels
    without a value grey. It is for people.
"""

from __future__ import annotations

import io

import numpy as np

__all__ = ["SIGMA_FILE", "SIGMA_NONE", "SIGMA_PICTURE", "sigma_picture_png", "sigma_um"]

SIGMA_FILE = "temporal_sigma_um.png"
"""The data: per-pixel temporal sigma in micrometres, 16-bit (:data:`SIGMA_NONE`: no value)."""
SIGMA_PICTURE = "temporal_sigma.png"
"""The picture: the map in colour with a colour bar in µm (not data: read :data:`SIGMA_FILE`)."""
SIGMA_NONE = 65535
"""The value of a pixel without a temporal sigma in :data:`SIGMA_FILE` (sigmas are clipped below it)."""
_NO_VALUE_GREY = "#b0b0b0"


def sigma_um(sigma_mm: np.ndarray) -> np.ndarray:
    """The 16-bit content of :data:`SIGMA_FILE`.

    Parameters
    ----------
    sigma_mm : (h, w) float, mm
        NaN where there is no sigma.

    Returns
    -------
    (h, w) uint16, µm
        ``rint(1000 sigma_mm)`` clipped to ``0 .. SIGMA_NONE - 1``; ``SIGMA_NONE`` for NaN.

    >>> sigma_um(np.array([[0.0004, 0.0015, np.nan, 70.0]])).tolist()
    [[0, 2, 65535, 65534]]
    """
    s = np.asarray(sigma_mm, dtype=float)
    um = np.clip(np.rint(np.nan_to_num(s, nan=0.0) * 1000.0), 0, SIGMA_NONE - 1)
    return np.where(np.isfinite(s), um, SIGMA_NONE).astype(np.uint16)


def sigma_picture_png(sigma_mm: np.ndarray) -> bytes:
    """The PNG bytes of :data:`SIGMA_PICTURE`: the map in colour with a colour bar in µm.

    Parameters
    ----------
    sigma_mm : (h, w) float, mm
        NaN where there is no sigma.

    Returns
    -------
    bytes
        An 8-bit RGB(A) PNG.
    """
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    um = np.asarray(sigma_mm, dtype=float) * 1000.0
    finite = um[np.isfinite(um)]
    top = max(float(np.percentile(finite, 99)) if len(finite) else 0.0, 1.0)
    h, w = um.shape
    fig, ax = plt.subplots(figsize=(8.0, max(2.5, 8.0 * h / max(w, 1)) + 0.6))
    cmap = matplotlib.colormaps["viridis"].with_extremes(bad=_NO_VALUE_GREY)
    im = ax.imshow(np.ma.masked_invalid(um), cmap=cmap, vmin=0.0, vmax=top, interpolation="nearest")
    bar = fig.colorbar(im, ax=ax, fraction=0.04, pad=0.02, extend="max")
    bar.set_label("temporal sigma, µm (per pixel, over the frames)")
    ax.set_xlabel(f"u, px from the kept rectangle's left ({w} px)")
    ax.set_ylabel(f"v, px from its top ({h} px)")
    ax.set_title("grey: no value (fewer than two frames with depth)", fontsize=9)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight", metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()
