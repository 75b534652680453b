"""Percentiles and medians as :func:`numpy.percentile` and :func:`numpy.median` give them, bit for bit.

``np.percentile`` (its default ``linear`` method) spends most of a call on
small arrays in its own machinery: the index arithmetic, a unique of the
indices and the interpolation. :func:`percentiles` does the same arithmetic in
the same order: the virtual index ``(n - 1) q / 100``, its floor and the next
index (both the last one above the range), one ``np.partition`` at them (and
at the first and last element, as NumPy does, so a NaN sorts last and makes
every percentile NaN), and NumPy's ``_lerp``: ``a + (b - a) t``, or
``b - (b - a)(1 - t)`` where ``t >= 0.5``.

>>> import numpy as np
>>> v = np.array([3.0, 1.0, 4.0, 1.0, 5.0, 9.0, 2.0, 6.0])
>>> percentiles(v, [5, 50, 95]).tolist() == np.percentile(v, [5, 50, 95]).tolist()
True
>>> median(v) == float(np.median(v)), median(v[:7]) == float(np.median(v[:7]))
(True, True)

:func:`median` is ``np.median``'s: one partition at the middle (two middle
elements when n is even, their mean ``(a + b) / 2``) and at the last element
(NaN last: the median is then NaN).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = ["median", "percentiles"]


def percentiles(values: np.ndarray, q: Sequence[float]) -> np.ndarray:
    """``np.percentile(values, q)`` of a 1-D array, bit for bit.

    Parameters
    ----------
    values : (n,) float
        n >= 1 (NaN allowed: every percentile is then NaN, as NumPy's).
    q : sequence of float
        Percentiles, 0 to 100.

    Returns
    -------
    (len(q),) float
    """
    a = np.asarray(values, dtype=float).ravel()
    n = len(a)
    if n == 0:
        raise ValueError("percentiles of no values")
    at = []  # (lower index, upper index, weight) of each percentile, in Python floats: IEEE's, as NumPy's
    for p in q:
        virtual = (n - 1) * (float(p) / 100)
        if virtual >= n - 1:
            lo = hi = n - 1
            t = virtual + 1  # NumPy's index -1 for above the range: its weight counts from there
        elif virtual < 0:
            lo = hi = 0
            t = virtual
        else:
            lo = math.floor(virtual)
            hi, t = lo + 1, virtual - lo
        at.append((lo, hi, t))
    part = np.partition(a, sorted({0, n - 1, *(i for lo, hi, _ in at for i in (lo, hi))}))
    if math.isnan(part[-1]):
        return np.full(len(at), np.nan)
    out = []
    for lo, hi, t in at:
        x, y = float(part[lo]), float(part[hi])
        out.append(y - (y - x) * (1 - t) if t >= 0.5 else x + (y - x) * t)
    return np.array(out)


def median(values: np.ndarray) -> float:
    """``np.median(values)`` of a 1-D array, bit for bit (NaN for no values, as NumPy's with its warning).

    Parameters
    ----------
    values : (n,) float
    """
    a = np.asarray(values, dtype=float).ravel()
    n = len(a)
    if n == 0:
        return float("nan")
    hi = n // 2
    lo = hi - 1 if n % 2 == 0 else hi
    part = np.partition(a, sorted({lo, hi, n - 1}))
    if math.isnan(part[-1]):
        return float("nan")
    # NumPy's mean of the middle: a sum from +0.0 (so -0.0 reads +0.0), over the count
    return 0.0 + float(part[hi]) if lo == hi else (0.0 + float(part[lo]) + float(part[hi])) / 2.0
