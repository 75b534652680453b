"""``depthfix live`` and ``depthfix view``: thin layers over :func:`depthfix.live.loop.run_live`."""

from __future__ import annotations

import argparse
import sys
from typing import Any

__all__ = ["register"]


def register(subparsers: Any) -> None:
    """Add ``depthfix live`` to the ``depthfix`` parser."""
    from depthfix.evaluator.commands import add_evaluation_options

    p = subparsers.add_parser(
        "live", help="evaluate a camera or a recording frame by frame, at the camera's rate",
        description="Evaluate every frame of a RealSense camera or of any recording depthfix import reads against "
                    "a fixture, showing per-feature RMSE, bias, density, fill rate and temporal noise as they "
                    "change. Ctrl-C stops it cleanly: what was asked for is written and it exits 0 (while it is still "
                    "starting: exit 130 and nothing is written).")
    p.add_argument("source", metavar="SOURCE",
                   help="realsense or realsense:SERIAL for a camera; or a recording (RealSense .bag/.db3, ROS 1/2 "
                        "bag, Azure Kinect .mkv) or a depthfix sequence folder")
    p.add_argument("--fixture", required=True, metavar="BUNDLE", help="the bundle folder written by depthfix generate")
    p.add_argument("--frames", type=int, metavar="N", help="stop after N frames (default: until the source ends)")
    p.add_argument("--out", metavar="DIR",
                   help="write live.jsonl (a line a frame) and summary.json into this new folder")
    p.add_argument("--record", metavar="DIR", help="also save the frames as a sequence capture, for depthfix evaluate")
    p.add_argument("--realtime", action="store_true",
                   help="play a recording at its recorded timestamps, as the camera would, dropping the frames that "
                        "arrive during an evaluation (default: as fast as they can be evaluated)")
    p.add_argument("--window", type=int, default=30, metavar="N",
                   help="frames of the sliding window of the temporal noise (default 30)")
    view = p.add_mutually_exclusive_group()
    view.add_argument("--rerun", action="store_true", help="stream to a Rerun viewer (needs depthfix[live])")
    view.add_argument("--rerun-save", metavar="FILE.rrd", help="write a Rerun .rrd file instead of streaming")
    p.add_argument("--workers", type=_workers, default="auto", metavar="N",
                   help="evaluate in N processes at once, one a core; auto (default): two when two cores are free "
                        "by the load average, else one, in this process (the choice is recorded in summary.json)")
    p.add_argument("--metrology", action="store_true",
                   help="also run depthfix evaluate's metrology stage on every frame (the colour-only pose's absolute "
                        "accuracy, the DQT plane metrics, the feature fits) into live.jsonl and summary.json's "
                        "medians; slower (default: off, the shape metrics alone)")
    p.add_argument("--distance", choices=("analytic", "mesh"), default="analytic",
                   help="distances to the closed-form features (analytic, default) or to the reference mesh only")
    add_evaluation_options(p)
    p.add_argument("--force", action="store_true", help="replace existing --out, --record and --rerun-save outputs")
    p.set_defaults(func=_live)
    _register_view(subparsers)


def _register_view(subparsers: Any) -> None:
    v = subparsers.add_parser(
        "view", help="show an evaluation (a capture or a sequence) in the live run's Rerun layout",
        description="Open a result folder of depthfix evaluate in the Rerun viewer, in the layout of depthfix live "
                    "--rerun (needs depthfix[live]): colour with markers and features, depth, signed error, "
                    "temporal sigma, every feature's RMSE, the totals and the 3D view. The capture and bundle "
                    "must be unchanged since the evaluation.")
    v.add_argument("result", metavar="RESULT_DIR", help="a folder written by depthfix evaluate --out")
    v.add_argument("--save", metavar="FILE.rrd", help="write a Rerun .rrd file instead of opening the viewer")
    v.add_argument("--force", action="store_true", help="replace an existing --save file")
    v.set_defaults(func=_view)


def _view(args: argparse.Namespace) -> int:
    from depthfix.live.view import view_result

    saved = view_result(args.result, args.save, force=args.force)
    if saved is not None:
        print(f"wrote {saved}")
    return 0


def _workers(text: str) -> int | str:
    """``--workers``: ``auto`` or a whole number from 1 (checked by :func:`~depthfix.live.pool.choose_workers`)."""
    if text == "auto":
        return text
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not auto or a whole number") from None
    if not 1 <= n <= 64:
        raise argparse.ArgumentTypeError(f"{n} is not from 1 to 64")
    return n


def _live(args: argparse.Namespace) -> int:
    from depthfix.errors import DepthfixError
    from depthfix.evaluator.commands import evaluation_options
    from depthfix.interrupts import describe
    from depthfix.live.loop import LiveOptions, run_live
    from depthfix.live.opening import is_camera, open_source
    from depthfix.live.pool import choose_workers
    from depthfix.live.records import OutSink, RecordSink
    from depthfix.live.terminal import TerminalView

    choice = choose_workers(args.workers)
    options = LiveOptions(frames=args.frames, realtime=args.realtime, window=args.window, distance=args.distance,
                          workers=choice.workers, workers_reason=choice.reason, evaluation=evaluation_options(args),
                          metrology=args.metrology)
    inputs = (args.fixture,) if is_camera(args.source) else (args.source, args.fixture)
    sinks: list[Any] = [TerminalView()]
    if args.out:
        sinks.append(OutSink(args.out, force=args.force, inputs=inputs))
    if args.record:
        sinks.append(RecordSink(args.record, force=args.force, inputs=inputs))
    if args.rerun or args.rerun_save:
        from depthfix.live.rerunview import RerunSink

        sinks.append(RerunSink(args.rerun_save, force=args.force, inputs=inputs, spawn=args.rerun))
    run = None
    try:
        with open_source(args.source) as source:
            run = run_live(source, args.fixture, options, sinks)
            try:
                for _ in run:
                    pass
            except DepthfixError as exc:
                if not run.taken:
                    raise
                raise DepthfixError(f"{exc.message} (after {len(run.taken)} frames{_wrote(args, sinks, '; ')})",
                                    hint=exc.hint, problems=exc.problems) from None
    except KeyboardInterrupt as exc:
        if run is None or not run.started:  # before the loop began: nothing was written, exit 130 (143, 129)
            raise
        stop = describe(exc)
        print(f"stopped by {stop.cause}{_wrote(args, sinks, '; ')}", file=sys.stderr)
        return 0 if stop.cause == "Ctrl-C" else stop.exit_code
    if wrote := _wrote(args, sinks, ""):
        print(wrote)
    return 0


def _wrote(args: argparse.Namespace, sinks: list[Any], sep: str) -> str:
    """``wrote ...`` naming only the files that exist, and the outputs asked for that were not written."""
    from pathlib import Path

    written = [Path(p) for s in sinks for p in getattr(s, "written", ())]
    asked = [a for a in (args.out, args.record, args.rerun_save) if a]
    missing = [a for a in asked if not any(w == Path(a) or Path(a) in w.parents for w in written)]
    parts = ([f"wrote {', '.join(map(str, written))}"] if written else []) + \
        ([f"no frame was taken: {', '.join(missing)} not written"] if missing else [])
    return sep + "; ".join(parts) if parts else ""
