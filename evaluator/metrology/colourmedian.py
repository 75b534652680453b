"""The per-pixel median of a stack of colour frames: a sequence's temporal-median colour.

:func:`colour_median` gives ``np.median(stack, axis=0).round().astype(np.uint8)``
bit for bit. NumPy's median partitions each pixel's values down the frame
axis, which is strided; here each block of pixels is laid out with its frames
contiguous and radix-sorted (``kind="stable"`` sorts 8-bit values by counting),
and the middle two are averaged as :func:`numpy.median` averages them. On 900
frames of a 188 x 320 rectangle with sensor noise (an sd of 3 levels) it took
0.33 s of CPU where ``np.median`` took 1.52 s (the same within 15 % on frames
that repeat a few images exactly, as the benchmark's do).

>>> import numpy as np
>>> stack = np.array([[[10, 200]], [[12, 0]], [[11, 255]], [[13, 1]]], dtype=np.uint8)
>>> colour_median(stack).tolist()  # (11 + 12) / 2 = 11.5 rounds to even, (1 + 200) / 2 = 100.5 too
[[12, 100]]
"""

from __future__ import annotations

import numpy as np

__all__ = ["colour_median"]


def colour_median(stack: np.ndarray) -> np.ndarray:
    """Each pixel's (and channel's) median over the frames, rounded half to even.

    Parameters
    ----------
    stack : (m, ...) uint8
        m >= 1 frames (a block of rows of them: the sort's copy is the block's size).

    Returns
    -------
    (...) uint8
        ``np.median(stack, axis=0).round().astype(np.uint8)``.
    """
    s = np.asarray(stack)
    if s.dtype != np.uint8 or s.ndim < 1 or not len(s):
        raise ValueError(f"stack must be (m >= 1, ...) uint8, got {s.dtype} of shape {s.shape}")
    m = len(s)
    lanes = np.ascontiguousarray(np.moveaxis(s, 0, -1))  # each pixel's frames contiguous
    lanes.sort(axis=-1, kind="stable")  # a radix sort for 8-bit values
    lo, hi = lanes[..., (m - 1) // 2], lanes[..., m // 2]
    return ((lo.astype(np.float64) + hi) / 2.0).round().astype(np.uint8)  # numpy's mean of the middle two
