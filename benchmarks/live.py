"""Benchmark: ``depthfix live`` on a recorded 1280 x 720 sequence, against the full evaluation and the paper.

Records a 90-frame sequence (vertical-cylinders, D415 at 610 mm, ``stereo``
noise, seeds 0..N-1, 30 frames/s) twice, holding the same frames:

- as a **ROS 2 bag** (``.mcap``) in realsense-ros's layout: raw ``rgb8`` colour
  and raw ``16UC1`` depth aligned to colour, in millimetres (realsense-ros's
  default depth units), with their ``camera_info``. This is what a robotics
  team records (``ros2 bag record`` of the camera driver), and reading a raw
  frame costs a copy, not a decoding, so it is the format the live figures are
  quoted for;
- as a **depthfix sequence folder** (PNG colour and depth, what ``depthfix
  import`` and ``live --record`` write), whose frames cost two PNG decodings.

Then it times, in process, with the machine described (and its load, and CPU
time beside wall time, as the machine is shared):

- the live loop, :func:`depthfix.live.run_live` with no sinks, on each format:
  frames/s in steady state (after the first frame) and its inverse, the time a
  frame, reading or decoding included (in the feed thread, overlapped with
  the evaluation); the read and evaluation times and the per-stage profile;
- the baseline: ``depthfix evaluate`` without the fast path, the full
  :func:`depthfix.evaluator.evaluate` of each frame with its loading (reading,
  bundle verification, input hashing) and without;
- the paper's per-frame algorithm, re-implemented faithfully (whole-frame
  deprojection, the published per-point corner loop, Umeyama, the crop of
  the whole registered cloud, libigl over the whole mesh, Eq. 1 to 3), on a
  few frames;
- how far each live frame's RMSE is from the full evaluation's.

Frames/s is the loop's own steady-state figure (frames after each worker's
first, over the time since it), so start-up (about 1.7 s for two workers to
import, load and verify the bundle) is not in it. Beside it the benchmark
prints the CPU a frame costs (with workers: the parent's reading and
hand-over plus a worker's evaluation) and what two idle cores would sustain
by CPU time alone, an estimate labelled as such. The last block holds the
figures the README quotes.

Measured 2026-12-15 on an Intel Xeon, 2 cores, 24 GiB, Python 3.11.7, numpy
2.4.6, OpenCV 5.1.0, otherwise idle (load average 2 to 3 from the benchmark
itself), medians of 5 runs of 90 frames:

=======================================  =========  ===========  ===============
run                                      frames/s   ms a frame   x the paper
=======================================  =========  ===========  ===============
live, ROS 2 bag (raw), one process       44.1       22.7         44 (42 by CPU)
live, ROS 2 bag (raw), ``--workers 2``   71.9       13.9         71 (44 by CPU)
live, sequence folder (PNG)              34.7       28.8         34
live, sequence folder, ``--workers 2``   35.0       28.6         35
``depthfix evaluate``, with loading      7.3        137.2        7
the paper's algorithm (re-implemented)   1.01       991.5        1
=======================================  =========  ===========  ===============

Per frame (CPU, in a worker): detect 4.1 ms (tracked windows and the edge
refinement), corners 3.9, register 0.5, crop 1.0, distance 4.5, raycast
(expected pixels) 3.5, metrics 1.8; reading a raw bag frame costs 3 to 4 ms in
the feed thread. A sequence folder's two PNG decodings cost 27 ms of CPU a
frame in the feed thread, more than the evaluation, so workers do not help
there. Each live frame's rmse_mm is within 8.1e-8 (relative) of the full
evaluation's. Under a load average of about 7 the same runs gave 20.5 and
23.3 frames/s on the bag.

Run: ``.venv/bin/python benchmarks/live.py [--frames 90] [--runs 5] [--paper-frames 3] [--data DIR]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # ros_recordings writes genuine bags
import numpy as np
from evaluate import published_corner_loop
from machine import cached_bytecode, describe_machine, scratch

FPS = 30.0
DEPTH_SCALE_M = 0.001  # realsense-ros publishes 16UC1 depth in the camera's units, 1 mm by default


def record(bundle_dir: Path, folder: Path, bag: Path, frames: int) -> None:
    """Write the benchmark's frames, stereo-noise renders (seeds 0..frames-1), as a sequence and a ROS 2 bag."""
    from ros_recordings import write_bag

    from depthfix.atomic import atomic_directory
    from depthfix.bundle import load_bundle
    from depthfix.sequence import CaptureInfo, Frame, SequenceWriter
    from depthfix.simulator import render_capture

    bundle = load_bundle(bundle_dir)
    colors, depths = [], []
    with atomic_directory(folder, force=False, inputs=[bundle_dir]) as tmp:
        writer = None
        for k in range(frames):
            cap = render_capture(bundle, noise="stereo", seed=k, depth_scale=DEPTH_SCALE_M)
            raw = np.rint(np.nan_to_num(cap.depth_mm, nan=0.0) / (DEPTH_SCALE_M * 1000.0)).astype(np.uint16)
            if writer is None:
                info = CaptureInfo(source={"kind": "simulator", "noise": "stereo"})
                writer = SequenceWriter(tmp, cap.intrinsics, info)
            writer.add(Frame(cap.color, raw, timestamp_s=k / FPS, index=k, truth=cap.truth))
            colors.append(cap.color)
            depths.append(raw)
        assert writer is not None
        writer.close()
        intrinsics = writer.intrinsics
    write_bag(bag, colors, depths, intrinsics, storage="mcap", layout="realsense", fps=FPS)


