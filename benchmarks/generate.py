"""Time `depthfix generate` for each built-in bundle and for all four together.

Each figure is the median wall time of several runs of the real CLI in a fresh
process, so the cold import (cadquery, OCP, build123d) is included.

Run: .venv/bin/python benchmarks/generate.py [--runs 3]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import cached_bytecode, describe_machine

CLI = Path(sys.executable).with_name("depthfix")
BUILTINS = ("vertical-cylinders", "horizontal-cylinders", "angled-plates", "spheres")


def _time(args: list[str], runs: int) -> float:
    times = []
    for _ in range(runs):
        with tempfile.TemporaryDirectory() as out:
            t0 = time.perf_counter()
            subprocess.run([str(CLI), "generate", *args, "--out", out], check=True, capture_output=True)
            times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=3)
    args = parser.parse_args()
    print(describe_machine())
    print(cached_bytecode())  # before any child starts
    print(f"median of {args.runs} runs, wall time of `depthfix generate` in a new process (cold import)")
    for name in BUILTINS:
        print(f"  {name:<22} {_time([name], args.runs):6.2f} s")
    total = _time(["all"], args.runs)
    print(f"  {'all four':<22} {total:6.2f} s   (aim: < 20 s)")


if __name__ == "__main__":
    main()
