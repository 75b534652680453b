"""Map a function over items with the second half computed by a forked child: two cores for GIL-bound work.

:func:`fork_half` starts a child process (``os.fork``: it shares this process's
memory, copy-on-write, so nothing is sent to it) that computes ``fn`` over the
second half of the items and sends the results back, pickled, through a pipe,
while this process computes the first half; :meth:`ForkedHalf.results` joins
them. Small NumPy work under Python's GIL (a sequence's per-frame figures)
then uses a second core, which threads cannot.

Nothing it computes differs from ``[fn(x) for x in items]``: the child runs
the same code on the same memory, and Python floats pickle exactly. Whatever
goes wrong in the child is repaired in this process, which computes the
child's half itself: an exception in ``fn`` (raised here again, as it would be
without the child), the child's death (a crash, the out-of-memory killer, a
``kill -9``), or a child that sends nothing within ``timeout_s`` after this
process's own half is done, or within ``timeout_s`` of its last sign of
progress where a ``heartbeat`` tells (it is killed: a deadlock a fork can
leave, in a library's thread state, costs time, never a hang).

The child is only forked where that is safe and worth it: on Linux, with at
least ``min_items`` items; elsewhere, and when ``fork`` fails, everything is
computed here. It ignores Ctrl-C, SIGTERM and SIGHUP (this process handles
them and kills the child on its way out), dies with this process
(``PR_SET_PDEATHSIG``), and ends with ``os._exit``: no exit function, no
buffered output of this process is run or written twice.

>>> half = fork_half(lambda x: x * x, list(range(100)), min_items=10)
>>> half.results() == [x * x for x in range(100)]
True
"""

from __future__ import annotations

import contextlib
import mmap
import os
import pickle
import select
import signal
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, Generic, TypeVar

from depthfix.errors import ParameterError

if TYPE_CHECKING:
    import numpy as np

__all__ = ["DEFAULT_MIN_ITEMS", "DEFAULT_TIMEOUT_S", "HEARTBEAT_S", "ForkedHalf", "fork_half", "shared_zeros"]

DEFAULT_MIN_ITEMS = 16
"""Fewest items worth a child: forking a large process takes a few milliseconds."""
DEFAULT_TIMEOUT_S = 30.0
"""How long the child may still take once this process's half is done, s (then it is killed)."""
HEARTBEAT_S = 0.25
"""How often a ``heartbeat`` is read while the child's half is awaited, s."""

T = TypeVar("T")
R = TypeVar("R")


