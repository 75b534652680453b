"""Temporal statistics of a sequence: N depth frames of one static pose.

Per pixel p of the pattern (a mask the caller gives, e.g. the pixels whose
ray from the registered camera hits a feature), over the n_p frames k with
depth there (0 and NaN are "no data" and are removed, as the DQT does):

``noise_median_mm``
    The median over pixels of the sample standard deviation
    ``s_p = sqrt(sum_k (z_pk - mean_p)^2 / (n_p - 1))`` (``ddof = 1``, the
    conventional estimator), mm. Only pixels with
    ``n_p >= max(Tolerances.temporal_min_valid_frames,
    ceil(Tolerances.temporal_min_valid_fraction * N))`` count.

    Bias: for Gaussian noise of standard deviation sigma, ``(n - 1) s^2 /
    sigma^2`` follows chi-square with n - 1 degrees of freedom, so the median
    of s over many pixels is ``sigma * sqrt(chi2.median(n - 1) / (n - 1))``:
    0.9628 sigma for n = 10, 0.9914 sigma for n = 40 (the DQT's window),
    0.9966 sigma for n = 100. :func:`median_sd_factor` gives the factor. The
    figure is reported as measured, not corrected (a correction assumes the
    noise is Gaussian).
``noise_relative_pct``
    The DQT's temporal noise (librealsense ``tools/depth-quality/
    rs-depth-quality.cpp``, ``calculate_temporal_noise``): per pixel the
    population standard deviation (``ddof = 0``, as the DQT's ``variance /=
    size``) divided by the pixel's median depth; the median over pixels, x 100.
    Unlike the DQT, pixels without enough frames are left out instead of
    entering the median as 0 (the DQT keeps a 0 for every empty pixel of its
    ROI, which pulls its median down when the fill rate is low).
``valid_fraction``
    ``sum_p n_p / (P * N)`` over the P pattern pixels.
``frames``
    N.

The temporal-median frame (:func:`temporal_median`, :func:`median_capture`)
is the per-pixel median of the valid depths: it keeps the systematic error of
a single frame and drops most of its temporal noise, so evaluating it in full
separates temporal noise from spatial and systematic error.

Per-frame metrics of a sequence are summarised by :func:`summarize` (median,
5th and 95th percentile over the frames).

>>> import numpy as np
>>> rng = np.random.default_rng(0)
>>> stack = 600.0 + rng.normal(0.0, 1.0, size=(10, 200, 200))
>>> t = temporal_noise(stack)
>>> t.frames, round(t.noise_median_mm / median_sd_factor(10), 2)
(10, 1.0)
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from depthfix.capture import Capture
from depthfix.errors import DepthfixError
from depthfix.evaluator.metrology.colourmedian import colour_median
from depthfix.tolerances import DEFAULT_TOLERANCES, Tolerances

__all__ = ["TemporalNoise", "TemporalSpread", "median_capture", "median_sd_factor", "min_valid_frames", "stack_depth",
           "summarize", "summarize_frames", "temporal_median", "temporal_noise", "temporal_spread"]


def median_sd_factor(n: int) -> float:
    """Median of the sample standard deviation (ddof = 1) of n Gaussian values, in units of sigma.

    ``sqrt(chi2.ppf(0.5, n - 1) / (n - 1))``, with the chi-squared median
    as scipy.stats computes it, ``2 gammaincinv((n - 1) / 2, 0.5)`` (from
    scipy.special, imported on the first call; scipy.stats would add a
    quarter of a second to every start-up).

    >>> round(median_sd_factor(10), 4)
    0.9628
    """
    if n < 2:
        raise ValueError("a standard deviation needs n >= 2")
    from scipy import special

    return math.sqrt(2.0 * float(special.gammaincinv((n - 1) / 2, 0.5)) / (n - 1))


def min_valid_frames(frames: int, tolerances: Tolerances = DEFAULT_TOLERANCES) -> int:
    """Frames with depth a pixel needs for its temporal statistics to count.

    ``max(temporal_min_valid_frames, ceil(temporal_min_valid_fraction * frames))``.

    >>> min_valid_frames(10), min_valid_frames(4)
    (5, 3)
    """
    return max(int(tolerances.temporal_min_valid_frames),
               math.ceil(tolerances.temporal_min_valid_fraction * frames - 1e-9))


def stack_depth(frames: Iterable[Capture]) -> np.ndarray:
    """The depth images of a sequence's frames as one (N, h, w) stack, mm (NaN for no data).

    Raises
    ------
    DepthfixError
        For frames without a depth image or of different sizes.
    """
    out = []
    for k, cap in enumerate(frames):
        if cap.depth_mm is None:
            raise DepthfixError(f"frame {k} has no depth image", hint="temporal statistics need depth frames")
        if out and cap.depth_mm.shape != out[0].shape:
            raise DepthfixError(f"frame {k} is {cap.depth_mm.shape[1]}x{cap.depth_mm.shape[0]}, frame 0 "
                                f"{out[0].shape[1]}x{out[0].shape[0]}", hint="a sequence keeps one image size")
        out.append(np.asarray(cap.depth_mm, dtype=float))
    if not out:
        raise DepthfixError("the sequence has no frames")
    return np.stack(out)


BLOCK_VALUES = 2_000_000
"""The temporal statistics go through a stack in blocks of rows of about this many values (frames x pixels),
so their working memory does not grow with the frames: a float64 block of 16 MB, a sorted uint16 one of 4 MB."""


def _clean(depth_mm: np.ndarray) -> np.ndarray:
    d = np.asarray(depth_mm, dtype=float)
    if d.ndim != 3:
        raise ValueError(f"depth_mm must have shape (N, h, w), got {d.shape}")
    return np.where(np.isfinite(d) & (d > 0), d, np.nan)


def _check_stack(depth: np.ndarray, scale_mm: float | None) -> np.ndarray:
    d = np.asarray(depth)
    if d.ndim != 3:
        raise ValueError(f"depth_mm must have shape (N, h, w), got {d.shape}")
    if scale_mm is not None and d.dtype != np.uint16:
        raise ValueError(f"a stack with scale_mm must be raw uint16 depth units, got {d.dtype}")
    return d


def _blocks(depth: np.ndarray) -> Iterable[tuple[int, int]]:
    """Row ranges ``(r, e)`` of about :data:`BLOCK_VALUES` values each."""
    n, h, w = depth.shape
    rows = max(1, BLOCK_VALUES // max(1, n * w))
    for r in range(0, h, rows):
        yield r, min(r + rows, h)


def _block_mm(depth: np.ndarray, r: int, e: int, scale_mm: float | None) -> np.ndarray:
    """(N, e - r, w) float, mm, NaN for no data: rows ``r:e`` of a stack (raw units times ``scale_mm``)."""
    if scale_mm is None:
        return _clean(depth[:, r:e])
    raw = depth[:, r:e]
    return np.where(raw > 0, raw.astype(np.float64) * scale_mm, np.nan)  # as depthfix.capture.depth_to_mm


def _nan_sum_squares(pix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each column's sum of squared deviations from its mean and its count, NaN left out: (k,) float, (k,) int.

    The steps of :func:`numpy.nanvar` up to its division, so that ``sqrt(ss / (count - ddof))`` is
    ``np.nanstd(pix, axis=0, ddof=ddof)`` bit for bit, both ``ddof`` from one pass.

    Parameters
    ----------
    pix : (N, k) float
    """
    mask = np.isnan(pix)
    arr = np.array(pix, copy=True)
    np.copyto(arr, 0, where=mask)
    count = np.sum(~mask, axis=0, dtype=np.intp, keepdims=True)
    avg = np.sum(arr, axis=0, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        avg = np.divide(avg, count, out=avg, casting="unsafe")
    np.subtract(arr, avg, out=arr, casting="unsafe")
    np.copyto(arr, 0, where=mask)
    return np.sum(np.multiply(arr, arr, out=arr), axis=0), count[0]


def _std(ss: np.ndarray, count: np.ndarray, ddof: int) -> np.ndarray:
    """``np.nanstd(pix, axis=0, ddof=ddof)`` from :func:`_nan_sum_squares`' ``(ss, count)``; NaN with no dof left."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > ddof, np.sqrt(ss / (count - ddof)), np.nan)


def _median_block(block: np.ndarray, min_frames: int, scale_mm: float | None) -> np.ndarray:
    """The per-pixel median of one block, as :func:`numpy.nanmedian` gives it (see :func:`temporal_median`)."""
    n = block.shape[0]
    if scale_mm is None:
        block = _clean(block)
        valid = np.isfinite(block)
    else:
        valid = block > 0
    count = np.count_nonzero(valid, axis=0)
    srt = np.sort(block, axis=0)  # NaN sorts last, raw 0 first: the valid values are contiguous
    first = np.zeros_like(count) if scale_mm is None else n - count
    lo = np.minimum(first + np.maximum(count - 1, 0) // 2, n - 1)  # count 0: any index, masked below
    hi = np.minimum(first + count // 2, n - 1)
    a = np.take_along_axis(srt, lo[None], axis=0)[0]
    b = np.take_along_axis(srt, hi[None], axis=0)[0]
    if scale_mm is not None:
        a, b = a.astype(np.float64) * scale_mm, b.astype(np.float64) * scale_mm
    # numpy's median of an even count is the mean of the middle two, (a + b) / 2; of an odd count
    # the middle value (a == b, and (a + a) / 2 == a exactly)
    out = np.where(count % 2 == 0, (a + b) / 2, a)
    return np.where(count >= max(int(min_frames), 1), out, np.nan)


@dataclass(frozen=True, eq=False)
class TemporalNoise:
    """Temporal statistics of a depth stack over a mask (see the module docstring).

    Attributes
    ----------
    frames : int
        N.
    pixels : int
        P, the pixels of the mask.
    pixels_measured : int
        Pixels with at least ``min_valid_frames`` frames of depth.
    min_valid_frames : int
    noise_median_mm : float or None, mm
        Median of the per-pixel sample standard deviation (ddof = 1).
    noise_relative_pct : float or None, %
        The DQT's form: median of sigma_p (ddof = 0) / median_p, x 100.
    valid_fraction : float or None
        Share of (pixel, frame) samples with depth.
    sigma_mm : (h, w) float, mm
        Per-pixel sample standard deviation; NaN outside the mask or with too
        few frames.
    median_mm : (h, w) float, mm
        The temporal-median depth frame over every pixel with enough frames
        (not only the mask); NaN elsewhere.
    count : (h, w) int
        Frames with depth per pixel.
    sigma_all_mm : (h, w) float or None, mm
        With ``sigma_everywhere``: the per-pixel sample standard deviation
        over every pixel with enough frames (the mask's and the rest), what
        ``temporal_noise(depth, None).sigma_mm`` gives; else None.
    """

    frames: int
    pixels: int
    pixels_measured: int
    min_valid_frames: int
    noise_median_mm: float | None
    noise_relative_pct: float | None
    valid_fraction: float | None
    sigma_mm: np.ndarray = field(repr=False)
    median_mm: np.ndarray = field(repr=False)
    count: np.ndarray = field(repr=False)
    sigma_all_mm: np.ndarray | None = field(default=None, repr=False)

    def to_json(self) -> dict[str, Any]:
        """The ``metrics.temporal`` object."""
        return {"frames": self.frames, "noise_median_mm": self.noise_median_mm,
                "noise_relative_pct": self.noise_relative_pct, "valid_fraction": self.valid_fraction,
                "pixels": self.pixels, "pixels_measured": self.pixels_measured,
                "min_valid_frames": self.min_valid_frames, "estimator": "sample standard deviation, ddof = 1"}


def temporal_median(depth_mm: np.ndarray, min_frames: int = 1, *, scale_mm: float | None = None) -> np.ndarray:
    """Per-pixel median of the valid depths of a stack.

    Computed in blocks of rows (:data:`BLOCK_VALUES`) by sorting each
    pixel's values, so its memory does not grow with the frames; the result
    is :func:`numpy.nanmedian`'s over the valid values, bit for bit.

    Parameters
    ----------
    depth_mm : (N, h, w) float, mm, or (N, h, w) uint16, raw depth units
        0 or NaN for no data. Raw units with ``scale_mm``.
    min_frames : int
        Pixels with fewer valid frames get NaN.
    scale_mm : float, optional
        Millimetres per raw unit (``depth_scale * 1000``): ``depth_mm`` holds
        raw uint16 units and each is read as ``raw * scale_mm``, as
        :func:`depthfix.capture.depth_to_mm` reads a depth image.

    Returns
    -------
    (h, w) float, mm
        An even count takes the mean of the middle two (scaled before they
        are added, as the median of the scaled values is).
    """
    d = _check_stack(depth_mm, scale_mm)
    out = np.full(d.shape[1:], np.nan)
    for r, e in _blocks(d):
        out[r:e] = _median_block(d[:, r:e], min_frames, scale_mm)
    return out


@dataclass(frozen=True, eq=False)
class TemporalSpread:
    """Each pixel's frames with depth and its deviations over them: the per-pixel part of :func:`temporal_noise`.

    Attributes
    ----------
    min_valid_frames : int
        Frames a pixel needs (:func:`min_valid_frames`, at most N).
    count : (h, w) int
        Frames with depth per pixel.
    sd_mm : (h, w) float, mm
        Sample standard deviation (ddof = 1) of the pixels asked for with enough frames; NaN elsewhere.
    sd0_mm : (h, w) float, mm
        Their population standard deviation (ddof = 0), the DQT's.
    """

    min_valid_frames: int
    count: np.ndarray = field(repr=False)
    sd_mm: np.ndarray = field(repr=False)
    sd0_mm: np.ndarray = field(repr=False)


def _stack_and_pixels(depth: np.ndarray, scale_mm: float | None, mask: np.ndarray | None,
                      name: str) -> tuple[np.ndarray, int, np.ndarray]:
    """The checked stack, its frames (at least 2) and the (h, w) bool pixels ``mask`` (``name``) asks for."""
    d = _check_stack(depth, scale_mm)
    if d.shape[0] < 2:
        raise DepthfixError(f"temporal noise needs at least 2 frames, got {d.shape[0]}",
                            hint="record a sequence of several frames of one pose")
    m = np.ones(d.shape[1:], dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    if m.shape != d.shape[1:]:
        raise ValueError(f"{name} must have shape {d.shape[1:]}, got {m.shape}")
    return d, d.shape[0], m


def temporal_spread(depth_mm: np.ndarray, tolerances: Tolerances = DEFAULT_TOLERANCES, *,
                    scale_mm: float | None = None, where: np.ndarray | None = None) -> TemporalSpread:
    """Each pixel's count and deviations over a stack, in blocks of rows (:data:`BLOCK_VALUES`).

    The part of :func:`temporal_noise` that reads the whole stack; a sequence computes it while its
    temporal-median frame is evaluated (:mod:`depthfix.evaluator.sequences`) and hands it over.

    Parameters
    ----------
    depth_mm : (N, h, w) float, mm, or (N, h, w) uint16, raw depth units
        As :func:`temporal_noise`'s; N >= 2.
    tolerances : Tolerances
        ``temporal_min_valid_frames`` and ``temporal_min_valid_fraction``.
    scale_mm : float, optional
        Millimetres per raw unit (see :func:`temporal_median`).
    where : (h, w) bool, optional
        The pixels whose deviations are computed (default every pixel).

    Returns
    -------
    TemporalSpread
    """
    d, n, m = _stack_and_pixels(depth_mm, scale_mm, where, "where")
    need = min(min_valid_frames(n, tolerances), n)
    count = np.zeros(d.shape[1:], dtype=np.intp)
    sd, sd0 = np.full(d.shape[1:], np.nan), np.full(d.shape[1:], np.nan)
    for r, e in _blocks(d):
        block = _block_mm(d, r, e, scale_mm)
        count[r:e] = np.count_nonzero(np.isfinite(block), axis=0)
        sel = m[r:e] & (count[r:e] >= need)
        # each column's sums run down its own frames: a column's figures do not depend on the others taken
        ss, k = _nan_sum_squares(block[:, sel])
        sd[r:e][sel] = _std(ss, k, 1)
        sd0[r:e][sel] = _std(ss, k, 0)
    return TemporalSpread(min_valid_frames=need, count=count, sd_mm=sd, sd0_mm=sd0)


def temporal_noise(depth_mm: np.ndarray, mask: np.ndarray | None = None,
                   tolerances: Tolerances = DEFAULT_TOLERANCES, *, scale_mm: float | None = None,
                   sigma_everywhere: bool = False, spread: TemporalSpread | None = None,
                   median_mm: np.ndarray | None = None) -> TemporalNoise:
    """Temporal noise of a static sequence (see the module docstring).

    Computed in blocks of rows (:data:`BLOCK_VALUES`), so its memory does
    not grow with the frames beyond the (h, w) maps it returns.

    Parameters
    ----------
    depth_mm : (N, h, w) float, mm, or (N, h, w) uint16, raw depth units
        z per pixel and frame; 0 or NaN for no data. N >= 2. Raw units with
        ``scale_mm``.
    mask : (h, w) bool, optional
        The pixels to summarise (the pattern's); default every pixel.
    tolerances : Tolerances
        ``temporal_min_valid_frames`` and ``temporal_min_valid_fraction``.
    scale_mm : float, optional
        Millimetres per raw unit (see :func:`temporal_median`).
    sigma_everywhere : bool
        Also :attr:`TemporalNoise.sigma_all_mm`, in the same pass over the
        stack (a sequence's sigma map besides its pattern's noise).
    spread : TemporalSpread, optional
        ``temporal_spread(depth_mm, tolerances, scale_mm=scale_mm, where=...)`` computed already, over
        every pixel with ``sigma_everywhere``, else over ``mask`` or more.
    median_mm : (h, w) float, mm, optional
        ``temporal_median(depth_mm, spread.min_valid_frames, scale_mm=scale_mm)`` computed already (a
        sequence's temporal-median frame).

    Returns
    -------
    TemporalNoise
    """
    d, n, m = _stack_and_pixels(depth_mm, scale_mm, mask, "mask")
    if spread is None:
        spread = temporal_spread(d, tolerances, scale_mm=scale_mm, where=None if sigma_everywhere else m)
    if spread.count.shape != d.shape[1:]:
        raise ValueError(f"spread must be of a stack of {d.shape[1:]} pixels, got {spread.count.shape}")
    need, count = spread.min_valid_frames, spread.count
    median = (temporal_median(d, need, scale_mm=scale_mm) if median_mm is None
              else np.asarray(median_mm, dtype=float))
    sel = m & (count >= need)
    s1 = spread.sd_mm[sel]
    noise = float(np.median(s1)) if len(s1) else None
    relative = float(np.median(spread.sd0_mm[sel] / median[sel]) * 100.0) if len(s1) else None
    p = int(m.sum())
    return TemporalNoise(frames=n, pixels=p, pixels_measured=int(sel.sum()), min_valid_frames=need,
                         noise_median_mm=noise, noise_relative_pct=relative,
                         valid_fraction=float(count[m].sum() / (p * n)) if p else None,
                         sigma_mm=np.where(sel, spread.sd_mm, np.nan), median_mm=median, count=count,
                         sigma_all_mm=spread.sd_mm if sigma_everywhere else None)


def median_capture(frames: Sequence[Capture], tolerances: Tolerances = DEFAULT_TOLERANCES) -> Capture:
    """The temporal-median frame of a static sequence, as a capture to evaluate in full.

    Depth: the per-pixel median of the valid depths, NaN where a pixel has
    fewer than :func:`min_valid_frames`. Colour: the per-pixel median of the
    colour frames (the markers are detected on a denoised image). Intrinsics
    and truth come from frame 0.

    Parameters
    ----------
    frames : sequence of Capture
        At least 2 frames of one pose, same size.
    tolerances : Tolerances

    Returns
    -------
    Capture
    """
    stack = stack_depth(frames)
    need = min(min_valid_frames(len(stack), tolerances), len(stack))
    colors = np.stack([np.asarray(f.color) for f in frames])
    color = colour_median(colors) if len(frames) > 1 else colors[0]
    first = frames[0]
    return Capture(color=color, depth_mm=temporal_median(stack, need), intrinsics=first.intrinsics,
                   truth=first.truth, source=first.source, timestamp_s=first.timestamp_s)


def summarize(values: Iterable[float | None]) -> dict[str, float | int | None]:
    """Median, 5th and 95th percentile (linear interpolation) of the non-null, finite values.

    >>> summarize([1.0, 2.0, None, 3.0])
    {'median': 2.0, 'p5': 1.1, 'p95': 2.9, 'frames': 3}
    """
    v = np.array([float(x) for x in values if x is not None and math.isfinite(float(x))], dtype=float)
    if not len(v):
        return {"median": None, "p5": None, "p95": None, "frames": 0}
    p5, p50, p95 = np.percentile(v, [5, 50, 95])
    return {"median": round(float(p50), 12), "p5": round(float(p5), 12), "p95": round(float(p95), 12),
            "frames": len(v)}


def summarize_frames(per_frame: Sequence[Mapping[str, Any]], names: Iterable[str] | None = None
                     ) -> dict[str, dict[str, float | int | None]]:
    """:func:`summarize` each numeric metric over the frames.

    Parameters
    ----------
    per_frame : sequence of mapping
        One ``{name: value}`` per frame (e.g. each frame's ``metrics.totals``).
    names : iterable of str, optional
        The metrics to summarise; default every key whose values are numbers.

    Returns
    -------
    dict
        ``{name: {median, p5, p95, frames}}``.
    """
    if names is None:
        keys: dict[str, None] = {}
        for row in per_frame:
            for k, v in row.items():
                if isinstance(v, int | float) and not isinstance(v, bool):
                    keys[k] = None
        names = keys
    return {k: summarize(row.get(k) for row in per_frame) for k in names}