def paper_frame(color: np.ndarray, raw: np.ndarray, intrinsics, bundle, tolerance_mm: float = 2.0,
                crop_mm: float = 3.0) -> dict[str, float]:
    """The paper's algorithm on one frame, as published: every step over the whole frame."""
    import cv2
    import igl

    from depthfix.aruco import dictionary
    from depthfix.evaluator.registration import umeyama

    k = intrinsics
    # Eq. 4 over the whole depth image, in metres (the SDK's deprojection)
    z = raw.astype(np.float64) * k.depth_scale
    v, u = np.mgrid[0:k.height, 0:k.width]
    pts = np.stack(((u - k.ppx) / k.fx * z, (v - k.ppy) / k.fy * z, z), axis=-1).reshape(-1, 3)
    pts = pts[pts[:, 2] > 0]
    gray = cv2.cvtColor(color, cv2.COLOR_RGB2GRAY)
    corners, ids, _ = cv2.aruco.ArucoDetector(dictionary(bundle.dictionary)).detectMarkers(gray)
    wanted = {m.id: m for m in bundle.markers}
    found = [(int(i), c.reshape(4, 2)) for c, i in zip(corners, ids.reshape(-1), strict=True) if int(i) in wanted]
    corner_list = [(int(c[1]), int(c[0])) for _, quad in found for c in quad]
    means = published_corner_loop(pts, k.fx, k.fy, k.ppx, k.ppy, corner_list)
    src, dst = [], []
    for mid, quad in found:
        for j, c in enumerate(quad):
            key = (int(c[1]), int(c[0]))
            if key in means:
                src.append(means[key] * 1000.0)
                dst.append(wanted[mid].corners_mm[j])
    R, t, _ = umeyama(np.array(src), np.array(dst))  # camera -> fixture, mm
    aligned = pts * 1000.0 @ R.T + t
    lo, hi = bundle.roi_mm
    inside = np.all((aligned >= lo - crop_mm) & (aligned <= hi + crop_mm), axis=1)
    cropped = aligned[inside]
    mesh = bundle.reference
    sq, _, _ = igl.point_mesh_squared_distance(cropped, np.asarray(mesh.vertices, float),
                                               np.asarray(mesh.faces, np.int64))
    d = np.sqrt(sq)
    # Eq. 3: pattern faces whose normal points against the camera's viewing direction, in the mesh frame
    labels = bundle.face_labels
    pattern = np.isin(labels, bundle.feature_face_labels)
    facing = (np.asarray(mesh.face_normals) @ (R @ np.array([0.0, 0.0, 1.0]))) < 0
    area = float(np.asarray(mesh.area_faces)[pattern & facing].sum())
    return {"rmse_mm": float(np.sqrt(np.mean(d**2))), "density_px_per_mm2": float((d < tolerance_mm).sum()) / area,
            "points": len(d)}


