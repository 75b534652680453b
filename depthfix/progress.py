"""Progress of long work: the one contract every command and library function follows.

A library function that can take more than a couple of seconds takes a
``progress`` argument (:data:`ProgressLike`) and reports through
:func:`progress_bar`; the CLI passes ``not args.quiet``:

- ``False`` or ``None``: silent (the library's default);
- ``True``: on standard error. When it is a terminal, a tqdm bar with the
  total, the rate and the time left, redrawn in place. Otherwise (a pipe, a
  log file, a notebook) a plain line at each tenth of the total (or at 1, 2,
  5, 10, 20... when the total is unknown), decided by the counts and never by
  a clock, and never a carriage return. A total of one item shows nothing
  (the bar could only say when it is done);
- a callable: called with a :class:`Step` after every update, for a
  notebook's own widget or a log.

>>> steps = []
>>> with progress_bar(steps.append, 2, "simulate", "frame") as bar:
...     bar.update()
...     bar.update()
>>> [(s.done, s.total) for s in steps]
[(1, 2), (2, 2)]
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import IO, Any

from depthfix.nativestderr import stderr_audible

__all__ = ["Bar", "ProgressCallback", "ProgressLike", "Step", "progress_bar"]


@dataclass(frozen=True)
class Step:
    """One update of a piece of work.

    Attributes
    ----------
    desc : str
        What is being done (``simulate``, ``evaluate``...).
    done : int
        Items done so far.
    total : int or None
        Items in all, when known.
    unit : str
        What an item is (``frame``, ``capture``...).
    note : str
        A remark on the work so far (``failed 2``), or empty.
    """

    desc: str
    done: int
    total: int | None
    unit: str
    note: str = ""


ProgressCallback = Callable[[Step], None]
"""Called with each :class:`Step`."""

ProgressLike = bool | ProgressCallback | None
"""What a library function's ``progress`` argument takes: see the module's description."""


class Bar:
    """The progress of one piece of work; a context manager that closes itself.

    This base class is silent; :func:`progress_bar` chooses the kind.

    Parameters
    ----------
    total : int or None
        Items in all, when known.
    desc : str
    unit : str
    initial : int
        Items already done (skipped as up to date).
    """

    def __init__(self, total: int | None, desc: str, unit: str, initial: int = 0) -> None:
        self.total, self.desc, self.unit = total, desc, unit
        self.done, self.note = initial, ""

    def update(self, n: int = 1) -> None:
        """Count ``n`` more items done."""
        self.done += n
        self._show()

    def set_note(self, note: str) -> None:
        """Set the remark shown beside the count (shown with the next update)."""
        self.note = note

    def close(self) -> None:
        """End the bar (a terminal's stays on its line)."""

    def _show(self) -> None:
        """Show the count (nothing, for a silent bar)."""

    def __enter__(self) -> Bar:
        return self

    def __exit__(self, kind: type[BaseException] | None, *exc: object) -> None:
        if kind is None:
            self.close()
        else:
            self.abandon()

    def abandon(self) -> None:
        """End the bar on an error: the count so far is not announced as the end."""
        self.close()


class _Callback(Bar):
    def __init__(self, fn: ProgressCallback, total: int | None, desc: str, unit: str, initial: int = 0) -> None:
        super().__init__(total, desc, unit, initial)
        self._fn = fn

    def _show(self) -> None:
        self._fn(Step(self.desc, self.done, self.total, self.unit, self.note))


class _Terminal(Bar):
    """A tqdm bar: total, rate and time left, redrawn in place."""

    def __init__(self, stream: IO[str], total: int | None, desc: str, unit: str, initial: int = 0) -> None:
        super().__init__(total, desc, unit, initial)
        from tqdm import tqdm

        self._tqdm = tqdm(total=total, desc=desc, unit=unit, initial=initial, file=stream, dynamic_ncols=True)

    def update(self, n: int = 1) -> None:
        """Count ``n`` more items done."""
        self.done += n
        self._tqdm.set_postfix_str(self.note, refresh=False)
        self._tqdm.update(n)

    def close(self) -> None:
        """End the bar, left on its line."""
        self._tqdm.close()


def _milestone(done: int, total: int | None) -> int:
    """Which line a count belongs to: its tenth of the total, or its step of 1, 2, 5, 10, 20... without one."""
    if total:
        return min(done, total) * 10 // total
    step, k = 0, 0
    while True:
        for m in (1, 2, 5):
            if done < m * 10**k:
                return step
            step += 1
        k += 1


class _Lines(Bar):
    """Plain lines, one per tenth of the total (or per 1, 2, 5, 10...), for a pipe, a file or a notebook."""

    def __init__(self, stream: IO[str], total: int | None, desc: str, unit: str, initial: int = 0) -> None:
        super().__init__(total, desc, unit, initial)
        self._stream, self._t0 = stream, time.monotonic()
        self._shown, self._last = _milestone(initial, total), initial

    def _show(self) -> None:
        m = _milestone(self.done, self.total)
        if m != self._shown:
            self._shown = m
            self._line()

    def close(self) -> None:
        """Say the final count, unless the last line did."""
        if self._last != self.done:
            self._line()

    def abandon(self) -> None:
        """Say nothing more: the error that stopped the work is what follows."""

    def _line(self) -> None:
        units = self.unit + ("" if self.unit.endswith("s") else "s")
        elapsed = time.monotonic() - self._t0
        if self.total:
            text = f"{self.desc}: {self.done}/{self.total} {units} ({100 * self.done // self.total}%)"
            if 0 < self.done < self.total:
                left = elapsed * (self.total - self.done) / self.done
                text += f", {_seconds(elapsed)} elapsed, about {_seconds(left)} left"
        else:
            text = f"{self.desc}: {self.done} {units}"
        if self.done and (not self.total or self.done >= self.total):
            text += f", {_seconds(elapsed)}"
        if self.note:
            text += f"; {self.note}"
        with stderr_audible():  # not into a PNG decode's silence in another thread
            print(text, file=self._stream, flush=True)
        self._last = self.done


def _seconds(s: float) -> str:
    """``2.7 s`` under ten seconds, ``42 s`` above."""
    return f"{s:.1f} s" if s < 10 else f"{s:.0f} s"


def progress_bar(progress: ProgressLike, total: int | None, desc: str, unit: str = "item", *, initial: int = 0,
                 stream: IO[str] | None = None) -> Bar:
    """The progress of one piece of work, shown as ``progress`` says.

    Parameters
    ----------
    progress : bool, callable or None
        ``False``/``None``: silent; ``True``: on ``stream``, a bar on a
        terminal and plain lines elsewhere; a callable: called with a
        :class:`Step` after each update.
    total : int or None
        Items in all, when known (0 is unknown too).
    desc : str
        What is being done.
    unit : str
        What an item is, singular.
    initial : int
        Items already done.
    stream : file, optional
        Standard error (at the time of the call) by default.

    Returns
    -------
    Bar
    """
    total = total or None
    if callable(progress):
        return _Callback(progress, total, desc, unit, initial)
    if not progress or total == 1:  # one item: a bar would only say when it is done
        return Bar(total, desc, unit, initial)
    out = stream if stream is not None else sys.stderr
    tty = _isatty(out)
    return (_Terminal if tty else _Lines)(out, total, desc, unit, initial)


def _isatty(stream: Any) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False
