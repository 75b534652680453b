"""``depthfix live``: a thin layer over :func:`depthfix.live.loop.run_live`."""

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
                    "change. Ctrl-C stops it cleanly: what was asked for is written and it exits 0.")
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
    p.add_argument("--distance", choices=("analytic", "mesh"), default="analytic",
                   help="distances to the closed-form features (analytic, default) or to the reference mesh only")
    add_evaluation_options(p)
    p.add_argument("--force", action="store_true", help="replace existing --out, --record and --rerun-save outputs")
    p.set_defaults(func=_live)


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
    from depthfix.live.loop import LiveOptions, run_live
    from depthfix.live.opening import is_camera, open_source
    from depthfix.live.pool import choose_workers
    from depthfix.live.records import OutSink, RecordSink
    from depthfix.live.terminal import TerminalView

    choice = choose_workers(args.workers)
    options = LiveOptions(frames=args.frames, realtime=args.realtime, window=args.window, distance=args.distance,
                          workers=choice.workers, workers_reason=choice.reason, evaluation=evaluation_options(args))
    inputs = (args.fixture,) if is_camera(args.source) else (args.source, args.fixture)
    sinks: list[Any] = [TerminalView()]
    outputs = []
    if args.out:
        sinks.append(OutSink(args.out, force=args.force, inputs=inputs))
        outputs.append(f"{args.out}/live.jsonl and summary.json")
    if args.record:
        sinks.append(RecordSink(args.record, force=args.force, inputs=inputs))
        outputs.append(f"the frames to {args.record}")
    if args.rerun or args.rerun_save:
        from depthfix.live.rerunview import RerunSink

        sinks.append(RerunSink(args.rerun_save, force=args.force, spawn=args.rerun))
        if args.rerun_save:
            outputs.append(args.rerun_save)
    wrote = "; wrote " + ", ".join(outputs) if outputs else ""
    try:
        with open_source(args.source) as source:
            run = run_live(source, args.fixture, options, sinks)
            try:
                for _ in run:
                    pass
            except DepthfixError as exc:
                if not run.taken:
                    raise
                raise DepthfixError(f"{exc.message} (after {len(run.taken)} frames{wrote})", hint=exc.hint,
                                    problems=exc.problems) from None
    except KeyboardInterrupt:
        print(f"stopped by Ctrl-C{wrote}", file=sys.stderr)
        return 0
    if outputs:
        print(wrote.removeprefix("; "))
    return 0
