"""The one worker core: interpreters that run one item at a time, die with their parent, and charge a crash to its item.

A :class:`WorkerPool` holds ``workers`` slots, each with a worker process: a
fresh interpreter (``python -c`` running :func:`serve`) talking over two
pipes. Workers do not re-run the caller's script (no ``if __name__ ==
"__main__"`` guard is needed), and no multiprocessing resource tracker is
started. The parent gives a slot one item at a time (:meth:`WorkerPool.give`)
and collects what comes back (:meth:`WorkerPool.wait`), so it always knows
which item every worker holds. What a worker runs is a :class:`WorkerSpec`: a
module-level ``start(*args)``, called once as the worker starts (load a
bundle, map a shared-memory slot), that returns the function each item is
passed to. Items and results travel by pickle over the pipes; a transport may
hand the worker file descriptors (``WorkerSpec.fds``) and put bulk data there
(the campaign pickles whole tasks, :mod:`depthfix.campaign.workers`; live
passes frames in shared memory, :mod:`depthfix.live.pool`).

Crashes: a worker that dies (a segfault or abort in native code, the
out-of-memory killer, a ``kill -9``) takes exactly its item with it. The slot
gets a new worker, the item runs again there, up to ``attempts`` runs in all,
and is then reported lost, under its key, with how the worker ended; every
other item goes on. An exception in the item's function is that item's result
(``"raised"``, with the traceback), and the worker goes on.

Signals: workers ignore SIGINT, SIGTERM and SIGHUP from their first
instruction (the parent blocks the three around the start, and the worker
ignores them before it unblocks them), so a Ctrl-C at a terminal, which
reaches the whole process group, stops the parent alone: it stops the
workers (SIGKILL) and handles the stop (:mod:`depthfix.interrupts`). A worker
is stopped from outside with SIGKILL. Death with the parent: on Linux the
kernel kills a worker when its parent goes (``prctl(PR_SET_PDEATHSIG,
SIGKILL)``), and on every system a thread in the worker waits on a lifeline
pipe whose other end only the parent holds, and ends the worker when it
closes. (Linux sends the death signal when the *thread* that started the
worker ends: use a pool from a thread that outlives it, as the main thread
does.)

>>> import math
>>> with WorkerPool([WorkerSpec.of(math.sqrt)]) as pool:
...     pool.give(0, "a", 9.0)
...     got = []
...     while not got:
...         got = pool.wait()
>>> got[0].status, got[0].value
('done', 3.0)
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import pickle
import signal
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from typing import Any

from depthfix.errors import DepthfixError, ParameterError

__all__ = ["BOOT", "DEFAULT_ATTEMPTS", "PARENT_POLL_S", "START_FAILURES", "STOP_SIGNALS", "Finished", "WorkerPool",
           "WorkerSpec", "describe_exit", "die_with_parent", "serve", "stop_signals_blocked", "watch_lifeline"]

DEFAULT_ATTEMPTS = 2
"""Runs of an item whose worker died before it is reported lost (a one-off kill is survived)."""
PARENT_POLL_S = 0.5
"""How often a worker without a lifeline checks that its parent still runs, s."""
START_FAILURES = 3
"""Workers of one slot that die before they are ready, running, before the pool gives up."""
_PR_SET_PDEATHSIG = 1
STOP_SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, n))
"""The signals that stop a command (Ctrl-C, SIGTERM, SIGHUP), where the system has them."""
BOOT = ("import signal as s; t = [getattr(s, n) for n in ('SIGINT', 'SIGTERM', 'SIGHUP') if hasattr(s, n)]; "
        "[s.signal(n, s.SIG_IGN) for n in t]; hasattr(s, 'pthread_sigmask') and s.pthread_sigmask(s.SIG_UNBLOCK, t); "
        "import sys; from depthfix.workerprocess import serve; serve(*map(int, sys.argv[1:5]))")
"""A worker's ``python -c`` program (its command line names ``depthfix.workerprocess``)."""


