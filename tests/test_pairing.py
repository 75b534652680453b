"""Colour and depth arrivals paired by the rule the README states, and the warm-up counted forward in time.

Oracles: the rule itself (README, recordings table: "colour and depth paired by timestamp within half a frame
period", the same frame number preferred), applied by hand to planted timestamps and frame numbers.
"""

import pytest

from depthfix.sources.pairing import Arrival, Pairer, WarmUp

PERIOD_MS = 1000.0 / 30  # a 30 frames/s camera: pairs within half of it, 16.67 ms
JUST_MS = 0.05  # how far past (or short of) the half period the planted offsets are


def _pair(pairer, *arrivals):
    """Every (depth number, colour number) pair the arrivals complete, in order."""
    out = []
    for kind, number, t in arrivals:
        out += [(d.number, c.number) for d, c in pairer.add(Arrival(kind, number, t, f"{kind}{number}"))]
    return out


@pytest.mark.parametrize("nearer", ["before", "after"])
def test_the_same_frame_number_wins_over_a_nearer_timestamp(nearer):
    """Colour 7 at 1012 ms is 12 ms from depth 7 and 3 ms from depth 6 (or 8), both within 16.7 ms: depth 7 is its
    partner, and the other depth frame is dropped (it can no longer pair) or waits for its own colour frame."""
    depths = [("depth", 6, 1009.0), ("depth", 7, 1024.0)] if nearer == "before" else \
        [("depth", 7, 1000.0), ("depth", 8, 1015.0)]
    p = Pairer(PERIOD_MS)
    assert _pair(p, *depths, ("color", 7, 1012.0)) == [(7, 7)]
    left = [a.number for a in p.pending["depth"]]
    dropped = [u.arrival.number for u in p.dropped]
    if nearer == "before":
        assert left == [] and dropped == [6]
    else:
        assert left == [8] and dropped == []
        assert _pair(p, ("color", 8, 1030.0)) == [(8, 8)]


@pytest.mark.parametrize("side", ["depth first", "colour first"])
def test_frames_just_beyond_half_a_period_never_pair(side):
    half = 0.5 * PERIOD_MS
    p = Pairer(PERIOD_MS)
    first, second = ("depth", "color") if side == "depth first" else ("color", "depth")
    # just inside: paired
    assert _pair(p, (first, 1, 1000.0), (second, 1, 1000.0 + half - JUST_MS)) == [(1, 1)]
    # just outside, in either direction of time: never paired, both reported with the tolerance
    assert _pair(p, (first, 2, 2000.0), (second, 2, 2000.0 + half + JUST_MS)) == []
    assert _pair(p, (first, 3, 3000.0), (second, 3, 3000.0 - half - JUST_MS)) == []
    p.finish()
    assert sorted((u.arrival.kind, u.arrival.number) for u in p.dropped) == [
        ("color", 2), ("color", 3), ("depth", 2), ("depth", 3)]
    assert {u.reason.split(" within ")[1] for u in p.dropped} == {"half a frame period (16.7 ms)"}


@pytest.mark.parametrize(("stamps_ms", "skipped"), [
    ([1000.0, 1040.0, 20.0, 50.0, 70.0, 100.0], 4),  # reset during it: 40 ms, then 30 and 20 ms more
    ([1000.0, 1040.0, 1080.0, 1100.0, 30.0, 10.0], 2),  # reset after it: every later frame kept
])
def test_the_warm_up_counts_forward_from_the_first_frame(stamps_ms, skipped):
    """A 0.08 s warm-up skips the frames until 80 ms of forward time have passed since the first frame."""
    w = WarmUp(0.08)
    kept = [t for t in stamps_ms if not w.skips(t)]
    assert w.skipped == skipped and kept == stamps_ms[skipped:]


def test_no_warm_up_skips_nothing():
    w = WarmUp(0.0)
    assert not any(w.skips(t) for t in (1000.0, 5.0, 5.0, 2000.0)) and w.skipped == 0
