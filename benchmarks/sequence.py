"""Benchmark: ``evaluate`` of a whole 1280 x 720 sequence, at 10, 200 and 900 frames: time and peak memory.

A few distinct frames are simulated once (vertical-cylinders, D415 at 610 mm,
``stereo`` noise, seeds 0, 1, ...); each sequence repeats them in turn, every
repeat with its depth perturbed by -1, 0 or +1 raw unit (0.1 mm) per pixel
(seeded), written through :class:`depthfix.sequence.SequenceWriter`.

Each run is a new process that imports the evaluator, opens the bundle and
evaluates the sequence in process (``depthfix.evaluator.evaluate``, which
decodes the frames, evaluates each with its per-frame headline, the temporal
statistics and the temporal-median frame). It prints, as the median over the
runs, frames per second of wall time and of CPU time (all threads of the
process and of the children it forks, for the second half of the frames and
then for half the frames' DQT and absolute figures: on a loaded machine the
CPU figure is the one to read, and frames/s on an idle core is about
``frames / CPU time``; the CPU of the evaluating thread, of the process's
other threads and of the children is given apart, and two idle cores give at
most twice the one core's figure), the largest child's peak RSS, and the peak RSS of the
process during the evaluation (its ``VmHWM``, reset after the warm-up: ``ru_maxrss`` survives
``exec``, so a new process's starts at the peak of the benchmark that spawned it), whole and per
frame: ``(peak RSS - RSS before the evaluation) / frames``, where "before" follows a warm-up
evaluation of frame 0 alone (lazy imports, the ray-tracing structures), and the slope between consecutive
lengths, ``(peak RSS(n2) - peak RSS(n1)) / (n2 - n1)``. ``--stages`` adds the
CPU time of each stage a frame (one run at the middle length, every frame
evaluated in the process: no child for the frames): reading (in the
read-ahead thread), shape stages, feature fits,
the DQT and absolute figures under the colour pose, and the sequence's own
steps. The machine and its load come first.

Run: ``.venv/bin/python benchmarks/sequence.py [--frames 10,200,900] [--runs 5]
[--runs-long 3] [--distinct 5] [--stages] [--against DIR [--together]]``

``--against DIR`` runs another source tree (``DEPTHFIX_SRC=DIR``, :func:`machine.tree_env`) alternately
with this one, run for run, so that a before/after comparison sees the same
load; its lines are marked ``--against``. With ``--together`` each run of one
tree starts at the same moment as a run of the other, so both meet the same
machine speed, which on a shared machine can move by 2x between runs a minute
apart: compare their CPU a frame (their wall times are those of two
evaluations sharing the cores).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from inputs import given_or_built
from machine import cached_bytecode, describe_machine, tree_env

LONG = 900
"""Sequences of at least this many frames get ``--runs-long`` runs."""

_CHILD = r"""
import json, resource, sys, threading, time
from pathlib import Path

def status_mib(field):  # VmRSS: now; VmHWM: this process's peak (reset by exec, unlike ru_maxrss)
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024
    return float("nan")

seq, bundle_dir, stages = sys.argv[1], sys.argv[2], sys.argv[3] == "1"
from depthfix.bundle import load_bundle
from depthfix.evaluator import evaluate
import depthfix.evaluator.sequences as S
import depthfix.sequence as Q
bundle = load_bundle(bundle_dir)
cpu = {}
if stages:
    def timed(name, fn):
        def run(*a, **k):
            t0 = time.thread_time()
            try:
                return fn(*a, **k)
            finally:
                cpu[name] = cpu.get(name, 0.0) + time.thread_time() - t0
        return run
    try:  # the frames' loop: every frame's stages timed here, no child for the second half (unseen here)
        import depthfix.evaluator.frameloop as L
    except ImportError:  # a tree from before the frames' child: the loop in sequences.py
        L = S
    else:
        L.DEFAULT_MIN_ITEMS = 10**9
    read = next(r for r in ("raw_frame", "frame_and_raw", "frame") if hasattr(Q.Sequence, r))  # the read-ahead's
    setattr(Q.Sequence, read, timed("read (depth PNG decode, checks; read-ahead)", getattr(Q.Sequence, read)))
    if hasattr(L, "search_markers"):
        L.search_markers = timed("marker search (read-ahead)", L.search_markers)
    from depthfix.evaluator.engine import FrameEvaluator

    FrameEvaluator.stages = timed("shape stages", FrameEvaluator.stages)
    FrameEvaluator.evaluate = timed("temporal-median frame, in full", FrameEvaluator.evaluate)
    L.frame_metrics = timed("feature fits and per-frame figures", L.frame_metrics)  # gone: fails, not silently
    for name, label in (("temporal_noise", "temporal noise"), ("_pattern_mask", "pattern mask")):
        setattr(S, name, timed(label, getattr(S, name)))
    planes = "DQT and absolute under the colour pose"
    try:
        import depthfix.evaluator.frameplanes as P
    except ImportError:  # a tree from before the forked child: all frames here
        S._per_frame_planes = timed(planes, S._per_frame_planes)
    else:  # this process's frames (the child's CPU is counted apart)
        P.FramePlanes.__init__ = timed(planes, P.FramePlanes.__init__)
        P.FramePlanes.__call__ = timed(planes, P.FramePlanes.__call__)
    stack = getattr(S, "FrameStack", None) or getattr(S, "_Stack")
    stack.median_capture = timed("temporal median (depth and colour)", stack.median_capture)
    stack.add = timed("stacking", stack.add)
