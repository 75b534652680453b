"""``depthfix simulate``: synthetic captures of a bundle."""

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


def register(sub: Any) -> None:
    """Add ``depthfix simulate`` to the ``depthfix`` parser."""
    p = sub.add_parser(
        "simulate", help="render synthetic captures of a bundle with a known pose and noise",
        description="Ray-cast the bundle's reference mesh (with a wall and a table) from a simulated "
                    "RGBD camera and write capture folders (color.png, depth.png, intrinsics.json, "
                    "truth.json).")
    p.add_argument("bundle", metavar="BUNDLE", help="bundle folder written by depthfix generate")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="capture folder; with --n > 1 it holds 000/, 001/, ...")
    p.add_argument("--camera", default="D415",
                   help="preset D415, D435 or ZEDM, or a camera .json file (default: D415)")
    p.add_argument("--distance", type=float, default=610.0, metavar="MM",
                   help="camera centre to the backplate's front face along the optical axis, mm "
                        "(default: 610)")
    p.add_argument("--tilt-x", type=float, default=0.0, metavar="DEG",
                   help="turn about the fixture's x axis, degrees; positive moves the camera down "
                        "(default: 0)")
    p.add_argument("--tilt-y", type=float, default=0.0, metavar="DEG",
                   help="turn about the fixture's y axis, degrees; positive moves the camera to +x "
                        "(default: 0)")
    p.add_argument("--shift", type=_shift, default=(0.0, 0.0), metavar="X,Y",
                   help="aim point on the front face, mm (default: 0,0)")
    p.add_argument("--noise", default="none", metavar="MODEL",
                   help="none, gaussian:SIGMA_MM, stereo or sgbm (default: none)")
    p.add_argument("--n", type=int, default=1, help="number of captures, seeds SEED, SEED+1, ...")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    p.add_argument("--depth-scale", type=float, default=0.0001, metavar="M",
                   help="metres per depth unit (default: 0.0001; RealSense uses 0.001)")
    p.add_argument("--force", action="store_true", help="replace an existing --out")
    p.set_defaults(func=_simulate)


def _simulate(args: argparse.Namespace) -> int:
    import time

    from depthfix.simulator.pipeline import simulate

    t0 = time.perf_counter()
    folders = simulate(args.bundle, args.out, camera=args.camera, distance_mm=args.distance,
                       tilt_x_deg=args.tilt_x, tilt_y_deg=args.tilt_y, shift_mm=args.shift,
                       noise=args.noise, n=args.n, seed=args.seed, depth_scale=args.depth_scale,
                       force=args.force)
    elapsed = time.perf_counter() - t0
    for f in folders:
        print(f)
    print(f"{len(folders)} capture(s) in {elapsed:.1f} s")
    return 0
