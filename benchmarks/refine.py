"""Benchmark: the edge-line corner refinement of four markers on a 1280 x 720 frame, with and without a lens.

Simulates the vertical cylinders (noise-free, 610 mm) through a D415 without
distortion and through the same camera with a Brown-Conrady, a RealSense
inverse Brown-Conrady and a Kannala-Brandt lens, detects the markers once
without refinement, and times :func:`~depthfix.evaluator.edgerefine.refine_quads`
on the four quads (the frame converted to float32 once, as ``detect_markers``
does): median of several runs, in ms. ``pinhole`` is the refinement without
intrinsics (the path every undistorted camera takes).

Run: ``.venv/bin/python benchmarks/refine.py [--runs 51]``
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy as np
from machine import describe_machine, scratch

LENSES = {"none": ("none", [0.0] * 5),
          "brown_conrady": ("brown_conrady", [0.08, -0.1, 0.0, 0.0, 0.0]),
          "inverse_brown_conrady": ("inverse_brown_conrady", [-0.055, 0.065, 0.0005, 0.0009, -0.021]),
          "kannala_brandt4": ("kannala_brandt4", [0.05, -0.02, 0.003, -0.001])}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=51)
    args = ap.parse_args()

    import cv2

    from depthfix.aruco import dictionary
    from depthfix.bundle import load_bundle
    from depthfix.capture import read_capture
    from depthfix.evaluator.edgerefine import refine_quads
    from depthfix.evaluator.markers import detect_markers
    from depthfix.generator import build_bundle
    from depthfix.simulator.cameras import PRESETS
    from depthfix.simulator.pipeline import simulate

    print(describe_machine() + f"; numpy {np.__version__}, OpenCV {cv2.__version__}")
    tmp = scratch("depthfix-bench-refine-")
    bundle_dir = build_bundle("vertical-cylinders", tmp / "bundles")
    bundle = load_bundle(bundle_dir)
    cells = dictionary(bundle.dictionary).markerSize + 2
    print(f"refine_quads of 4 markers on 1280 x 720, median of {args.runs} runs (ms):")
    for name, (model, coeffs) in LENSES.items():
        camera = tmp / f"{name}.json"
        camera.write_text(json.dumps(PRESETS["D415"].to_json() | {"name": name, "lens_model": model,
                                                                   "lens_coeffs": coeffs}), encoding="utf-8")
        cap = read_capture(simulate(bundle_dir, tmp / name, camera=camera, noise="none", seed=1)[0])
        gray = cv2.cvtColor(cap.color, cv2.COLOR_RGB2GRAY).astype(np.float32)
        quads = [m.corners_px for m in detect_markers(cap.color, bundle, refine=False).markers]
        rows = [("pinhole", None)] + ([("lens", cap.intrinsics)] if cap.intrinsics.distorted else [])
        for label, intr in rows:
            times = []
            for _ in range(args.runs):
                t0 = time.perf_counter()
                refine_quads([gray] * len(quads), quads, cells, intrinsics=intr)
                times.append(time.perf_counter() - t0)
            print(f"  {name:<22} {label:<8} {1000 * statistics.median(times):7.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
