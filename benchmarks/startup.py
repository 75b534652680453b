"""Benchmark: what a user waits for when a command starts — each command as a whole process, beside the paper's.

For each command, as a new process (median of ``--runs``): wall time, CPU time (user + system of the
child: on a shared machine wall time grows with the load, CPU time much less) and import time (the sum
of ``python -X importtime``'s top-level entries: every module the command imports, the interpreter's
own included). The commands:

- ``depthfix --help`` (aim: 0.2 s) and ``depthfix evaluate --help``;
- ``python -c "import depthfix.evaluator.pipeline"``: the evaluator's start-up alone;
- ``depthfix evaluate CAPTURE --fixture BUNDLE --out DIR`` of one simulated 1280 x 720 capture of
  ``vertical-cylinders`` (610 mm, wall and table, ``gaussian`` noise), writing ``result.json`` and
  ``errors.ply`` (aim: 0.4 s on an idle core, 3x the paper's process);
- the paper's algorithm as a process (``benchmarks/live.py``'s re-implementation of the published
  per-frame algorithm: the whole-frame deprojection, the per-point corner loop, Umeyama, libigl's
  point-to-mesh distance, Eq. 3's density), reading the same capture and writing its figures as JSON.

Each child compiles its modules once and then reads them from a bytecode cache (``PYTHONPYCACHEPREFIX``,
a folder of the benchmark's own, after a warm-up round that is not counted), as an installed package
does: ``pip install`` writes the bytecode, and ``PYTHONDONTWRITEBYTECODE`` (set on some machines) would
make every run compile depthfix again, about 0.1 s of CPU. ``--no-bytecode-cache`` measures that instead.

With ``--compare-src DIR`` (another checkout of depthfix, e.g. a ``git worktree`` of an older commit) every
depthfix command is also run from that tree (``DEPTHFIX_SRC=DIR`` through ``benchmarks/srctree``, with any
install of depthfix), side by side: before and after.
The heavy modules each command imports are listed too (trimesh, SciPy and which of its subpackages,
networkx, numba, Pillow, OpenCV, libigl).

Run: ``.venv/bin/python benchmarks/startup.py [--runs 7] [--compare-src DIR] [--keep DIR]
[--no-bytecode-cache]``
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import describe_machine, scratch, tree_env

HEAVY = ("trimesh", "scipy", "networkx", "numba", "PIL", "cv2", "igl", "numpy")
_LIST_MODULES = ("import atexit, sys\n"
                 "def _heavy():\n"
                 "    names = {m.split('.')[0] for m in sys.modules}\n"
                 "    subs = sorted({m.split('.')[1] for m in sys.modules if m.startswith('scipy.') "
                 "and not m.split('.')[1].startswith('_') and m.split('.')[1] != 'version'})\n"
                 "    print('HEAVY', ' '.join(n + ('(' + ','.join(subs) + ')' if n == 'scipy' else '') "
                 f"for n in {HEAVY!r} if n in names), file=sys.stderr)\n"
                 "atexit.register(_heavy)\n")


def _timed(cmd: list[str], env: dict[str, str]) -> tuple[float, float]:
    """Wall and CPU (user + sys of the child) seconds of one command."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def _import_s(cmd: list[str], env: dict[str, str]) -> float:
    """Seconds of import, the sum of ``-X importtime``'s top-level cumulative entries."""
    proc = subprocess.run([cmd[0], "-X", "importtime", *cmd[1:]], check=True, capture_output=True,
                          encoding="utf-8", env=env)
    total = 0
    for line in proc.stderr.splitlines():
        if line.startswith("import time:") and not line.startswith("import time: self"):
            _, cumulative, name = line[len("import time:"):].split("|")
            if not name.startswith("  "):  # top level: one space after the bar
                total += int(cumulative)
    return total / 1e6


def _heavy(cmd: list[str], env: dict[str, str]) -> str:
    """The heavy modules a command has imported when it exits."""
    script = cmd[1:]
    if script[0] == "-c":
        code = _LIST_MODULES + script[1]
    else:
        code = _LIST_MODULES + f"import runpy, sys\nsys.argv = {script!r}\nrunpy.run_path({script[0]!r}, " \
                               "run_name='__main__')\n"
    proc = subprocess.run([cmd[0], "-c", code], capture_output=True, encoding="utf-8", env=env)
    line = [x for x in proc.stderr.splitlines() if x.startswith("HEAVY")]
    return line[-1][len("HEAVY "):] if line else "?"


def measure(cases: dict[str, tuple[list[str], dict[str, str]]], runs: int) -> dict[str, dict[str, object]]:
    """Median wall, CPU and import seconds of each case over ``runs`` rounds, and its heavy modules.

    The cases take turns within each round, so a change in the machine's load falls on all of them alike.
    """
    times: dict[str, list[tuple[float, float]]] = {k: [] for k in cases}
    imports: dict[str, list[float]] = {k: [] for k in cases}
    for cmd, env in cases.values():  # a warm-up round, not counted: bytecode written, files in the page cache
        _timed(cmd, env)
    for _ in range(runs):
        for key, (cmd, env) in cases.items():
            times[key].append(_timed(cmd, env))
            imports[key].append(_import_s(cmd, env))
    med = statistics.median
    return {key: {"wall": med(t[0] for t in times[key]), "cpu": med(t[1] for t in times[key]),
                  "import": med(imports[key]), "heavy": _heavy(*cases[key])} for key in cases}


