"""One thread for the libraries' own pools while depthfix computes: BLAS and OpenCV.

NumPy's matrix products (``a @ b`` on an ``(n, 3)`` array, the dot of two
long vectors) call OpenBLAS, which splits them over as many threads as
there are cores. Depthfix's products are small and memory-bound: waking the
pool costs more than it saves, up to milliseconds a call on a loaded
machine (an evaluation of one 1280 x 720 frame took 1.6 times its
single-thread time with two threads). The split also moves the last bits
of a sum with the core count, so the same inputs gave different bytes on
different machines. :func:`one_blas_thread` limits every loaded BLAS to one
thread for the duration of a ``with`` block (threadpoolctl) and restores
the user's setting after it.

OpenCV splits its filters, colour conversions and marker search over a pool
of its own (``cv::parallel_for_``), on images of a pattern's size, where the
split costs more than it saves too: a 60-frame sequence took 7 % more wall
time and 6 % more CPU with it (its outputs are the same bytes either way,
OpenCV's results do not depend on its thread count).
:func:`one_opencv_thread` sets it to one thread for a block, and
:func:`one_thread_each` does both.

>>> import numpy as np
>>> with one_blas_thread():
...     float(np.arange(1000.0) @ np.arange(1000.0))
332833500.0
>>> import cv2
>>> before = cv2.getNumThreads()
>>> with one_opencv_thread():
...     cv2.getNumThreads()
1
>>> cv2.getNumThreads() == before
True
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

__all__ = ["one_blas_thread", "one_opencv_thread", "one_thread_each"]

_lock = threading.Lock()
_controller: Any = None


def _blas_controller() -> Any:
    """The threadpoolctl controller of the BLAS libraries loaded so far, made once (it costs ~1 ms)."""
    global _controller
    with _lock:
        if _controller is None:
            import numpy  # noqa: F401  (its BLAS must be loaded before the controller looks)
            from threadpoolctl import ThreadpoolController

            _controller = ThreadpoolController()
        return _controller


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """Limit every BLAS library to one thread inside the block (see the module docstring).

    The libraries are found the first time (NumPy's and SciPy's OpenBLAS are
    loaded by then); the limit is process-wide, so other threads' products
    in the block run on one thread too.
    """
    with _blas_controller().limit(limits=1, user_api="blas"):
        yield


@contextmanager
def one_opencv_thread() -> Iterator[None]:
    """Run OpenCV's parallel loops on one thread inside the block (see the module docstring).

    The setting is process-wide (``cv2.setNumThreads``); the one before the
    block is restored after it.
    """
    import cv2

    before = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        cv2.setNumThreads(before)


@contextmanager
def one_thread_each() -> Iterator[None]:
    """:func:`one_blas_thread` and :func:`one_opencv_thread` together."""
    with one_blas_thread(), one_opencv_thread():
        yield
