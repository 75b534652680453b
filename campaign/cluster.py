"""The Dask executor of a batch: the same tasks on a Dask distributed cluster.

``scheduler`` is the address of a running scheduler (the captures, bundles
and results folder must be visible to every worker at the same paths);
without one a LocalCluster is started. Captures travel in chunks, several to a
Dask task (:func:`chunk_size`: about :data:`CHUNKS_PER_WORKER` chunks a worker,
at most :data:`CHUNK_MAX` captures each), which spreads Dask's per-task cost
(scheduling, serialisation, a worker thread's hand-over) over the chunk; each
worker process keeps the bundles it loaded (:mod:`depthfix.bundlecache`) for
every later chunk. Each capture of a chunk is evaluated by itself
(:func:`~depthfix.campaign.task.run_task` never raises: a capture's error is
its own outcome). A chunk whose Dask task fails (its worker killed, by a crash
in native code or from outside) is sent again one capture to a task, so that
Dask charges a capture that keeps killing its workers to that capture alone
(``KilledWorker``; on the LocalCluster started here each worker holds only the
task it runs, so a death is charged to that task alone; a running scheduler
should be started with ``distributed.scheduler.worker-saturation: 1.0`` for
the same). The LocalCluster started here runs its workers as local workers
run (:data:`LOCAL_CLUSTER_CONFIG`: glibc's default allocator tuning, no
profiler), forked from a ``multiprocessing`` forkserver where the system has
one (it imports Dask once, stays for the next cluster of this process, and
keeps a terminal's Ctrl-C from its workers: :func:`_start_forkserver`);
workers of a running cluster gain the allocator's tuning from
``distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_: null``. On an
interruption the tasks still queued are cancelled.

>>> check_scheduler("tcp://10.0.0.5:8786")
>>> check_scheduler("not a url")  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
depthfix.errors.DepthfixError: --scheduler 'not a url' is not a Dask scheduler address: ...
  hint: give the address `dask scheduler` prints, e.g. tcp://10.0.0.5:8786
"""

from __future__ import annotations

import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from typing import Any

from depthfix.errors import DepthfixError

__all__ = ["CHUNKS_PER_WORKER", "CHUNK_MAX", "DASK_CONNECT_TIMEOUT_S", "LOCAL_CLUSTER_CONFIG", "check_scheduler",
           "chunk_size", "connect_scheduler", "run_chunk", "run_dask"]

DASK_CONNECT_TIMEOUT_S = 10.0
"""How long to wait for a Dask scheduler to answer, s."""
CHUNKS_PER_WORKER = 4
"""Chunks a worker gets, about (several, so that a slow chunk does not leave the others idle at the end)."""
CHUNK_MAX = 16
"""The most captures in one Dask task (results arrive, and progress shows, a chunk at a time)."""
LOCAL_CLUSTER_CONFIG: dict[str, Any] = {
    # Dask's nanny starts each worker with MALLOC_TRIM_THRESHOLD_=65536, which also turns off glibc's
    # dynamic mmap threshold: every array over 128 KiB is then a fresh mmap, page-faulted and zeroed, and
    # an evaluation (MB-sized temporaries) spent 2.5x the system CPU of a local worker. None unsets it.
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
    # the statistical profiler samples the worker thread every 10 ms for a dashboard this cluster does not have
    "distributed.worker.profile.enabled": False,
    # workers forked from one server process that has imported Dask once (spawn imports it in each worker, about
    # 0.7 s of CPU apiece, and each leaves through the interpreter's whole shutdown, about 0.4 s at close)
    "distributed.worker.multiprocessing-method": (
        "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"),
}
"""Dask settings of the LocalCluster a batch starts itself (``benchmarks/campaign.py`` measures them)."""


