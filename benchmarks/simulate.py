"""Seconds per 1280 x 720 simulated capture, for each noise model.

Run: .venv/bin/python benchmarks/simulate.py [--runs N]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from inputs import given_or_built
from machine import describe_machine


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=5, help="timed runs per model (default: 5)")
    parser.add_argument("--bundle", help="a bundle folder (default: build vertical-cylinders)")
    args = parser.parse_args()

    from depthfix.bundle import load_bundle
    from depthfix.simulator import render_capture

    with tempfile.TemporaryDirectory() as tmp:
        bundle = load_bundle(given_or_built(args.bundle, Path(tmp)))
        print(describe_machine())
        try:
            print(f"load average: {', '.join(f'{x:.2f}' for x in os.getloadavg())}")
        except OSError:
            pass
        render_capture(bundle, noise="none")  # warm-up: builds the scene and its Embree BVH once
        print(f"bundle {bundle.name}, D415 at 610 mm, 1280 x 720; median of {args.runs} runs")
        for noise, aim_s in (("none", 1.0), ("gaussian:0.5", 1.0), ("stereo", 1.0), ("window", 1.0), ("sgbm", 5.0)):
            times = []
            for i in range(args.runs):
                t0 = time.perf_counter()
                render_capture(bundle, noise=noise, seed=i)
                times.append(time.perf_counter() - t0)
            med = statistics.median(times)
            print(f"  {noise:14s} {med:6.3f} s/capture (min {min(times):.3f}, max {max(times):.3f}; "
                  f"aim <= {aim_s:g} s)")


if __name__ == "__main__":
    main()