def live_runs(path: Path, bundle, runs: int, workers: int = 1) -> dict:
    """``runs`` passes of the live loop over a recording: per-pass frames/s and per-frame figures (steady state).

    Steady state starts after each worker's first frame (searched whole, with
    the pattern check): frames/s is the loop's own (frames after the first, over
    the time since it), the CPU of this process is counted from that frame on,
    and a worker's CPU is its evaluation's thread time (``cpu_s``).
    """
    from depthfix.live import LiveOptions, run_live
    from depthfix.sources.registry import open_recording

    fps, parent_cpu, main_cpu, start_s, read, read_cpu, evaluate, worker_cpu = [], [], [], [], [], [], [], []
    results = []
    stages, stages_cpu = {}, {}
    for _ in range(runs):
        with open_recording(path) as source:
            t0 = time.perf_counter()
            run = run_live(source, bundle, LiveOptions(workers=workers))
            frames, c0, m0 = [], 0.0, 0.0
            for f in run:
                frames.append(f)
                if len(frames) == 1:
                    start_s.append(time.perf_counter() - t0)
                if len(frames) == workers:
                    c0, m0 = time.process_time(), time.thread_time()
            parent_cpu.append((time.process_time() - c0) / (len(frames) - workers))
            main_cpu.append((time.thread_time() - m0) / (len(frames) - workers))
        fps.append(run.summary.frames_per_s)
        steady = [f for f in frames[workers:] if f.ok]  # each worker's first frame is searched whole
        read.append(statistics.median(f.read.wall_s for f in steady))
        read_cpu.append(statistics.median(f.read.cpu_s for f in steady))
        evaluate.append(statistics.median(f.evaluate_s for f in steady))
        worker_cpu.append(statistics.median(f.result.cpu_s["total"] for f in steady))
        for key in steady[0].result.timings_s:
            stages.setdefault(key, []).append(statistics.median(f.result.timings_s[key] for f in steady))
            stages_cpu.setdefault(key, []).append(statistics.median(f.result.cpu_s[key] for f in steady))
        results = frames
    med = statistics.median
    cpu = med(parent_cpu) if workers == 1 else med(parent_cpu) + med(worker_cpu)
    # what two idle cores would sustain, from CPU time alone: in one process the main thread (evaluation and
    # statistics) is the bottleneck, the feed thread reading on the other core; with workers, all the CPU a
    # frame costs spread over both cores, and never faster than the parent's main thread
    bound = 1 / med(main_cpu) if workers == 1 else min(2 / cpu, 1 / med(main_cpu))
    return {"fps": med(fps), "fps_runs": fps, "cpu": cpu, "parent_cpu": med(parent_cpu), "bound": bound,
            "worker_cpu": med(worker_cpu), "start": med(start_s), "read": med(read), "read_cpu": med(read_cpu),
            "evaluate": med(evaluate), "stages": {k: med(v) for k, v in stages.items()},
            "stages_cpu": {k: med(v) for k, v in stages_cpu.items()}, "frames": results,
            "refused": sum(not f.ok for f in results)}


def with_sinks(path: Path, bundle, out: Path) -> float:
    """Frames/s of the loop as ``depthfix live PATH --out DIR`` runs it: the terminal view (plain lines) and --out."""
    import io

    from depthfix.live import OutSink, TerminalView, run_live
    from depthfix.sources.registry import open_recording

    with open_recording(path) as source:
        run = run_live(source, bundle, sinks=[TerminalView(io.StringIO()), OutSink(out, force=True)])
        for _ in run:
            pass
    return run.summary.frames_per_s


