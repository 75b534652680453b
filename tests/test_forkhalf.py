"""fork_half: the second half of a map in a forked child, the same results as a plain map, repaired on any failure."""

from __future__ import annotations

import os
import signal
import sys
import time

import pytest

from depthfix.errors import ParameterError
from depthfix.forkhalf import fork_half, shared_zeros

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the child is forked on Linux only")


def _square_and_pid(x: int) -> tuple[int, int]:
    return x * x, os.getpid()


def _gone(pid: int) -> bool:
    """No such process, not even a zombie."""
    return not os.path.exists(f"/proc/{pid}")


def test_the_child_computes_the_second_half_and_the_results_are_a_plain_map_s():
    half = fork_half(_square_and_pid, range(41), min_items=4)
    pid = half.pid
    got = half.results()
    assert [v for v, _ in got] == [x * x for x in range(41)]  # the closed form
    pids = [p for _, p in got]
    assert pids[:21] == [os.getpid()] * 21 and set(pids[21:]) == {pid} and pid != os.getpid()
    assert half.forked_items == 20 and half.repaired is None and _gone(pid)


def test_a_share_sets_how_many_the_child_takes_and_few_items_are_not_forked():
    half = fork_half(_square_and_pid, range(40), child_share=0.75, min_items=4)
    got = half.results()
    assert half.forked_items == 30 and [p for _, p in got].count(os.getpid()) == 10
    small = fork_half(_square_and_pid, range(3), min_items=4)
    assert small.pid is None and small.forked_items == 0
    assert small.results() == [(x * x, os.getpid()) for x in range(3)]
    with pytest.raises(ParameterError, match="child_share"):
        fork_half(_square_and_pid, range(40), child_share=1.5)
    with pytest.raises(ParameterError, match="timeout_s"):
        fork_half(_square_and_pid, range(40), timeout_s=0)


def _misbehaving_in_the_child(how: str, parent: int):
    def fn(x: int) -> int:
        if os.getpid() != parent and x == 30:
            if how == "raise":
                raise ValueError("only in the child")
            if how == "crash":
                os.kill(os.getpid(), signal.SIGKILL)
            if how == "hang":
                time.sleep(600)
        return x * x
    return fn


@pytest.mark.parametrize(("how", "why"), [("raise", "raised ValueError: only in the child"),
                                          ("crash", "ended before its results were whole"),
                                          ("hang", "sent nothing within 0.5 s")])
def test_whatever_goes_wrong_in_the_child_its_half_is_computed_here(how, why):
    start = time.monotonic()
    half = fork_half(_misbehaving_in_the_child(how, os.getpid()), range(40), min_items=4, timeout_s=0.5)
    pid = half.pid
    assert half.results() == [x * x for x in range(40)]
    assert half.repaired is not None and why in half.repaired
    assert _gone(pid) and time.monotonic() - start < 60  # a hung child is killed, not waited for


def test_an_error_of_the_map_itself_is_raised_as_a_plain_map_raises_it():
    def fn(x: int) -> int:
        if x == 30:
            raise ValueError(f"item {x}")
        return x
    half = fork_half(fn, range(40), min_items=4)
    pid = half.pid
    with pytest.raises(ValueError, match="item 30"):
        half.results()
    assert _gone(pid)


def test_an_interrupt_here_stops_the_child_and_the_child_ignores_one():
    parent = os.getpid()

    def fn(x: int) -> int:
        if os.getpid() == parent and x == 5:
            raise KeyboardInterrupt
        if os.getpid() != parent and x == 20:
            os.kill(os.getpid(), signal.SIGINT)  # what a Ctrl-C at a terminal also sends the child: ignored
            time.sleep(600)  # and then kept busy, to be killed
        return x
    half = fork_half(fn, range(40), min_items=4)
    pid = half.pid
    with pytest.raises(KeyboardInterrupt):
        half.results()
    assert _gone(pid)
    # closing before the results (something raised in between) stops the child too
    other = fork_half(_misbehaving_in_the_child("hang", os.getpid()), range(40), min_items=4)
    pid = other.pid
    other.close()
    assert _gone(pid)


def test_a_child_sent_ctrl_c_finishes_its_half():
    parent = os.getpid()

    def fn(x: int) -> tuple[int, int]:
        if os.getpid() != parent and x == 25:
            os.kill(os.getpid(), signal.SIGINT)
        return x, os.getpid()
    half = fork_half(fn, range(40), min_items=4)
    got = half.results()
    assert half.repaired is None and [v for v, _ in got] == list(range(40)) and got[-1][1] != parent


STEP_S = 0.15  # the slow child's time an item: its half (10 items) takes 1.5 s, three times the timeout


def test_a_child_whose_heartbeat_moves_is_waited_for_and_one_whose_heartbeat_stops_is_not():
    parent = os.getpid()
    done = shared_zeros((1,), "int64")  # shared with the child: its count of items done

    def slow(hang_after: int | None):
        def fn(x: int) -> int:
            if os.getpid() != parent:
                if hang_after is not None and done[0] == hang_after:
                    time.sleep(600)
                time.sleep(STEP_S)
                done[0] += 1
            return x * x
        return fn

    beats = []
    half = fork_half(slow(None), range(20), min_items=4, timeout_s=0.5,
                     heartbeat=lambda: beats.append(int(done[0])) or int(done[0]))
    assert half.results() == [x * x for x in range(20)] and half.repaired is None
    assert beats == sorted(beats) and len(beats) >= 3  # read while it was awaited, seeing it progress
    done[0] = 0
    start = time.monotonic()
    stuck = fork_half(slow(3), range(20), min_items=4, timeout_s=0.5, heartbeat=lambda: int(done[0]))
    pid = stuck.pid
    assert stuck.results() == [x * x for x in range(20)]
    assert "within 0.5 s of its last progress" in stuck.repaired and _gone(pid)
    assert time.monotonic() - start < 60
