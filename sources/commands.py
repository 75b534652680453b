"""``depthfix import`` and ``depthfix capture``: thin layers over :mod:`depthfix.sources`."""

from __future__ import annotations

import argparse
import sys
from typing import Any

__all__ = ["register"]


def _topics(text: str) -> tuple[str, str]:
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 2 or not all(parts):
        raise argparse.ArgumentTypeError("give two topics, COLOR,DEPTH")
    return parts[0], parts[1]


def add_selection_options(p: argparse.ArgumentParser) -> None:
    """``--frames``, ``--start`` and ``--every`` (import and live share them)."""
    p.add_argument("--frames", type=int, metavar="N", help="keep N frames (default: all)")
    p.add_argument("--start", type=int, default=0, metavar="S", help="skip the first S usable frames")
    p.add_argument("--every", type=int, default=1, metavar="K", help="keep every K-th frame")


def _import_description() -> str:
    from depthfix.sources.registry import FORMATS

    formats = "; ".join(f.description + (f" (needs depthfix[{f.extra}])" if f.extra else "") for f in FORMATS)
    return (f"Read a recording and save its frames, depth aligned to colour, as a sequence capture "
            f"(intrinsics.json, capture.json, frames/NNNNNN/). Formats: {formats}.")


def register(subparsers: Any) -> None:
    """Add the sources' subcommands to the ``depthfix`` parser."""
    from depthfix.lazyhelp import LazyText

    p = subparsers.add_parser(
        "import", help="turn a recording into a sequence capture depthfix evaluates",
        description=LazyText(_import_description))
    p.add_argument("recording", metavar="RECORDING", help="a recording file, or a ROS 2 bag folder")
    p.add_argument("--out", metavar="DIR", help="the sequence folder to create (required unless --list)")
    add_selection_options(p)
    p.add_argument("--topics", type=_topics, metavar="COLOR,DEPTH",
                   help="ROS bags: the colour and depth topics (default: chosen automatically)")
    p.add_argument("--align", choices=("rs.align", "rs_align", "nearest"), metavar="METHOD",
                   help="how unaligned depth is aligned to colour: rs.align (librealsense, needs pyrealsense2), "
                        "rs_align (librealsense's rule, bit for bit, without it) or nearest (each colour pixel's "
                        "nearest surface); default: rs.align for RealSense files, nearest for ROS and Kinect")
    p.add_argument("--list", action="store_true", help="print the streams or topics found and what would be picked")
    p.add_argument("--force", action="store_true", help="replace an existing --out folder written by depthfix")
    p.set_defaults(func=_import)
    _register_capture(subparsers)
    _register_devices(subparsers)

    from depthfix.sources.planecommand import register as register_plane

    register_plane(subparsers)


def _resolution(text: str) -> tuple[int, int]:
    w, sep, h = text.lower().partition("x")
    if not sep or not w.isdigit() or not h.isdigit():
        raise argparse.ArgumentTypeError("give WIDTHxHEIGHT, e.g. 1280x720")
    return int(w), int(h)


def _register_devices(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "devices", help="list the cameras plugged in (RealSense: name, serial, firmware, USB, presets)",
        description="List the RealSense cameras plugged in (needs depthfix[realsense]), as rs-enumerate-devices "
                    "does: name, serial, firmware, USB type, sensors and the visual presets --preset takes. "
                    "With none plugged in it says so and exits 0.")
    p.add_argument("--json", action="store_true", help="print a JSON list instead of lines")
    p.set_defaults(func=_devices)


def _devices(args: argparse.Namespace) -> int:
    from depthfix.jsonio import dumps
    from depthfix.sources.devices import format_devices, list_devices
    from depthfix.sources.realsense import sdk_version

    devices = list_devices()
    if args.json:
        sys.stdout.write(dumps([d.to_json() for d in devices]))
    else:
        print("\n".join(format_devices(devices, sdk_version())))
    return 0


def _register_capture(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "capture", help="take a sequence capture from a live RealSense camera",
        description="Stream a RealSense camera (needs depthfix[realsense]) and save its frames, depth aligned to "
                    "colour, as a sequence capture with the intrinsics, depth scale and every sensor option.")
    p.add_argument("--camera", required=True, metavar="realsense[:SERIAL]",
                   help="the camera, e.g. realsense:819312071234")
    p.add_argument("--out", required=True, metavar="DIR", help="the sequence folder to create")
    p.add_argument("--frames", type=int, default=30, metavar="N", help="frames to keep after the warm-up (default 30)")
    p.add_argument("--warmup-s", type=float, default=2.0, metavar="S",
                   help="seconds of frames skipped while auto-exposure settles (default 2)")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--preset", metavar="NAME", help="a visual preset: high_accuracy, default, hand...")
    group.add_argument("--preset-json", metavar="FILE", help="a preset JSON saved by the RealSense Viewer")
    p.add_argument("--option", action="append", default=[], metavar="NAME=VALUE",
                   help="a sensor option, repeatable (laser_power=150; color.exposure=100 for the RGB sensor)")
    p.add_argument("--resolution", type=_resolution, metavar="WxH", help="colour resolution (default: the camera's)")
    p.add_argument("--fps", type=float, metavar="F", help="frame rate (default: the camera's)")
    p.add_argument("--record", metavar="FILE", help="also record the raw streams to FILE (.db3)")
    p.add_argument("--force", action="store_true", help="replace an existing --out folder (and --record file)")
    p.set_defaults(func=_capture, param_flags={"warmup_s": "--warmup-s", "width": "--resolution",
                                               "height": "--resolution"})


def _capture(args: argparse.Namespace) -> int:
    from pathlib import Path

    from depthfix.errors import DepthfixError
    from depthfix.sources.registry import FORMATS

    kind, _, serial = args.camera.partition(":")
    if kind != "realsense":
        raise DepthfixError(f"--camera {args.camera}: depthfix captures from RealSense cameras",
                            hint="use --camera realsense or realsense:SERIAL; "
                                 "to measure a recording, use depthfix import")
    fmt = next(f for f in FORMATS if f.name == "realsense")
    fmt.load()  # names the extra when pyrealsense2 is missing
    from depthfix.sources.rslive import CameraSettings, capture, parse_option

    options = dict(parse_option(o) for o in args.option)
    settings = CameraSettings(resolution=args.resolution, fps=args.fps, preset=args.preset,
                              preset_json=Path(args.preset_json) if args.preset_json else None, options=options,
                              warmup_s=args.warmup_s)
    s = capture(args.out, settings, frames=args.frames, serial=serial or None, record=args.record, force=args.force,
                progress=not args.quiet)
    print(f"wrote {s.frames} frames from the camera to {s.out}" + (f"; recorded {args.record}" if args.record else ""))
    return 0


def _import(args: argparse.Namespace) -> int:
    from depthfix.errors import DepthfixError
    from depthfix.sources.importer import Selection, import_recording
    from depthfix.sources.registry import list_recording

    if args.list:
        print(list_recording(args.recording).to_text())
        return 0
    if not args.out:
        raise DepthfixError("depthfix import needs --out DIR (or --list to see the streams)")
    sel = Selection(frames=args.frames, start=args.start, every=args.every)
    s = import_recording(args.recording, args.out, sel, topics=args.topics, alignment=args.align, force=args.force,
                         progress=not args.quiet)
    print(f"wrote {s.frames} frames of {s.kind} to {s.out}" + (f" ({s.dropped} dropped; see capture.json)"
                                                                if s.dropped else ""))
    return 0
