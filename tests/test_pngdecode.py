"""depthfix.pngdecode against planted pixels and libpng (``cv2.imdecode``): the same pixels, or declined to libpng.

The oracles: the array a file was written from, and OpenCV's libpng decoding
the same bytes. A file the fast path declines must come out of
:func:`depthfix.images.decode_image` exactly as libpng gives it (or with the
error libpng gives).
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

from depthfix.errors import DepthfixError
from depthfix.images import decode_image, encode_png
from depthfix.pngdecode import decode_plain_png

DATA = Path(__file__).parent / "data"
RNG_SEED = 20261225


def _libpng(data: bytes) -> np.ndarray | None:
    """libpng's pixels (RGB order), as ``decode_image`` asked OpenCV for them before the fast path."""
    img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if img is not None and img.ndim == 3 and img.shape[2] == 3:
        img = np.ascontiguousarray(img[:, :, ::-1])
    return img


def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def _hand_png(image: np.ndarray, filters: list[int], level: int, idat_sizes: int, extra: bytes = b"") -> bytes:
    """A PNG built here (not by libpng): each row filtered None (0) or Sub (1), the stream cut in IDATs."""
    h, w = image.shape[:2]
    samples = 1 if image.ndim == 2 else image.shape[2]
    bits, colour = (16, 0) if image.dtype == np.uint16 else (8, 0 if samples == 1 else 2)
    data = image.astype(">u2").tobytes() if bits == 16 else image.tobytes()
    rows = np.frombuffer(data, dtype=np.uint8).reshape(h, -1).astype(np.int16)
    lane = samples * bits // 8
    out = bytearray()
    for r, f in enumerate(filters):
        row = rows[r].copy()
        if f == 1:
            row[lane:] = (rows[r][lane:] - rows[r][:-lane]) % 256
        out += bytes([f]) + row.astype(np.uint8).tobytes()
    stream = zlib.compress(bytes(out), level)
    idats = b"".join(_chunk(b"IDAT", stream[i:i + idat_sizes]) for i in range(0, len(stream), idat_sizes))
    ihdr = _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, bits, colour, 0, 0, 0))
    return b"\x89PNG\r\n\x1a\n" + ihdr + extra + idats + _chunk(b"IEND", b"")


