"""Benchmark: the pattern check's share of one frame's evaluation.

Renders simulated 1280 x 720 D415 captures in memory (the calibrated
``window`` model on the horizontal cylinders, ``stereo`` noise on the vertical
cylinders) and times, per capture, the shape stages with and without the
pattern check and the whole evaluation (metrology included): medians of
several runs, wall and CPU time (CPU time moves much less with a shared
machine's load), caches warm as in a batch. Prints the machine first.

Run: ``.venv/bin/python benchmarks/patterncheck.py [--runs 7]``; it runs on any
version of depthfix (compare two checkouts: ``PYTHONPATH=benchmarks/srctree DEPTHFIX_SRC=DIR``).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import describe_machine, timed

CASES = (("horizontal-cylinders", "window"), ("vertical-cylinders", "stereo"))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=7)
    args = ap.parse_args()

    from depthfix.bundle import load_bundle
    from depthfix.evaluator import EvaluateOptions
    from depthfix.evaluator.engine import Clock, FrameEvaluator, shape_stages
    from depthfix.evaluator.references.loading import load_references
    from depthfix.generator import build_bundle
    from depthfix.simulator.pipeline import render_capture

    print(describe_machine())
    opt = EvaluateOptions()
    with tempfile.TemporaryDirectory() as tmp:
        for fixture, noise in CASES:
            bundle = load_bundle(build_bundle(fixture, Path(tmp)))
            refs = load_references(bundle, opt)
            cap = render_capture(bundle, camera="D415", noise=noise, seed=1)
            args_ = (cap, bundle, refs, opt)
            with_check = timed(lambda a=args_: shape_stages(*a, Clock(), check=True), args.runs)
            without = timed(lambda a=args_: shape_stages(*a, Clock(), check=False), args.runs)
            line = (f"{fixture}, D415 {noise}, median of {args.runs}: shape stages with the check "
                    f"{with_check[0]:.3f} s wall / {with_check[1]:.3f} s CPU, without {without[0]:.3f} / "
                    f"{without[1]:.3f}; the check {with_check[0] - without[0]:.3f} s wall / "
                    f"{with_check[1] - without[1]:.3f} s CPU")
            # the whole frame, metrology included; a new engine each time, so the check runs in each
            frame = timed(lambda b=bundle, r=refs, c=cap: FrameEvaluator(b, options=opt, references=r,
                                                                         track=False).evaluate(c), args.runs)
            line += f"; a whole frame {frame[0]:.3f} s wall / {frame[1]:.3f} s CPU"
            print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
