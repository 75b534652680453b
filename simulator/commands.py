"""``depthfix simulate`` and ``depthfix plan``: synthetic captures of a bundle, and what a camera will see."""

from __future__ import annotations

import argparse
from typing import Any

__all__ = ["register"]


def _shift(text: str) -> tuple[float, float]:
    parts = text.replace(" ", "").split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not X,Y in mm (e.g. 10,-5)") from None
    if len(values) == 1:
        return values[0], 0.0
    if len(values) != 2:
        raise argparse.ArgumentTypeError(f"{text!r} must be X,Y in mm (e.g. 10,-5)")
    return values[0], values[1]


def _camera_help() -> str:
    from depthfix.simulator.cameras import PRESETS

    return f"preset {', '.join(PRESETS)}, or a camera .json file (default: D415)"


def _noise_help() -> str:
    from depthfix.simulator.noise import noise_help

    return f"NAME, NAME:VALUE or NAME:FIELD=VALUE,... (default: none). {noise_help()}"


def register(sub: Any) -> None:
    """Add ``depthfix simulate`` and ``depthfix plan`` to the ``depthfix`` parser."""
    from depthfix.lazyhelp import LazyText

    p = sub.add_parser(
        "simulate", help="render synthetic captures of a bundle with a known pose and noise",
        description="Ray-cast the bundle's reference mesh (with a wall and a table) from a simulated "
                    "RGBD camera and write capture folders (color.png, depth.png, intrinsics.json, "
                    "truth.json), or one sequence capture with --sequence.")
    p.add_argument("bundle", metavar="BUNDLE", help="bundle folder written by depthfix generate")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="capture folder; with --n > 1 it holds 000/, 001/, ...")
    p.add_argument("--camera", default="D415", help=LazyText(_camera_help))
    p.add_argument("--distance", dest="distance_mm", type=float, default=610.0, metavar="MM",
                   help="camera centre to the backplate's front face along the optical axis, mm (default: 610)")
    p.add_argument("--tilt-x", dest="tilt_x_deg", type=float, default=0.0, metavar="DEG",
                   help="turn about the fixture's x axis, degrees; positive moves the camera down (default: 0)")
    p.add_argument("--tilt-y", dest="tilt_y_deg", type=float, default=0.0, metavar="DEG",
                   help="turn about the fixture's y axis, degrees; positive moves the camera to +x (default: 0)")
    p.add_argument("--shift", dest="shift_mm", type=_shift, default=(0.0, 0.0), metavar="X,Y",
                   help="aim point on the front face, mm (default: 0,0)")
    p.add_argument("--noise", default="none", metavar="MODEL",
                   help=LazyText(_noise_help))
    p.add_argument("--blur-px", dest="blur_px", type=float, default=0.0, metavar="S",
                   help="blur the depth laterally by a Gaussian of S pixels after the noise, normalised over "
                        "valid pixels, as a camera's spatial filter does (default: 0, none)")
    count = p.add_mutually_exclusive_group()
    count.add_argument("--n", type=int, default=None, help="number of captures, seeds SEED, SEED+1, ... (default: 1)")
    count.add_argument("--sequence", type=int, default=None, metavar="N",
                       help="write one sequence capture of N frames of the same pose, seeds SEED, SEED+1, ...")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    p.add_argument("--depth-scale", dest="depth_scale", type=float, default=0.0001, metavar="M",
                   help="metres per depth unit (default: 0.0001; RealSense uses 0.001)")
    p.add_argument("--force", action="store_true", help="replace an existing --out")
    p.set_defaults(func=_simulate, param_flags={"n": "--n/--sequence"})

    pl = sub.add_parser("plan", help="predict marker size and pixel density before printing",
                        description="Render a bundle with the simulator's camera at a distance and report each "
                                    "marker's size in pixels, the pixel density on each feature, whether the "
                                    "fixture fits the view, and a marker size or distance that would work.")
    pl.add_argument("bundle", metavar="BUNDLE", help="a bundle folder written by depthfix generate")
    pl.add_argument("--camera", default="D415", help=LazyText(_camera_help))
    pl.add_argument("--distance", dest="distance_mm", type=float, default=610.0, metavar="MM",
                    help="camera to the backplate's front face, mm (default 610)")
    pl.set_defaults(func=_plan)


def _simulate(args: argparse.Namespace) -> int:
    import time

    from depthfix.simulator.pipeline import simulate

    t0 = time.perf_counter()
    n = args.sequence if args.sequence is not None else (1 if args.n is None else args.n)
    folders = simulate(args.bundle, args.out, camera=args.camera, distance_mm=args.distance_mm,
                       tilt_x_deg=args.tilt_x_deg, tilt_y_deg=args.tilt_y_deg, shift_mm=args.shift_mm,
                       noise=args.noise, n=n, seed=args.seed, depth_scale=args.depth_scale, force=args.force,
                       sequence=args.sequence is not None, blur_px=args.blur_px,
                       progress=not args.quiet)
    elapsed = time.perf_counter() - t0
    for f in folders:
        print(f)
    what = f"a sequence of {n} frame(s)" if args.sequence is not None else f"{len(folders)} capture(s)"
    print(f"{what} in {elapsed:.1f} s")
    return 0


def _plan(args: argparse.Namespace) -> int:
    from depthfix.simulator.plan import format_plan, plan_bundle

    print(format_plan(plan_bundle(args.bundle, camera=args.camera, distance_mm=args.distance_mm)))
    return 0
