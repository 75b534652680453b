"""The published input layout: an image, a point-cloud PLY and ``camera_matrix.json``.

This is what the paper's code reads (a RealSense colour frame, the point cloud
``librealsense`` exports, and the colour intrinsics), so anyone holding the
published fixtures and data can use depthfix on it.

- The PLY holds camera-frame vertices (OpenCV frame) in the published units:
  ``value / depth_scale`` is millimetres, so the published ``depth_scale =
  0.001`` reads a cloud in metres. Other elements (faces) and properties
  (colours, normals) are ignored. Organised clouds (one vertex per pixel, with
  zeros for no data) and unorganised ones both work: points are projected into
  the image to find the pixels they belong to.
- ``camera_matrix.json`` has ``fx, fy, ppx, ppy`` in pixels; the image gives
  the size.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from depthfix.camera import load_intrinsics
from depthfix.capture import Capture, read_image
from depthfix.errors import DepthfixError

__all__ = ["CAMERA_MATRIX_FILE", "PUBLISHED_DEPTH_SCALE", "find_published", "read_ply_points",
           "read_published"]

CAMERA_MATRIX_FILE = "camera_matrix.json"
PUBLISHED_DEPTH_SCALE = 0.001
"""The published code's ``depth_scale``: PLY units per millimetre (a cloud in metres)."""

_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


def _parse_header(path: Path, data: bytes) -> tuple[str, list[tuple[str, int, list[tuple[str, ...]]]], int]:
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise DepthfixError(f"{path} is not a PLY file", hint="give the point cloud exported with the frame")
    body = data.index(b"\n", end) + 1
    fmt = ""
    elements: list[tuple[str, int, list[tuple[str, ...]]]] = []
    for raw in data[:end].decode("ascii", errors="replace").splitlines():
        words = raw.split()
        if not words:
            continue
        if words[0] == "format" and len(words) >= 2:
            fmt = words[1]
        elif words[0] == "element" and len(words) == 3:
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property" and elements:
            elements[-1][2].append(tuple(words[1:]))
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise DepthfixError(f"{path} has an unknown PLY format {fmt!r}")
    return fmt, elements, body


def read_ply_points(path: str | Path) -> np.ndarray:
    """The vertex positions of a PLY file, ascii or binary.

    Parameters
    ----------
    path : path

    Returns
    -------
    (n, 3) float
        ``x, y, z`` in the file's units.

    Raises
    ------
    DepthfixError
        For a missing, malformed or truncated file, or non-finite coordinates.
    """
    path = Path(path)
    if not path.is_file():
        raise DepthfixError(f"point cloud {path} not found")
    try:
        data = path.read_bytes()
        fmt, elements, start = _parse_header(path, data)
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise DepthfixError(f"cannot read point cloud {path}: {exc}") from None
    if not elements or elements[0][0] != "vertex":
        raise DepthfixError(f"{path} has no vertex element first")
    _, n, props = elements[0]
    if any(p[0] == "list" for p in props):
        raise DepthfixError(f"{path} has list properties on its vertices")
    names = [p[1] for p in props if len(p) == 2]
    if not {"x", "y", "z"} <= set(names):
        raise DepthfixError(f"{path} vertices lack x, y or z", hint=f"they have {', '.join(names)}")
    try:
        if fmt == "ascii":
            lines = data[start:].decode("ascii").split("\n", n)[:n]
            if len(lines) < n:
                raise ValueError(f"expected {n} vertex lines, found {len(lines)}")
            table = np.loadtxt(lines, dtype=float, ndmin=2) if n else np.zeros((0, len(names)))
            cols = [names.index(c) for c in "xyz"]
            xyz = table[:, cols]
        else:
            order = "<" if fmt == "binary_little_endian" else ">"
            dtype = np.dtype([(p[1], order + _PLY_TYPES[p[0]]) for p in props])
            if len(data) - start < n * dtype.itemsize:
                raise ValueError(f"the file is truncated: {n} vertices need {n * dtype.itemsize} bytes")
            rec = np.frombuffer(data, dtype=dtype, count=n, offset=start)
            xyz = np.column_stack([rec[c].astype(float) for c in "xyz"])
    except (KeyError, ValueError, UnicodeDecodeError) as exc:
        raise DepthfixError(f"cannot read point cloud {path}: {exc}") from None
    bad = ~np.isfinite(xyz).all(axis=1)
    if bad.any():
        raise DepthfixError(f"point cloud {path} has {int(bad.sum())} vertices with NaN or infinite coordinates",
                            hint="export invalid pixels as zeros, or drop them")
    return xyz


