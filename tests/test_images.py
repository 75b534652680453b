"""Images read from bytes, size-checked from the header, decoded quietly."""

from __future__ import annotations

import struct
import subprocess
import sys
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from depthfix.errors import DepthfixError
from depthfix.images import decode_image, encode_png, image_size, read_image_file
from depthfix.limits import Limits

CLI = Path(sys.executable).with_name("depthfix")


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def _png_bomb(width: int, height: int) -> bytes:
    """A valid PNG of a huge all-zero 8-bit grayscale image: a few kB on disk."""
    raw = zlib.compressobj(9)
    row = b"\x00" * (width + 1)
    body = b"".join(raw.compress(row) for _ in range(64)) + raw.flush()  # only the start: never decoded
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", body) + _chunk(b"IEND", b"")


def test_png_and_jpeg_sizes_come_from_the_header_and_agree_with_opencv(rng):
    img = rng.integers(0, 255, (37, 53, 3), dtype=np.uint8)
    ok, jpg = cv2.imencode(".jpg", img)
    assert ok
    assert image_size(encode_png(img)) == (53, 37)
    assert image_size(jpg.tobytes()) == (53, 37)
    assert image_size(b"GIF89a...") is None


@pytest.mark.parametrize("size", [(30000, 30000), (100_000, 1000)])
def test_a_png_bomb_is_refused_before_it_is_decoded(size, tmp_path):
    data = _png_bomb(*size)
    assert len(data) < 200_000
    path = tmp_path / "depth.png"
    path.write_bytes(data)
    with pytest.raises(DepthfixError, match=rf"is {size[0]}x{size[1]} px, outside 1 to 50,000,000 pixels"):
        read_image_file(path, depth=8)


def test_the_limit_is_the_one_given():
    data = encode_png(np.zeros((10, 20), np.uint8))
    with pytest.raises(DepthfixError, match="outside 1 to 100 pixels"):
        decode_image(data, "x.png", limits=Limits(max_image_pixels=100))
    assert decode_image(data, "x.png", limits=Limits(max_image_pixels=200)).shape == (10, 20)


def test_a_path_with_bytes_that_are_not_utf8_is_read(tmp_path, rng):
    folder = Path(bytes(tmp_path) .decode() + "/" + b"caf\xe9".decode("utf-8", "surrogateescape"))
    folder.mkdir()
    img = rng.integers(0, 65535, (4, 5), dtype=np.uint16)
    (folder / "depth.png").write_bytes(encode_png(img))
    np.testing.assert_array_equal(read_image_file(folder / "depth.png", depth=16), img)


