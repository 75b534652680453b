"""Silencing what native libraries write to standard error, without losing what depthfix writes there.

libpng and libjpeg (inside OpenCV) print their warnings and errors straight
to file descriptor 2; a corrupt image must still give one ``error:`` line and
nothing else. :func:`quiet_native_stderr` points descriptor 2 at the null
device while a decode runs. Threads share the silence (the first to enter
silences, the last to leave restores), so two PNGs decode at once.

Whatever else the process writes to standard error meanwhile would be lost
with libpng's noise: an ``error:`` line, the line that says a command was
interrupted, a progress line, written by another thread while a frame
decodes ahead. Those are written inside :func:`stderr_audible`, which waits
until no thread is inside a silence and keeps new ones out until the line is
written (a decode takes milliseconds).

No NumPy or OpenCV here: the CLI writes its lines through this module.

>>> import os
>>> with quiet_native_stderr():
...     _ = os.write(2, b"dropped")
>>> with stderr_audible():
...     pass
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
from collections.abc import Iterator

__all__ = ["quiet_native_stderr", "stderr_audible"]

_CHANGED = threading.Condition()  # guards _STATE; notified when the last silence ends
_STATE = {"inside": 0, "saved": -1}  # threads inside a silence; the saved descriptor 2 (-1: none)
_LOCAL = threading.local()  # this thread's depth of silences, so that a writer inside one does not wait on itself


def _flush_python_stderr() -> None:
    with contextlib.suppress(AttributeError, ValueError, OSError):
        sys.stderr.flush()


@contextlib.contextmanager
def quiet_native_stderr() -> Iterator[None]:
    """Silence what native libraries write to file descriptor 2 inside the block (see the module docstring)."""
    with _CHANGED:
        if _STATE["inside"] == 0:
            _flush_python_stderr()
            try:
                saved = os.dup(2)
            except OSError:  # no stderr at all: nothing to silence
                saved = -1
            if saved >= 0:
                null = os.open(os.devnull, os.O_WRONLY)
                os.dup2(null, 2)
                os.close(null)
            _STATE["saved"] = saved
        _STATE["inside"] += 1
    _LOCAL.depth = getattr(_LOCAL, "depth", 0) + 1
    try:
        yield
    finally:
        _LOCAL.depth -= 1
        with _CHANGED:
            _STATE["inside"] -= 1
            if _STATE["inside"] == 0:
                if _STATE["saved"] >= 0:
                    os.dup2(_STATE["saved"], 2)
                    os.close(_STATE["saved"])
                    _STATE["saved"] = -1
                _CHANGED.notify_all()


@contextlib.contextmanager
def stderr_audible() -> Iterator[None]:
    """Write to standard error inside the block: no silence is on, and none starts until it ends.

    A thread inside a silence of its own does not wait (its line is dropped with the native noise, as
    it would have been).
    """
    if getattr(_LOCAL, "depth", 0):
        yield
        return
    with _CHANGED:
        while _STATE["inside"]:
            _CHANGED.wait()
        try:
            yield
        finally:
            _flush_python_stderr()
