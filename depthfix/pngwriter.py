"""PNG files encoded in a thread pool and written in order, by the thread that asked for them.

PNG encoding is most of the cost of saving a frame (3-12 ms for a
1280 x 720 colour image and about 4 ms for its depth, one core, with
:mod:`depthfix.pngencode`), and it releases the GIL, so :class:`PngWriter`
hands each image to a small pool of threads and goes on reading the next
frame. The bytes are those of :func:`depthfix.images.encode_png` (the same
call), so a file written this way is byte for byte the file a synchronous
write gives.

Only the encoding runs in the pool. Files are written by the caller's thread,
in the order they were submitted, when a later :meth:`PngWriter.submit` finds
them encoded or at :meth:`PngWriter.flush`: nothing is ever written into a
folder after the caller has moved on (an :func:`~depthfix.atomic.atomic_directory`
removing its temporary folder after an error cannot race a late write).
Each image is copied when submitted, so a source may reuse its buffers. At
most :attr:`PngWriter.window` images wait at a time; a submit beyond that
writes the oldest first.

>>> import numpy as np, tempfile
>>> from depthfix.images import read_image_file
>>> folder = Path(tempfile.mkdtemp())
>>> w = PngWriter()
>>> w.submit(folder / "a.png", np.arange(12, dtype=np.uint16).reshape(3, 4))
>>> w.flush()
>>> read_image_file(folder / "a.png", depth=16).tolist()
[[0, 1, 2, 3], [4, 5, 6, 7], [8, 9, 10, 11]]
"""

from __future__ import annotations

import os
import threading
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np

from depthfix.images import encode_png

__all__ = ["ENCODE_THREADS_MAX", "PngWriter", "encode_threads"]

ENCODE_THREADS_MAX = 4
"""The most encoding threads used, whatever the core count."""

_POOL: ThreadPoolExecutor | None = None
_POOL_LOCK = threading.Lock()


def encode_threads() -> int:
    """Threads of the shared encoding pool: the cores this process may run on, 1 to :data:`ENCODE_THREADS_MAX`."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return max(1, min(ENCODE_THREADS_MAX, cores))


def _pool() -> ThreadPoolExecutor:
    """The process's encoding pool, started on first use."""
    global _POOL
    with _POOL_LOCK:
        if _POOL is None:
            _POOL = ThreadPoolExecutor(max_workers=encode_threads(), thread_name_prefix="depthfix-png")
        return _POOL


class PngWriter:
    """Encode PNGs in the shared pool; write them in submission order from the calling thread.

    Parameters
    ----------
    window : int, optional
        Images encoded or waiting at a time (default twice the pool's threads).
    """

    def __init__(self, window: int | None = None) -> None:
        self.window = max(1, window if window is not None else 2 * encode_threads())
        self._pending: deque[tuple[Path, Future[bytes]]] = deque()

    def submit(self, path: str | Path, image: np.ndarray) -> None:
        """Queue ``image`` for ``path``, writing whichever earlier images are encoded already.

        Parameters
        ----------
        path : path
            The file to write (its folder must exist).
        image : (h, w, 3) uint8 RGB, (h, w) uint8 or (h, w) uint16
            Copied now.

        Raises
        ------
        ValueError, OSError
            From an earlier image that could not be encoded or written.
        """
        self._pending.append((Path(path), _pool().submit(encode_png, np.array(image, copy=True))))
        while self._pending and (len(self._pending) > self.window or self._pending[0][1].done()):
            self._write_oldest()

    def flush(self) -> None:
        """Wait for every queued image and write it.

        Raises
        ------
        ValueError, OSError
            From an image that could not be encoded or written.
        """
        while self._pending:
            self._write_oldest()

    def discard(self) -> None:
        """Forget the queued images without writing them (after an error)."""
        for _, fut in self._pending:
            fut.cancel()
        self._pending.clear()

    def __len__(self) -> int:
        return len(self._pending)

    def _write_oldest(self) -> None:
        path, fut = self._pending.popleft()
        try:
            path.write_bytes(fut.result())
        except BaseException:
            self.discard()
            raise