@pytest.mark.parametrize("damage", ["truncate", "flip-ihdr", "flip-idat", "garbage"])
def test_a_corrupt_png_is_one_error_line_and_nothing_on_stderr_from_libpng(damage, tmp_path):
    good = bytearray(encode_png(np.arange(10000, dtype=np.uint16).reshape(100, 100)))
    bad = {"truncate": bytes(good[:60]), "flip-ihdr": bytes(good[:23] + b"\x07" + good[24:]),
           "flip-idat": bytes(good[:60] + bytes([good[60] ^ 0x55]) + good[61:]),
           "garbage": b"\x89PNG\r\n\x1a\n" + b"x" * 40}[damage]
    path = tmp_path / "d.png"
    path.write_bytes(bad)
    code = ("import sys\nfrom depthfix.images import read_image_file\nfrom depthfix.errors import DepthfixError\n"
            f"try:\n    read_image_file({str(path)!r}, depth=16)\nexcept DepthfixError as e:\n"
            "    print('error:', str(e).splitlines()[0], file=sys.stderr)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, encoding="utf-8")
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: cannot ")


def test_wrong_bit_depth_and_channels_are_named():
    with pytest.raises(DepthfixError, match="must be single-channel 16-bit"):
        decode_image(encode_png(np.zeros((3, 3), np.uint8)), "depth.png", depth=16)
    with pytest.raises(DepthfixError, match="not 8-bit"):
        decode_image(encode_png(np.zeros((3, 3), np.uint16)), "color.png", depth=8)


def test_rgb_survives_a_round_trip_in_rgb_order(rng):
    img = rng.integers(0, 255, (6, 7, 3), dtype=np.uint8)
    np.testing.assert_array_equal(decode_image(encode_png(img), "c.png"), img)
    # and OpenCV, an independent reader, sees BGR on disk
    np.testing.assert_array_equal(cv2.imdecode(np.frombuffer(encode_png(img), np.uint8), cv2.IMREAD_COLOR),
                                  img[:, :, ::-1])


@pytest.mark.parametrize("variant", ["plain", "interlaced", "transparent colour"])
def test_an_8_bit_rgb_png_decodes_to_what_pillow_reads(rng, tmp_path, variant):
    # decoded straight to RGB (no channel swap afterwards): Pillow, another PNG reader, is the oracle
    from PIL import Image

    img = rng.integers(0, 256, (37, 53, 3), dtype=np.uint8)
    path = tmp_path / "c.png"
    extra = {"interlaced": {"interlace": 1}, "transparent colour": {"transparency": tuple(int(x) for x in img[0, 0])}}
    Image.fromarray(img, "RGB").save(path, **extra.get(variant, {}))
    data = path.read_bytes()
    assert data[24:26] == b"\x08\x02"  # IHDR: 8 bits, colour type 2 (RGB)
    assert (b"tRNS" in data) == (variant == "transparent colour")
    with Image.open(path) as im:
        expected = np.asarray(im.convert("RGB"))
    out = decode_image(data, "c.png")
    assert out.dtype == np.uint8 and out.flags.c_contiguous
    np.testing.assert_array_equal(out, expected)
    np.testing.assert_array_equal(out, img)


def test_a_16_bit_rgb_png_is_still_refused_as_not_8_bit():
    data = cv2.imencode(".png", np.zeros((4, 5, 3), np.uint16))[1].tobytes()
    assert data[24:26] == b"\x10\x02"
    with pytest.raises(DepthfixError, match="not 8-bit"):
        decode_image(data, "color.png")


def test_threads_share_the_silence_and_the_last_to_leave_restores_stderr(tmp_path):
    """Two threads inside quiet_native_stderr at once: what fd 2 gets inside is dropped, what it gets after is
    kept, and each thread's own corrupt-PNG decode still gives its error (in a process whose fd 2 is a file)."""
    good = encode_png(np.arange(10000, dtype=np.uint16).reshape(100, 100))
    (tmp_path / "bad.png").write_bytes(good[:60])
    code = f"""
import os, sys, threading
from depthfix.images import read_image_file
from depthfix.nativestderr import quiet_native_stderr
from depthfix.errors import DepthfixError
inside, errors = threading.Barrier(2), []
def work(tag):
    with quiet_native_stderr():
        inside.wait(timeout=10)            # both threads are in the silence now (serialised: it breaks)
        os.write(2, b"lost " + tag + b"\\n")
        inside.wait(timeout=10)
    try:
        read_image_file({str(tmp_path / "bad.png")!r}, depth=16)
    except DepthfixError as exc:
        errors.append(str(exc).splitlines()[0])
threads = [threading.Thread(target=work, args=(t,)) for t in (b"a", b"b")]
for t in threads: t.start()
for t in threads: t.join()
os.write(2, b"kept\\n")
print(len(errors), file=sys.stderr)
"""
    err = tmp_path / "stderr.txt"
    with err.open("w") as fd2:
        proc = subprocess.run([sys.executable, "-c", code], stderr=fd2, cwd="/")
    assert proc.returncode == 0
    assert err.read_text().split() == ["kept", "2"]  # nothing from inside, nothing from libpng


def test_a_line_written_while_another_thread_decodes_is_not_lost(tmp_path):
    """What depthfix writes to stderr (an error: line, the interruption's line, progress) waits for a silence
    another thread holds, and a silence started meanwhile waits for the line: before, under load, a Ctrl-C's
    line was lost into a read-ahead decode's silence (exit 130, nothing on stderr)."""
    code = """
import os, sys, threading, time
from depthfix.nativestderr import quiet_native_stderr, stderr_audible
inside = threading.Event()
def decode():
    with quiet_native_stderr():
        inside.set()
        os.write(2, b"libpng noise\\n")
        time.sleep(0.3)                      # a long decode
worker = threading.Thread(target=decode)
worker.start()
inside.wait()
with stderr_audible():
    sys.stderr.write("error: kept\\n")
worker.join()
"""
    err = tmp_path / "stderr.txt"
    with err.open("w") as fd2:
        proc = subprocess.run([sys.executable, "-c", code], stderr=fd2, cwd="/")
    assert proc.returncode == 0
    assert err.read_text() == "error: kept\n"
