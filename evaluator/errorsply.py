"""``errors.ply``: the cropped, registered cloud coloured by its signed error.

A binary little-endian PLY with one vertex per cropped point:

``x, y, z`` (float)
    Fixture-frame position in metres (depthfix writes metres in PLY outputs).
``red, green, blue`` (uchar)
    A diverging colour map of the signed error, blue (behind the surface)
    through white to red (in front of it), saturating at +-``limit_mm``.
``scalar_signed_error_mm`` (float)
    The signed distance to the reference mesh, mm. CloudCompare loads
    ``scalar_*`` properties as scalar fields.
``scalar_feature`` (int)
    The face label of the closest face (see ``fixture.json`` features).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from depthfix.errors import DepthfixError

__all__ = ["diverging_colors", "read_errors_ply", "write_errors_ply"]

# ColorBrewer RdBu (11 classes), from blue (negative) to red (positive)
_RDBU = np.array([
    (5, 48, 97), (33, 102, 172), (67, 147, 195), (146, 197, 222), (209, 229, 240), (247, 247, 247),
    (253, 219, 199), (244, 165, 130), (214, 96, 77), (178, 24, 43), (103, 0, 31)], dtype=float)

_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"),
                   ("scalar_signed_error_mm", "<f4"), ("scalar_feature", "<i4")])
_PLY_TYPES = (("x", "float"), ("y", "float"), ("z", "float"), ("red", "uchar"), ("green", "uchar"),
              ("blue", "uchar"), ("scalar_signed_error_mm", "float"), ("scalar_feature", "int"))


def diverging_colors(values: np.ndarray, limit: float) -> np.ndarray:
    """Map values to a blue-white-red colour map symmetric about 0.

    Parameters
    ----------
    values : (n,) float
    limit : float
        Values at or beyond +-limit take the end colours; > 0.

    Returns
    -------
    (n, 3) uint8 RGB
    """
    if not limit > 0:
        raise ValueError("limit must be positive")
    x = np.clip((np.asarray(values, float) / limit + 1.0) / 2.0, 0.0, 1.0) * (len(_RDBU) - 1)
    i = np.minimum(np.floor(x).astype(int), len(_RDBU) - 2)
    f = (x - i)[:, None]
    rgb = _RDBU[i] * (1 - f) + _RDBU[i + 1] * f
    return np.rint(rgb).astype(np.uint8)


def write_errors_ply(path: Path, points_mm: np.ndarray, signed_mm: np.ndarray, labels: np.ndarray,
                     limit_mm: float) -> None:
    """Write ``errors.ply``.

    Parameters
    ----------
    path : Path
        Destination (inside a temporary output folder).
    points_mm : (n, 3) float, mm
        Fixture-frame points.
    signed_mm : (n,) float, mm
    labels : (n,) int
    limit_mm : float, mm
        Saturation of the colour map.
    """
    p = np.asarray(points_mm, float)
    n = len(p)
    if p.shape != (n, 3) or np.shape(signed_mm) != (n,) or np.shape(labels) != (n,):
        raise ValueError("points_mm (n, 3), signed_mm (n,) and labels (n,) must agree")
    rec = np.empty(n, dtype=_DTYPE)
    rec["x"], rec["y"], rec["z"] = (p / 1000.0).T
    rgb = diverging_colors(signed_mm, limit_mm) if n else np.zeros((0, 3), np.uint8)
    rec["red"], rec["green"], rec["blue"] = rgb.T
    rec["scalar_signed_error_mm"] = signed_mm
    rec["scalar_feature"] = labels
    header = ["ply", "format binary_little_endian 1.0",
              "comment depthfix errors.ply: fixture frame, metres; signed error in mm (+ = in front)",
              f"comment colour map: RdBu, saturating at +-{limit_mm:g} mm",
              f"element vertex {n}"]
    header += [f"property {kind} {name}" for name, kind in _PLY_TYPES]
    header.append("end_header")
    with open(path, "wb") as fh:
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        fh.write(rec.tobytes())


def read_errors_ply(path: Path) -> np.ndarray:
    """Read an ``errors.ply`` written by :func:`write_errors_ply`.

    Returns
    -------
    structured array
        Fields ``x, y, z`` (m), ``red, green, blue``,
        ``scalar_signed_error_mm``, ``scalar_feature``.
    """
    data = Path(path).read_bytes()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise DepthfixError(f"{path} is not an errors.ply file")
    header = data[:end].decode("ascii").splitlines()
    n = next(int(line.split()[2]) for line in header if line.startswith("element vertex"))
    body = data[end + len(b"end_header\n"):]
    if len(body) != n * _DTYPE.itemsize:
        raise DepthfixError(f"{path} is truncated")
    return np.frombuffer(body, dtype=_DTYPE, count=n)
