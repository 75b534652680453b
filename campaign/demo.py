"""``depthfix demo``: the whole method, end to end, on simulated cameras.

1. Generate the four built-in fixtures into ``OUT/fixtures/``.
2. Simulate every camera preset x fixture x sample at 610 mm with the
   ``window`` noise model (calibrated against the paper's tables) into ``OUT/captures/<camera>/<fixture>/<sample>/``
   (the default campaign layout). Capture ``k`` (counting over cameras,
   fixtures and samples) uses seed ``seed + k``.
3. Evaluate them all with :func:`~depthfix.campaign.batch.evaluate_batch` into
   ``OUT/results/``.
4. Optionally (``study_noise``, e.g. ``sgbm``) a Table II study of its own, one
   camera on both cylinder fixtures, in ``OUT/study/``; by default Table II
   comes from the main campaign (``window`` is weak on horizontal structure).
5. Print the Table I analogue (fixture x metric x camera, median of the
   samples, best in bold) and the Table II analogue (horizontal versus
   vertical cylinders), each followed by the same medians with the paper's
   figure beside each cell (:mod:`depthfix.campaign.paper_tables`), also
   written to ``OUT/table1.md`` and ``OUT/table2.md`` (with CSV beside them),
   and write the campaign report ``OUT/report.html``.

Re-running reuses every bundle, capture and result that is up to date (a
bundle whose files verify, a capture whose ``truth.json`` records the same
camera, noise, distance, seed and bundle, a result whose input hashes match),
so a second run takes seconds; ``force`` rebuilds them all. ``OUT/demo.json``
marks the folder as the demo's; any other existing, non-empty folder (or a
file) is refused, with or without ``force``.

The captures and their seeds are :func:`demo_plan`'s:

>>> plan = demo_plan("out/demo", DemoOptions(cameras=("D415",), fixtures=("spheres",), samples=2))
>>> for c in plan.captures:
...     print(c.camera, c.fixture, c.noise, c.seed, c.folder.as_posix(), c.study)
D415 spheres window 0 out/demo/captures/D415/spheres/000 False
D415 spheres window 1 out/demo/captures/D415/spheres/001 False
"""

from __future__ import annotations

import html
import json
import multiprocessing
import os
import time
from collections.abc import Callable
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from depthfix.atomic import atomic_write_bytes, atomic_write_json
from depthfix.bounds import check_int, check_number
from depthfix.campaign.uptodate import bundle_fresh, capture_fresh, remember_report, report_fresh, report_key
from depthfix.errors import DepthfixError
from depthfix.simulator.cameras import paper_presets

__all__ = ["BUILTIN_FIXTURES", "DEMO_CAMERAS", "STUDY_FIXTURES", "DemoOptions", "DemoPlan", "DemoResult",
           "PlannedCapture", "demo_plan", "run_demo"]

BUILTIN_FIXTURES = ("vertical-cylinders", "horizontal-cylinders", "angled-plates", "spheres")
DEMO_CAMERAS = paper_presets()
"""The paper's cameras, from the simulator's camera registry."""
MARKER_FILE = "demo.json"
MAX_DISTANCE_MM = 10_000.0
"""The farthest camera distance the demo accepts, mm (its cameras see depth to about 10 m)."""