def _ms(x: float) -> str:
    return f"{1000 * x:7.1f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=90)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--paper-frames", type=int, default=3)
    ap.add_argument("--data", type=Path, help="reuse (or write once) the bundle and recordings here")
    args = ap.parse_args()

    import cv2

    from depthfix.bundle import load_bundle
    from depthfix.evaluator import evaluate, load
    from depthfix.generator import build_bundle
    from depthfix.sequence import read_sequence
    from depthfix.sources.folder import FolderSource

    load1, load5, _ = os.getloadavg()
    print(describe_machine() + f"; numpy {np.__version__}, OpenCV {cv2.__version__}; "
          f"load average {load1:.1f} (1 min), {load5:.1f} (5 min) at the start")
    print(cached_bytecode())  # before any child starts
    data = scratch("depthfix-live-", args.data)
    bundle_dir = data / "bundles" / "vertical-cylinders"
    if not (bundle_dir / "fixture.json").is_file():
        build_bundle("vertical-cylinders", data / "bundles")
    seq, bag = data / "sequence", data / "bag"
    if not (seq / "capture.json").is_file():
        t0 = time.perf_counter()
        record(bundle_dir, seq, bag, args.frames)
        print(f"recorded {args.frames} frames into {seq} and {bag} in {time.perf_counter() - t0:.0f} s")
    bundle = load_bundle(bundle_dir)
    recorded = read_sequence(seq)
    intr, n_frames = recorded.intrinsics, len(recorded)
    print(f"recording: {n_frames} frames, {intr.width}x{intr.height}, vertical-cylinders, D415 at 610 mm, "
          f"stereo noise, depth in 1 mm units")

    live = {}
    formats = (("ros2-mcap", bag, "the ROS 2 bag (mcap), raw rgb8 + 16UC1: a copy per frame"),
               ("sequence", seq, "the depthfix sequence folder: two PNG decodings per frame"))
    for name, path, what in formats:
        for workers in (1, 2):
            key = name if workers == 1 else f"{name}, --workers 2"
            r = live[key] = live_runs(path, bundle, args.runs, workers=workers)
            how = "in this process" if workers == 1 else "in two worker processes (--workers 2)"
            print(f"\nlive loop (run_live, no sinks) {how}, on {what}; median of {args.runs} runs of {n_frames} "
                  f"frames, steady state:")
            print(f"  {r['fps']:5.1f} frames/s = {_ms(1 / r['fps'])} ms a frame, reading included "
                  f"(runs: {', '.join(f'{x:.1f}' for x in r['fps_runs'])} frames/s); {r['refused']} frames refused; "
                  f"first frame after {r['start']:.2f} s")
            if workers == 1:
                print(f"  CPU per frame: {_ms(r['cpu'])} ms (both threads of the process)")
            else:
                print(f"  CPU per frame: {_ms(r['cpu'])} ms = {_ms(r['parent_cpu'])} ms in the parent (reading, "
                      f"hand-over, statistics) + {_ms(r['worker_cpu'])} ms evaluating in a worker")
            print(f"  two idle cores would sustain {r['bound']:5.1f} frames/s by CPU time alone (an estimate, "
                  f"not a measurement)")
            print(f"  read (feed thread):  {_ms(r['read'])} ms wall, {_ms(r['read_cpu'])} ms CPU")
            print(f"  evaluate:            {_ms(r['evaluate'])} ms wall, {_ms(r['worker_cpu'])} ms CPU"
                  f"{' (in a worker, hand-over included in the wall time)' if workers > 1 else ''}")
            for stage, v in r["stages"].items():
                if stage != "total":
                    print(f"    {stage:<10} {_ms(v)} ms wall, {_ms(r['stages_cpu'][stage])} ms CPU")

    print_worker_verdict(live, [name for name, _, _ in formats])

    fps = with_sinks(bag, bundle, data / "out")
    print(f"\nwith the terminal view and --out (live.jsonl, summary.json), on the ROS 2 bag: {fps:5.1f} frames/s")

    # the baseline: the full evaluation of each frame
    full_io, full_cpu, full_only, full_stages, agreement = [], [], [], [], []
    frames = live["ros2-mcap"]["frames"]
    for k in range(n_frames):
        t0, c0 = time.perf_counter(), time.process_time()
        inp = load(seq, bundle_dir, frame=k)
        r = evaluate(inp)
        full_io.append(time.perf_counter() - t0)
        full_cpu.append(time.process_time() - c0)
        t0 = time.perf_counter()
        r = evaluate(inp.capture, bundle)
        full_only.append(time.perf_counter() - t0)
        full_stages.append(r.timings_s)
        if frames[k].ok:
            live_rmse = frames[k].result.totals["rmse_mm"]
            agreement.append(abs(live_rmse / r.measurements.totals.errors.rmse_mm - 1))
    full_s, full_c = statistics.median(full_io), statistics.median(full_cpu)
    print(f"\nbaseline: depthfix evaluate without the fast path, each of the {n_frames} frames (median):")
    print(f"  load (read, verify the bundle, hash the inputs) + evaluate: {_ms(full_s)} ms "
          f"({1 / full_s:5.1f} frames/s), {_ms(full_c)} ms CPU")
    print(f"  evaluate alone (decoded capture, bundle loaded once):      {_ms(statistics.median(full_only))} ms")
    for key in full_stages[0]:
        if key != "total":
            print(f"      {key:<10} {_ms(statistics.median([x[key] for x in full_stages]))} ms")
    print(f"  live (ROS 2 bag) vs full rmse_mm: largest relative difference {max(agreement):.2e} "
          f"(median {statistics.median(agreement):.2e}) over {len(agreement)} frames")

    # the paper's algorithm
    paper, paper_cpu = [], []
    with FolderSource(seq) as src:
        for i, frame in enumerate(src.frames()):
            if i >= args.paper_frames:
                break
            t0, c0 = time.perf_counter(), time.process_time()
            p = paper_frame(frame.color, frame.depth, intr, bundle)
            paper.append(time.perf_counter() - t0)
            paper_cpu.append(time.process_time() - c0)
    paper_s, paper_c = statistics.median(paper), statistics.median(paper_cpu)
    print(f"\npaper's algorithm (re-implemented), median of {len(paper)} frames: {paper_s:.2f} s a frame "
          f"({paper_c:.2f} s CPU; rmse {p['rmse_mm']:.3f} mm over {p['points']} points, "
          f"density {p['density_px_per_mm2']:.2f} 1/mm²)")
    load1, load5, _ = os.getloadavg()
    print(f"load average at the end: {load1:.1f} (1 min), {load5:.1f} (5 min)")

    print(f"\nthe figures (the README quotes these), 1280x720, {n_frames} frames, medians of {args.runs} runs; "
          f"ratio = the paper's time a frame over this one (wall; CPU in brackets):")
    for name, r in live.items():
        print(f"  depthfix live, {name + ':':<28} {r['fps']:5.1f} frames/s = {_ms(1 / r['fps'])} ms a frame, "
              f"{paper_s * r['fps']:4.0f}x the paper ({paper_c / r['cpu']:3.0f}x CPU)")
    print(f"  {'depthfix evaluate (baseline):':<43} {1 / full_s:5.1f} frames/s = {_ms(full_s)} ms a frame, "
          f"{paper_s / full_s:4.0f}x the paper ({paper_c / full_c:3.0f}x CPU)")
    print(f"  {'the paper (re-implemented):':<43} {1 / paper_s:5.2f} frames/s = {_ms(paper_s)} ms a frame "
          f"({_ms(paper_c)} ms CPU)")
    return 0


WIN = 1.1  # two workers "win" when they give at least 10 % more frames/s than one process


def print_worker_verdict(live: dict, names: list[str]) -> None:
    """Where two workers beat one process (measured here, and on two idle cores by CPU), and what auto picks."""
    from depthfix.live.pool import choose_workers

    print(f"\nwhen two workers win (at least {WIN:.1f}x one process's frames/s):")
    for name in names:
        one, two = live[name], live[f"{name}, --workers 2"]
        measured, idle = two["fps"] / one["fps"], two["bound"] / one["bound"]
        print(f"  {name}: two workers give {measured:.2f}x one process here (wall), {idle:.2f}x on two idle cores "
              f"by CPU time: {'two win' if measured >= WIN else 'one process is as fast'} on this machine now, "
              f"{'two would win' if idle >= WIN else 'one process would be as fast'} on an idle one")
    choice = choose_workers("auto")
    print(f"  --workers auto picks {choice.workers} on this machine now: {choice.reason}")


if __name__ == "__main__":
    sys.exit(main())