def find_published(path: str | Path) -> tuple[Path, Path, Path]:
    """Find the image, PLY and intrinsics of the published layout.

    Parameters
    ----------
    path : path
        A ``.ply`` file (its image is the ``.png`` or ``.jpg`` of the same
        stem, its intrinsics ``camera_matrix.json`` beside it), or a folder
        holding exactly one PLY.

    Returns
    -------
    image, ply, intrinsics : Path
    """
    path = Path(path)
    if path.is_dir():
        plys = sorted(path.glob("*.ply"))
        if len(plys) != 1:
            raise DepthfixError(f"{path} holds {len(plys)} .ply files; name the one to evaluate",
                                hint="a capture folder holds color.png, depth.png and intrinsics.json")
        path = plys[0]
    if not path.is_file():
        raise DepthfixError(f"point cloud {path} not found")
    images = [path.with_suffix(s) for s in (".png", ".jpg", ".jpeg")]
    image = next((p for p in images if p.is_file()), None)
    if image is None:
        raise DepthfixError(f"no image {path.stem}.png beside {path}", hint="pass --image")
    return image, path, path.parent / CAMERA_MATRIX_FILE


def read_published(image: str | Path, ply: str | Path, intrinsics: str | Path,
                   depth_scale: float = PUBLISHED_DEPTH_SCALE) -> Capture:
    """Read the published layout into a :class:`~depthfix.capture.Capture`.

    Parameters
    ----------
    image : path
        Colour, grayscale or IR frame (8-bit PNG or JPEG).
    ply : path
        Camera-frame point cloud; ``value / depth_scale`` is mm.
    intrinsics : path
        ``camera_matrix.json`` (or our ``intrinsics.json``).
    depth_scale : float
        PLY units per millimetre (published: 0.001, a cloud in metres).

    Returns
    -------
    Capture
        ``depth_mm`` is None; ``points_mm`` holds the valid points.

    Raises
    ------
    DepthfixError
        For missing or unreadable files, NaN coordinates, absurd intrinsics,
        or a depth scale that puts the cloud at an implausible distance.
    """
    if not (math.isfinite(depth_scale) and depth_scale > 0):
        raise DepthfixError(f"--depth-scale {depth_scale!r} must be a positive number")
    color = read_image(Path(image))
    h, w = color.shape[:2]
    intr = load_intrinsics(Path(intrinsics), width=w, height=h)
    if (intr.width, intr.height) != (w, h):
        raise DepthfixError(f"intrinsics say {intr.width}x{intr.height} but the image is {w}x{h}")
    raw = read_ply_points(ply)
    pts = raw / depth_scale
    pts = pts[pts[:, 2] > 0]
    if len(pts) == 0:
        raise DepthfixError(f"point cloud {ply} has no points in front of the camera (all zero?)",
                            hint="was the depth stream enabled?")
    median_mm = float(np.median(pts[:, 2]))
    if not 50.0 <= median_mm <= 20_000.0:
        raise DepthfixError(f"--depth-scale {depth_scale:g} puts the cloud's median depth at {median_mm:.1f} mm, "
                            "which is implausible",
                            hint="the published clouds are in metres with --depth-scale 0.001; "
                                 "a cloud in millimetres needs --depth-scale 1")
    return Capture(color=color, depth_mm=None, intrinsics=intr, truth=None, points_mm=pts, source=Path(ply))
