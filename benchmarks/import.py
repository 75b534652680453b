"""Benchmark: depthfix import of ROS 2 bags (sqlite3 .db3 and mcap), 1280 x 720, 30 frames.

Prints the machine, then for each bag (aligned depth as realsense-ros records it with
align_depth.enable, and unaligned depth that depthfix aligns through /tf_static) the
frames per second of ``import_recording`` in process (median of several runs: read,
decode, align, write PNGs), and the time per frame of the depth alignment alone
(depthfix.sources.align.reproject, 1280 x 720 to 1280 x 720, both rules).

Each import also prints its CPU time per frame (every thread of the process) and
that of the main thread alone (reading, decoding, aligning, writing; the PNGs are
encoded in a thread pool, depthfix.pngwriter). On a loaded machine the wall time
says little; ``idle`` is the rate an idle machine with this many cores would give,
frames / max(CPU / cores, main-thread CPU), as long as the encoding threads and the
main thread overlap fully.

Run: ``.venv/bin/python benchmarks/import.py [--runs 5] [--frames 30]``
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import numpy as np
from machine import describe_machine


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--frames", type=int, default=30)
    args = ap.parse_args()

    from ros_recordings import plane_depth, tilt, write_bag
    from scipy.spatial.transform import Rotation

    from depthfix.camera import Intrinsics
    from depthfix.pose import Pose
    from depthfix.sources import import_recording
    from depthfix.sources.align.reproject import DepthReprojector, ReprojectParams

    print(describe_machine())
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    rng = np.random.default_rng(0)
    kc = Intrinsics(1280, 720, 910.0, 910.0, 640.3, 359.2, depth_scale=0.001)
    kd = Intrinsics(1280, 720, 940.0, 940.0, 639.1, 361.0, depth_scale=0.001)
    pose = Pose(Rotation.from_euler("xyz", [0.05, -0.1, 0.02], degrees=True).as_matrix(), np.array([15.0, 0.1, 0.2]))
    base = plane_depth(kd, tilt(10, 20), 600.0)
    colors = [rng.integers(0, 256, (720, 1280, 3), dtype=np.uint8) for _ in range(args.frames)]
    depths = [np.rint(base + rng.normal(0, 1.0, base.shape)).astype(np.uint16) for _ in range(args.frames)]
    root = Path(tempfile.mkdtemp(prefix="depthfix-import-bench-"))
    try:
        for storage in ("sqlite3", "mcap"):
            for aligned in (True, False):
                extra = {} if aligned else {"depth_k": kd, "color_from_depth": pose}
                bag = write_bag(root / f"{storage}-{aligned}", colors, depths, kc, storage=storage, **extra)
                size_mb = sum(f.stat().st_size for f in bag.rglob("*") if f.is_file()) / 1e6
                times, cpus, mains = [], [], []
                for r in range(args.runs):
                    out = root / f"out-{storage}-{aligned}-{r}"
                    t, c, m = time.perf_counter(), time.process_time(), time.thread_time()
                    s = import_recording(bag, out)
                    times.append(time.perf_counter() - t)
                    cpus.append(time.process_time() - c)
                    mains.append(time.thread_time() - m)
                    assert s.frames == args.frames
                    shutil.rmtree(out)
                med, cpu, main_cpu = (statistics.median(x) for x in (times, cpus, mains))
                idle = args.frames / max(cpu / cores, main_cpu)
                kind = "aligned" if aligned else "unaligned"
                print(f"{storage:7s} {kind:9s} bag {size_mb:6.0f} MB: {args.frames / med:5.1f} frames/s "
                      f"({med:.2f} s for {args.frames} frames, median of {args.runs}); CPU "
                      f"{1000 * cpu / args.frames:5.1f} ms a frame, main thread {1000 * main_cpu / args.frames:5.1f};"
                      f" idle {cores} cores: {idle:5.1f} frames/s")
        for method in ("nearest", "rs_align"):
            r = DepthReprojector(kd, kc, pose, ReprojectParams(method))
            r(depths[0])
            times = []
            for d in depths[: max(5, min(10, args.frames))]:
                t = time.perf_counter()
                r(d)
                times.append(time.perf_counter() - t)
            print(f"reproject {method:8s} 1280x720 -> 1280x720: {1000 * statistics.median(times):6.1f} ms per frame "
                  f"(median of {len(times)})")
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
