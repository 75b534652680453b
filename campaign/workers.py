"""The campaign's transport over the worker core: whole tasks pickled over pipes, a crash charged to its task.

:func:`run_isolated` runs every task in the worker processes of a
:class:`~depthfix.workerprocess.WorkerPool` (up to ``workers``), one task per
worker at a time, the task and its result pickled over the worker's pipes.
A worker that dies (a segfault or abort in native code, the out-of-memory
killer, a ``kill``) takes exactly one task with it: that task is given to the
slot's new worker, up to ``attempts`` runs in all, and then reported lost
with the cause; every other task goes on. With ``workers=1`` the task still
runs in a process of its own, so a crash never takes the caller down with it.
Workers die with their parent and ignore Ctrl-C, which the parent handles
(:mod:`depthfix.workerprocess`); any exception here stops them.

>>> import math
>>> got = {}
>>> run_isolated([("a", 4.0), ("b", 9.0)], math.sqrt, got.__setitem__, print, workers=1)
>>> got
{'a': 2.0, 'b': 3.0}
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

from depthfix.workerprocess import DEFAULT_ATTEMPTS, WorkerPool, WorkerSpec

__all__ = ["run_isolated"]


def run_isolated(items: Sequence[tuple[str, Any]], fn: Callable[[Any], Any], on_result: Callable[[str, Any], None],
                 on_lost: Callable[[str, str], None], *, workers: int, attempts: int = DEFAULT_ATTEMPTS) -> None:
    """Run ``fn(arg)`` for every ``(key, arg)`` in worker processes, one task per worker at a time.

    Parameters
    ----------
    items : sequence of (str, object)
        Tasks: a unique key and the picklable argument of ``fn``.
    fn : callable
        A module-level function (workers import it by name); its result must
        pickle.
    on_result : callable
        ``on_result(key, result)``, called here as each task finishes.
    on_lost : callable
        ``on_lost(key, why)`` for a task that raised (``why`` starts with the
        exception) or whose worker died ``attempts`` times (``why`` says how).
    workers : int
        Worker processes, at least 1 (no more are started than there are tasks).
    attempts : int
        Runs of a task whose worker dies before it is lost.

    Raises
    ------
    DepthfixError
        If worker processes die before they are ready, three times running.
    """
    if not items:
        return
    queue = deque(items)
    with WorkerPool([WorkerSpec.of(fn)] * max(1, min(workers, len(queue))), attempts=attempts) as pool:
        while queue or pool.busy:
            for slot in pool.idle():
                if queue:
                    pool.give(slot, *queue.popleft())
            for item in pool.wait():
                if item.status == "done":
                    on_result(item.key, item.value)
                else:
                    on_lost(item.key, item.value)
