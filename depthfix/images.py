"""Image files read and written safely: from bytes, size-checked first, quietly.

OpenCV is never handed a path (a path with bytes that are not valid UTF-8
crashes it): files are read by Python and decoded with ``cv2.imdecode``.
Before anything is decoded the PNG or JPEG header gives the image's size, and
an image over :attr:`depthfix.limits.Limits.max_image_pixels` is refused, so a
small file that decodes to gigabytes (a "PNG bomb") costs nothing. libpng and
libjpeg write warnings straight to the process's standard error; they are
silenced during decoding so that a user sees one ``error:`` line. The PNGs
depthfix writes are encoded by :mod:`depthfix.pngencode` and decoded by
:mod:`depthfix.pngdecode`, with the same pixels as libpng's, in a fraction of
OpenCV's time.

>>> import numpy as np
>>> data = encode_png(np.arange(12, dtype=np.uint16).reshape(3, 4))
>>> image_size(data)
(4, 3)
>>> decode_image(data, "example.png", depth=16).tolist()
[[0, 1, 2, 3], [4, 5, 6, 7], [8, 9, 10, 11]]
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from depthfix.errors import DepthfixError
from depthfix.limits import DEFAULT_LIMITS, Limits
from depthfix.nativestderr import quiet_native_stderr
from depthfix.pngdecode import PNG_SIGNATURE, decode_plain_png
from depthfix.pngencode import encode_plain_png

__all__ = ["decode_image", "encode_png", "image_size", "read_image_file", "write_png"]

_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def image_size(data: bytes) -> tuple[int, int] | None:
    """``(width, height)`` from a PNG or JPEG header, without decoding; None for other formats.

    Raises
    ------
    ValueError
        A PNG or JPEG whose header is truncated or malformed.
    """
    if data[:8] == PNG_SIGNATURE:
        if len(data) < 24 or data[12:16] != b"IHDR":
            raise ValueError("the PNG header is truncated or has no IHDR chunk")
        width, height = struct.unpack(">II", data[16:24])
        return int(width), int(height)
    if data[:2] == b"\xff\xd8":
        i = 2
        while i + 4 <= len(data):
            if data[i] != 0xFF:
                raise ValueError("the JPEG header is malformed")
            marker = data[i + 1]
            if marker == 0xFF:  # fill byte
                i += 1
                continue
            if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
                i += 2
                continue
            (length,) = struct.unpack(">H", data[i + 2:i + 4])
            if marker in _JPEG_SOF:
                if i + 9 > len(data):
                    break
                height, width = struct.unpack(">HH", data[i + 5:i + 9])
                return int(width), int(height)
            i += 2 + length
        raise ValueError("the JPEG header is truncated (no frame header found)")
    return None


def _cv2():
    import cv2

    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    return cv2


def decode_image(data: bytes, name: str, *, depth: int = 8, limits: Limits = DEFAULT_LIMITS) -> np.ndarray:
    """Decode PNG or JPEG bytes.

    Parameters
    ----------
    data : bytes
        The file's content.
    name : str
        Named in error messages (the file's path).
    depth : {8, 16}
        8: an 8-bit image, returned as RGB (h, w, 3) uint8 or grayscale (h, w)
        uint8. 16: a single-channel 16-bit image, (h, w) uint16.
    limits : Limits
        ``max_image_pixels``.

    Returns
    -------
    ndarray

    Raises
    ------
    DepthfixError
        An unknown format, a truncated or corrupt file, an image too large,
        or the wrong bit depth or channel count.
    """
    try:
        size = image_size(data)
    except ValueError as exc:
        raise DepthfixError(f"cannot read image {name}: {exc}", hint="the file is truncated or corrupt") from None
    if size is None:
        raise DepthfixError(f"cannot read image {name}: it is not a PNG or JPEG file",
                            hint="save the frame as PNG (16-bit for depth)")
    w, h = size
    if w == 0 or h == 0 or w * h > limits.max_image_pixels:
        raise DepthfixError(f"image {name} is {w}x{h} px, outside 1 to {limits.max_image_pixels:,} pixels",
                            hint="depthfix reads camera frames; is this the right file?")
    plain = decode_plain_png(data, depth)  # None for any other file, a JPEG too
    if plain is not None:  # the PNGs depthfix writes, in under half libpng's time (depthfix.pngdecode)
        return plain
    cv2 = _cv2()
    # an 8-bit RGB PNG (IHDR bit depth 8, colour type 2) is decoded straight to RGB (the same bytes, no swap)
    rgb = depth == 8 and data[:8] == PNG_SIGNATURE and data[24:26] == b"\x08\x02"
    with quiet_native_stderr():
        img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR_RGB if rgb else cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DepthfixError(f"cannot decode image {name}", hint="the file is truncated or corrupt")
    if rgb:
        return img
    if depth == 16:
        if img.dtype != np.uint16 or img.ndim != 2:
            raise DepthfixError(f"depth image {name} must be single-channel 16-bit, "
                                f"got {img.dtype} with shape {img.shape}",
                                hint="save depth as a 16-bit grayscale PNG")
        return img
    if img.dtype != np.uint8:
        raise DepthfixError(f"image {name} is {img.dtype}, not 8-bit", hint="save the colour or IR frame as 8-bit")
    if img.ndim == 3 and img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    if img.ndim == 3 and img.shape[2] == 3:
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    if img.ndim == 3:
        return np.ascontiguousarray(img[:, :, 0])
    return img


def read_image_file(path: str | Path, *, depth: int = 8, limits: Limits = DEFAULT_LIMITS) -> np.ndarray:
    """Read a PNG or JPEG file (see :func:`decode_image`), with a clear error when it is missing.

    The file is checked against ``limits.max_image_file_bytes`` before it is read.
    """
    path = Path(path)
    try:
        st = path.stat()
    except OSError:
        raise DepthfixError(f"image {path} not found") from None
    if not path.is_file():
        raise DepthfixError(f"image {path} is not a file")
    if st.st_size > limits.max_image_file_bytes:
        raise DepthfixError(f"image {path} is {st.st_size:,} bytes, more than {limits.max_image_file_bytes:,}")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise DepthfixError(f"cannot read image {path}: {exc.strerror or exc}") from None
    return decode_image(data, str(path), depth=depth, limits=limits)


def encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of an 8- or 16-bit grey or RGB image (:func:`depthfix.pngencode.encode_plain_png`).

    Parameters
    ----------
    image : (h, w, 3) RGB or (h, w) grey, uint8 or uint16

    Raises
    ------
    ValueError
        Another dtype or shape, or an empty image.
    """
    return encode_plain_png(image)


def write_png(path: str | Path, image: np.ndarray) -> None:
    """Write :func:`encode_png` bytes to ``path`` (inside a temporary output folder)."""
    Path(path).write_bytes(encode_png(image))
