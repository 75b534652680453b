"""Pair colour and depth frames that arrive one at a time, by frame number and timestamp.

Recordings and cameras deliver the two streams as separate frames, and the
pairs a player or syncer hands out are not always right: pyrealsense2's
pipeline, playing a recording, pairs depth ``k + 1`` with colour ``k`` every
other set. :class:`Pairer` re-pairs them: a colour and a depth frame belong
together when their timestamps agree within half a frame period (the
shorter of the two streams' periods); among such candidates one with the
same frame number wins, then the nearest in time. Where the two streams'
timestamps are in different clock domains, only equal frame numbers pair.
A frame with timestamp 0 (a camera that gave no time) is never paired.
Frames left without a partner are reported with the reason. :class:`WarmUp`
then skips the pairs of a camera's first seconds (auto-exposure settling).

>>> p = Pairer(period_ms=33.3)
>>> p.add(Arrival("depth", 1, 1000.0, "d1")), p.add(Arrival("depth", 2, 1033.3, "d2"))
([], [])
>>> [(d.payload, c.payload) for d, c in p.add(Arrival("color", 1, 1000.0, "c1"))]
[('d1', 'c1')]
>>> [(d.payload, c.payload) for d, c in p.add(Arrival("color", 2, 1033.3, "c2"))]
[('d2', 'c2')]
>>> p.add(Arrival("color", 3, 0.0, "c3")), [a.reason for a in p.dropped]
([], ['timestamp 0: the camera gave this colour frame no time'])
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

__all__ = ["Arrival", "Pairer", "Unpaired", "WarmUp"]

_MAX_PENDING = 8


@dataclass(frozen=True)
class Arrival:
    """One frame of one stream, as it arrived.

    Attributes
    ----------
    kind : str
        ``color`` or ``depth``.
    number : int
        The stream's frame number.
    timestamp_ms : float
        The frame's timestamp, milliseconds (librealsense's unit).
    payload : object
        The frame itself, passed through.
    domain : str
        The timestamp's clock domain.
    """

    kind: str
    number: int
    timestamp_ms: float
    payload: Any
    domain: str = ""


@dataclass(frozen=True)
class Unpaired:
    """A frame that found no partner.

    Attributes
    ----------
    arrival : Arrival
    reason : str
    """

    arrival: Arrival
    reason: str


class Pairer:
    """Pair colour and depth arrivals (see the module docstring).

    Parameters
    ----------
    period_ms : float
        The shorter of the two streams' frame periods, milliseconds.
    """

    def __init__(self, period_ms: float) -> None:
        self.tolerance_ms = 0.5 * float(period_ms)
        self.pending: dict[str, deque[Arrival]] = {"color": deque(), "depth": deque()}
        self.dropped: list[Unpaired] = []

    def _drop(self, a: Arrival, reason: str) -> None:
        self.dropped.append(Unpaired(a, reason))

    def _matches(self, a: Arrival, b: Arrival) -> bool:
        if a.domain != b.domain:
            return a.number == b.number
        return abs(a.timestamp_ms - b.timestamp_ms) <= self.tolerance_ms

    def add(self, a: Arrival) -> list[tuple[Arrival, Arrival]]:
        """Take one arrival; return the ``(depth, colour)`` pairs it completes (zero or one)."""
        if a.timestamp_ms == 0:
            self._drop(a, f"timestamp 0: the camera gave this {'colour' if a.kind == 'color' else 'depth'} "
                          f"frame no time")
            return []
        other = self.pending["depth" if a.kind == "color" else "color"]
        candidates = [b for b in other if self._matches(a, b)]
        if not candidates:
            mine = self.pending[a.kind]
            mine.append(a)
            self._expire(other, a)
            if len(mine) > _MAX_PENDING:
                self._drop_first(mine)
            return []
        best = min(candidates, key=lambda b: (b.number != a.number, abs(b.timestamp_ms - a.timestamp_ms)))
        while other[0] is not best:
            self._drop_first(other)
        other.popleft()
        return [(a, best) if a.kind == "depth" else (best, a)]

    def _expire(self, other: deque[Arrival], a: Arrival) -> None:
        # A frame of the other stream that ``a`` has passed by more than the tolerance can never pair
        # (timestamps grow), unless the domains differ and only frame numbers count.
        while other and other[0].domain == a.domain and a.timestamp_ms - other[0].timestamp_ms > self.tolerance_ms:
            self._drop_first(other)

    def _drop_first(self, queue: deque[Arrival]) -> None:
        old = queue.popleft()
        self._drop(old, self._reason(old.kind))

    def _reason(self, kind: str) -> str:
        partner = "depth" if kind == "color" else "colour"
        mine = "colour" if kind == "color" else "depth"
        return f"{mine} frame without a {partner} frame within half a frame period ({self.tolerance_ms:.3g} ms)"

    def finish(self) -> None:
        """Report every frame still waiting for a partner."""
        for kind in ("depth", "color"):
            while self.pending[kind]:
                self._drop_first(self.pending[kind])


class WarmUp:
    """The frames of the first ``warmup_s`` seconds, counted forward from the first paired frame.

    Only the time the clock moves forward counts: a clock that is reset (runs backwards) neither ends the
    warm-up nor prolongs it, and once a frame has been kept no later frame is skipped, whatever its time.

    >>> w = WarmUp(0.05)
    >>> [w.skips(t) for t in (1000.0, 1033.3, 10.0, 40.0, 60.0, 5.0)], w.skipped
    ([True, True, True, False, False, False], 3)
    """

    def __init__(self, warmup_s: float) -> None:
        self.left_ms = 1000.0 * warmup_s
        self.last_ms: float | None = None
        self.skipped = 0

    def skips(self, timestamp_ms: float) -> bool:
        """Whether the frame of ``timestamp_ms`` falls in the warm-up (and is counted as skipped)."""
        if self.left_ms <= 0:
            return False
        if self.last_ms is not None:
            self.left_ms -= max(0.0, timestamp_ms - self.last_ms)
        self.last_ms = timestamp_ms
        if self.left_ms <= 0:
            return False
        self.skipped += 1
        return True
