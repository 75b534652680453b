"""Benchmark: a sequence's temporal-median colour, ``np.median`` against :func:`colour_median`.

The stack is what :class:`depthfix.evaluator.framestack.FrameStack` keeps:
``--frames`` frames of a ``--rows`` x ``--cols`` RGB rectangle (a D415 at
610 mm keeps 188 x 320), taken in its blocks of rows
(:data:`depthfix.evaluator.metrology.temporal.BLOCK_VALUES`). Two kinds of
frames, both seeded: one image with sensor noise (Gaussian, an sd of 3
levels, as a camera's colour frames of a static scene), and a few images
repeated exactly (what ``benchmarks/sequence.py``'s frames are). For each,
``np.median(block, axis=0).round().astype(np.uint8)`` (what the stack used
before) and :func:`~depthfix.evaluator.metrology.colourmedian.colour_median`
take turns, ``--runs`` rounds; the medians of their CPU and wall time are
printed, after checking that both give the same bytes. The machine and its
load come first.

Run: ``.venv/bin/python benchmarks/colourmedian.py [--frames 900] [--rows 188] [--cols 320] [--runs 5]``
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import alternated, describe_machine


def _blocked(median: Callable[[np.ndarray], np.ndarray], stack: np.ndarray) -> Callable[[], np.ndarray]:
    """The whole rectangle's median, block of rows by block of rows, as the stack takes it."""
    from depthfix.evaluator.metrology import temporal

    m, rows, cols = stack.shape[:3]
    step = max(1, temporal.BLOCK_VALUES // max(1, m * cols * 3))

    def run() -> np.ndarray:
        out = np.empty(stack.shape[1:], dtype=np.uint8)
        for r in range(0, rows, step):
            out[r:r + step] = median(stack[:, r:r + step])
        return out
    return run


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=900, help="frames in the stack (default 900)")
    ap.add_argument("--rows", type=int, default=188, help="rows of the kept rectangle (default 188)")
    ap.add_argument("--cols", type=int, default=320, help="columns of the kept rectangle (default 320)")
    ap.add_argument("--runs", type=int, default=5, help="rounds, the two taking turns (default 5)")
    args = ap.parse_args()
    if min(args.frames, args.rows, args.cols, args.runs) < 1:
        print("error: --frames, --rows, --cols and --runs must be at least 1", file=sys.stderr)
        return 2
    from depthfix.evaluator.metrology.colourmedian import colour_median

    print(describe_machine())
    rng = np.random.default_rng(0)
    shape = (args.rows, args.cols, 3)
    base = rng.integers(0, 256, size=(5, *shape)).astype(np.uint8)
    kinds = {
        "one image, sensor noise sd 3": np.clip(base[0] + rng.normal(0.0, 3.0, size=(args.frames, *shape)).round(),
                                                0, 255).astype(np.uint8),
        "5 images repeated exactly": np.stack([base[k % 5] for k in range(args.frames)]),
    }
    print(f"{args.frames} frames of {args.rows} x {args.cols} RGB, medians of {args.runs} rounds (seed 0)")
    for kind, stack in kinds.items():
        before = _blocked(lambda b: np.median(b, axis=0).round().astype(np.uint8), stack)
        after = _blocked(colour_median, stack)
        if not np.array_equal(before(), after()):
            print(f"error: colour_median differs from np.median on {kind}", file=sys.stderr)
            return 1
        times = alternated({"np.median": before, "colour_median": after}, args.runs)
        (wb, cb), (wa, ca) = times["np.median"], times["colour_median"]
        print(f"  {kind:30s} np.median {cb:6.3f} s CPU ({wb:6.3f} wall); colour_median {ca:6.3f} s CPU "
              f"({wa:6.3f} wall): {cb / ca:4.1f}x; the same bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