def describe_exit(exitcode: int | None) -> str:
    """How a process ended, in words: ``"was killed by SIGSEGV"``, ``"exited with code 3"``.

    >>> describe_exit(-11)
    'was killed by SIGSEGV'
    >>> describe_exit(3)
    'exited with code 3'
    """
    if exitcode is None:
        return "vanished"
    if exitcode < 0:
        try:
            return f"was killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"was killed by signal {-exitcode}"
    return f"exited with code {exitcode}"


def watch_lifeline(fd: int) -> None:
    """End this process once the write end of the pipe whose read end is ``fd`` has closed everywhere.

    The portable half of :func:`die_with_parent`: a daemon thread blocks on
    the pipe, which the parent never writes and the kernel closes when the
    parent ends, however it ends.
    """
    def watch() -> None:
        with contextlib.suppress(OSError):
            while os.read(fd, 1):
                pass
        os._exit(1)

    threading.Thread(target=watch, name="depthfix-lifeline", daemon=True).start()


def die_with_parent(parent_pid: int, lifeline_fd: int | None = None) -> None:
    """Make this process end when ``parent_pid`` does (a worker's first act; also a pool initializer).

    Parameters
    ----------
    parent_pid : int
    lifeline_fd : int, optional
        The read end of a pipe only the parent writes to (:func:`watch_lifeline`);
        without one, a thread checks the parent's pid every :data:`PARENT_POLL_S`.
    """
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    if os.getppid() != parent_pid:  # the parent died before the kernel was told
        os._exit(1)
    if lifeline_fd is not None:
        watch_lifeline(lifeline_fd)
        return

    def poll() -> None:
        while True:
            time.sleep(PARENT_POLL_S)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=poll, name="depthfix-parent-watch", daemon=True).start()


@dataclass(frozen=True)
class WorkerSpec:
    """What a worker runs: ``handle = start(*args)`` once, then ``handle(item)`` for each item.

    Attributes
    ----------
    start : callable
        Module-level (the worker imports it by name, on the parent's
        ``sys.path``); returns the per-item function. An error it raises stops
        the pool with that error (a :class:`DepthfixError` as it was).
    args : tuple
        Picklable.
    fds : tuple of int
        File descriptors the worker inherits, under the same numbers.
    """

    start: Callable[..., Callable[[Any], Any]]
    args: tuple[Any, ...] = ()
    fds: tuple[int, ...] = ()

    @classmethod
    def of(cls, fn: Callable[[Any], Any]) -> WorkerSpec:
        """A worker that runs ``fn(item)`` (a module-level function) for each item."""
        return cls(_itself, (fn,))


def _itself(fn: Callable[[Any], Any]) -> Callable[[Any], Any]:
    return fn


@dataclass(frozen=True)
class Finished:
    """An item that came back.

    Attributes
    ----------
    key : object
        The item's key, as given.
    status : str
        ``"done"`` (``value`` is the result), ``"raised"`` (``value`` is the
        exception and its traceback, as text) or ``"lost"`` (its worker died
        ``attempts`` times; ``value`` says how).
    value : object
    slot : int
        The slot that ran it (it holds nothing now).
    """

    key: Any
    status: str
    value: Any
    slot: int


def _send_result(outbox: Connection, status: str, value: Any) -> None:
    try:
        outbox.send((status, value))
    except (pickle.PicklingError, TypeError, AttributeError) as exc:  # nothing was sent: say why instead
        outbox.send(("raised", f"the result could not be pickled: {type(exc).__name__}: {exc}"))


def serve(read_fd: int, write_fd: int, lifeline_fd: int, parent_pid: int) -> None:
    """A worker's life: start, then take an item, run it, send the result, until the pipe closes (in the worker)."""
    die_with_parent(parent_pid, lifeline_fd)
    for signum in STOP_SIGNALS:
        signal.signal(signum, signal.SIG_IGN)
    inbox, outbox = Connection(read_fd, writable=False), Connection(write_fd, readable=False)
    path, spec = inbox.recv()  # the parent's import path first, so that the spec's module imports here too
    sys.path[:] = path
    try:
        spec = pickle.loads(spec)
        handle = spec.start(*spec.args)
    except Exception as exc:
        outbox.send(("failed", (exc.message, exc.hint, exc.problems) if isinstance(exc, DepthfixError)
                     else (f"a worker process could not start: {type(exc).__name__}: {exc}", None, [])))
        return
    outbox.send(("ready", None))
    while True:
        try:
            item = inbox.recv()
        except (EOFError, OSError):
            return
        try:
            result = handle(item)
        except Exception as exc:  # reported for this item alone; the worker goes on
            _send_result(outbox, "raised", f"{type(exc).__name__}: {exc}\n" + "".join(traceback.format_exception(exc)))
            continue
        _send_result(outbox, "done", result)


