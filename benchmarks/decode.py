"""Benchmark: decoding a 1280 x 720 frame's two PNGs, libpng (OpenCV) against depthfix's own decoder.

One frame is simulated (vertical-cylinders, D415 at 610 mm, ``stereo``
noise, seed 0, written as a sequence frame, so its PNGs are the ones depthfix
writes: :func:`depthfix.images.encode_png`). Each PNG is decoded ``--runs``
times by ``cv2.imdecode`` (what :func:`depthfix.images.decode_image` called
before :mod:`depthfix.pngdecode`) and by :func:`depthfix.images.decode_image`
(now through :mod:`depthfix.pngdecode`), the two alternated call for call;
the medians of CPU and wall time are printed, with the file sizes. The
decoded pixels are checked equal first. Then both PNGs of the frame decoded
at once in two threads, as a sequence's read-ahead does
(:func:`depthfix.captureformat.read_frame_images`): the wall time of the
pair, one decoder against the other. The machine and its load come first.

Run: ``.venv/bin/python benchmarks/decode.py [--runs 60] [--bundle DIR]``
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from inputs import given_or_built
from machine import alternated, describe_machine


def _libpng(data: bytes, depth: int) -> np.ndarray:
    """What ``decode_image`` did before depthfix's decoder: OpenCV's libpng (RGB straight for an RGB PNG)."""
    import cv2

    flag = cv2.IMREAD_COLOR_RGB if depth == 8 else cv2.IMREAD_UNCHANGED
    return cv2.imdecode(np.frombuffer(data, dtype=np.uint8), flag)


def _pair(decode: Callable[[bytes, int], object], color: bytes, depth: bytes) -> Callable[[], object]:
    """Both PNGs at once: the colour in a thread, the depth here, as ``read_frame_images`` does."""
    pool = ThreadPoolExecutor(1)

    def run() -> object:
        done = pool.submit(decode, color, 8)
        decode(depth, 16)
        return done.result()
    return run


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=60, help="decodes per image and decoder (default 60)")
    ap.add_argument("--bundle", help="a vertical-cylinders bundle folder (default: build one)")
    args = ap.parse_args()
    from depthfix.images import decode_image
    from depthfix.simulator.pipeline import simulate

    print(describe_machine())
    with tempfile.TemporaryDirectory(prefix="depthfix-decode-bench-") as t:
        tmp = Path(t)
        bundle_dir = given_or_built(args.bundle, tmp / "bundles")
        simulate(bundle_dir, tmp / "seq", noise="stereo", n=1, seed=0, sequence=True)
        frame = next((tmp / "seq" / "frames").iterdir())
        files = {"depth.png": ((frame / "depth.png").read_bytes(), 16),
                 "color.png": ((frame / "color.png").read_bytes(), 8)}
    print(f"one simulated frame, vertical-cylinders, D415 1280 x 720, stereo noise; medians of {args.runs} "
          "decodes, the decoders alternated")
    ours = lambda data, depth: decode_image(data, "bench", depth=depth)  # noqa: E731
    for name, (data, depth) in files.items():
        if not np.array_equal(ours(data, depth), _libpng(data, depth)):
            print(f"error: {name}: depthfix's pixels differ from libpng's", file=sys.stderr)
            return 1
        got = alternated({"libpng": lambda d=data, k=depth: _libpng(d, k),
                           "depthfix": lambda d=data, k=depth: ours(d, k)}, args.runs)
        (lw, lc), (dw, dc) = got["libpng"], got["depthfix"]
        print(f"  {name} ({len(data) / 1e6:.2f} MB, {depth}-bit): CPU libpng {1000 * lc:6.2f} ms -> depthfix "
              f"{1000 * dc:6.2f} ms ({lc / dc:.2f}x); wall {1000 * lw:6.2f} -> {1000 * dw:6.2f} ms")
    (color, _), (depth16, _) = files["color.png"], files["depth.png"]
    got = alternated({"libpng": _pair(_libpng, color, depth16), "depthfix": _pair(ours, color, depth16)},
                      args.runs)
    (lw, lc), (dw, dc) = got["libpng"], got["depthfix"]
    print(f"  both at once, two threads: wall libpng {1000 * lw:6.2f} ms -> depthfix {1000 * dw:6.2f} ms "
          f"({lw / dw:.2f}x); CPU {1000 * lc:6.2f} -> {1000 * dc:6.2f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
