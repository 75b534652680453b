"""The PNG files depthfix writes, decoded in less than half the time OpenCV takes.

Decoding the depth and colour PNGs of a frame was about 40 % of the CPU a
frame of a sequence costs (12 ms for a 1280 x 720 depth image and 18 ms for
its colour image, in ``cv2.imdecode``), nearly all of it libpng's zlib
inflating the data. The PNGs depthfix writes (:func:`depthfix.images.encode_png`,
:mod:`depthfix.pngencode`: every row filtered *Sub*, as OpenCV's libpng wrote
them before) are the frames of every sequence depthfix records, imports or
simulates, and they need none of libpng's generality. :func:`decode_plain_png`
decodes exactly that subset, which older depthfix files (OpenCV's) share:

- the inflate is `ISA-L <https://github.com/intel/isa-l>`_'s (through
  ``isal``), 2-3 times zlib's speed, with the stream's Adler-32 checked;
- the rows' *Sub* filter is undone by a cumulative sum modulo 256 along each
  byte lane (NumPy), and rows filtered *None* are taken as they are; a 16-bit
  image's two lanes are summed, low byte first, straight into a native
  ``uint16`` image on a little-endian machine (no byte swap after);
- every chunk's CRC is checked, as libpng does.

Both steps release the GIL, so a read-ahead thread decodes while the
evaluating thread runs. ``benchmarks/decode.py`` measures both decoders on a
simulated frame (depth 9.1 -> 3.6 ms of CPU, colour 13.2 -> 6.1 ms, on a
2-core AMD EPYC).

Every other file is declined (``None``) and decoded by OpenCV, as before:
interlaced images, palettes, alpha or transparency (``tRNS``), colour
management chunks (``gAMA``, ``sRGB``, ``iCCP``, ``sBIT``, ``cHRM``), rows
filtered *Up*, *Average* or *Paeth*, a damaged chunk or stream, a header
claiming more pixels than its stream can inflate to (before any buffer is
made), and any kind of image :func:`depthfix.images.decode_image` does not
ask for. A file this
module decodes gives the pixels libpng gives (tested against ``cv2.imdecode``
on depthfix's files, Pillow's, hand-built ones and every PNG of the test
data); a file it declines gives libpng's pixels, or its error, because it is
libpng that decodes it.

>>> import numpy as np
>>> from depthfix.images import encode_png
>>> depth = np.array([[0, 1, 65535], [256, 4096, 7]], dtype=np.uint16)
>>> decode_plain_png(encode_png(depth), depth=16).tolist()
[[0, 1, 65535], [256, 4096, 7]]
>>> decode_plain_png(b"not a png", depth=16) is None
True
"""

from __future__ import annotations

import struct
import sys

import numpy as np

__all__ = ["PNG_SIGNATURE", "decode_plain_png"]

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
"""The eight bytes every PNG file begins with."""
_PIXELS_SAFE = frozenset({b"tEXt", b"zTXt", b"iTXt", b"tIME", b"pHYs"})
"""Ancillary chunks libpng reads without changing a pixel it returns; any other ancillary chunk declines."""
_DEFLATE_MAX_RATIO = 1032
"""The most bytes a byte of deflate stream can inflate to (a 258-byte match in one bit, RFC 1951)."""
_KINDS = {(16, 0, 16): 1, (8, 2, 8): 3, (8, 0, 8): 1}
"""(bit depth, colour type, depth asked for) -> samples a pixel: 16-bit grey, 8-bit RGB, 8-bit grey."""


def _chunks(data: bytes) -> list[tuple[bytes, memoryview]] | None:
    """The chunks up to ``IEND``, each CRC-checked; None for a truncated or damaged file."""
    from isal import isal_zlib

    view, i, out = memoryview(data), len(PNG_SIGNATURE), []
    while i + 12 <= len(data):
        (length,) = struct.unpack_from(">I", data, i)
        end = i + 12 + length
        if end > len(data):
            return None
        kind = bytes(view[i + 4:i + 8])
        (crc,) = struct.unpack_from(">I", data, end - 4)
        if isal_zlib.crc32(view[i + 4:end - 4]) != crc:
            return None
        out.append((kind, view[i + 8:end - 4]))
        if kind == b"IEND":
            return out
        i = end
    return None


