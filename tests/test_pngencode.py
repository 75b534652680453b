"""depthfix.pngencode against planted pixels and three independent readers: libpng, Pillow and Python's zlib.

The oracles: the array a file was written from; libpng (``cv2.imdecode``)
and Pillow decoding the bytes; and the file taken apart by hand with the
standard library (``struct``, ``zlib.crc32``, ``zlib.decompress``), which
shares no code with ISA-L.
"""

from __future__ import annotations

import io
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from depthfix.images import encode_png, read_image_file
from depthfix.pngencode import encode_plain_png

DATA = Path(__file__).parent / "data"
RNG_SEED = 20261225
README_SIZE_RATIOS = {"real": 0.965, "simulated": 1.17}
"""The README's sizes against OpenCV's file: a real D415 colour frame 3.5 % smaller, a simulated one 17 % larger."""
SIZE_MARGIN = 0.03
"""How far a size ratio may move: it is fixed for one image and the pinned ``isal`` and zlib, and moves with the
image's content (1.1691 for the simulated colour of three noise models and seeds)."""


def _images(rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Planted images of every kind and awkward shape, with the extreme values in them."""
    out: dict[str, np.ndarray] = {}
    for h, w in ((1, 1), (1, 17), (13, 1), (37, 53)):
        for name, dtype, top in (("grey8", np.uint8, 255), ("grey16", np.uint16, 65535)):
            img = rng.integers(0, top + 1, (h, w), dtype=dtype)
            img.flat[0], img.flat[-1] = top, 0
            out[f"{name}-{h}x{w}"] = img
        rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        rgb.flat[0] = 255
        out[f"rgb8-{h}x{w}"] = rgb
        out[f"rgb16-{h}x{w}"] = rng.integers(0, 65536, (h, w, 3), dtype=np.uint16)
    out["depth-smooth"] = (600 + np.add.outer(np.arange(120), np.arange(160))).astype(np.uint16)
    out["strided"] = np.arange(40 * 30 * 3, dtype=np.uint8).reshape(40, 30, 3)[::2, ::-1]  # not contiguous
    return out


def _libpng(data: bytes) -> np.ndarray:
    img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    assert img is not None, "libpng refused the file"
    return np.ascontiguousarray(img[:, :, ::-1]) if img.ndim == 3 else img


def _chunks(data: bytes) -> list[tuple[bytes, bytes]]:
    """The file's chunks, each CRC checked with the standard library's zlib."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    i, out = 8, []
    while i < len(data):
        (length,) = struct.unpack_from(">I", data, i)
        kind, body = data[i + 4:i + 8], data[i + 8:i + 8 + length]
        (crc,) = struct.unpack_from(">I", data, i + 8 + length)
        assert crc == zlib.crc32(kind + body), kind
        out.append((kind, body))
        i += 12 + length
    return out


def test_libpng_and_pillow_read_back_the_exact_samples_of_every_kind_and_shape() -> None:
    for name, img in _images(np.random.default_rng(RNG_SEED)).items():
        data = encode_plain_png(img)
        np.testing.assert_array_equal(_libpng(data), img, err_msg=name)
        if not name.startswith("rgb16"):  # Pillow has no 16-bit RGB mode
            np.testing.assert_array_equal(np.asarray(Image.open(io.BytesIO(data))), img, err_msg=name)
        assert encode_plain_png(img.copy()) == data, f"{name}: not the same bytes twice"


def test_the_file_is_one_header_one_stream_and_the_end_with_every_row_filtered_sub() -> None:
    img = _images(np.random.default_rng(RNG_SEED))["grey16-37x53"]
    chunks = _chunks(encode_plain_png(img))
    assert [kind for kind, _ in chunks] == [b"IHDR", b"IDAT", b"IEND"]
    assert struct.unpack(">IIBBBBB", chunks[0][1]) == (53, 37, 16, 0, 0, 0, 0)
    rows = np.frombuffer(zlib.decompress(chunks[1][1]), dtype=np.uint8).reshape(37, 1 + 53 * 2)  # Adler-32 checked
    assert (rows[:, 0] == 1).all()
    # undo Sub by hand: each byte plus the byte two before (one 16-bit pixel), modulo 256; big-endian samples
    raw = rows[:, 1:].astype(np.int64)
    for j in range(2, raw.shape[1]):
        raw[:, j] = (raw[:, j] + raw[:, j - 2]) % 256
    np.testing.assert_array_equal(raw[:, 0::2] * 256 + raw[:, 1::2], img)


def _size_ratio(rgb: np.ndarray) -> float:
    ours = encode_png(rgb)
    np.testing.assert_array_equal(_libpng(ours), rgb)
    ok, theirs = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))  # what encode_png called before
    assert ok
    return len(ours) / len(theirs)


def test_a_real_d415_frame_is_smaller_and_a_simulated_one_larger_than_opencv_s_file_as_the_readme_says(
        capture_dir) -> None:
    real = read_image_file(DATA / "rootai-captures" / "vert_cylinders" / "1.png")
    simulated = read_image_file(capture_dir("vertical-cylinders") / "color.png")
    for kind, rgb in (("real", real), ("simulated", simulated)):
        assert _size_ratio(rgb) == pytest.approx(README_SIZE_RATIOS[kind], abs=SIZE_MARGIN), kind


@pytest.mark.parametrize("bad", [np.zeros((4, 4), np.float32), np.zeros((4, 4, 4), np.uint8),
                                 np.zeros((4, 4, 1), np.uint8), np.zeros((0, 4), np.uint16), np.zeros(5, np.uint8)])
def test_an_image_png_cannot_hold_as_it_is_is_refused_by_name(bad: np.ndarray) -> None:
    with pytest.raises(ValueError, match=r"^image: cannot encode"):
        encode_plain_png(bad)
