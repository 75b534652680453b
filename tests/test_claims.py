"""Claims: items taken one at a time by a process and its forked child, each exactly once, whatever dies."""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

import numpy as np
import pytest

from depthfix.claims import Claims
from depthfix.errors import ParameterError
from depthfix.forkhalf import shared_zeros

linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="a child is forked on Linux only")


def test_one_worker_takes_every_item_in_order_and_a_repair_gets_the_items_of_its_number_first():
    claims = Claims(5)
    first = claims.take(0)
    assert [next(first), next(first)] == [0, 1]
    assert list(claims.take(1)) == [2, 3, 4]  # the rest, in order
    assert list(first) == [] and list(claims.take(2)) == []  # none left
    assert claims.taken_by(0) == [0, 1] and claims.taken_by(1) == [2, 3, 4] and claims.taken_by(3) == []
    assert list(claims.take(1)) == [2, 3, 4]  # worker 1 again (its repair): its own items, and no new one
    claims.close()
    claims.close()  # idempotent
    assert list(Claims(0).take(0)) == []


def test_bad_counts_and_workers_are_refused_by_name():
    with pytest.raises(ParameterError, match="count"):
        Claims(-1)
    with pytest.raises(ParameterError, match="worker"):
        next(Claims(3).take(127))
    with pytest.raises(ParameterError, match="worker"):
        next(Claims(3).take(-1))


def _child(work) -> int:
    """Fork; the child runs ``work()`` and exits 0 (1 if it raised)."""
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            work()
            code = 0
        finally:
            os._exit(code)
    return pid


@linux_only
def test_a_process_and_its_child_take_each_item_exactly_once_between_them():
    n = 400
    claims = Claims(n)
    mine, theirs = [], shared_zeros((n,), np.int8)

    def child_work():
        for i in claims.take(1):
            theirs[i] = 1
            time.sleep(0.0005)  # each item takes a moment, as a frame does: the two interleave

    pid = _child(child_work)
    for i in claims.take(0):
        mine.append(i)
        time.sleep(0.0005)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    child_items = np.flatnonzero(theirs).tolist()
    assert mine == sorted(mine) and not set(mine) & set(child_items)  # each item once, each worker in order
    assert sorted(mine + child_items) == list(range(n))  # and every item
    assert claims.taken_by(1) == child_items and claims.taken_by(0) == mine  # the record, seen from here
    assert mine and child_items  # both took a share (each had hundreds of chances)
    claims.close()


@linux_only
def test_a_child_killed_while_it_takes_an_item_leaves_no_lock_held():
    claims = Claims(10)

    class DieWhileLocked:
        """Stands in for the taker record, read as it is; the child's write under the lock kills it there."""

        def __init__(self, record):
            self.record = record

        def __getitem__(self, key):
            return self.record[key]

        def __setitem__(self, key, value):
            os.kill(os.getpid(), signal.SIGKILL)

    def child_work():
        claims._taker = DieWhileLocked(claims._taker)  # the one place inside the lock a test can reach
        next(claims.take(1))

    pid = _child(child_work)
    _, status = os.waitpid(pid, 0)
    assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL
    # the kernel released the dead child's lock (a lock left held would block this thread for good), and
    # the count had not moved: every item is taken here
    taken: list[int] = []
    thread = threading.Thread(target=lambda: taken.extend(claims.take(0)), daemon=True)
    thread.start()
    thread.join(60.0)
    assert not thread.is_alive() and taken == list(range(10)) and claims.taken_by(1) == []
    claims.close()