def chunk_size(tasks: int, workers: int) -> int:
    """Captures per Dask task: about :data:`CHUNKS_PER_WORKER` chunks a worker, 1 to :data:`CHUNK_MAX`.

    >>> chunk_size(120, 2), chunk_size(3, 2), chunk_size(10_000, 8)
    (15, 1, 16)
    """
    return max(1, min(CHUNK_MAX, -(-tasks // (max(1, workers) * CHUNKS_PER_WORKER))))


def run_chunk(work: Callable[[Any], Any], chunk: Sequence[Any]) -> list[Any]:
    """``work(task)`` for each task of a chunk, in order (runs on a Dask worker).

    Parameters
    ----------
    work : callable
        Must not raise for one task (:func:`~depthfix.campaign.task.run_task`).
    chunk : sequence of Task

    Returns
    -------
    list of Outcome
    """
    return [work(t) for t in chunk]


def check_scheduler(address: str) -> None:
    """Refuse a Dask scheduler address that cannot be one (before anything starts).

    Raises
    ------
    DepthfixError
        Naming the address and the form it must take.
    """
    from distributed.comm.addressing import parse_address, parse_host_port
    from distributed.comm.registry import backends

    try:
        scheme, loc = parse_address(address, strict=True)
        if scheme not in backends:
            raise ValueError(f"unknown scheme {scheme!r} (known: {', '.join(sorted(backends))})")
        if scheme in ("tcp", "tls", "ws", "wss"):
            port = parse_host_port(loc)[1]
            if not 0 < port < 65536:
                raise ValueError(f"port {port} is not 1 to 65535")
    except (ValueError, TypeError) as exc:
        raise DepthfixError(f"--scheduler {address!r} is not a Dask scheduler address: {exc}",
                            hint="give the address `dask scheduler` prints, e.g. tcp://10.0.0.5:8786") from None


def connect_scheduler(address: str) -> Any:
    """A ``distributed.Client`` of the running scheduler at ``address``; the caller closes it.

    :func:`~depthfix.campaign.batch.evaluate_batch` connects once before it
    writes anything, so an unreachable scheduler leaves no results folder.

    Raises
    ------
    DepthfixError
        When the scheduler cannot be reached within ``DASK_CONNECT_TIMEOUT_S``.
    """
    from distributed import Client

    try:
        return Client(address, timeout=f"{DASK_CONNECT_TIMEOUT_S}s")
    except (OSError, ValueError, TypeError) as exc:
        raise DepthfixError(f"cannot reach the Dask scheduler at {address}: {exc}",
                            hint="start one with `dask scheduler` and workers with `dask worker ADDRESS`, "
                                 "or omit --scheduler to use a LocalCluster") from None


def run_dask(tasks: Sequence[Any], workers: int, scheduler: str | None, done: Callable[[Any], None],
             work: Callable[[Any], Any], record: Callable[[Any, BaseException, str], Any]) -> None:
    """Run ``work(task)`` for every task on a Dask cluster, calling ``done`` with each outcome here.

    Parameters
    ----------
    tasks : sequence of Task
    workers : int
        LocalCluster processes (without ``scheduler``).
    scheduler : str or None
        A running scheduler's address.
    done : callable
    work : callable
        Returns the task's :class:`~depthfix.campaign.task.Outcome`; a task
        that fails on the cluster (a killed worker) is recorded with
        ``record(task, exc, message)``.
    record : callable
        Writes a failure's ``error.json`` and returns a note.

    Raises
    ------
    DepthfixError
        When the scheduler cannot be reached.
    """
    import logging

    from distributed import Client, LocalCluster
    from distributed import as_completed as dask_completed

    cluster = None
    try:
        if scheduler:
            client = connect_scheduler(scheduler)
        else:
            import dask

            from depthfix.workerprocess import DEFAULT_ATTEMPTS

            # a task is run as often as a local worker runs one (a one-off kill is survived); a worker holds only
            # the task it runs, so that a worker's death is charged to that task and no other (Dask counts it
            # against every task a dead worker held); and the workers run as local ones do (LOCAL_CLUSTER_CONFIG)
            with dask.config.set({"distributed.scheduler.allowed-failures": DEFAULT_ATTEMPTS - 1,
                                  "distributed.scheduler.worker-saturation": 1.0, **LOCAL_CLUSTER_CONFIG}):
                _start_forkserver()
                # Dask's own log lines stay out of the batch's output: every capture's failure is recorded and
                # summarised by the batch, and a worker that outlives the scheduler by a heartbeat on a Ctrl-C
                # would log a traceback at ERROR
                cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                       dashboard_address=None, silence_logs=logging.CRITICAL)
            client = Client(cluster)
        try:
            _run_chunks(client, tasks, chunk_size(len(tasks), _worker_count(client, workers)), done, work, record,
                        dask_completed)
        finally:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()


def _start_forkserver() -> None:
    """Start the forkserver of :data:`LOCAL_CLUSTER_CONFIG`, whose workers ignore a terminal's Ctrl-C.

    The server imports Dask (``distributed``) and
    :mod:`~depthfix.campaign.forkserverhook`, which ignores SIGINT in it and so
    in every worker it forks (a Ctrl-C at a terminal reaches the whole process
    group; this process handles it). Dask's
    ``distributed.nanny.pre-spawn-environ`` is written into this process's
    environment first, as the nanny writes it before it starts a worker, so
    that the server and its workers have it. A server already running (this
    process's earlier batch's) is kept. Runs inside the cluster's
    ``dask.config.set``.
    """
    if LOCAL_CLUSTER_CONFIG["distributed.worker.multiprocessing-method"] != "forkserver":
        return
    from multiprocessing import forkserver

    import dask

    from depthfix.campaign.forkserverhook import SERVER_FLAG

    for name, value in (dask.config.get("distributed.nanny.pre-spawn-environ") or {}).items():
        if value is not None:
            os.environ.setdefault(name, str(value))  # the nanny's rule: a variable already set is kept
    multiprocessing.get_context("forkserver").set_forkserver_preload(["distributed",
                                                                      "depthfix.campaign.forkserverhook"])
    os.environ[SERVER_FLAG] = "1"  # in the environment the server starts with, not in this process's after
    try:
        forkserver.ensure_running()
    finally:
        os.environ.pop(SERVER_FLAG, None)


def _worker_count(client: Any, workers: int) -> int:
    """The cluster's worker threads now (``workers`` when it does not say)."""
    try:
        return sum(int(w.get("nthreads", 1)) for w in client.scheduler_info()["workers"].values()) or workers
    except (KeyError, TypeError, AttributeError, OSError):
        return workers


def _run_chunks(client: Any, tasks: Sequence[Any], size: int, done: Callable[[Any], None],
                work: Callable[[Any], Any], record: Callable[[Any, BaseException, str], Any],
                completed: Callable[..., Any]) -> None:
    """Submit the tasks in chunks of ``size``; a failed chunk of several goes again one task a chunk."""
    token = f"{os.getpid()}-{time.time_ns()}"
    count = 0

    def submit(chunk: list[Any]) -> Any:
        nonlocal count
        count += 1
        return client.submit(run_chunk, work, chunk, key=f"depthfix-evaluate-{token}-{count}", pure=False)

    futures = {submit(list(tasks[i:i + size])): list(tasks[i:i + size]) for i in range(0, len(tasks), size)}
    queue = completed(list(futures))
    try:
        for fut in queue:
            chunk = futures.pop(fut)
            try:
                outcomes = fut.result()
            except Exception as exc:  # KilledWorker, lost connection
                if len(chunk) > 1:  # which capture did it? each alone, so that the one at fault is charged
                    for t in chunk:
                        again = submit([t])
                        futures[again] = [t]
                        queue.add(again)
                    continue
                outcomes = [record(chunk[0], exc, f"the Dask task failed: {type(exc).__name__}: {exc}")]
            for outcome in outcomes:
                done(outcome)
    except BaseException:
        client.cancel(list(futures))
        raise
