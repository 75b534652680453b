"""Ctrl-C, SIGTERM and SIGHUP: every command stops the same clean way, at any moment, and says which it was.

A command stopped by Ctrl-C, ``kill PID``, a closed terminal or a CI timeout
stops as it does on Ctrl-C: temporaries removed, partial work kept or
discarded as the command documents, one line naming the signal
(``interrupted``, ``terminated``, ``hung up``) and exit status 128 + the
signal's number (130, 143, 129), as a shell reports it.

Inside :func:`termination_as_interrupt` the three signals raise
:class:`Interrupted` (a ``KeyboardInterrupt``) in the main thread, except
while a module is being imported: then the signal is held and delivered as
soon as the outermost import returns (and likewise while trimesh or numba's
compiler runs). Third-party modules are not safe to
interrupt while they import: trimesh catches ``BaseException`` around its
optional imports (so Ctrl-C was lost and the command ran on), and a
``KeyboardInterrupt`` halfway through scipy, numba or OCP leaves a
half-initialised module that fails later with an unrelated error
(``NameError: _ndimage_api``, ``SystemError: CPUDispatcher``, ``ImportError``).
trimesh also catches ``BaseException`` while it reads a mesh, so a Ctrl-C
there became "cannot read reference mesh".

>>> import os, signal
>>> with termination_as_interrupt():
...     try:
...         os.kill(os.getpid(), signal.SIGTERM)
...     except Interrupted as exc:
...         print(exc.reason, exc.exit_code)
terminated 143
"""

from __future__ import annotations

import _thread
import atexit
import contextlib
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from types import FrameType
from typing import Any

__all__ = ["Interrupted", "describe", "exit_on_signal", "held_interrupts", "termination_as_interrupt"]

_NAMES = {"SIGINT": ("interrupted", "Ctrl-C"), "SIGTERM": ("terminated", "SIGTERM"), "SIGHUP": ("hung up", "SIGHUP")}
_RESEND_S = 0.02  # how often a held signal is offered again while an import runs


class Interrupted(KeyboardInterrupt):
    """A stop by a signal: Ctrl-C (SIGINT), SIGTERM or SIGHUP.

    Parameters
    ----------
    signum : int
        The signal's number.
    """

    def __init__(self, signum: int = signal.SIGINT) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)

    @property
    def reason(self) -> str:
        """``interrupted``, ``terminated`` or ``hung up``: the line the CLI prints."""
        return _NAMES.get(signal.Signals(self.signum).name, ("interrupted", ""))[0]

    @property
    def cause(self) -> str:
        """``Ctrl-C``, ``SIGTERM`` or ``SIGHUP``."""
        name = signal.Signals(self.signum).name
        return _NAMES.get(name, ("", name))[1]

    @property
    def exit_code(self) -> int:
        """128 + the signal's number, as a shell reports a process it stopped."""
        return 128 + self.signum


def describe(exc: BaseException) -> Interrupted:
    """``exc`` as an :class:`Interrupted` (a bare ``KeyboardInterrupt`` is Ctrl-C)."""
    return exc if isinstance(exc, Interrupted) else Interrupted(signal.SIGINT)


_HOLD_IN = ("<frozen importlib._bootstrap", f"{os.sep}trimesh{os.sep}", f"{os.sep}numba{os.sep}")
"""A signal is held while a frame of these is on the main thread's stack: an import, trimesh (which catches
``BaseException`` when it loads a mesh too, turning Ctrl-C into a wrong error) and numba (whose compiler, stopped
midway, fails with ``SystemError: CPUDispatcher``)."""


def _importing(frame: FrameType | None) -> bool:
    """Whether the main thread is inside an import, trimesh or numba's compiler (see ``_HOLD_IN``)."""
    while frame is not None:
        name = frame.f_code.co_filename
        if name.startswith(_HOLD_IN[0]) or any(part in name for part in _HOLD_IN[1:]):
            return True
        frame = frame.f_back
    return False