class ForkedHalf(Generic[T, R]):
    """The map started by :func:`fork_half`; :meth:`results` computes this process's half and joins the child's.

    Attributes
    ----------
    pid : int or None
        The child's process id (None when nothing was forked).
    forked_items : int
        How many items the child was given (0 without a child).
    repaired : str or None
        Why the child's half was computed here after all (None if it was not).
    """

    def __init__(self, fn: Callable[[T], R], items: Sequence[T], split: int, pid: int | None,
                 fd: int | None, timeout_s: float, heartbeat: Callable[[], object] | None = None) -> None:
        self._fn, self._items, self._split = fn, items, split
        self.pid, self._fd, self._timeout_s, self._heartbeat = pid, fd, timeout_s, heartbeat
        self.forked_items = len(items) - split if pid is not None else 0
        self.repaired: str | None = None

    def results(self) -> list[R]:
        """``[fn(x) for x in items]``: the first half here, the second from the child (see the module docstring)."""
        try:
            mine = [self._fn(x) for x in self._items[:self._split]]
            theirs = self._collect()
        finally:
            self.close()
        if theirs is None:
            theirs = [self._fn(x) for x in self._items[self._split:]]
        return mine + theirs

    def _collect(self) -> list[R] | None:
        if self.pid is None:
            return None
        data, deadline = bytearray(), time.monotonic() + self._timeout_s
        beat = self._heartbeat() if self._heartbeat is not None else None
        while True:
            left = deadline - time.monotonic()
            wait = left if self._heartbeat is None else min(left, HEARTBEAT_S)
            if left <= 0:
                since = " of its last progress" if self._heartbeat is not None else ""
                self.repaired = f"the child sent nothing within {self._timeout_s:g} s{since}"
                return None
            if not select.select([self._fd], [], [], wait)[0]:
                if self._heartbeat is not None and (now := self._heartbeat()) != beat:
                    beat, deadline = now, time.monotonic() + self._timeout_s  # it progresses: not hung
                continue
            chunk = os.read(self._fd, 1 << 20)  # type: ignore[arg-type]
            if not chunk:
                break
            data += chunk
        try:
            status, value = pickle.loads(data)
        except Exception:  # a child that died mid-write: its half is computed here
            self.repaired = "the child ended before its results were whole"
            return None
        if status != "done":
            self.repaired = f"the child's half raised {value}"
            return None
        return value

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()

    def close(self) -> None:
        """Kill and reap the child if it still runs (what :meth:`results` does on its way out); idempotent."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
        if self.pid is not None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, signal.SIGKILL)  # it has written all it will: never left running
            with contextlib.suppress(ChildProcessError):
                os.waitpid(self.pid, 0)
            self.pid = None


def fork_half(fn: Callable[[T], R], items: Sequence[T], *, child_share: float = 0.5,
              min_items: int = DEFAULT_MIN_ITEMS, timeout_s: float = DEFAULT_TIMEOUT_S,
              heartbeat: Callable[[], object] | None = None) -> ForkedHalf[T, R]:
    """Start computing ``fn`` over the second half of ``items`` in a forked child.

    Call it before starting other threads that run while the map does (a thread busy at the fork
    is not in the child, and what it holds stays held there).

    Parameters
    ----------
    fn : callable
        ``fn(item) -> result``; results must pickle.
    items : sequence
    child_share : float
        The fraction of the items the child computes (the last ones), in [0, 1]: more than half when this
        process has other work meanwhile.
    min_items : int
        Fewest items for which a child is forked.
    timeout_s : float
        How long the child may still take once this process's half is done, s; with a ``heartbeat``,
        how long it may go without progress.
    heartbeat : callable, optional
        ``heartbeat()``: a value the child changes as it progresses (a count in shared memory), read every
        :data:`HEARTBEAT_S` while the child's half is awaited; each change restarts ``timeout_s``. It may
        also report that progress (a progress bar).

    Returns
    -------
    ForkedHalf
        Its :meth:`~ForkedHalf.results` are ``[fn(x) for x in items]``; :meth:`~ForkedHalf.close` it (in a
        ``finally``) where something may raise before them.
    """
    if not 0.0 <= child_share <= 1.0:
        raise ParameterError("child_share", child_share, "a fraction in [0, 1]")
    if not timeout_s > 0:
        raise ParameterError("timeout_s", timeout_s, "must be more than 0 s")
    items = list(items)
    split = len(items) - int(child_share * len(items))  # the child: the share, rounded down
    forkable = sys.platform.startswith("linux") and hasattr(os, "fork")
    if not forkable or len(items) < max(2, min_items) or split == len(items):
        return ForkedHalf(fn, items, len(items), None, None, timeout_s)
    from depthfix.workerprocess import STOP_SIGNALS, stop_signals_blocked

    parent, (rfd, wfd) = os.getpid(), os.pipe()
    try:
        with stop_signals_blocked(), warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)  # 3.12's warning of a fork beside threads
            pid = os.fork()
    except OSError:
        os.close(rfd)
        os.close(wfd)
        return ForkedHalf(fn, items, len(items), None, None, timeout_s)
    if pid == 0:  # the child: never returns
        _child(fn, items[split:], wfd, rfd, parent, STOP_SIGNALS)
    os.close(wfd)
    return ForkedHalf(fn, items, split, pid, rfd, timeout_s, heartbeat)


def shared_zeros(shape: tuple[int, ...], dtype: Any) -> np.ndarray:
    """Zeros in anonymous shared memory (an ``mmap``): what a child forked later writes there, this process reads.

    Parameters
    ----------
    shape : tuple of int
    dtype : numpy dtype

    Returns
    -------
    ndarray
        ``shape``, ``dtype``, all zero, writable; its pages are taken as they are first written.

    >>> a = shared_zeros((2, 3), "int64")
    >>> a.shape, int(a.sum())
    ((2, 3), 0)
    """
    import numpy as np

    count, item = int(np.prod(shape, dtype=np.int64)), np.dtype(dtype).itemsize
    return np.frombuffer(mmap.mmap(-1, max(count * item, 1)), dtype=dtype, count=count).reshape(shape)


def _child(fn: Callable[[T], R], items: Sequence[T], wfd: int, rfd: int, parent: int,
           stop_signals: tuple[int, ...]) -> None:
    """Compute ``fn`` over ``items``, write ``("done", results)`` or ``("raised", text)`` to ``wfd``, exit."""
    code = 1
    try:
        for signum in stop_signals:  # blocked since before the fork: ignored before any can arrive
            signal.signal(signum, signal.SIG_IGN)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, stop_signals)
        os.close(rfd)
        from depthfix.workerprocess import die_with_parent

        die_with_parent(parent)
        try:
            message = ("done", [fn(x) for x in items])
        except BaseException as exc:  # reported; the parent computes this half itself
            message = ("raised", f"{type(exc).__name__}: {exc}")
        data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
        view = memoryview(data)
        while view:
            view = view[os.write(wfd, view):]
        code = 0
    finally:
        os._exit(code)
