"""The Dask executor of a batch: the same tasks on a Dask distributed cluster.

``scheduler`` is the address of a running scheduler (the captures, bundles
and results folder must be visible to every worker at the same paths);
without one a LocalCluster is started. Dask runs one task per worker thread
and charges a task that keeps killing its workers to that task alone
(``KilledWorker``). On an interruption the tasks still queued are cancelled.

>>> check_scheduler("tcp://10.0.0.5:8786")
>>> check_scheduler("not a url")  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
depthfix.errors.DepthfixError: --scheduler 'not a url' is not a Dask scheduler address: ...
  hint: give the address `dask scheduler` prints, e.g. tcp://10.0.0.5:8786
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from typing import Any

from depthfix.errors import DepthfixError

__all__ = ["DASK_CONNECT_TIMEOUT_S", "check_scheduler", "connect_scheduler", "run_dask"]

DASK_CONNECT_TIMEOUT_S = 10.0
"""How long to wait for a Dask scheduler to answer, s."""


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
        Returns the task's :class:`~depthfix.campaign.batch.Outcome`; a task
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
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                                   silence_logs=logging.ERROR)
            client = Client(cluster)
        try:
            token = f"{os.getpid()}-{time.time_ns()}"
            futures = {client.submit(work, t, key=f"depthfix-evaluate-{token}-{i}", pure=False): t
                       for i, t in enumerate(tasks)}
            try:
                for fut in dask_completed(list(futures)):
                    task = futures[fut]
                    try:
                        outcome = fut.result()
                    except Exception as exc:  # KilledWorker, lost connection: record and go on
                        msg = f"the Dask task failed: {type(exc).__name__}: {exc}"
                        outcome = record(task, exc, msg)
                    done(outcome)
            except BaseException:
                client.cancel(list(futures))
                raise
        finally:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()
