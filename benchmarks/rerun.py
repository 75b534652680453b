"""Benchmark: what a repeat costs when nothing changed — a demo re-run, and a repeated ``load()`` in a notebook.

1. ``depthfix demo`` is run once into a temporary folder (or ``--out``, kept), then re-run ``--runs`` times
   as a new process with every bundle, capture, result and the report up to date: the median wall and CPU
   time of a re-run (aim: 3 s). The parent checks freshness before any worker starts, so a re-run starts
   none and draws no figure.
2. In one process: ``depthfix.evaluator.load()`` then ``evaluate()`` of one capture, the first call (the
   bundle verified, its mesh and distance structures built) against the median of the repeats (the bundle
   returned from :mod:`depthfix.bundlecache`).

Run: ``.venv/bin/python benchmarks/rerun.py [--runs 5] [--out DIR]``
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import cached_bytecode, describe_machine


def _timed(cmd: list[str]) -> tuple[float, float]:
    """Wall and CPU (user + sys of the child) seconds of one command."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def demo_rerun(out: Path, runs: int) -> None:
    exe = str(Path(sys.executable).with_name("depthfix"))
    cmd = [exe, "demo", "--out", str(out)]
    wall, cpu = _timed(cmd)
    print(f"demo, first run: {wall:.1f} s wall, {cpu:.1f} s CPU")
    times = [_timed(cmd) for _ in range(runs)]
    print(f"demo re-run, nothing to do (median of {runs}): {statistics.median(t[0] for t in times):.2f} s wall, "
          f"{statistics.median(t[1] for t in times):.2f} s CPU")


def notebook_load(root: Path, runs: int) -> None:
    from depthfix.evaluator import evaluate, load
    from depthfix.generator import build_bundle
    from depthfix.simulator import simulate

    bundle = build_bundle("vertical-cylinders", root / "fixtures")
    capture = root / "capture"
    simulate(bundle, capture, camera="D415", noise="stereo", n=1, seed=1)
    t0 = time.perf_counter()
    evaluate(load(capture, bundle))
    first = time.perf_counter() - t0
    again = []
    for _ in range(runs):
        t0 = time.perf_counter()
        evaluate(load(capture, bundle))
        again.append(time.perf_counter() - t0)
    median = statistics.median(again)
    print(f"load() + evaluate() in one process: first {first * 1e3:.0f} ms, then {median * 1e3:.0f} ms "
          f"(median of {runs}, the bundle from the cache)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--out", type=Path, default=None, help="the demo's folder (default: a temporary one)")
    args = ap.parse_args()
    print(describe_machine())
    print(cached_bytecode())  # before any child starts
    with tempfile.TemporaryDirectory() as tmp:
        demo_rerun(args.out or Path(tmp) / "demo", args.runs)
        notebook_load(Path(tmp), args.runs)
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONHASHSEED", "0")
    sys.exit(main())
