"""Items taken one at a time by a process and the child it forks: whichever is free takes the next.

Splitting a map in two fixed halves (:func:`depthfix.forkhalf.fork_half`)
leaves one core idle for as long as one half outlasts the other, and this
process's half does: it also hashes the inputs and draws the progress bar.
:class:`Claims` hands out the items instead. The count of items taken lives
in shared memory (:func:`~depthfix.forkhalf.shared_zeros`), changed under a
POSIX record lock (``os.lockf`` on an anonymous file), which the kernel
releases when its holder dies: a child killed while it takes an item never
leaves the lock held. Each item's taker is recorded, so that the items of a
worker that failed can be taken again by the one that repairs it
(:meth:`Claims.take` yields them first).

>>> claims = Claims(4)
>>> first = claims.take(0)
>>> next(first), list(claims.take(1)), list(first)
(0, [1, 2, 3], [])
>>> claims.taken_by(1)
[1, 2, 3]
>>> claims.close()
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

import numpy as np

from depthfix.errors import ParameterError
from depthfix.forkhalf import shared_zeros

__all__ = ["Claims"]

_WORKERS = 127
"""Workers a taker's record can name (an int8, 0 for none)."""


class Claims:
    """Items ``0 .. count - 1`` handed out in order, one at a time, to the workers that ask.

    Create it before forking: the counts are shared with the children forked after.

    Parameters
    ----------
    count : int
        Items, at least 0.
    """

    def __init__(self, count: int) -> None:
        if count < 0:
            raise ParameterError("count", count, "at least 0")
        self.count = int(count)
        self._next = shared_zeros((1,), np.int64)
        self._taker = shared_zeros((max(self.count, 1),), np.int8)  # worker + 1; 0: not taken
        self._fd: int | None = None  # one process without fork (off Linux) needs no lock: nobody else takes
        if hasattr(os, "memfd_create"):
            self._fd = os.memfd_create("depthfix-claims", os.MFD_CLOEXEC)

    def take(self, worker: int) -> Iterator[int]:
        """Items for ``worker``: first those recorded as its (a failed worker's, to repair), then each next one.

        Parameters
        ----------
        worker : int
            0 to 126: this process's number, or a child's.

        Yields
        ------
        int
            An item no other worker has been given; each is taken only as the one before is done with.
        """
        if not 0 <= worker < _WORKERS:
            raise ParameterError("worker", worker, f"0 to {_WORKERS - 1}")
        yield from self.taken_by(worker)
        while (item := self._claim(worker)) is not None:
            yield item

    def taken_by(self, worker: int) -> list[int]:
        """The items ``worker`` has taken so far, in order."""
        return np.flatnonzero(self._taker[:self.count] == worker + 1).tolist()

    def _claim(self, worker: int) -> int | None:
        with self._locked():
            item = int(self._next[0])
            if item >= self.count:
                return None
            self._taker[item] = worker + 1  # recorded first: a worker that dies here has the item to repair
            self._next[0] = item + 1
        return item

    @contextlib.contextmanager
    def _locked(self) -> Iterator[None]:
        if self._fd is None:
            yield
            return
        os.lockf(self._fd, os.F_LOCK, 0)  # whole file; released by the kernel if this process dies
        try:
            yield
        finally:
            os.lockf(self._fd, os.F_ULOCK, 0)

    def close(self) -> None:
        """Close the lock's file (the counts stay readable); idempotent."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