class _Handler:
    """The signal handler: raise :class:`Interrupted`, or hold the signal until the running import ends.

    The held signal is one for the process (class attributes), so nested
    blocks (the CLI's, a batch's) share it and it is raised once.
    """

    held: int | None = None
    _resender: threading.Thread | None = None

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        if _importing(frame):
            _Handler.held = _Handler.held or signum
            if _Handler._resender is None or not _Handler._resender.is_alive():
                _Handler._resender = threading.Thread(target=_Handler._resend, name="depthfix-held-signal",
                                                      daemon=True)
                _Handler._resender.start()
            return
        signum, _Handler.held = _Handler.held or signum, None
        raise Interrupted(signum)

    @staticmethod
    def _resend() -> None:
        """Offer the held signal to the main thread again until it is raised there."""
        while _Handler.held is not None:
            time.sleep(_RESEND_S)
            if (held := _Handler.held) is not None:
                _thread.interrupt_main(held)


@contextlib.contextmanager
def termination_as_interrupt(signals: tuple[str, ...] = ("SIGINT", "SIGTERM", "SIGHUP")) -> Iterator[None]:
    """Turn ``signals`` into :class:`Interrupted` while the block runs, holding them during imports.

    In a thread other than the main one it does nothing (Python delivers
    signals to the main thread only). A signal held when the block ends is
    raised then.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    handler = _Handler()
    names = [s for s in signals if hasattr(signal, s)]
    old: dict[str, Any] = {name: signal.signal(getattr(signal, name), handler) for name in names}
    try:
        yield
    finally:
        for name, previous in old.items():
            signal.signal(getattr(signal, name), previous)
        held, _Handler.held = _Handler.held, None
    if held is not None:
        raise Interrupted(held)


@contextlib.contextmanager
def held_interrupts() -> Iterator[None]:
    """Hold Ctrl-C, SIGTERM and SIGHUP while the block runs (outputs being closed), then raise the first.

    In a thread other than the main one it does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    names = [n for n in _NAMES if hasattr(signal, n)]
    old = {n: signal.signal(getattr(signal, n), lambda signum, _frame: caught.append(signum)) for n in names}
    try:
        yield
    finally:
        for n, handler in old.items():
            signal.signal(getattr(signal, n), handler)
    if caught:
        raise Interrupted(caught[0])


def exit_on_signal(outcome: list[int]) -> None:
    """Where no other handler is set, end the process at once on Ctrl-C, SIGTERM or SIGHUP.

    For the CLI's own process: installed before the command runs, it is what
    :func:`termination_as_interrupt` restores when the command ends. The
    interpreter's shutdown can take a second (worker pools, dask, numba), and a
    signal in it would otherwise end in Python's default (a traceback, or death
    by the signal) and change the exit code of a command whose outputs are
    complete. The process exits with ``outcome[0]`` (the command's exit code)
    once it is there. Before it is (a signal in the moment before the
    command's own handlers are in place), the command has been stopped: the
    process prints the line naming the signal, as the CLI does, and exits with
    128 + the signal's number. The last exit function
    to run (registered first) ignores the signals: the interpreter resets
    Python-level handlers to the default before it tears its modules down.
    Main thread only.
    """
    if threading.current_thread() is not threading.main_thread():
        return

    def finish(signum: int, frame: FrameType | None) -> None:
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        if outcome:
            os._exit(outcome[0])
        stop = Interrupted(signum)
        with contextlib.suppress(OSError):  # straight to the descriptor: the handler may have cut a write short
            os.write(2, f"{stop.reason}\n".encode())
        os._exit(stop.exit_code)

    def ignore() -> None:
        for name in _NAMES:
            if hasattr(signal, name):
                signal.signal(getattr(signal, name), signal.SIG_IGN)

    atexit.register(ignore)
    for name in _NAMES:
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), finish)