@dataclass(frozen=True)
class DemoOptions:
    """What the demo simulates.

    Attributes
    ----------
    cameras : tuple of str
        Camera presets.
    fixtures : tuple of str
        Built-in fixture names.
    samples : int
        Captures per camera and fixture (the paper: 3).
    distance_mm : float, mm
        Camera to the fixture's front face (the paper: 24 in = 610 mm).
    noise : str
        Simulator noise model (``window``: calibrated against the paper's tables).
    study_camera : str
        Camera of the horizontal-versus-vertical study (the paper: D415).
    study_noise : str
        Noise model of a Table II study of its own (e.g. ``sgbm``); empty (the
        default): Table II from the main campaign.
    seed : int
        Seed of the first capture.
    workers : int
        Worker processes; 0 means one per core.
    progress : bool
        Progress bars on standard error.
    """

    cameras: tuple[str, ...] = DEMO_CAMERAS
    fixtures: tuple[str, ...] = BUILTIN_FIXTURES
    samples: int = 3
    distance_mm: float = 610.0
    noise: str = "window"
    study_camera: str = "D415"
    study_noise: str = ""
    seed: int = 0
    workers: int = 0
    progress: bool = True

    def __post_init__(self) -> None:
        if not self.cameras:
            raise DepthfixError("--cameras is empty", hint="e.g. --cameras D415,D435,ZEDM")
        if not self.fixtures:
            raise DepthfixError("--fixtures is empty", hint="e.g. --fixtures " + ",".join(BUILTIN_FIXTURES))
        check_int("samples", self.samples, low=1, high=100)
        check_int("seed", self.seed, low=0)
        check_int("workers", self.workers, low=0, high=1024)
        check_number("distance_mm", self.distance_mm, low=0.0, low_open=True, high=MAX_DISTANCE_MM,
                     hint="the distance from the camera to the fixture's front face, e.g. 610")


@dataclass(frozen=True)
class DemoResult:
    """What the demo wrote.

    Attributes
    ----------
    out : Path
    table1 : str
        The Table I analogue, Markdown.
    table2 : str
        The Table II analogue, Markdown (empty without both cylinder fixtures).
    report : Path
    seconds : dict
        Wall time per stage, s.
    built : tuple of str
        The bundles built (not reused).
    simulated : int
        Captures rendered (not reused).
    batch : BatchSummary
        The evaluation's summary.
    report_drawn : bool
        The report was drawn now (False: it was up to date, its inputs unchanged).
    """

    out: Path
    table1: str
    table2: str
    report: Path
    seconds: dict[str, float]
    built: tuple[str, ...]
    simulated: int
    batch: Any
    report_drawn: bool = True


def _build(name: str, root: str) -> str:
    """Build one bundle; its name. Runs in a worker."""
    from depthfix.generator import build_bundle

    build_bundle(name, root, force=True)
    return name


STUDY_FIXTURES = ("horizontal-cylinders", "vertical-cylinders")


@dataclass(frozen=True)
class PlannedCapture:
    """One capture the demo simulates.

    Attributes
    ----------
    camera : str
        The preset's name.
    fixture : str
    sample : int
    folder : Path
        ``<root>/<camera>/<fixture>/<sample:03d>``.
    noise : str
        The noise model's command-line form.
    noise_json : str
        Its recorded form (canonical JSON), compared with ``truth.json``.
    seed : int
        ``seed + k`` for the k-th capture of the plan.
    study : bool
        Part of the horizontal-versus-vertical study.
    """

    camera: str
    fixture: str
    sample: int
    folder: Path
    noise: str
    noise_json: str
    seed: int
    study: bool = False


@dataclass(frozen=True)
class DemoPlan:
    """Where the demo writes and what it simulates.

    Attributes
    ----------
    out : Path
    cameras : tuple of str
        Preset names as the simulator spells them.
    study_camera : str
    study : bool
        The Table II study runs (a study noise model and both cylinder fixtures).
    captures : tuple of PlannedCapture
        Table I's captures, then the study's.
    """

    out: Path
    cameras: tuple[str, ...]
    study_camera: str
    study: bool
    captures: tuple[PlannedCapture, ...]

    @property
    def fixtures_root(self) -> Path:
        """``OUT/fixtures``."""
        return self.out / "fixtures"

    @property
    def captures_root(self) -> Path:
        """``OUT/captures``: Table I's campaign."""
        return self.out / "captures"

    @property
    def results_root(self) -> Path:
        """``OUT/results``."""
        return self.out / "results"

    @property
    def study_captures(self) -> Path:
        """``OUT/study/captures``."""
        return self.out / "study" / "captures"

    @property
    def study_results(self) -> Path:
        """``OUT/study/results``."""
        return self.out / "study" / "results"