from depthfix.capture import read_capture
evaluate(read_capture(seq, frame=0), bundle)  # warm-up: lazy imports, ray-tracing structures, caches
cpu.clear()  # the stages' times are the sequence's alone
before = status_mib("VmRSS")
try:  # the peak from here on, the warm-up's left out (Linux: "5" resets VmHWM to the RSS now)
    Path("/proc/self/clear_refs").write_text("5")
except OSError:
    pass
def children_s():  # the CPU of child processes ended and reaped (a sequence's forked child)
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime
t0, c0, m0, k0 = time.perf_counter(), time.process_time(), time.thread_time(), children_s()
result = evaluate(seq, bundle)
wall, main_s = time.perf_counter() - t0, time.thread_time() - m0
child_s = children_s() - k0
cpu_s = time.process_time() - c0 + child_s
if stages and child_s:
    cpu["the forked child (its frames' DQT and absolute)"] = child_s
peak = status_mib("VmHWM")  # not ru_maxrss: after exec it keeps the benchmark's own peak, the parent's
child_peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
print(json.dumps({"wall_s": wall, "cpu_s": cpu_s, "main_s": main_s, "child_s": child_s, "peak_mib": peak,
                  "child_peak_mib": child_peak, "before_mib": before,
                  "evaluated": len(result.sequence.evaluated), "stages": cpu,
                  "rmse_mm": result.to_json()["metrics"]["totals"]["rmse_mm"]}))
