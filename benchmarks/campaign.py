"""Benchmark: evaluate-batch throughput, captures per second, for 1, 2 and 4 workers.

Simulates 36 captures once (D415, D435, ZEDM x the four built-ins x 3 samples,
``stereo`` at 610 mm, as the demo does), then runs ``evaluate_batch`` with
``--force`` over them for each worker count, several times, and prints the
median wall time and captures per second. Workers are spawned processes, so
each run includes their start-up (importing the evaluator, loading each
bundle once per worker); 1 worker runs in this process, with its imports
and bundle cache warm after the first run.

Then, for ``--dask-workers`` (default 2) worker processes, it compares the
local executor with the Dask one on a ``distributed.LocalCluster``
(``processes=True``, ``threads_per_worker=1``, with the settings of
``depthfix.campaign.cluster.LOCAL_CLUSTER_CONFIG``) started once and reached by
its address, as a running cluster is (those runs exclude the workers'
start-up, and the first loads the bundles into them); and, as a user runs
them, the two commands ``depthfix evaluate-batch --workers N`` and the same
with ``--executor dask`` (a LocalCluster that the batch starts and closes
itself), each a new process, timed whole: start-up, imports, the workers'
start and close. The four alternate, so that they see the same load; the
overhead printed is the ratio of medians of wall times, Dask over local.
(The commands' CPU is not given: Dask's workers are children of the
multiprocessing forkserver, which outlives the command's process and is not
waited for by it.)

Run: ``.venv/bin/python benchmarks/campaign.py [--runs 5] [--workers 1,2,4] [--dask-workers 2]``
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import cached_bytecode, describe_machine, scratch


def as_demo():
    """The demo's evaluation options (the defaults: the pattern check accepts every demo capture).

    Imported here, not at the top: Dask's spawned workers re-run this script's top level.
    """
    from depthfix.evaluator import EvaluateOptions

    return EvaluateOptions()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--dask-workers", type=int, default=2, help="0: skip the Dask comparison")
    ap.add_argument("--workers", default="1,2,4")
    ap.add_argument("--keep", metavar="DIR", help="reuse or keep the simulated campaign in DIR")
    args = ap.parse_args()
    from depthfix.campaign.batch import BatchOptions, evaluate_batch
    from depthfix.campaign.demo import DemoOptions, run_demo

    print(describe_machine())
    print(cached_bytecode())  # before any child starts
    base = scratch("depthfix-bench-", args.keep)
    t0 = time.perf_counter()
    run_demo(base / "demo", DemoOptions(progress=False), echo=lambda s: None)
    print(f"campaign: 36 captures in {base / 'demo' / 'captures'} (prepared in {time.perf_counter() - t0:.0f} s)")
    root, fixtures = base / "demo" / "captures", base / "demo" / "fixtures"
    print(f"{'workers':>7} {'median s':>9} {'captures/s':>11} {'speed-up':>9}   runs (s)")
    base_rate = None
    for w in (int(x) for x in args.workers.split(",") if x):  # --workers "": the Dask comparison alone
        times = []
        for _ in range(args.runs):
            t = time.perf_counter()
            s = evaluate_batch(root, fixtures, base / f"results-{w}", BatchOptions(workers=w, force=True,
                                                                                  progress=False, evaluate=as_demo()))
            times.append(time.perf_counter() - t)
            assert s.count("ok") == 36, s.text()
        med = statistics.median(times)
        rate = 36 / med
        base_rate = base_rate or rate
        print(f"{w:>7} {med:>9.2f} {rate:>11.1f} {rate / base_rate:>8.2f}x   " + ", ".join(f"{x:.2f}" for x in times))
    print(f"(the machine has {os.cpu_count()} cores: more workers than cores only add start-up and contention)")
    if args.dask_workers:
        compare_dask(root, fixtures, base, args.dask_workers, args.runs)
    print(describe_machine())
    return 0


def _cpu_s() -> float:
    """CPU time of this process and of its children that have ended (the batch's workers), s."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def _command(root: Path, fixtures: Path, out: Path, workers: int, executor: str) -> float:
    """Wall time of ``depthfix evaluate-batch --force`` as a whole process (start-up, imports, cluster), s."""
    cmd = [sys.executable, "-m", "depthfix.cli", "evaluate-batch", str(root), "--fixtures", str(fixtures),
           "--out", str(out), "--workers", str(workers), "--executor", executor, "--force", "--quiet"]
    t = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, encoding="utf-8", check=False)
    wall = time.perf_counter() - t
    assert p.returncode == 0, p.stderr
    return wall


def compare_dask(root: Path, fixtures: Path, base: Path, workers: int, runs: int) -> None:
    """Local executor against Dask on a LocalCluster, the same worker processes, median of ``runs``."""
    import logging

    import dask
    from distributed import LocalCluster

    import depthfix.campaign.cluster as cluster_module
    from depthfix.campaign.batch import BatchOptions, evaluate_batch

    n = 36
    # as the batch starts its own; without these, Dask's default MALLOC_TRIM_THRESHOLD_ would stay in this
    # process's environment, where every later worker, local ones too, inherits it (the fallback: older trees)
    settings = getattr(cluster_module, "LOCAL_CLUSTER_CONFIG",
                       {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None})
    with dask.config.set(settings):
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=logging.ERROR)
    try:
        walls: dict[str, list[float]] = {"local": [], "dask": [], "local-cmd": [], "dask-cmd": []}
        local_cpus: list[float] = []  # the in-process local runs' (Dask's workers outlive the batch)
        for _ in range(runs):  # alternated, so that all see the same load
            for ex in ("local", "dask"):
                opts = BatchOptions(workers=workers, executor=ex, force=True, progress=False,
                                    scheduler=cluster.scheduler_address if ex == "dask" else None, evaluate=as_demo())
                t, c = time.perf_counter(), _cpu_s()
                s = evaluate_batch(root, fixtures, base / f"results-{ex}", opts)
                walls[ex].append(time.perf_counter() - t)
                if ex == "local":
                    local_cpus.append(_cpu_s() - c)
                assert s.count("ok") == n, s.text()
            for ex in ("local", "dask"):  # the commands, each a new process: the cluster's whole start-up and close
                walls[f"{ex}-cmd"].append(_command(root, fixtures, base / f"results-{ex}-cmd", workers, ex))
    finally:
        cluster.close()
    med = {ex: statistics.median(v) for ex, v in walls.items()}
    what = {"local": "local executor (workers started by the batch)",
            "dask": "Dask, a running LocalCluster",
            "local-cmd": "`depthfix evaluate-batch` as a process, local workers",
            "dask-cmd": "`depthfix evaluate-batch --executor dask` as a process (its own LocalCluster)"}
    for ex, v in walls.items():
        cpu = {"local": f"; CPU {statistics.median(local_cpus):.2f} s median (this process and its workers)",
               "dask": "; its workers' CPU is not counted: they outlive the batch"}.get(ex, "")
        print(f"{what[ex]}, {workers} workers: {med[ex]:6.2f} s median for {n} captures "
              f"({1000 * med[ex] / n:5.0f} ms a capture){cpu}; runs " + ", ".join(f"{x:.2f}" for x in v))
    for ex, against in (("dask", "local"), ("dask-cmd", "local-cmd")):
        print(f"{what[ex]}: overhead over {what[against]} {med[ex] / med[against] - 1:+.0%} "
              f"({med[ex] - med[against]:+.2f} s, {1000 * (med[ex] - med[against]) / n:+.0f} ms a capture, wall)")


if __name__ == "__main__":
    sys.exit(main())
