"""``depthfix plane``: the Depth Quality Tool's measurement of a flat target.

A thin layer over :func:`depthfix.sources.planes.measure_source_plane`.
"""

from __future__ import annotations

import argparse
from typing import Any

__all__ = ["format_plane", "register"]

_LABELS = (("fill_rate_pct", "fill rate", "%", ".2f"), ("distance_mm", "distance", "mm", ".2f"),
           ("angle_deg", "angle", "deg", ".3f"), ("plane_fit_rms_mm", "plane fit RMS", "mm", ".4f"),
           ("plane_fit_rms_pct", "plane fit RMS", "%", ".4f"), ("z_accuracy_pct", "Z accuracy", "%", "+.4f"),
           ("subpixel_rms_px", "subpixel RMS", "px", ".4f"), ("temporal_noise_pct", "temporal noise", "%", ".4f"))


def _roi(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not four whole pixels X0,Y0,X1,Y1") from None
    if len(values) != 4:
        raise argparse.ArgumentTypeError(f"{text!r} is not four pixels X0,Y0,X1,Y1")
    return values


def register(subparsers: Any) -> None:
    """Add ``depthfix plane`` to the ``depthfix`` parser."""
    p = subparsers.add_parser(
        "plane", help="the RealSense Depth Quality Tool's figures of a flat target, for any camera",
        description="Measure a flat target (a wall) as the RealSense Depth Quality Tool does, headless: fill "
                    "rate, distance, angle, plane fit RMS, Z accuracy and subpixel RMS of a ROI, computed "
                    "exactly (metrics.dqt) and as the tool prints them (metrics.dqt_tool); for a sequence "
                    "the median over the frames and the temporal noise (docs/metrics.md).")
    p.add_argument("capture", metavar="CAPTURE|RECORDING",
                   help="a folder with depth.png and intrinsics.json (colour optional), a sequence folder "
                        "(intrinsics.json, frames/NNNNNN/depth.png) or a recording depthfix reads")
    roi = p.add_mutually_exclusive_group()
    roi.add_argument("--roi", type=_roi, metavar="X0,Y0,X1,Y1",
                     help="the ROI in pixels, X0 <= u < X1 and Y0 <= v < Y1 (the tool's convention)")
    roi.add_argument("--roi-percent", type=float, metavar="P",
                     help="the centred P %% of each side, rounded as the tool rounds it (default 40, the tool's)")
    p.add_argument("--ground-truth-mm", type=float, metavar="D",
                   help="the target's true z on the ray through the image centre, mm (enables Z accuracy)")
    p.add_argument("--baseline-mm", type=float, metavar="B",
                   help="stereo baseline, mm (default: intrinsics.json's baseline_mm; enables subpixel RMS)")
    p.add_argument("--out", metavar="DIR", help="write plane.json into this new folder")
    p.add_argument("--force", action="store_true", help="replace an existing --out folder")
    p.add_argument("--json", action="store_true", help="print plane.json instead of the table")
    p.set_defaults(func=_plane)


def format_plane(data: dict[str, Any]) -> str:
    """A readable table of a ``plane.json`` dict: each figure exactly and as the tool prints it."""
    r = data["roi"]
    lines = [f"{data['source']} ({data['kind']}, {data['frames_used']} of {data['frames']} frames): ROI "
             f"{r['min_x']},{r['min_y']},{r['max_x']},{r['max_y']}", "",
             f"{'figure':<22} {'depthfix':>12} {'DQT prints':>12}"]
    exact, tool = data["metrics"]["dqt"], data["metrics"]["dqt_tool"]
    for key, label, unit, spec in _LABELS:
        if key in exact:
            cells = ["-" if d.get(key) is None else format(d[key], spec) for d in (exact, tool)]
            lines.append(f"{label + ' (' + unit + ')':<22} {cells[0]:>12} {cells[1]:>12}")
    lines += [f"note: {n}" for n in data["notes"]]
    return "\n".join(lines)


def _plane(args: argparse.Namespace) -> int:
    from depthfix.atomic import atomic_directory, check_target
    from depthfix.jsonio import dumps
    from depthfix.sources.planes import measure_source_plane

    if args.out:  # before the work: never into an input
        check_target(args.out, args.force, [args.capture])
    m = measure_source_plane(args.capture, roi=args.roi, roi_percent=args.roi_percent,
                             ground_truth_mm=args.ground_truth_mm, baseline_mm=args.baseline_mm)
    data = m.to_json()
    if args.out:
        with atomic_directory(args.out, force=args.force, inputs=[args.capture], kind="plane") as tmp:
            (tmp / "plane.json").write_text(dumps(data), encoding="utf-8")
    print(dumps(data) if args.json else format_plane(data), end="" if args.json else "\n")
    if args.out and not args.json:
        print(f"\nwrote {args.out}/plane.json")
    return 0