def _image_data(data: bytes) -> tuple[tuple[int, int, int, int], bytes] | None:
    """``((width, height, bit depth, colour type), the IDAT chunks' stream)``; None outside the subset."""
    chunks = _chunks(data) if data[:8] == PNG_SIGNATURE else None
    if not chunks or chunks[0][0] != b"IHDR" or len(chunks[0][1]) != 13:
        return None
    w, h, bits, colour, compression, filtering, interlace = struct.unpack(">IIBBBBB", chunks[0][1])
    kinds = [kind for kind, _ in chunks[1:-1]]
    idat = [k for k, kind in enumerate(kinds) if kind == b"IDAT"]
    if (compression, filtering, interlace) != (0, 0, 0) or not idat or idat[-1] - idat[0] + 1 != len(idat):
        return None  # interlaced, an unknown method, or image data split by another chunk
    if any(kind != b"IDAT" and kind not in _PIXELS_SAFE for kind in kinds):
        return None  # a palette, transparency, colour management, or a chunk unknown here
    return (w, h, bits, colour), b"".join(body for kind, body in chunks[1:-1] if kind == b"IDAT")


def decode_plain_png(data: bytes, depth: int) -> np.ndarray | None:
    """Decode a PNG of the subset depthfix writes, or decline it.

    Parameters
    ----------
    data : bytes
        The file's content.
    depth : {8, 16}
        The image asked for, as in :func:`depthfix.images.decode_image`.

    Returns
    -------
    ndarray or None
        16: a 16-bit grey PNG as (h, w) uint16. 8: an 8-bit RGB PNG as
        (h, w, 3) uint8 RGB, an 8-bit grey one as (h, w) uint8. None for any
        other file (see the module docstring), which OpenCV then decodes.
    """
    from isal import isal_zlib

    found = _image_data(data)
    if found is None:
        return None
    (w, h, bits, colour), stream = found
    samples = _KINDS.get((bits, colour, depth))
    if not samples or w == 0 or h == 0:
        return None
    lane = samples * bits // 8
    size = h * (1 + w * lane)
    if size > _DEFLATE_MAX_RATIO * len(stream) + 1024:
        return None  # more than any deflate stream of this length can hold: nothing is allocated for it
    try:  # a buffer one byte larger than the image: the inflate ends without growing it (a third faster)
        raw = isal_zlib.decompress(stream, bufsize=size + 1)
    except isal_zlib.error:
        return None
    if len(raw) != size:
        return None
    rows = np.frombuffer(raw, dtype=np.uint8).reshape(h, 1 + w * lane)
    filters = rows[:, 0]
    if int(filters.max()) > 1:
        return None  # Up, Average or Paeth (or an invalid filter): libpng's
    px = rows[:, 1:].reshape(h, w, lane)
    if bits == 16 and sys.byteorder == "little":  # the bytes unfiltered into a native image, low byte first
        image = np.empty((h, w), dtype=np.uint16)
        _unfilter(px[:, :, ::-1], filters == 1, image.view(np.uint8).reshape(h, w, 2))
        return image
    out = _unfilter(px, filters == 1, np.empty(px.shape, dtype=np.uint8))
    if bits == 16:
        return out.view(">u2").reshape(h, w).astype(np.uint16)
    return out if samples == 3 else out.reshape(h, w)


def _unfilter(px: np.ndarray, sub: np.ndarray, out: np.ndarray) -> np.ndarray:
    """``out`` (h, w, lane) uint8: the rows of ``px`` (h, w, lane), *Sub* undone on rows ``sub`` (h,), the rest kept."""
    if sub.all():
        return np.cumsum(px, axis=1, dtype=np.uint8, out=out)  # Sub: each byte adds the byte one pixel before, mod 256
    out[...] = px
    out[sub] = np.cumsum(px[sub], axis=1, dtype=np.uint8)
    return out
