"""Benchmark: the evaluator on one 1280 x 720 simulated capture with background.

Prints the machine (with its load average: on a shared machine wall times
grow with the load, CPU times much less), the per-stage and total in-process
time (median of several runs, bundle and mesh caches warm as in a batch; the
metrology stages ``fits``, ``pnp``, ``render``, ``absolute`` and ``dqt``
included) with the CPU time of an evaluation, the CLI's wall and CPU time
and its start-up (importing the evaluator), the registration error of the
``paper`` corner method beside the default on the same noise-free capture,
and the published per-point corner loop for reference.

Run: ``.venv/bin/python benchmarks/evaluate.py [--runs 7] [--skip-loop]``
"""

from __future__ import annotations

import argparse
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy as np
from machine import cached_bytecode, describe_machine, scratch


def published_corner_loop(points_m: np.ndarray, fx: float, fy: float, ppx: float, ppy: float,
                          corner_list: list[tuple[int, int]], pixel_tol: int = 3) -> dict:
    """The published code's corner search, re-typed: one Python iteration per point."""
    found: dict[tuple[int, int], list[np.ndarray]] = {c: [] for c in corner_list}
    for point in points_m:
        u = np.floor(fx * point[0] / point[2] + ppx)
        v = np.floor(fy * point[1] / point[2] + ppy)
        for corner in corner_list:
            if corner[0] - pixel_tol <= v <= corner[0] + pixel_tol and \
               corner[1] - pixel_tol <= u <= corner[1] + pixel_tol:
                found[corner].append(point)
                break
    return {k: np.mean(v, axis=0) for k, v in found.items() if v}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--skip-loop", action="store_true", help="skip the published per-point loop")
    args = ap.parse_args()

    import cv2

    from depthfix.bundle import load_bundle
    from depthfix.capture import read_capture
    from depthfix.evaluator import EvaluateOptions, evaluate, load, write_result
    from depthfix.evaluator.markers import detect_markers
    from depthfix.generator import build_bundle
    from depthfix.simulator.pipeline import simulate

    print(describe_machine() + f"; numpy {np.__version__}, OpenCV {cv2.__version__}")
    print(cached_bytecode())  # before any child starts
    tmp = scratch("depthfix-bench-")
    bundle_dir = build_bundle("vertical-cylinders", tmp / "bundles")
    cap_dir = tmp / "capture"
    simulate(bundle_dir, cap_dir, noise="none", seed=1)
    cap = read_capture(cap_dir)
    valid = int(np.isfinite(cap.depth_mm).sum())
    print(f"capture: {cap.intrinsics.width}x{cap.intrinsics.height}, {valid} valid depth pixels "
          f"(vertical-cylinders, 610 mm, wall and table, noise none)")

    # in-process, per stage
    stages: dict[str, list[float]] = {}
    totals, totals_io = [], []
    bundle = load_bundle(bundle_dir)
    evaluate(cap, bundle)  # warm: reference mesh, BVH
    cpus = []
    for i in range(args.runs):
        t0 = time.perf_counter()
        inp = load(cap_dir, bundle_dir)
        t_load = time.perf_counter() - t0
        c0 = time.process_time()
        r = evaluate(inp.capture, bundle, files=inp.files)
        cpus.append(time.process_time() - c0)
        t1 = time.perf_counter()
        write_result(r, tmp / f"out{i}")
        t_write = time.perf_counter() - t1
        for k, v in r.timings_s.items():
            stages.setdefault(k, []).append(v)
        stages.setdefault("load (read + hash)", []).append(t_load)
        stages.setdefault("write", []).append(t_write)
        totals.append(r.timings_s["total"])
        totals_io.append(t_load + r.timings_s["total"] + t_write)
    print(f"\nin-process stages, median of {args.runs} runs (s):")
    for k, v in stages.items():
        if k != "total":
            print(f"  {k:<20} {statistics.median(v):8.4f}")
    print(f"  {'total (evaluate)':<20} {statistics.median(totals):8.4f}")
    print(f"  {'total incl. I/O':<20} {statistics.median(totals_io):8.4f}")
    print(f"  {'CPU (evaluate)':<20} {statistics.median(cpus):8.4f}   (one BLAS thread: depthfix.threadpools)")
    print(f"  points in crop: {r.totals['points']}, rmse {r.totals['rmse_mm']:.4f} mm")

    # CLI wall and CPU time, and its start-up
    exe = Path(sys.executable).with_name("depthfix")

    def run(cmd: list[str]) -> tuple[float, float]:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)

    cli = [run([str(exe), "evaluate", str(cap_dir), "--fixture", str(bundle_dir), "--out", str(tmp / f"cli{i}")])
           for i in range(args.runs)]
    start = [run([sys.executable, "-c", "import depthfix.evaluator.pipeline"]) for _ in range(args.runs)]
    med = statistics.median
    print(f"\nCLI (depthfix evaluate ... --out), median of {args.runs}: wall {med(w for w, _ in cli):.2f} s, "
          f"CPU {med(c for _, c in cli):.2f} s; of which start-up (python -c 'import depthfix.evaluator.pipeline'): "
          f"wall {med(w for w, _ in start):.2f} s, CPU {med(c for _, c in start):.2f} s")

    # paper vs default corners on the same noise-free capture
    print("\nregistration on the same noise-free capture:")
    print(f"  {'corners':<8} {'pose err mm':>12} {'pose err deg':>13} {'corner rms mm':>14} {'rmse mm':>9}")
    for method in ("default", "paper"):
        r = evaluate(cap, bundle, EvaluateOptions(corners=method))
        print(f"  {method:<8} {r.data['truth']['pose_error_mm']:12.4f} {r.data['truth']['pose_error_deg']:13.5f} "
              f"{r.data['registration']['rms_mm']:14.4f} {r.totals['rmse_mm']:9.4f}")

    if not args.skip_loop:
        det = detect_markers(cap.color, bundle)
        corner_list = [(int(c[1]), int(c[0])) for m in det.markers for c in m.corners_px]
        pts_m = cap.points() / 1000.0
        k = cap.intrinsics
        t0 = time.perf_counter()
        published_corner_loop(pts_m, k.fx, k.fy, k.ppx, k.ppy, corner_list)
        loop = time.perf_counter() - t0
        print(f"\npublished per-point corner loop over {len(pts_m)} points: {loop:.2f} s "
              f"({loop / statistics.median(totals):.0f}x our whole in-process evaluation)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
