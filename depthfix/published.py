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

from collections.abc import Iterable
from pathlib import Path

import numpy as np

from depthfix.bounds import check_number
from depthfix.camera import load_intrinsics
from depthfix.captureformat import CAMERA_MATRIX_FILE, Capture, CaptureFiles, CaptureLayout, read_image
from depthfix.errors import DepthfixError
from depthfix.limits import DEFAULT_LIMITS, Limits

__all__ = ["PLY_TYPES", "PUBLISHED_DEPTH_SCALE", "PUBLISHED_LAYOUT", "parse_ply_header", "published_files",
           "read_ply_points", "read_published"]

PUBLISHED_DEPTH_SCALE = 0.001
"""The published code's ``depth_scale``: PLY units per millimetre (a cloud in metres)."""

_MAX_HEADER_BYTES = 64 * 1024


PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
             "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
             "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}
"""NumPy type codes of the PLY scalar types (:func:`parse_ply_header` accepts these;
:mod:`depthfix.meshrecord` reads with them too)."""

def parse_ply_header(path: Path, data: bytes, limits: Limits = DEFAULT_LIMITS
                     ) -> tuple[str, list[tuple[str, int, list[tuple[str, ...]]]], int]:
    """The format, elements and data offset of a PLY file, checked before any data is read.

    Parameters
    ----------
    path : Path
        Named in errors.
    data : bytes
        The file's content (at least its header).
    limits : Limits
        ``max_ply_vertices`` bounds every element's count.

    Returns
    -------
    format : str
        ``ascii``, ``binary_little_endian`` or ``binary_big_endian``.
    elements : list of (name, count, properties)
        ``properties`` are the words after ``property`` on each line.
    offset : int
        Where the data begins.

    Raises
    ------
    DepthfixError
        Not a PLY, a header without ``end_header``, an unknown format, an
        element count that is not a whole number of at most the limit, or a
        property of an unknown type.
    """
    end = data.find(b"end_header", 0, _MAX_HEADER_BYTES)
    if not data.startswith(b"ply") or end < 0:
        raise DepthfixError(f"{path} is not a PLY file (no 'ply' magic and 'end_header' line)",
                            hint="give the point cloud exported with the frame")
    nl = data.find(b"\n", end)
    body = len(data) if nl < 0 else nl + 1
    fmt = ""
    elements: list[tuple[str, int, list[tuple[str, ...]]]] = []
    for raw in data[:end].decode("ascii", errors="replace").splitlines():
        words = raw.split()
        if not words:
            continue
        if words[0] == "format" and len(words) >= 2:
            fmt = words[1]
        elif words[0] == "element":
            if len(words) != 3 or not words[2].isdigit():
                raise DepthfixError(f"{path}: PLY header line {raw.strip()!r} needs a name and a count of 0 or more")
            count = int(words[2])
            if count > limits.max_ply_vertices:
                raise DepthfixError(f"{path}: PLY element {words[1]} has {count:,} entries; at most "
                                    f"{limits.max_ply_vertices:,}")
            elements.append((words[1], count, []))
        elif words[0] == "property" and elements:
            prop = tuple(words[1:])
            types = prop[1:3] if prop and prop[0] == "list" else prop[:1]
            if len(prop) < (4 if prop and prop[0] == "list" else 2) or any(t not in PLY_TYPES for t in types):
                raise DepthfixError(f"{path}: PLY header line {raw.strip()!r} has an unknown property type")
            elements[-1][2].append(prop)
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise DepthfixError(f"{path} has an unknown PLY format {fmt!r}")
    return fmt, elements, body


def read_ply_points(path: str | Path) -> np.ndarray:
    r"""The vertex positions of a PLY file, ascii or binary.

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

    Examples
    --------
    >>> import tempfile
    >>> path = Path(tempfile.mkdtemp()) / "cloud.ply"
    >>> _ = path.write_text("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
    ...                     "property float z\nend_header\n0.01 0.02 0.61\n0 0 0\n", encoding="ascii")
    >>> read_ply_points(path).tolist()
    [[0.01, 0.02, 0.61], [0.0, 0.0, 0.0]]
    >>> path.write_text("ply\nformat ascii 1.0\nelement vertex -5\nend_header\n", encoding="ascii") and None
    >>> read_ply_points(path)
    Traceback (most recent call last):
    ...
    depthfix.errors.DepthfixError: ... PLY header line 'element vertex -5' needs a name and a count of 0 or more
    """
    path = Path(path)
    if not path.is_file():
        raise DepthfixError(f"point cloud {path} not found")
    try:
        with open(path, "rb") as fh:
            head = fh.read(_MAX_HEADER_BYTES)
        fmt, elements, start = parse_ply_header(path, head)
        data = path.read_bytes()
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
            dtype = np.dtype([(p[1], order + PLY_TYPES[p[0]]) for p in props])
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
    depth_scale = check_number("depth_scale", depth_scale, low=0, low_open=True,
                               hint="the published clouds are in metres: 0.001")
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
        raise DepthfixError(f"depth_scale {depth_scale:g} puts the cloud's median depth at {median_mm:.1f} mm, "
                            "which is implausible",
                            hint="the published clouds are in metres with --depth-scale 0.001; "
                                 "a cloud in millimetres needs --depth-scale 1")
    return Capture(color=color, depth_mm=None, intrinsics=intr, truth=None, points_mm=pts, source=Path(ply))


_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def _sniff(folder: Path, names: Iterable[str]) -> bool:
    names = set(names)
    return CAMERA_MATRIX_FILE in names and sum(n.lower().endswith(".ply") for n in names) == 1


def published_files(path: Path, frame: int | None = None, image: Path | None = None,
                    intrinsics: Path | None = None) -> CaptureFiles:
    """The image, PLY and ``camera_matrix.json`` of the published layout at ``path``.

    Parameters
    ----------
    path : Path
        The ``.ply`` file, or a folder holding exactly one.
    frame : None
        The layout has one frame; the argument is the registry's signature.
    image, intrinsics : Path, optional
        Override the image of the PLY's stem and ``camera_matrix.json`` beside it.

    Raises
    ------
    DepthfixError
        No or several ``.ply`` files, or no image beside it.
    """
    if path.is_dir():
        plys = sorted(p for p in path.iterdir() if p.suffix.lower() == ".ply" and p.is_file())
        if len(plys) != 1:
            raise DepthfixError(f"{path} holds {len(plys)} .ply files; name the one to evaluate",
                                hint="a capture folder holds color.png, depth.png and intrinsics.json, a "
                                     "sequence capture.json and frames/, the published layout one .ply")
        path = plys[0]
    if not path.is_file():
        raise DepthfixError(f"point cloud {path} not found")
    if image is None:
        image = next((p for p in (path.with_suffix(s) for s in _IMAGE_SUFFIXES) if p.is_file()), None)
        if image is None:
            raise DepthfixError(f"no image {path.stem}.png beside {path}", hint="pass --image")
    intr = intrinsics if intrinsics is not None else path.parent / CAMERA_MATRIX_FILE
    return CaptureFiles("published", path.parent, {"image": Path(image), "ply": path, "intrinsics": Path(intr)})


def _read(found: CaptureFiles, depth_scale: float | None) -> Capture:
    f = found.files
    return read_published(f["image"], f["ply"], f["intrinsics"],
                          PUBLISHED_DEPTH_SCALE if depth_scale is None else depth_scale)


PUBLISHED_LAYOUT = CaptureLayout("published", _sniff, published_files, _read)
"""The published layout's entry in :data:`depthfix.capture.LAYOUTS`."""
