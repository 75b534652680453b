"""Exact medians of float32 values, ``np.median`` bit for bit, by radix selection in linear time.

For the numba passes of depth reprojection (:mod:`depthfix.sources.align.tangents`,
:mod:`depthfix.sources.align.splat`): a median over every pixel of a frame,
without the sort ``np.median`` does. Non-negative float32 values order as
their int32 bits, so two counting passes over the high 16 and low 15 bits
find the k-th smallest; the kernels are compiled with numba (single-threaded,
cached).

>>> import numpy as np
>>> bool(median32(np.array([3.0, 1.0, 2.0, 5.0], np.float32)) == np.median([3.0, 1.0, 2.0, 5.0]))
True
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["median32", "span_median"]

_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}


@numba.njit(**_JIT)
def _kth_bits(bits: np.ndarray, k: int) -> np.int32:
    """The k-th smallest (0-based) of non-negative float32 values given by their bits (radix select)."""
    hi_count = np.zeros(1 << 16, np.int64)
    for b in bits:
        hi_count[b >> 15] += 1
    acc = 0
    hi = 0
    for hi in range(1 << 16):
        if acc + hi_count[hi] > k:
            break
        acc += hi_count[hi]
    k -= acc
    lo_count = np.zeros(1 << 15, np.int64)
    for b in bits:
        if (b >> 15) == hi:
            lo_count[b & 0x7FFF] += 1
    acc = 0
    lo = 0
    for lo in range(1 << 15):
        if acc + lo_count[lo] > k:
            break
        acc += lo_count[lo]
    return np.int32((hi << 15) | lo)


def median32(values: np.ndarray) -> np.float32:
    """``np.median`` of non-negative, finite float32 values, bit for bit, by radix selection (no sort).

    Parameters
    ----------
    values : (n,) float32
        Non-negative and finite; n > 0.

    Returns
    -------
    numpy.float32
    """
    v = np.ascontiguousarray(values, np.float32)
    bits = np.where(v == 0, np.float32(0), v).view(np.int32)  # -0.0 sorts as +0.0
    n = len(bits)
    if n % 2:
        return np.int32(_kth_bits(bits, n // 2)).view(np.float32)
    lo = np.int32(_kth_bits(bits, n // 2 - 1)).view(np.float32)
    hi = np.int32(_kth_bits(bits, n // 2)).view(np.float32)
    return np.float32(np.float32(lo + hi) / np.float32(2))


@numba.njit(**_JIT)
def _pick(count: np.ndarray, k: int) -> tuple[int, int]:
    """The bin holding the k-th smallest, and k within it."""
    acc = 0
    for i in range(count.size):
        if acc + count[i] > k:
            return i, k - acc
        acc += count[i]
    return count.size - 1, 0


@numba.njit(**_JIT)
def span_median(minus: np.ndarray, plus: np.ndarray) -> np.float32:
    """``np.median((plus + minus)[(plus > 0) & (minus > 0)])``, bit for bit; 0.5 where no sample reaches both ways.

    A radix selection of both middle values over the float32 bits (two passes, no sort).

    Parameters
    ----------
    minus, plus : (h, w) float32, px
        Non-negative.

    Returns
    -------
    numpy.float32
    """
    m_flat, p_flat = minus.ravel(), plus.ravel()
    span = np.empty(m_flat.size, np.float32)
    for q in range(m_flat.size):  # negative: not counted
        span[q] = p_flat[q] + m_flat[q] if (p_flat[q] > 0) & (m_flat[q] > 0) else np.float32(-1.0)
    bits = span.view(np.int32)
    hi_count = np.zeros(1 << 16, np.int64)
    n = 0
    for q in range(bits.size):
        b = bits[q]
        if b >= 0:
            hi_count[b >> 15] += 1
            n += 1
    if n == 0:
        return np.float32(0.5)
    k1, k2 = (n - 1) // 2, n // 2  # the two middle ranks (equal when n is odd)
    hi1, r1 = _pick(hi_count, k1)
    hi2, r2 = _pick(hi_count, k2)
    lo1 = np.zeros(1 << 15, np.int64)
    lo2 = np.zeros(1 << 15, np.int64)
    for q in range(bits.size):
        b = bits[q]
        if b >= 0 and b >> 15 == hi1:
            lo1[b & 0x7FFF] += 1
        if b >= 0 and b >> 15 == hi2:
            lo2[b & 0x7FFF] += 1
    out = np.empty(2, np.int32)
    out[0] = (hi1 << 15) | _pick(lo1, r1)[0]
    out[1] = (hi2 << 15) | _pick(lo2, r2)[0]
    a, b_ = out.view(np.float32)
    if n % 2:
        return a
    return (a + b_) / np.float32(2)
