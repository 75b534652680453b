"""Lateral blur of a depth map, as a camera's spatial filter makes it.

A spatial or hole-filling filter replaces each pixel's depth by a weighted
mean of its neighbours': depth edges spread sideways (a step becomes a ramp a
few pixels wide) while flat regions keep their depth and lose noise. The
simulator models that with a Gaussian of ``sigma_px`` pixels applied *after*
the noise model (so it composes with every one), as a normalised convolution
over the valid pixels (Knutsson & Westin 1993):

    blurred = G * (d w) / G * w,    w = 1 where d has data, else 0,

so a hole neither pulls its neighbours toward zero nor is filled: pixels
without depth stay without depth. ``sigma_px = 0`` leaves the depth as it is.
The kernel is SciPy's ``ndimage.gaussian_filter`` (truncated at 4 sigma, edges
mirrored), which the closed form ``exp(-2 pi^2 sigma^2 / p^2)`` of the
modulation of a period ``p`` follows (``tests/test_blur.py``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from depthfix.bounds import check_number

__all__ = ["MAX_BLUR_PX", "DepthBlur", "blur_depth", "gaussian_blur"]

MAX_BLUR_PX = 50.0
"""The largest blur accepted, pixels (a filter wider than this is no longer a camera's)."""

_MIN_WEIGHT = 1e-6


def gaussian_blur(image: np.ndarray, sigma_px: float) -> np.ndarray:
    """A Gaussian of ``sigma_px`` pixels (0: none), edges mirrored: the filter :func:`blur_depth` applies.

    ``scipy.ndimage.gaussian_filter(image, sigma_px, mode="mirror")`` (its kernel truncated at 4 sigma), with
    OpenCV's filter; the evaluator's pattern check models a camera's blur with it too, and imports no SciPy.

    Parameters
    ----------
    image : (h, w) float
    sigma_px : float, pixels

    Returns
    -------
    (h, w) float64
    """
    if sigma_px <= 0:
        return image
    radius = int(4.0 * sigma_px + 0.5)
    k = 2 * radius + 1
    return cv2.GaussianBlur(np.ascontiguousarray(image, dtype=np.float64), (k, k), sigmaX=sigma_px, sigmaY=sigma_px,
                            borderType=cv2.BORDER_REFLECT_101)


def blur_depth(depth_mm: np.ndarray, sigma_px: float) -> np.ndarray:
    """Blur a depth map by a Gaussian of ``sigma_px``, normalised over the valid pixels.

    Parameters
    ----------
    depth_mm : (h, w) float, mm
        Depth; NaN or 0 or less where there is none.
    sigma_px : float, pixels
        The Gaussian's standard deviation, 0 to :data:`MAX_BLUR_PX`.

    Returns
    -------
    (h, w) float, mm
        The blurred depth; NaN exactly where ``depth_mm`` had none.

    Examples
    --------
    A step of 5 mm becomes an error function; the hole stays a hole:

    >>> d = np.where(np.arange(40) < 20, 600.0, 605.0)[None, :].repeat(5, axis=0)
    >>> d[2, 0] = np.nan
    >>> b = blur_depth(d, 2.0)
    >>> round(float(b[1, 20] - b[1, 19]), 2), bool(np.isnan(b[2, 0])), round(float(b[1, 2]), 6)
    (1.0, True, 600.0)
    """
    sigma = check_number("blur_px", sigma_px, low=0.0, high=MAX_BLUR_PX)
    d = np.asarray(depth_mm, dtype=float)
    if d.ndim != 2:
        raise ValueError(f"depth_mm must be (h, w), not {d.shape}")
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(d) & (d > 0)
    if sigma == 0.0 or not valid.any():
        return np.where(valid, d, np.nan)
    w = valid.astype(float)
    num = gaussian_blur(np.where(valid, d, 0.0), sigma)
    den = gaussian_blur(w, sigma)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = num / den
    return np.where(valid & (den > _MIN_WEIGHT), out, np.nan)


@dataclass(frozen=True)
class DepthBlur:
    """The simulator's post-noise lateral blur (``simulate --blur-px``).

    Attributes
    ----------
    sigma_px : float, pixels
        Standard deviation of the Gaussian; 0 for none.
    """

    sigma_px: float = 0.0

    def __post_init__(self) -> None:
        """Check the width at the boundary."""
        object.__setattr__(self, "sigma_px", check_number("blur_px", self.sigma_px, low=0.0, high=MAX_BLUR_PX,
                                                          hint="give a Gaussian's sigma in pixels, e.g. 1.5"))

    def apply(self, depth_mm: np.ndarray) -> np.ndarray:
        """Blur ``depth_mm`` (see :func:`blur_depth`)."""
        return blur_depth(depth_mm, self.sigma_px)

    def to_json(self) -> dict[str, Any]:
        """What ``truth.json`` and ``capture.json`` record."""
        return {"name": "gaussian", "sigma_px": self.sigma_px,
                "normalised": "over valid pixels (normalised convolution)"}