def demo_plan(out: str | Path, options: DemoOptions | None = None) -> DemoPlan:
    """The demo's captures and seeds (nothing is written).

    Raises
    ------
    DepthfixError
        For an unknown camera, noise model or built-in fixture.
    """
    from depthfix.generator import builtin_names
    from depthfix.simulator import load_camera, parse_noise

    opt = options or DemoOptions()
    out = Path(out)
    unknown = [f for f in opt.fixtures if f not in builtin_names()]
    if unknown:
        raise DepthfixError(f"unknown built-in fixture {', '.join(map(repr, unknown))}",
                            hint="built-ins: " + ", ".join(builtin_names()))
    cameras = tuple(load_camera(c).name for c in opt.cameras)
    study = bool(opt.study_noise) and all(f in opt.fixtures for f in STUDY_FIXTURES)
    study_camera = load_camera(opt.study_camera).name

    def recorded(noise: str) -> str:
        return json.dumps(parse_noise(noise).to_json(), sort_keys=True)

    rows = [(camera, name, i, out / "captures", opt.noise, recorded(opt.noise), False)
            for camera in cameras for name in opt.fixtures for i in range(opt.samples)]
    if study:
        rows += [(study_camera, name, i, out / "study" / "captures", opt.study_noise, recorded(opt.study_noise), True)
                 for name in STUDY_FIXTURES for i in range(opt.samples)]
    captures = tuple(PlannedCapture(camera=camera, fixture=name, sample=i, folder=root / camera / name / f"{i:03d}",
                                    noise=noise, noise_json=njson, seed=opt.seed + k, study=is_study)
                     for k, (camera, name, i, root, noise, njson, is_study) in enumerate(rows))
    return DemoPlan(out=out, cameras=cameras, study_camera=study_camera, study=study, captures=captures)


_SIM_BUNDLES: dict[str, Any] = {}


def _simulate(bundle: str, out: str, camera: str, noise: str, distance_mm: float, seed: int) -> str:
    """Render one capture (bundles cached per worker, so the scene is built once). Runs in a worker."""
    from depthfix.bundle import load_bundle
    from depthfix.simulator import simulate

    b = _SIM_BUNDLES.get(bundle)
    if b is None:
        b = _SIM_BUNDLES[bundle] = load_bundle(bundle)
    simulate(b, out, camera=camera, noise=noise, distance_mm=distance_mm, n=1, seed=seed, force=True)
    return out


def _run(pool: Executor, jobs: list[tuple[Callable[..., Any], tuple[Any, ...]]], desc: str,
         enabled: bool) -> list[Any]:
    from depthfix.progress import progress_bar

    results = []
    with progress_bar(enabled and bool(jobs), len(jobs), desc, "bundle" if desc == "generate" else "capture") as bar:
        futures = [pool.submit(fn, *args) for fn, args in jobs]
        for fut in as_completed(futures):
            results.append(fut.result())
            bar.update(1)
    return results


def _claim(plan: DemoPlan, opt: DemoOptions) -> None:
    """Make ``plan.out`` the demo's folder; refuse a file or someone else's folder there (even with ``force``).

    Every bundle and capture folder the demo would write is checked first: one
    that exists and was not written by depthfix is never replaced.
    """
    from depthfix.atomic import is_depthfix_output

    out = plan.out
    if out.exists() and not out.is_dir():
        raise DepthfixError(f"--out {out} is a file, not a folder", hint="name a folder for the demo, e.g. out/demo")
    if out.is_dir() and any(out.iterdir()) and not (out / MARKER_FILE).is_file():
        raise DepthfixError(f"{out} exists and was not made by depthfix demo; it is never written into",
                            hint="choose a new or empty --out")
    targets = [plan.fixtures_root / name for name in opt.fixtures] + [c.folder for c in plan.captures]
    foreign = [str(t) for t in targets if (t.exists() or t.is_symlink())
               and (not t.is_dir() or t.is_symlink() or not is_depthfix_output(t))]
    if foreign:
        raise DepthfixError(f"{len(foreign)} of the folders the demo writes hold{'s' if len(foreign) == 1 else ''} "
                            "files depthfix did not write", problems=foreign,
                            hint="move them away, or choose another --out; the demo never replaces them")
    from depthfix.campaign.batch import make_folder

    make_folder(out, "the demo's folder")
    atomic_write_json(out / MARKER_FILE, {"schema": "depthfix.demo/1", "options": asdict(opt)})