def _images(rng: np.random.Generator, h: int, w: int) -> dict[str, tuple[np.ndarray, int]]:
    """Planted images of each kind the fast path takes, noisy and smooth (stored and compressed deflate blocks)."""
    ramp = (np.arange(h)[:, None] * 3 + np.arange(w)[None, :] * 7).astype(np.int64)
    return {
        "depth noise": (rng.integers(0, 65536, (h, w), dtype=np.uint16), 16),
        "depth ramp": (((600 + ramp + rng.integers(-1, 2, (h, w))) % 65536).astype(np.uint16), 16),
        "rgb noise": (rng.integers(0, 256, (h, w, 3), dtype=np.uint8), 8),
        "rgb ramp": (np.stack([ramp % 256, (ramp // 3) % 256, np.full((h, w), 128)], axis=2).astype(np.uint8), 8),
        "grey": (rng.integers(0, 256, (h, w), dtype=np.uint8), 8),
    }


@pytest.mark.parametrize(("h", "w"), [(1, 1), (1, 9), (7, 1), (37, 53), (720, 1280)])
def test_the_pngs_depthfix_writes_are_decoded_here_to_the_planted_pixels(h, w):
    rng = np.random.default_rng(RNG_SEED + h * 10007 + w)
    for name, (image, depth) in _images(rng, h, w).items():
        data = encode_png(image)
        got = decode_plain_png(data, depth)
        assert got is not None, f"{name}: the fast path declined depthfix's own PNG"
        assert got.dtype == image.dtype and got.shape == image.shape and got.flags.c_contiguous, name
        np.testing.assert_array_equal(got, image, err_msg=name)
        np.testing.assert_array_equal(got, _libpng(data), err_msg=name)
        np.testing.assert_array_equal(decode_image(data, name, depth=depth), image, err_msg=name)


@pytest.mark.parametrize("level", [0, 1, 6, 9])
@pytest.mark.parametrize("idat_sizes", [1, 1000, 1 << 20])
def test_rows_filtered_none_or_sub_in_any_mix_and_any_cut_of_the_stream(level, idat_sizes):
    """PNGs built here, not by libpng: every filter mix the fast path takes, stored to best compression."""
    rng = np.random.default_rng(RNG_SEED + level * 31 + idat_sizes)
    h, w = 23, 41
    for name, (image, _depth) in _images(rng, h, w).items():
        for filters in ([0] * h, [1] * h, rng.integers(0, 2, h).tolist()):
            data = _hand_png(image, filters, level, idat_sizes, extra=_chunk(b"tEXt", b"Comment\0hand-built"))
            np.testing.assert_array_equal(_libpng(data), image, err_msg=name)  # the hand encoder is a PNG encoder
            got = decode_plain_png(data, 16 if image.dtype == np.uint16 else 8)
            assert got is not None, name
            np.testing.assert_array_equal(got, image, err_msg=f"{name} {filters}")


def test_pillow_pngs_with_other_filters_are_declined_and_read_by_libpng():
    """Pillow's adaptive filtering uses Up, Average and Paeth: those files go to libpng, with the same pixels."""
    rng = np.random.default_rng(RNG_SEED)
    declined = 0
    for name, (image, depth) in _images(rng, 64, 96).items():
        buf = io.BytesIO()
        Image.fromarray(image).save(buf, format="PNG")  # 16-bit grey is mode I;16
        data = buf.getvalue()
        stream = zlib.decompress(b"".join(_bodies(data, b"IDAT")))
        stride = len(stream) // image.shape[0]
        other_filters = any(stream[r * stride] > 1 for r in range(image.shape[0]))
        got = decode_plain_png(data, depth)
        assert (got is None) == other_filters, name
        declined += got is None
        np.testing.assert_array_equal(decode_image(data, name, depth=depth), image, err_msg=name)
    assert declined >= 2  # the ramps at least: libpng's path is exercised


def _bodies(data: bytes, kind: bytes) -> list[bytes]:
    out, i = [], 8
    while i < len(data):
        (n,) = struct.unpack(">I", data[i:i + 4])
        if data[i + 4:i + 8] == kind:
            out.append(data[i + 8:i + 8 + n])
        i += 12 + n
    return out


def _with_chunk(data: bytes, chunk: bytes) -> bytes:
    """``chunk`` inserted after IHDR."""
    return data[:33] + chunk + data[33:]


@pytest.mark.parametrize("case", ["tRNS", "gAMA", "sBIT", "interlaced", "palette", "rgb16 as 8-bit",
                                  "grey8 as depth", "depth as 8-bit", "rgba"])
def test_what_the_fast_path_does_not_take_is_left_to_libpng(case):
    rng = np.random.default_rng(RNG_SEED)
    grey16 = rng.integers(0, 65536, (12, 10), dtype=np.uint16)
    rgb = rng.integers(0, 256, (12, 10, 3), dtype=np.uint8)
    depth = 8
    if case == "tRNS":
        data = _with_chunk(encode_png(rgb), _chunk(b"tRNS", struct.pack(">HHH", 1, 2, 3)))
    elif case == "gAMA":
        data = _with_chunk(encode_png(rgb), _chunk(b"gAMA", struct.pack(">I", 45455)))
    elif case == "sBIT":
        data, depth = _with_chunk(encode_png(grey16), _chunk(b"sBIT", bytes([12]))), 16
    elif case == "interlaced":  # the same data declared Adam7: libpng reads it as such (or refuses it)
        data = encode_png(rgb)
        ihdr = bytearray(data[16:29])
        ihdr[12] = 1
        data = data[:8] + _chunk(b"IHDR", bytes(ihdr)) + data[33:]
    elif case == "palette":
        buf = io.BytesIO()
        Image.fromarray(rgb[:, :, 0]).convert("P").save(buf, format="PNG")
        data = buf.getvalue()
    elif case == "rgb16 as 8-bit":
        data = encode_png(rgb.astype(np.uint16) * 257)
    elif case == "rgba":
        _, buf = cv2.imencode(".png", np.dstack([rgb, rgb[:, :, :1]]))
        data = buf.tobytes()
    elif case == "grey8 as depth":
        data, depth = encode_png(rgb[:, :, 0]), 16
    else:
        data = encode_png(grey16)
    assert decode_plain_png(data, depth) is None
    ref = _libpng(data)
    try:
        got = decode_image(data, case, depth=depth)
    except DepthfixError:
        return  # refused as before (libpng's image is not the kind asked for, or no image)
    assert ref is not None
    if ref.ndim == 3 and ref.shape[2] == 4:
        ref = np.ascontiguousarray(cv2.cvtColor(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED),
                                                cv2.COLOR_BGRA2RGB))
    np.testing.assert_array_equal(got, ref)


@pytest.mark.parametrize("where", ["idat body", "idat crc", "ihdr body", "stream fixed crc", "truncated"])
def test_a_damaged_file_is_declined_and_libpng_decides(where):
    rng = np.random.default_rng(RNG_SEED)
    image = ((np.arange(40 * 30).reshape(40, 30) * 37) % 4000 + rng.integers(0, 3, (40, 30))).astype(np.uint16)
    data = bytearray(encode_png(image))
    first = data.index(b"IDAT")
    if where == "idat body":
        data[first + 20] ^= 0x40
    elif where == "idat crc":
        data[first + 4 + struct.unpack(">I", data[first - 4:first])[0]] ^= 1
    elif where == "ihdr body":
        data[23] ^= 1  # the height's lowest byte
    elif where == "stream fixed crc":  # the deflate stream damaged under a valid CRC: zlib's own check catches it
        n = struct.unpack(">I", data[first - 4:first])[0]
        body = bytearray(data[first + 4:first + 4 + n])
        body[-1] ^= 0x10  # in the Adler-32 of the stream
        data[first - 4:first + 8 + n] = _chunk(b"IDAT", bytes(body))
    else:
        data = data[:len(data) // 2]
    data = bytes(data)
    assert decode_plain_png(data, 16) is None
    ref = _libpng(data)
    if ref is None:
        with pytest.raises(DepthfixError, match=r"cannot decode|cannot read"):
            decode_image(data, where, depth=16)
    else:  # libpng tolerated it: its pixels stand, as before
        np.testing.assert_array_equal(decode_image(data, where, depth=16), ref)


def test_every_png_of_the_test_data_decodes_to_libpng_pixels():
    """The real frames (D415 captures, DQT references, recordings' frames): whichever path, libpng's pixels."""
    paths = sorted(DATA.rglob("*.png"))
    assert len(paths) >= 8
    fast = 0
    for path in paths:
        data = path.read_bytes()
        depth = 16 if data[24] == 16 else 8
        ref = _libpng(data)
        got = decode_image(data, str(path), depth=depth)
        if ref.ndim == 3 and ref.shape[2] == 4:
            continue  # alpha: OpenCV's conversion, the same call as before
        np.testing.assert_array_equal(got, ref, err_msg=str(path))
        fast += decode_plain_png(data, depth) is not None
    assert fast >= 4  # depthfix's own files among them take the fast path


def test_an_image_larger_than_its_stream_can_hold_is_declined_before_anything_is_allocated():
    """A 20000 x 20000 RGB header over a 1 kB stream (1.2 GB of pixels): declined, the buffer never made."""
    import tracemalloc

    stream = zlib.compress(bytes(1000), 9)
    data = (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", struct.pack(">IIBBBBB", 20000, 20000, 8, 2, 0, 0, 0))
            + _chunk(b"IDAT", stream) + _chunk(b"IEND", b""))
    tracemalloc.start()
    try:
        assert decode_plain_png(data, 8) is None
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 1 << 20  # bytes: the 1.2 GB image was never allocated


def test_random_damage_never_escapes_as_anything_but_libpngs_outcome():
    """300 seeded mutations (a byte changed, a cut, a chunk's length changed, bytes after the end) of depthfix PNGs: the
    fast path declines or gives libpng's pixels, and ``decode_image`` gives libpng's pixels or a DepthfixError."""
    rng = np.random.default_rng(RNG_SEED)
    originals = [(encode_png(image), depth) for image, depth in _images(rng, 9, 13).values()]
    outcomes = {"fast": 0, "libpng's pixels": 0, "refused": 0}
    for k in range(300):
        data, depth = originals[k % len(originals)]
        damaged = bytearray(data)
        where = int(rng.integers(8, len(damaged)))
        if k % 4 == 0:
            damaged[where] = int(rng.integers(0, 256))
        elif k % 4 == 1:
            damaged = damaged[:where]
        elif k % 4 == 2:  # the first IDAT's length field, with the rest left as it is
            at = damaged.index(b"IDAT") - 4
            damaged[at:at + 4] = struct.pack(">I", int(rng.integers(0, 1 << 32)))
        else:  # bytes after IEND, which readers ignore
            damaged += rng.integers(0, 256, int(rng.integers(1, 40)), dtype=np.uint8).tobytes()
        damaged = bytes(damaged)
        fast = decode_plain_png(damaged, depth)
        ref = _libpng(damaged)
        if fast is not None:
            np.testing.assert_array_equal(fast, ref, err_msg=f"mutation {k}")
        try:
            got = decode_image(damaged, f"mutation {k}", depth=depth)
        except DepthfixError:
            outcomes["refused"] += 1
            continue
        if ref.ndim == 3 and ref.shape[2] == 4:  # BGRA: decode_image drops the alpha, in RGB order
            ref = np.ascontiguousarray(ref[:, :, 2::-1])
        np.testing.assert_array_equal(got, ref, err_msg=f"mutation {k}")
        outcomes["fast" if fast is not None else "libpng's pixels"] += 1
    assert outcomes["fast"] >= 50 and outcomes["refused"] >= 100, outcomes  # both paths and the refusal exercised
