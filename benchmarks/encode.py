"""Benchmark: encoding a 1280 x 720 frame's two PNGs, libpng and zlib (OpenCV) against depthfix's own encoder.

One frame is simulated (vertical-cylinders, D415 at 610 mm, ``stereo``
noise, seed 0), and with it the real D415 colour frame of the test data and
the random-noise colour image ``benchmarks/import.py`` records (the worst
case for deflate). Each image is encoded ``--runs`` times by
``cv2.imencode`` (what :func:`depthfix.images.encode_png` called before
:mod:`depthfix.pngencode`) and by :func:`depthfix.images.encode_png`, the two
alternated call for call; the medians of CPU and wall time are printed, with
the file sizes. Each file is first decoded by libpng and checked to hold the
exact pixels. The machine and its load come first.

Run: ``.venv/bin/python benchmarks/encode.py [--runs 30] [--bundle DIR]``
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from inputs import given_or_built
from machine import alternated, describe_machine, scratch

REAL_FRAME = Path(__file__).resolve().parents[1] / "tests" / "data" / "rootai-captures" / "vert_cylinders" / "1.png"


def _opencv(image: np.ndarray) -> bytes:
    """What ``encode_png`` did before depthfix's encoder: OpenCV's libpng, zlib level 1, rows filtered Sub."""
    import cv2

    img = cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if image.ndim == 3 else image
    ok, buf = cv2.imencode(".png", img)
    assert ok
    return buf.tobytes()


def _images(bundle: str | None) -> dict[str, np.ndarray]:
    from depthfix.capture import read_capture
    from depthfix.images import read_image_file
    from depthfix.simulator.pipeline import simulate

    tmp = scratch("depthfix-encode-bench-")
    simulate(given_or_built(bundle, tmp / "bundles"), tmp / "cap", noise="stereo", seed=0)
    cap = read_capture(tmp / "cap")
    units = np.rint(np.nan_to_num(cap.depth_mm / (1000 * cap.intrinsics.depth_scale))).astype(np.uint16)
    return {"simulated depth (16-bit)": units, "simulated colour": cap.color,
            "D415 colour (tests/data)": read_image_file(REAL_FRAME),
            "random colour (import.py)": np.random.default_rng(0).integers(0, 256, (720, 1280, 3), dtype=np.uint8)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=30, help="encodes per image and encoder (default 30)")
    ap.add_argument("--bundle", help="a vertical-cylinders bundle folder (default: build one)")
    args = ap.parse_args()
    import cv2

    from depthfix.images import encode_png

    print(describe_machine())
    print(f"medians of {args.runs} encodes, the encoders alternated; sizes in MB")
    for name, image in _images(args.bundle).items():
        files = {"opencv": _opencv(image), "depthfix": encode_png(image)}
        for data in files.values():
            back = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
            back = back[:, :, ::-1] if back.ndim == 3 else back
            if not np.array_equal(back, image):
                print(f"error: {name}: libpng does not read back the pixels encoded", file=sys.stderr)
                return 1
        got = alternated({"opencv": lambda i=image: _opencv(i), "depthfix": lambda i=image: encode_png(i)}, args.runs)
        (ow, oc), (dw, dc) = got["opencv"], got["depthfix"]
        size_o, size_d = (len(files[k]) / 1e6 for k in ("opencv", "depthfix"))
        print(f"  {name:26s} CPU OpenCV {1000 * oc:6.2f} ms -> depthfix {1000 * dc:6.2f} ms ({oc / dc:.2f}x); "
              f"wall {1000 * ow:6.2f} -> {1000 * dw:6.2f} ms; size {size_o:.3f} -> {size_d:.3f}")
    print(describe_machine())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