def _prepare(plan: DemoPlan, opt: DemoOptions, force: bool, workers: int,
             seconds: dict[str, float]) -> tuple[tuple[str, ...], int]:
    """Build the bundles and simulate the captures that are not up to date; ``(bundles built, captures made)``.

    Freshness is checked here, before any worker starts: a re-run with nothing to do starts none (a worker
    that imports the generator costs seconds of CPU).
    """
    t0 = time.perf_counter()
    order = sorted(opt.fixtures, key=lambda n: n != "spheres")  # the slowest first
    stale = [n for n in order if force or not bundle_fresh(plan.fixtures_root / n)]
    pool: ProcessPoolExecutor | None = None
    try:
        if stale:
            pool = _pool(workers)
            built = tuple(sorted(_run(pool, [(_build, (n, str(plan.fixtures_root))) for n in stale], "generate",
                                      opt.progress)))
        else:
            built = ()
        seconds["generate"] = time.perf_counter() - t0
        t1 = time.perf_counter()
        jobs = [(_simulate, (str(plan.fixtures_root / c.fixture), str(c.folder), c.camera, c.noise, opt.distance_mm,
                             c.seed))
                for c in plan.captures if force or not capture_fresh(c, plan.fixtures_root, opt.distance_mm)]
        if jobs:
            pool = pool or _pool(workers)
            _run(pool, jobs, "simulate", opt.progress)
        seconds["simulate"] = time.perf_counter() - t1
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    return built, len(jobs)


def _pool(workers: int) -> ProcessPoolExecutor:
    from depthfix.workerprocess import die_with_parent

    return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=die_with_parent, initargs=(os.getpid(),))


def _intro(plan: DemoPlan, opt: DemoOptions) -> str:
    e = html.escape
    return (f"<p>The depthfix demo: {len(plan.cameras)} simulated cameras ({e(', '.join(plan.cameras))}) x "
            f"{len(opt.fixtures)} fixtures x {opt.samples} samples at {opt.distance_mm:g} mm with the "
            f"<code>{e(opt.noise)}</code> noise model, evaluated against the generated bundles. The paper's "
            "Table I is the first comparison table; its Table II is the horizontal-versus-vertical section"
            + (f", from a study of its own: {e(plan.study_camera)} with the <code>{e(opt.study_noise)}"
               "</code> model, whose real stereo matching shows the weakness on horizontal structure"
               if plan.study else "") + ".</p>")


def _tables(plan: DemoPlan, opt: DemoOptions) -> tuple[str, str, list[Any], list[Any]]:
    """Write table1/table2 (Markdown and CSV); ``(table 1, table 2, Table I records, study records)``."""
    from depthfix.campaign.comparison import CompareOptions, compare
    from depthfix.campaign.orientation import orientation_records
    from depthfix.campaign.results import load_records, printable
    from depthfix.campaign.tables import to_csv, to_markdown

    records = [r for r in load_records(plan.results_root)
               if r.groups.get("camera") in plan.cameras and r.fixture in opt.fixtures]
    table1 = compare(records, CompareOptions(by="camera"))
    md1 = printable(to_markdown(table1))
    study_records = load_records(plan.study_results) if plan.study else records
    orient = orientation_records(study_records)
    md2 = ""
    if orient:
        table2 = compare(orient, CompareOptions(by="camera"))
        md2 = printable(to_markdown(table2))
        atomic_write_bytes(plan.out / "table2.csv", printable(to_csv(table2)).encode())
    from depthfix.campaign.paper_tables import with_paper

    md1, md2 = with_paper(md1, md2, records, study_records, plan.cameras)
    if md2:
        atomic_write_bytes(plan.out / "table2.md", md2.encode())
    atomic_write_bytes(plan.out / "table1.md", md1.encode())
    atomic_write_bytes(plan.out / "table1.csv", printable(to_csv(table1)).encode())
    return md1, md2, records, study_records


