"""The PNG files depthfix writes, encoded in a sixth to two fifths of the time OpenCV takes.

Encoding a frame's colour and depth PNGs was most of the CPU a saved frame
costs: 20-29 ms for a 1280 x 720 colour image and 15-20 ms for its depth, in
``cv2.imencode``, nearly all of it zlib's deflate at level 1. A frame is
saved by every import, recording, live ``--out`` and simulated capture, so an
import that aligns depth spent a third of its CPU on it. This module writes
the same kind of file with `ISA-L <https://github.com/intel/isa-l>`_'s
deflate (through ``isal``, level :data:`DEFLATE_LEVEL`), at 2.4-6.8 times the
speed of zlib's level 1 (``benchmarks/encode.py``, 2026-12-25): a real D415
colour frame in 11 ms instead of 27, 3.5 % smaller; a simulated depth image
in 3.9 ms instead of 18, 4 % smaller; a simulated colour image in 8.5 ms
instead of 29, 17 % larger (its synthetic texture has repeats that zlib's
match finder takes better).

- one ``IHDR`` (8 or 16 bits a sample, grey or RGB, no interlace), one
  ``IDAT`` and ``IEND``; no other chunk, so no colour management that a reader
  could apply to the samples;
- every row filtered *Sub* (each byte less the byte one pixel before, modulo
  256, with NumPy), as OpenCV's libpng filters these images; a 16-bit sample
  is stored big-endian, as PNG requires;
- every chunk's CRC-32 (``isal``'s, zlib's polynomial), and the stream's
  Adler-32, written by ``isal``.

These are the files :func:`depthfix.pngdecode.decode_plain_png` decodes
without libpng. Any PNG reader gives back the exact samples (tested with
libpng through OpenCV and with Pillow); only the compressed bytes differ from
OpenCV's. Both steps release the GIL, so :class:`depthfix.pngwriter.PngWriter`
encodes in a thread pool.

The bytes are the same for the same image and ``isal`` version on one
machine. Across x86-64 processors with SSE4.2 they should be too: ISA-L's
level 1 and 2 match finder dispatches to SSE, AVX or AVX2 builds of one
algorithm with one (CRC) hash, and its AVX-512 Huffman stage codes the same
symbols with the same table; only this AMD EPYC (AVX-512) was tried here.
Another architecture (ARM) may compress to other bytes, which decode to the
same samples, as zlib's own SIMD builds do.

>>> import numpy as np
>>> from depthfix.pngdecode import decode_plain_png
>>> depth = np.array([[0, 1, 65535], [256, 4096, 7]], dtype=np.uint16)
>>> data = encode_plain_png(depth)
>>> data[1:4], decode_plain_png(data, depth=16).tolist()
(b'PNG', [[0, 1, 65535], [256, 4096, 7]])
"""

from __future__ import annotations

import struct

import numpy as np

from depthfix.pngdecode import PNG_SIGNATURE

__all__ = ["DEFLATE_LEVEL", "encode_plain_png"]

DEFLATE_LEVEL = 2
"""ISA-L's deflate level (0-3; 2 is its default): as fast as its level 1 here, with files 0-1 % smaller;
3 is slower."""

_COLOUR_TYPE = {1: 0, 3: 2}
"""Samples a pixel -> PNG colour type: grey, RGB."""


def _chunk(kind: bytes, body: bytes | memoryview) -> bytes:
    from isal import isal_zlib

    crc = isal_zlib.crc32(body, isal_zlib.crc32(kind)) & 0xFFFFFFFF
    return b"".join((struct.pack(">I", len(body)), kind, body, struct.pack(">I", crc)))


def _sub_rows(image: np.ndarray, samples: int) -> tuple[np.ndarray, int]:
    """Each PNG row of ``image`` (``samples`` a pixel): filter byte 1 (*Sub*), its filtered bytes; the bit depth."""
    h, w = image.shape[:2]
    if image.dtype == np.uint16:
        raw = image.astype(">u2", copy=False).view(np.uint8).reshape(h, w * 2 * samples)
        bits = 16
    else:
        raw = image.reshape(h, w * samples)
        bits = 8
    lane = samples * bits // 8  # bytes a pixel: the Sub filter's distance
    rows = np.empty((h, 1 + raw.shape[1]), dtype=np.uint8)
    rows[:, 0] = 1
    rows[:, 1:1 + lane] = raw[:, :lane]
    np.subtract(raw[:, lane:], raw[:, :-lane], out=rows[:, 1 + lane:])  # uint8: modulo 256
    return rows, bits


def encode_plain_png(image: np.ndarray) -> bytes:
    """PNG bytes of an 8- or 16-bit grey or RGB image (see the module docstring).

    Parameters
    ----------
    image : (h, w) or (h, w, 3) uint8 or uint16
        Grey, or RGB in that order; ``h`` and ``w`` at least 1.

    Returns
    -------
    bytes
        The file's content.

    Raises
    ------
    ValueError
        ``image`` has another dtype or shape, or no pixel.
    """
    from isal import isal_zlib

    img = np.asarray(image)
    samples = 1 if img.ndim == 2 else 3 if img.ndim == 3 and img.shape[2] == 3 else 0
    if img.dtype not in (np.uint8, np.uint16) or samples not in _COLOUR_TYPE or img.size == 0:
        raise ValueError(f"image: cannot encode a {img.dtype} array of shape {img.shape} as PNG "
                         "(expected (h, w) or (h, w, 3) uint8 or uint16, at least one pixel)")
    rows, bits = _sub_rows(np.ascontiguousarray(img), samples)
    h, w = img.shape[:2]
    header = struct.pack(">IIBBBBB", w, h, bits, _COLOUR_TYPE[samples], 0, 0, 0)
    stream = isal_zlib.compress(rows, DEFLATE_LEVEL)
    return b"".join((PNG_SIGNATURE, _chunk(b"IHDR", header), _chunk(b"IDAT", stream), _chunk(b"IEND", b"")))
