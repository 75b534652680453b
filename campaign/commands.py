"""``depthfix evaluate-batch``, ``compare``, ``report`` and ``demo``: thin layers over the library."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from depthfix.evaluator.commands import add_evaluation_options

__all__ = ["register"]

DEFAULT_METRICS_TEXT = "rmse_mm,density_px_per_mm2"


def _add_run_options(p: argparse.ArgumentParser) -> None:
    """``--workers`` and ``--quiet`` / ``--no-progress`` (evaluate-batch and demo)."""
    p.add_argument("--workers", type=int, default=0, metavar="N",
                   help="worker processes (default: one per core); each evaluates one capture at a time")
    p.add_argument("-q", "--quiet", "--no-progress", dest="quiet", action="store_true",
                   help="no progress on standard error (errors only); --no-progress is the older name")


def _add_table_options(p: argparse.ArgumentParser, prefix: str = "") -> None:
    """``--by`` and ``--metrics`` (compare and report)."""
    p.add_argument("--by", metavar="FIELD",
                   help=f"{prefix}group field for the columns (default: camera); device or preset: the camera or "
                        "depth preset each result.json names")
    p.add_argument("--metrics", metavar="LIST", default=DEFAULT_METRICS_TEXT,
                   help=f"{prefix}comma-separated metrics (default: {DEFAULT_METRICS_TEXT}); e.g. bias_mm, std_mm, "
                        "p95_abs_mm, completeness, inlier_fraction, pose_error_mm")


def _register_batch(subparsers: Any) -> None:
    b = subparsers.add_parser(
        "evaluate-batch", help="evaluate every capture of a campaign, in parallel and resumably",
        description="Find every capture under ROOT (layout <camera>/<fixture>/<sample>/, or as ROOT/campaign.toml "
                    "says; symbolic links are followed), evaluate each against its bundle in worker processes and "
                    "write OUT/<same path>/result.json (or error.json). Captures whose result is up to date (same "
                    "input hashes and parameters) are skipped; a failing or crashing capture is recorded alone and "
                    "does not stop the rest; folders passed over are listed with the reason. Ctrl-C stops at once "
                    "and says what was kept. Exit code 1 when any capture failed.")
    b.add_argument("root", metavar="ROOT", help="the campaign folder")
    b.add_argument("--fixtures", required=True, metavar="DIR",
                   help="folder of bundles, one per fixture name (the --out of depthfix generate)")
    b.add_argument("--out", required=True, metavar="DIR",
                   help="results folder: new, empty, or the --out of an earlier evaluate-batch (reused to resume)")
    _add_run_options(b)
    b.add_argument("--executor", choices=("local", "dask"), default="local",
                   help="local worker processes (default) or a Dask distributed cluster")
    b.add_argument("--scheduler", metavar="ADDRESS",
                   help="with --executor dask: a running scheduler, e.g. tcp://10.0.0.5:8786 (captures, bundles "
                        "and --out must be at the same paths on every worker); default: start a LocalCluster")
    b.add_argument("--retry-failed", action="store_true", help="re-run captures whose recorded failure is up to date")
    b.add_argument("--force", action="store_true", help="re-evaluate every capture, even those up to date")
    add_evaluation_options(b)
    b.set_defaults(func=_evaluate_batch)


def _register_compare(subparsers: Any) -> None:
    c = subparsers.add_parser(
        "compare", help="compare a campaign's results: fixtures x metrics x groups (the paper's Table I)",
        description="Median over samples of each metric for each fixture and group, the best per row in bold. "
                    "Markdown goes to standard output; --out also writes compare.md, compare.csv and compare.html (and "
                    "depth_scale.png when captures at three or more distances give a depth-scale fit).")
    c.add_argument("results", metavar="RESULTS", help="the --out folder of depthfix evaluate-batch")
    _add_table_options(c)
    c.add_argument("--features", action="store_true",
                   help="add per-feature rows (against cylinder radius, sphere diameter, plate angle)")
    c.add_argument("--digits", type=int, default=4, help="significant digits shown (and at which ties are judged)")
    c.add_argument("--out", metavar="DIR",
                   help="also write compare.md, compare.csv and compare.html into this new folder")
    c.add_argument("--force", action="store_true", help="replace an --out folder that compare wrote")
    c.set_defaults(func=_compare)


def _register_report(subparsers: Any) -> None:
    r = subparsers.add_parser(
        "report", help="write a self-contained HTML report of one result or of a whole campaign",
        description="For one result folder: the colour image with the detected markers and the reprojected fixture "
                    "outline, the signed-error map over the image, the error histogram, per-feature bars and the "
                    "metrics (with pass/fail when --max-rmse or --min-density is given). For a results folder: the "
                    "comparison tables and plots of each metric against the group and against feature size or "
                    "angle. Images are embedded; the file opens offline. The report is never written over a file it "
                    "reads, even with --force.")
    r.add_argument("path", metavar="RESULT_DIR|RESULTS", help="a result folder (result.json) or a results folder")
    r.add_argument("--out", metavar="FILE", help="the HTML file (default: report.html inside PATH)")
    r.add_argument("--max-rmse", type=float, metavar="MM", help="pass only with rmse_mm at most this, mm")
    r.add_argument("--min-density", type=float, metavar="D",
                   help="pass only with density_px_per_mm2 at least this, 1/mm²")
    _add_table_options(r, prefix="campaign: ")
    r.add_argument("--capture", metavar="DIR", help="one result: the capture folder, if it moved since evaluation")
    r.add_argument("--fixture", metavar="BUNDLE", help="one result: the bundle folder, if it moved since evaluation")
    r.add_argument("--force", action="store_true", help="replace an existing report file")
    r.set_defaults(func=_report)


def _register_demo(subparsers: Any) -> None:
    d = subparsers.add_parser(
        "demo", help="the whole method end to end: generate, simulate, evaluate, compare, report",
        description="Generate the four built-in fixtures, simulate 3 camera presets x 4 fixtures x 3 samples at "
                    "610 mm, evaluate them all, print the Table I analogue (camera selection) and the Table II "
                    "analogue (horizontal versus vertical cylinders, from the same campaign, or from a study of "
                    "its own with --study-noise), each beside the paper's figures, and write OUT/report.html. "
                    "Re-running reuses what is up to date.")
    d.add_argument("--out", default="out/demo", metavar="DIR",
                   help="output folder: new, empty or made by demo (default: out/demo)")
    d.add_argument("--cameras", metavar="LIST",
                   help="camera presets, comma-separated (default: the paper's cameras in the simulator's registry)")
    d.add_argument("--fixtures", default="vertical-cylinders,horizontal-cylinders,angled-plates,spheres",
                   metavar="LIST", help="built-in fixtures (default: all four)")
    d.add_argument("--samples", type=int, default=3, metavar="N", help="samples per camera and fixture (default 3)")
    d.add_argument("--distance", type=float, default=610.0, metavar="MM", help="camera distance, mm (default 610)")
    d.add_argument("--noise", default="window",
                   help="noise model (default: window, calibrated against the paper's Tables I and II)")
    d.add_argument("--study-camera", default="D415", metavar="CAMERA",
                   help="camera of the horizontal-versus-vertical study (default: D415, as in the paper)")
    d.add_argument("--study-noise", default="off", metavar="MODEL",
                   help="noise model of a study of its own on --study-camera (e.g. sgbm); 'off' (the default) "
                        "takes Table II from the main campaign")
    d.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    _add_run_options(d)
    d.add_argument("--force", action="store_true", help="rebuild every bundle, capture and result")
    d.set_defaults(func=_demo)


def register(subparsers: Any) -> None:
    """Add the campaign subcommands to the ``depthfix`` parser."""
    _register_batch(subparsers)
    _register_compare(subparsers)
    _register_report(subparsers)
    _register_demo(subparsers)


def _interrupted(exc: Any) -> None:
    """Say what an interrupted batch kept (the CLI then names the signal: exit code 130, 143 or 129)."""
    from depthfix.campaign.batch import BatchInterrupted

    if isinstance(exc, BatchInterrupted):
        print(exc.summary.text(), file=sys.stderr)


def _evaluate_batch(args: argparse.Namespace) -> int:
    from depthfix.campaign.batch import BatchOptions, evaluate_batch
    from depthfix.evaluator.commands import evaluation_options

    ev = evaluation_options(args)
    opts = BatchOptions(workers=args.workers, executor=args.executor, scheduler=args.scheduler,
                        retry_failed=args.retry_failed, force=args.force, progress=not args.quiet, evaluate=ev)
    try:
        summary = evaluate_batch(args.root, args.fixtures, args.out, opts)
    except KeyboardInterrupt as exc:
        _interrupted(exc)
        raise
    print(summary.text())
    return 1 if summary.failed else 0


def _compare(args: argparse.Namespace) -> int:
    from depthfix.campaign.comparison import CompareOptions, compare, parse_metrics
    from depthfix.campaign.results import load_records, printable
    from depthfix.campaign.tables import to_csv, to_html, to_markdown

    opts = CompareOptions(by=args.by, metrics=parse_metrics(args.metrics), features=args.features, digits=args.digits)
    records = load_records(args.results, progress=not args.quiet)
    comparison = compare(records, opts)
    text = printable(to_markdown(comparison))
    if args.out:
        from pathlib import Path

        from depthfix.atomic import atomic_directory
        from depthfix.campaign.results import result_files

        inputs = result_files(Path(args.results), records)
        with atomic_directory(args.out, force=args.force, inputs=inputs, kind="comparison") as tmp:
            (tmp / "compare.md").write_text(text, encoding="utf-8")
            (tmp / "compare.csv").write_text(printable(to_csv(comparison)), encoding="utf-8")
            (tmp / "compare.html").write_text(printable(to_html(comparison)), encoding="utf-8")
            plotted = any(f.scale_error_se_pct is not None for f in comparison.depth_scale)
            if plotted:
                from depthfix.campaign.figures import depth_scale_png

                (tmp / "depth_scale.png").write_bytes(depth_scale_png(comparison.depth_scale, comparison.by))
    sys.stdout.write(text)
    if args.out:
        files = "compare.csv, compare.html and depth_scale.png" if plotted else "compare.csv and compare.html"
        print(printable(f"\nwrote {args.out}/compare.md, {files}"))
    return 0


def _report(args: argparse.Namespace) -> int:
    from depthfix.campaign.comparison import parse_metrics
    from depthfix.campaign.report import ReportOptions, write_report
    from depthfix.campaign.results import printable

    opts = ReportOptions(max_rmse_mm=args.max_rmse, min_density_px_per_mm2=args.min_density, by=args.by,
                         metrics=parse_metrics(args.metrics))
    path = write_report(args.path, args.out, opts, capture=args.capture, fixture=args.fixture, force=args.force,
                        progress=not args.quiet)
    print(printable(f"wrote {path}"))
    return 0


def _demo(args: argparse.Namespace) -> int:
    from depthfix.campaign.demo import DEMO_CAMERAS, DemoOptions, run_demo

    cameras = DEMO_CAMERAS if args.cameras is None else tuple(s.strip() for s in args.cameras.split(",") if s.strip())
    opts = DemoOptions(cameras=cameras,
                       fixtures=tuple(s.strip() for s in args.fixtures.split(",") if s.strip()),
                       samples=args.samples, distance_mm=args.distance, noise=args.noise,
                       study_camera=args.study_camera,
                       study_noise="" if args.study_noise.lower() in ("", "off") else args.study_noise, seed=args.seed,
                       workers=args.workers, progress=not args.quiet)
    try:
        run_demo(args.out, opts, force=args.force, echo=print)
    except KeyboardInterrupt as exc:
        _interrupted(exc)
        raise
    return 0
