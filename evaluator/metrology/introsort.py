"""The order GCC's ``std::sort`` leaves equal keys in, for reproducing the Depth Quality Tool's trim.

The tool drops the 0.5 % nearest and farthest points after ``std::sort`` by
z, which is unstable: of several points at the same depth, which are dropped
depends on the sort's steps, and that moves its RMS figures by up to 3e-3
relative on a tilted plane. This module performs libstdc++'s introsort
(``bits/stl_algo.h``, ``bits/stl_heap.h``: median-of-three quicksort to
runs of 16, heapsort past ``2 log2 n`` levels, then one insertion sort)
step for step on an index array, so the same points are kept. Compiled
with numba.

>>> import numpy as np
>>> keys = np.array([3.0, 1.0, 2.0, 1.0], dtype=np.float32)
>>> std_sort_order(keys).tolist()
[1, 3, 2, 0]
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["std_sort_order"]

_THRESHOLD = 16
_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}


@numba.njit(**_JIT)
def _adjust_heap(idx: np.ndarray, keys: np.ndarray, first: int, hole: int, length: int, value: int) -> None:
    top = hole
    second = hole
    while second < (length - 1) // 2:
        second = 2 * (second + 1)
        if keys[idx[first + second]] < keys[idx[first + second - 1]]:
            second -= 1
        idx[first + hole] = idx[first + second]
        hole = second
    if (length & 1) == 0 and second == (length - 2) // 2:
        second = 2 * (second + 1)
        idx[first + hole] = idx[first + second - 1]
        hole = second - 1
    parent = (hole - 1) // 2
    while hole > top and keys[idx[first + parent]] < keys[value]:
        idx[first + hole] = idx[first + parent]
        hole = parent
        parent = (hole - 1) // 2
    idx[first + hole] = value


@numba.njit(**_JIT)
def _heap_sort(idx: np.ndarray, keys: np.ndarray, first: int, last: int) -> None:
    length = last - first
    if length >= 2:  # make_heap
        parent = (length - 2) // 2
        while True:
            _adjust_heap(idx, keys, first, parent, length, idx[first + parent])
            if parent == 0:
                break
            parent -= 1
    while last - first > 1:  # sort_heap: pop_heap of [first, last)
        last -= 1
        value = idx[last]
        idx[last] = idx[first]
        _adjust_heap(idx, keys, first, 0, last - first, value)


@numba.njit(**_JIT)
def _partition_pivot(idx: np.ndarray, keys: np.ndarray, first: int, last: int) -> int:
    a, b, c = first + 1, first + (last - first) // 2, last - 1
    ka, kb, kc = keys[idx[a]], keys[idx[b]], keys[idx[c]]
    if ka < kb:
        m = b if kb < kc else (c if ka < kc else a)
    else:
        m = a if ka < kc else (c if kb < kc else b)
    idx[first], idx[m] = idx[m], idx[first]
    pivot = keys[idx[first]]
    lo, hi = first + 1, last
    while True:
        while keys[idx[lo]] < pivot:
            lo += 1
        hi -= 1
        while pivot < keys[idx[hi]]:
            hi -= 1
        if not lo < hi:
            return lo
        idx[lo], idx[hi] = idx[hi], idx[lo]
        lo += 1


@numba.njit(**_JIT)
def _introsort(idx: np.ndarray, keys: np.ndarray, depth: int) -> None:
    stack = [(0, len(idx), depth)]
    while stack:
        first, last, limit = stack.pop()
        while last - first > _THRESHOLD:
            if limit == 0:
                _heap_sort(idx, keys, first, last)
                break
            limit -= 1
            cut = _partition_pivot(idx, keys, first, last)
            stack.append((cut, last, limit))
            last = cut


@numba.njit(**_JIT)
def _insertion_sort(idx: np.ndarray, keys: np.ndarray) -> None:
    n = len(idx)
    guarded = min(n, _THRESHOLD)
    for i in range(1, n):
        val = idx[i]
        if i < guarded and keys[val] < keys[idx[0]]:
            for j in range(i, 0, -1):
                idx[j] = idx[j - 1]
            idx[0] = val
            continue
        j = i
        while j > 0 and keys[val] < keys[idx[j - 1]]:  # j > 0 always holds past the first 16
            idx[j] = idx[j - 1]
            j -= 1
        idx[j] = val


def std_sort_order(keys: np.ndarray) -> np.ndarray:
    """The permutation ``std::sort`` (libstdc++) applies to elements with these keys.

    Parameters
    ----------
    keys : (n,) float
        Compared with ``<`` (as the tool's ``a.z < b.z``), in their own dtype.

    Returns
    -------
    (n,) int64
        ``keys[order]`` is sorted; equal keys in the order GCC's sort leaves them.
    """
    k = np.ascontiguousarray(keys)
    if k.ndim != 1:
        raise ValueError(f"keys must have shape (n,), got {k.shape}")
    idx = np.arange(len(k), dtype=np.int64)
    if len(k) > 1:
        _introsort(idx, k, 2 * (len(k).bit_length() - 1))
        _insertion_sort(idx, k)
    return idx
