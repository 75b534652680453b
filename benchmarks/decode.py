"""Benchmark: decoding a camera frame's two PNGs, depthfix's reader against OpenCV's.

Simulates one 1280 x 720 D415 capture of the vertical cylinders (``stereo``
noise), writes its ``color.png`` and ``depth.png`` as depthfix writes them,
and times, on their bytes, ``cv2.imdecode`` (what depthfix used before) and
:func:`depthfix.images.decode_image` (imagecodecs' libpng with zlib-ng for
these PNGs): medians of several runs, wall and CPU time, and whether both give
the same pixels. Prints the machine first.

Run: ``.venv/bin/python benchmarks/decode.py [--runs 25]``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import describe_machine, timed


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=25)
    args = ap.parse_args()

    import cv2
    import numpy as np

    from depthfix.bundle import load_bundle
    from depthfix.captureformat import read_frame_and_raw
    from depthfix.generator import build_bundle
    from depthfix.images import decode_image, encode_png
    from depthfix.simulator.pipeline import render_capture

    print(describe_machine())
    with tempfile.TemporaryDirectory() as tmp:
        bundle = load_bundle(build_bundle("vertical-cylinders", Path(tmp)))
        cap = render_capture(bundle, camera="D415", noise="stereo", seed=1)
        raw = np.rint(np.nan_to_num(cap.depth_mm) / (cap.intrinsics.depth_scale * 1000.0)).astype(np.uint16)
        folder = Path(tmp) / "frame"
        folder.mkdir()
        files = {"color.png": (encode_png(cap.color), 8, cv2.IMREAD_COLOR_RGB),
                 "depth.png": (encode_png(raw), 16, cv2.IMREAD_UNCHANGED)}
        print("1280 x 720 D415 frame, vertical-cylinders, stereo noise; medians of", args.runs, "runs, ms")
        for name, (data, depth, flag) in files.items():
            (folder / name).write_bytes(data)
            buf = np.frombuffer(data, np.uint8)
            same = np.array_equal(cv2.imdecode(buf, flag), decode_image(data, name, depth=depth))
            ow, oc = (1000 * t for t in timed(lambda b=buf, f=flag: cv2.imdecode(b, f), args.runs))
            dw, dc = (1000 * t for t in timed(lambda d=data, n=name, k=depth: decode_image(d, n, depth=k), args.runs))
            print(f"  {name} ({len(data) / 1e6:.2f} MB): cv2.imdecode {ow:6.2f} wall {oc:6.2f} CPU; "
                  f"decode_image {dw:6.2f} wall {dc:6.2f} CPU ({dw / ow:.2f}x); same pixels: {same}")
        fw, fc = (1000 * t for t in timed(lambda: read_frame_and_raw(folder, cap.intrinsics), args.runs))
        print(f"  read_frame_and_raw (both decoded at once, the checks, depth to mm): {fw:.2f} wall {fc:.2f} CPU")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
