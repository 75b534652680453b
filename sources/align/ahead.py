"""Depth aligned to colour a few frames ahead, in threads, handed back in the recording's order.

Aligning a 1280 x 720 depth image by the ``nearest`` rule
(:class:`~depthfix.sources.align.reproject.DepthReprojector`) costs about 50 ms of one
core, more than reading and decoding the frame, and its kernels release the
GIL (Numba ``nogil``, NumPy, OpenCV). :class:`AlignAhead` therefore aligns up
to :data:`ALIGN_AHEAD_FRAMES` frames at once in a small thread pool while the
source reads on, and hands each frame back in the order it was put in, with
the frames a source refused (``dropped``) kept in their place among them, so
that what a consumer sees, and when it sees it relative to the drops, is
exactly what aligning each frame in turn gives. The reprojector holds no
per-call state (its tables are built once), so frames can be aligned
concurrently; the bytes are those of a call in the reading thread.

>>> ahead = AlignAhead(None)
>>> ahead.put(None, (3, 0.1, "no depth"))
>>> [x for x in ahead.ready(everything=True)]
[(None, (3, 0.1, 'no depth'))]
>>> ahead.close()
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from depthfix.pngwriter import encode_threads
from depthfix.sequence import Frame
from depthfix.sources.align.reproject import DepthReprojector

__all__ = ["ALIGN_AHEAD_FRAMES", "AlignAhead", "RawFrame"]

ALIGN_AHEAD_FRAMES = 4
"""Frames read and being aligned before the oldest is handed back (a constant: the output never depends on it)."""


@dataclass(frozen=True, eq=False)
class RawFrame:
    """A frame as read, its depth in the depth camera's own frame (not yet aligned).

    Attributes
    ----------
    color : (h, w, 3) uint8
    depth : (hd, wd) uint16
        Raw depth units of the depth camera.
    timestamp_s : float or None
    index : int or None
    metadata : dict
    """

    color: np.ndarray = field(repr=False)
    depth: np.ndarray = field(repr=False)
    timestamp_s: float | None = None
    index: int | None = None
    metadata: Mapping[str, Any] = field(default_factory=dict)

    def aligned(self, reprojector: DepthReprojector | None) -> Frame:
        """The :class:`~depthfix.sequence.Frame`, depth aligned by ``reprojector`` (None: already aligned)."""
        depth = self.depth if reprojector is None else reprojector(self.depth)
        return Frame(self.color, depth, timestamp_s=self.timestamp_s, index=self.index, metadata=self.metadata)


class AlignAhead:
    """Align frames in a thread pool; hand them (and drops) back in order.

    Parameters
    ----------
    reprojector : DepthReprojector or None
        None: the depth is aligned already, and frames pass straight through.
    window : int
        Frames in flight before :meth:`ready` waits for the oldest.
    """

    def __init__(self, reprojector: DepthReprojector | None, window: int = ALIGN_AHEAD_FRAMES) -> None:
        self.reprojector = reprojector
        self.window = max(1, window)
        self._items: deque[tuple[Future[Frame] | None, tuple | None]] = deque()
        self._pool: ThreadPoolExecutor | None = None

    def put(self, raw: RawFrame | None, dropped: tuple | None = None) -> None:
        """Queue a frame to align, or (``raw`` None) a drop's ``(index, timestamp_s, reason)``."""
        if raw is None:
            self._items.append((None, dropped))
            return
        fut: Future[Frame]
        if self.reprojector is None:
            fut = Future()
            fut.set_result(raw.aligned(None))
        else:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(max_workers=encode_threads(), thread_name_prefix="depthfix-align")
            fut = self._pool.submit(raw.aligned, self.reprojector)
        self._items.append((fut, None))

    def ready(self, everything: bool = False) -> Iterator[tuple[Frame | None, tuple | None]]:
        """``(frame, None)`` or ``(None, dropped)`` from the oldest on, while the oldest is done or too many wait.

        Parameters
        ----------
        everything : bool
            Wait for every queued frame (at the end of the source).

        Raises
        ------
        Exception
            Whatever aligning the oldest frame raised (the frames queued after
            it are dropped).
        """
        while self._items:
            fut, dropped = self._items[0]
            if not (everything or len(self._items) > self.window or fut is None or fut.done()):
                return
            self._items.popleft()
            if fut is None:
                yield None, dropped
                continue
            try:
                frame = fut.result()
            except BaseException:  # the frames after it are never handed back, as when aligning in turn
                self.close()
                raise
            yield frame, None

    def close(self) -> None:
        """Drop what is queued and stop the threads (the ones running finish in the background)."""
        for fut, _ in self._items:
            if fut is not None:
                fut.cancel()
        self._items.clear()
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None
