"""Read the items of a sequence ahead of their use, in a thread of their own.

:func:`read_ahead` runs ``read(0)``, ``read(1)``, ... in one background
thread (a :class:`concurrent.futures.ThreadPoolExecutor` of one worker) a
few items ahead of the consumer, and hands out their futures in order. A
sequence's frames are decoded this way while the previous frame is
evaluated, where one process evaluates them all: PNG decoding and file
reads release the GIL, so they overlap the evaluation on another core
(where a forked child evaluates frames too, both cores are busy already and
each process reads in line, :mod:`depthfix.evaluator.frameloop`). The live command's feed
(:mod:`depthfix.live.feed`) does the same for a recording or a camera, with
pacing and dropping; this is its plain form for files on disk, where every
item is read and none is dropped.

An item whose ``read`` raises keeps its exception: ``future.result()``
raises it for that item alone, and the items after it are still read.

>>> futures = read_ahead(lambda k: 10 * k, 4)
>>> [f.result() for f in futures]
[0, 10, 20, 30]
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TypeVar

__all__ = ["AHEAD", "read_ahead"]

AHEAD = 2
"""Items read ahead of the one being used: the memory of this many more decoded frames."""

T = TypeVar("T")


def read_ahead(read: Callable[[int], T], count: int, ahead: int = AHEAD) -> Iterator[Future[T]]:
    """The futures of ``read(k)`` for ``k = 0 .. count - 1``, in order, each read up to ``ahead`` items early.

    Parameters
    ----------
    read : callable
        ``read(k)``: item ``k``; called in the background thread, in order.
    count : int
        Items.
    ahead : int
        While the consumer holds item ``k``, items ``k + 1 .. k + ahead``
        are read or queued (``ahead >= 1``).

    Yields
    ------
    Future
        Item ``k``'s: ``result()`` waits for it and returns it, or raises what
        ``read(k)`` raised.

    Notes
    -----
    Closing the iterator (``close()``, or an exception in the consumer, e.g.
    Ctrl-C) cancels the items not yet started and waits for the one being
    read.
    """
    if ahead < 1:
        raise ValueError(f"ahead must be at least 1, got {ahead}")
    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="depthfix-read-ahead")
    pending: deque[Future[T]] = deque()
    try:
        for k in range(count):
            pending.append(pool.submit(read, k))
            if len(pending) > ahead:
                yield pending.popleft()
        while pending:
            yield pending.popleft()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