def _closing(plan: DemoPlan, opt: DemoOptions, result: DemoResult, study_summary: Any) -> list[str]:
    """The lines the demo prints."""
    s = result.seconds
    lines = [f"\nTable I analogue: camera selection ({opt.samples} samples at {opt.distance_mm:g} mm, {opt.noise})\n",
             result.table1]
    if result.table2:
        how = f"{plan.study_camera}, {opt.study_noise}, {opt.samples} samples" if plan.study else opt.noise
        lines += [f"Table II analogue: horizontal versus vertical cylinders ({how})\n", result.table2]
    lines.append(result.batch.text())
    if study_summary is not None:
        lines.append(study_summary.text())
    fresh = "" if result.report_drawn else " (up to date)"
    tables = f"{plan.out}/table1.md" + (f", {plan.out}/table2.md" if result.table2 else "")
    lines.append(f"wrote {result.report}{fresh} and {tables} in {s['total']:.0f} s (generate {s['generate']:.0f} s, "
                 f"simulate {s['simulate']:.0f} s, evaluate {s['evaluate']:.0f} s, report {s['report']:.0f} s)")
    return lines


def run_demo(out: str | Path = "out/demo", options: DemoOptions | None = None, *, force: bool = False,
             echo: Callable[[str], None] = print) -> DemoResult:
    """Run the demo (see the module docstring).

    Parameters
    ----------
    out : path
        The demo's folder: new, empty, or one the demo made.
    options : DemoOptions, optional
    force : bool
        Rebuild every bundle, capture and result.
    echo : callable
        Receives the tables and the closing lines.

    Returns
    -------
    DemoResult

    Raises
    ------
    DepthfixError
        For an ``out`` that is a file or a folder the demo did not make,
        an unknown camera or noise model, or a fixture name that is not a built-in.
    BatchInterrupted
        On Ctrl-C during the evaluation (its summary says what was kept).
    """
    from depthfix.campaign.batch import BatchOptions, evaluate_batch
    from depthfix.campaign.report import REPORT_FILE, ReportOptions, campaign_report_html

    opt = options or DemoOptions()
    plan = demo_plan(out, opt)
    _claim(plan, opt)
    workers = opt.workers or os.cpu_count() or 1
    seconds: dict[str, float] = {}
    t0 = time.perf_counter()
    built, simulated = _prepare(plan, opt, force, workers, seconds)
    t2 = time.perf_counter()
    batch_options = BatchOptions(workers=workers, progress=opt.progress, force=force)
    summary = evaluate_batch(plan.captures_root, plan.fixtures_root, plan.results_root, batch_options)
    study_summary = (evaluate_batch(plan.study_captures, plan.fixtures_root, plan.study_results, batch_options)
                     if plan.study else None)
    seconds["evaluate"] = time.perf_counter() - t2
    t3 = time.perf_counter()
    md1, md2, records, study_records = _tables(plan, opt)
    report = plan.out / REPORT_FILE
    key = report_key((plan.results_root, plan.study_results), _intro(plan, opt))
    drawn = force or not report_fresh(report, key)
    if drawn:
        html_text = campaign_report_html(plan.results_root, ReportOptions(), records=records, intro=_intro(plan, opt),
                                         orientation_from=study_records)
        atomic_write_bytes(report, html_text.encode("utf-8", "backslashreplace"))
        remember_report(report, key)
    seconds["report"] = time.perf_counter() - t3
    seconds["total"] = time.perf_counter() - t0
    result = DemoResult(out=plan.out, table1=md1, table2=md2, report=report, seconds=seconds, built=built,
                        simulated=simulated, batch=summary, report_drawn=drawn)
    for line in _closing(plan, opt, result, study_summary):
        echo(line)
    return result