@contextlib.contextmanager
def stop_signals_blocked() -> Iterator[None]:
    """Block SIGINT, SIGTERM and SIGHUP in this thread (a process started now inherits the mask)."""
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)  # a signal that came meanwhile is delivered here


def _times(n: int) -> str:
    return {1: "once", 2: "twice"}.get(n, f"{n} times")


class _Worker:
    """One worker process, its pipes and lifeline, and the item it holds."""

    def __init__(self) -> None:
        self.proc: subprocess.Popen[bytes] | None = None
        self.inbox: Connection | None = None
        self.outbox: Connection | None = None
        self.lifeline: int | None = None
        self.ready = self.dead = False
        self.item: tuple[Any, Any] | None = None

    def start(self, spec: WorkerSpec) -> None:
        down_r, down_w = os.pipe()
        up_r, up_w = os.pipe()
        life_r, self.lifeline = os.pipe()
        self.outbox, self.inbox = Connection(down_w, readable=False), Connection(up_r, writable=False)
        try:
            with stop_signals_blocked():
                self.proc = subprocess.Popen([sys.executable, "-c", BOOT, str(down_r), str(up_w), str(life_r),
                                              str(os.getpid())], pass_fds=(down_r, up_w, life_r, *spec.fds))
        except OSError as exc:
            raise DepthfixError(f"cannot start a worker process ({sys.executable}): {exc}",
                                hint="check the system's process and memory limits") from None
        finally:
            for fd in (down_r, up_w, life_r):
                os.close(fd)
        with contextlib.suppress(OSError):  # it died already: its pipe says so next
            self.outbox.send((list(sys.path), pickle.dumps(spec)))

    def give(self, item: tuple[Any, Any]) -> None:
        self.item = item
        assert self.outbox is not None
        with contextlib.suppress(OSError):  # it died; its pipe says so next
            self.outbox.send(item[1])

    def messages(self) -> list[tuple[str, Any]]:
        """Every message waiting; marks the worker dead when its pipe has closed (it exited)."""
        out = []
        assert self.inbox is not None
        try:
            while self.inbox.poll():
                out.append(self.inbox.recv())
        except (EOFError, OSError):
            self.dead = True
        return out

    def stop(self) -> int | None:
        """Kill the process now, reap it and close its pipes; how it ended (negative: a signal)."""
        code = None
        if self.proc is not None:
            with contextlib.suppress(OSError):
                self.proc.kill()
            code = self.proc.wait()
        for conn in (self.inbox, self.outbox):
            if conn is not None:
                conn.close()
        if self.lifeline is not None:
            os.close(self.lifeline)
        self.proc = self.inbox = self.outbox = self.lifeline = None
        return code