def paper_process(capture_dir: Path, bundle_dir: Path, out: Path) -> None:
    """The paper's algorithm as a process: read the capture and bundle, run it, write its figures."""
    import numpy as np

    from depthfix.bundle import load_bundle
    from depthfix.camera import load_intrinsics
    from depthfix.images import read_image_file
    from live import paper_frame

    intrinsics = load_intrinsics(capture_dir / "intrinsics.json")
    color = read_image_file(capture_dir / "color.png")
    raw = read_image_file(capture_dir / "depth.png", depth=16)
    figures = paper_frame(color, np.asarray(raw), intrinsics, load_bundle(bundle_dir))
    out.mkdir(parents=True, exist_ok=True)
    (out / "result.json").write_text(json.dumps(figures, indent=1), encoding="utf-8")


def _prepare(root: Path) -> tuple[Path, Path]:
    bundle_dir, capture_dir = root / "bundles" / "vertical-cylinders", root / "capture"
    if not (bundle_dir / "fixture.json").is_file():
        from depthfix.generator import build_bundle

        build_bundle("vertical-cylinders", root / "bundles")
    if not (capture_dir / "depth.png").is_file():
        from depthfix.simulator.pipeline import simulate

        simulate(bundle_dir, capture_dir, noise="gaussian:0.5", seed=1)
    return bundle_dir, capture_dir


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--compare-src", type=Path, metavar="DIR", help="another depthfix checkout, run side by side")
    ap.add_argument("--keep", type=Path, metavar="DIR", help="build the bundle and capture here and keep them")
    ap.add_argument("--no-bytecode-cache", action="store_true",
                    help="compile every module in every run (as with PYTHONDONTWRITEBYTECODE), no cache")
    ap.add_argument("--paper-process", nargs=3, type=Path, metavar=("CAPTURE", "BUNDLE", "OUT"),
                    help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.paper_process:
        paper_process(*args.paper_process)
        return 0
    print(describe_machine())
    root = scratch("depthfix-startup-", args.keep)
    bundle_dir, capture_dir = _prepare(root)
    print(f"capture: {capture_dir} (vertical-cylinders, 1280x720, gaussian:0.5); runs: {args.runs}")
    py, exe = sys.executable, str(Path(sys.executable).with_name("depthfix"))
    out = root / "out"
    commands = {
        "depthfix --help": [py, exe, "--help"],
        "depthfix evaluate --help": [py, exe, "evaluate", "--help"],
        "import depthfix.evaluator.pipeline": [py, "-c", "import depthfix.evaluator.pipeline"],
        "depthfix evaluate (one frame, --out)": [py, exe, "evaluate", str(capture_dir), "--fixture",
                                                 str(bundle_dir), "--out", str(out), "--force"],
    }
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONDONTWRITEBYTECODE", "PYTHONPYCACHEPREFIX")}
    if args.no_bytecode_cache:
        env["PYTHONDONTWRITEBYTECODE"] = "1"
    else:
        env["PYTHONPYCACHEPREFIX"] = str(root / "bytecode")
    print("bytecode: " + ("compiled in every run" if args.no_bytecode_cache else f"cached in {root / 'bytecode'}"))
    trees = {"this tree": os.environ.get("DEPTHFIX_SRC")}  # None: the installed depthfix, as it is
    if args.compare_src:
        trees = {"compared": str(args.compare_src.resolve()), **trees}
    cases = {(name, label): (cmd, tree_env(src, env) if src else dict(env))
             for label, src in trees.items() for name, cmd in commands.items()}
    paper_cmd = [py, str(Path(__file__).resolve()), "--paper-process", str(capture_dir), str(bundle_dir),
                 str(root / "paper")]
    cases[("the paper's algorithm as a process", "")] = (paper_cmd, dict(env))
    results = measure(cases, args.runs)
    paper = results[("the paper's algorithm as a process", "")]
    rows = [(name, label, m) for (name, label), m in results.items()]
    print(f"\n{'command':<38} {'tree':<10} {'wall s':>7} {'CPU s':>7} {'import s':>9}  {'x paper (wall, CPU)':<20} "
          "heavy modules")
    for name, label, m in rows:
        ratio = f"{paper['wall'] / m['wall']:5.2f}x {paper['cpu'] / m['cpu']:5.2f}x" if "evaluate (" in name else ""
        print(f"{name:<38} {label:<10} {m['wall']:7.3f} {m['cpu']:7.3f} {m['import']:9.3f}  {ratio:<20} {m['heavy']}")
    print("\n(medians; wall by the clock, CPU from the rusage of each child, import from -X importtime, "
          "which adds its own overhead; the cases take turns in each round)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