"""


def write_sequence(distinct: list, intrinsics, folder: Path, frames: int, seed: int = 0) -> None:
    """``frames`` frames repeating ``distinct`` (color, raw depth, truth) in turn, depth perturbed by -1..+1 unit."""
    import numpy as np

    from depthfix.atomic import atomic_directory
    from depthfix.sequence import CaptureInfo, Frame, SequenceWriter

    rng = np.random.default_rng(seed)
    with atomic_directory(folder) as tmp:
        writer = SequenceWriter(tmp, intrinsics, CaptureInfo(source={"kind": "benchmark", "seed": seed}))
        for i in range(frames):
            color, raw, truth = distinct[i % len(distinct)]
            step = rng.integers(-1, 2, size=raw.shape, dtype=np.int32) if i >= len(distinct) else 0
            depth = np.where(raw > 0, np.clip(raw.astype(np.int32) + step, 1, 65535), 0).astype(np.uint16)
            writer.add(Frame(color, depth, timestamp_s=i / 30.0, index=i, truth=truth))
        writer.close()


def distinct_frames(bundle_dir: Path, tmp: Path, count: int) -> tuple[list, object]:
    """Simulate ``count`` stereo-noise frames once; return their (color, raw depth, truth) and the intrinsics."""
    from depthfix.capture import DEPTH_FILE
    from depthfix.images import read_image_file
    from depthfix.sequence import read_sequence
    from depthfix.simulator.pipeline import simulate

    out = tmp / "distinct"
    simulate(bundle_dir, out, noise="stereo", n=count, seed=0, sequence=True)
    seq = read_sequence(out)
    frames = []
    for k in range(len(seq)):
        cap = seq.frame(k)
        raw = read_image_file(out / "frames" / seq.names[k] / DEPTH_FILE, depth=16)
        frames.append((cap.color, raw, cap.truth))
    return frames, seq.intrinsics


def _child_args(seq: Path, bundle_dir: Path, stages: bool, src: str | None) -> tuple[list[str], dict[str, str]]:
    """The command line of one run and its environment; ``src``: the source tree it imports (``DEPTHFIX_SRC``)."""
    env = tree_env(src) if src else dict(os.environ)
    return [sys.executable, "-c", _CHILD, str(seq), str(bundle_dir), "1" if stages else "0"], env


def run_child(seq: Path, bundle_dir: Path, stages: bool = False, src: str | None = None) -> dict:
    """One run in a new process; ``src``: the depthfix source tree it imports (``DEPTHFIX_SRC``)."""
    cmd, env = _child_args(seq, bundle_dir, stages, src)
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env)
    return json.loads(out.stdout.strip().splitlines()[-1])


def run_together(seq: Path, bundle_dir: Path, srcs: list[str | None]) -> list[dict]:
    """One run of each tree of ``srcs`` (None: this one), all started at once, so they meet the same load."""
    procs = []
    for src in srcs:
        cmd, env = _child_args(seq, bundle_dir, False, src)
        procs.append(subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env))
    outs = [p.communicate() for p in procs]
    for p, (out, err) in zip(procs, outs, strict=True):
        if p.returncode:
            raise subprocess.CalledProcessError(p.returncode, p.args, out, err)
    return [json.loads(out.strip().splitlines()[-1]) for out, _ in outs]


def report(label: str, rows: list[dict], n: int) -> float:
    """Print the medians of one tree's runs at ``n`` frames; return the median peak RSS, MiB."""
    wall = statistics.median(r["wall_s"] for r in rows)
    cpu = statistics.median(r["cpu_s"] for r in rows)
    main_ms = statistics.median(1000 * r["main_s"] / n for r in rows)
    child_ms = statistics.median(1000 * r.get("child_s", 0.0) / n for r in rows)
    other_ms = statistics.median(1000 * (r["cpu_s"] - r["main_s"] - r.get("child_s", 0.0)) / n for r in rows)
    child_peak = statistics.median(r.get("child_peak_mib", 0.0) for r in rows)
    peak = statistics.median(r["peak_mib"] for r in rows)
    per = statistics.median((r["peak_mib"] - r["before_mib"]) / n for r in rows)
    print(f"  {label}{n:4d} frames ({rows[0]['evaluated']} evaluated), median of {len(rows)}: wall {wall:7.2f} s "
          f"= {n / wall:5.1f} frames/s ({1000 * wall / n:5.1f} ms a frame); CPU {cpu:7.2f} s = "
          f"{n / cpu:5.1f} frames/s ({1000 * cpu / n:5.1f} ms); peak RSS {peak:7.0f} MiB, "
          f"{per:5.2f} MiB a frame above the {rows[0]['before_mib']:.0f} MiB before; "
          f"rmse_mm {rows[0]['rmse_mm']:.4f}", flush=True)
    total_ms = main_ms + other_ms + child_ms
    print(f"       CPU a frame: {main_ms:.1f} ms in the evaluating thread, {other_ms:.1f} ms in its other threads "
          f"(the read-ahead and the rest), {child_ms:.1f} ms in the forked children (the second half of the "
          f"frames, then of their DQT and absolute figures); on two idle cores at most {2000 / total_ms:.1f} "
          f"frames/s (both cores' time), on one {1000 / total_ms:.1f}; the largest child's peak RSS "
          f"{child_peak:.0f} MiB (the pages it shares with the process counted in both)")
    return peak


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", default="10,200,900", help="sequence lengths, comma-separated")
    ap.add_argument("--runs", type=int, default=5, help="runs per length below 900 frames (default 5)")
    ap.add_argument("--runs-long", type=int, default=3, help="runs at 900 frames and more (default 3)")
    ap.add_argument("--distinct", type=int, default=5, help="distinct simulated frames (default 5)")
    ap.add_argument("--bundle", help="a vertical-cylinders bundle folder (default: build one)")
    ap.add_argument("--stages", action="store_true", help="CPU time of each stage a frame")
    ap.add_argument("--against", metavar="DIR", help="another depthfix source tree (e.g. a git archive of the "
                    "commit before a change), run alternately with this one")
    ap.add_argument("--together", action="store_true", help="with --against, run the two trees at the same time "
                    "(both runs' CPU meets the same machine speed; their wall is that of two sharing the cores)")
    args = ap.parse_args()
    if args.together and not args.against:
        ap.error("--together needs --against DIR")
    lengths = [int(x) for x in args.frames.split(",")]

    print(describe_machine())
    print(cached_bytecode())  # before any child starts
    with tempfile.TemporaryDirectory(prefix="depthfix-seq-bench-") as t:
        tmp = Path(t)
        bundle_dir = given_or_built(args.bundle, tmp / "bundles")
        distinct, intr = distinct_frames(bundle_dir, tmp, args.distinct)
        print(f"vertical-cylinders, D415 1280 x 720 at 610 mm, stereo noise; {args.distinct} distinct frames "
              "repeated, each repeat perturbed by -1..+1 raw unit; a new process per run")
        last: tuple[int, float] | None = None
        for n in lengths:
            seq = tmp / f"seq{n}"
            write_sequence(distinct, intr, seq, n)
            runs = args.runs if n < LONG else args.runs_long
            rows: list[dict] = []
            against: list[dict] = []
            for _ in range(runs):  # with --against, the two trees' runs alternate (or run together), under one load
                if args.together:
                    mine, theirs = run_together(seq, bundle_dir, [None, args.against])
                    rows.append(mine)
                    against.append(theirs)
                    continue
                rows.append(run_child(seq, bundle_dir))
                if args.against:
                    against.append(run_child(seq, bundle_dir, src=args.against))
            peak = report("", rows, n)
            if against:
                report("--against: ", against, n)
            if last is not None:
                slope = (peak - last[1]) / (n - last[0])
                print(f"       peak RSS slope from {last[0]} frames: {slope:.2f} MiB a frame")
            last = (n, peak)
            if args.stages and n == lengths[len(lengths) // 2]:
                st = run_child(seq, bundle_dir, stages=True)
                print(f"  stages at {n} frames, CPU ms a frame (one run; total {1000 * st['cpu_s'] / n:.1f}):")
                for name, s in sorted(st["stages"].items(), key=lambda kv: -kv[1]):
                    print(f"    {name:40s} {1000 * s / n:7.2f}")
            import shutil

            shutil.rmtree(seq)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