class WorkerPool:
    """Worker processes in slots, one item each at a time, a dead worker replaced (see the module docstring).

    Parameters
    ----------
    specs : sequence of WorkerSpec
        One a slot: what its workers run.
    attempts : int
        Runs of an item whose worker dies before it is lost (1: lost at once).

    Raises
    ------
    ParameterError
        For no slots or ``attempts`` below 1.
    """

    def __init__(self, specs: Sequence[WorkerSpec], *, attempts: int = DEFAULT_ATTEMPTS) -> None:
        if not specs:
            raise ParameterError("specs", [], "must name at least one worker")
        if isinstance(attempts, bool) or not isinstance(attempts, int) or attempts < 1:
            raise ParameterError("attempts", attempts, "must be a whole number, at least 1")
        self.attempts = attempts
        self._specs = list(specs)
        self._workers: list[_Worker] = []
        self._deaths: dict[Any, int] = {}
        self._start_failures = [0] * len(specs)
        try:
            for i in range(len(specs)):
                self._workers.append(_Worker())
                self._workers[i].start(self._specs[i])
        except BaseException:
            self.close()
            raise

    def __enter__(self) -> WorkerPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def idle(self) -> list[int]:
        """The slots that hold no item (their worker may still be starting: an item given waits for it)."""
        return [i for i, w in enumerate(self._workers) if w.item is None]

    @property
    def busy(self) -> int:
        """Items given and not yet finished."""
        return sum(w.item is not None for w in self._workers)

    @property
    def ready(self) -> bool:
        """Whether every slot's worker has started."""
        return all(w.ready for w in self._workers)

    @property
    def pids(self) -> list[int | None]:
        """The process id of each slot's worker now."""
        return [w.proc.pid if w.proc is not None else None for w in self._workers]

    def give(self, slot: int, key: Any, item: Any) -> None:
        """Give ``slot``'s worker ``item`` (picklable) under ``key`` (unique among the items of the pool)."""
        if slot not in self.idle():
            raise ParameterError("slot", slot, "holds an item already: give it another once it is finished")
        proc = self._workers[slot].proc
        if proc is not None and proc.poll() is not None:  # it died idle: the item goes to its successor
            self._replace(slot)
        self._workers[slot].give((key, item))

    def wait(self, timeout: float | None = None) -> list[Finished]:
        """Wait up to ``timeout`` s (``None``: for ever) for any worker; the items that finished meanwhile.

        Raises
        ------
        DepthfixError
            A worker's ``start`` raised (its error), or a slot's workers died
            before they were ready :data:`START_FAILURES` times running.
        """
        wait([w.inbox for w in self._workers if w.inbox is not None], timeout)  # a message, or a pipe's end
        out: list[Finished] = []
        for i, w in enumerate(self._workers):
            for status, value in w.messages():
                if status == "ready":
                    w.ready, self._start_failures[i] = True, 0
                elif status == "failed":
                    raise DepthfixError(*value)
                elif w.item is not None:
                    out.append(Finished(w.item[0], status, value, i))
                    w.item = None
            if w.dead:
                out += self._replace(i)
        return out

    def wait_ready(self, timeout: float) -> None:
        """Wait until every slot's worker has started (before any item is given).

        Raises
        ------
        DepthfixError
            As :meth:`wait`, or when they have not started within ``timeout`` s.
        """
        if self.busy:
            raise ParameterError("busy", self.busy, "items are held: wait_ready comes before the first give")
        deadline = time.monotonic() + timeout
        while not self.ready:
            left = deadline - time.monotonic()
            if left <= 0:
                raise DepthfixError(f"worker processes did not start within {timeout:g} s",
                                    hint="check the machine's load, or use fewer workers")
            self.wait(left)

    def _replace(self, i: int) -> list[Finished]:
        """Bury slot ``i``'s dead worker, charge or re-queue its item, and start another."""
        w = self._workers[i]
        code = w.stop()
        out: list[Finished] = []
        again = None
        if w.item is not None and w.ready:
            key = w.item[0]
            n = self._deaths[key] = self._deaths.get(key, 0) + 1
            if n < self.attempts:
                again = w.item  # run again on the slot's next worker
            else:
                out.append(Finished(key, "lost", f"its worker process {describe_exit(code)} while evaluating it, "
                                                 f"{_times(n)} (a crash in native code, or killed from outside)", i))
        elif not w.ready:
            again = w.item  # an item given to a worker that never started is not charged
            self._start_failures[i] += 1
            if self._start_failures[i] >= START_FAILURES:
                raise DepthfixError(f"worker processes {describe_exit(code)} before they were ready, "
                                    f"{START_FAILURES} times running",
                                    hint=f"check that depthfix imports: {sys.executable} -c 'import "
                                         "depthfix.workerprocess'")
        self._workers[i] = fresh = _Worker()
        fresh.start(self._specs[i])
        if again is not None:
            fresh.give(again)
        return out

    def close(self) -> None:
        """Stop every worker now (SIGKILL) and reap it."""
        for w in self._workers:
            w.stop()
