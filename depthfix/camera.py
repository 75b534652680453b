"""Pinhole intrinsics: loading, projection and deprojection.

Pixels follow OpenCV's convention: integer coordinates are pixel centres, so
pixel ``(u, v)`` covers ``[u - 0.5, u + 0.5) x [v - 0.5, v + 0.5)``. The camera
frame is OpenCV's: x right, y down, z forward. Depth images hold z, not range.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from depthfix.errors import DepthfixError

__all__ = ["Intrinsics", "load_intrinsics"]

_REQUIRED = ("fx", "fy", "ppx", "ppy")


@dataclass(frozen=True)
class Intrinsics:
    """A pinhole camera, with the depth image's scale.

    Attributes
    ----------
    width, height : int
        Image size, pixels.
    fx, fy : float
        Focal lengths, pixels.
    ppx, ppy : float
        Principal point, pixels (OpenCV pixel-centre convention).
    depth_scale : float
        Metres per depth-image unit (RealSense: 0.001; our simulator: 0.0001).
    model : str
        Distortion model name, pyrealsense2 style (``"none"``, ``"brown_conrady"``...).
    coeffs : tuple of float
        Distortion coefficients in OpenCV order (k1, k2, p1, p2, k3).
    """

    width: int
    height: int
    fx: float
    fy: float
    ppx: float
    ppy: float
    depth_scale: float = 0.001
    model: str = "none"
    coeffs: tuple[float, ...] = field(default=(0.0, 0.0, 0.0, 0.0, 0.0))

    def __post_init__(self) -> None:
        problems = []
        for name in ("width", "height"):
            v = getattr(self, name)
            if not (isinstance(v, int | np.integer) and 0 < v <= 100_000):
                problems.append(f"{name} = {v!r} must be a positive whole number of pixels")
        for name in ("fx", "fy"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 1.0 <= v <= 1e6):
                problems.append(f"{name} = {v!r} px is absurd (expected about 300 to 3000)")
        for name, size in (("ppx", self.width), ("ppy", self.height)):
            v = getattr(self, name)
            if not (math.isfinite(v) and -0.5 <= v <= float(size) - 0.5):
                problems.append(f"{name} = {v!r} px lies outside the image")
        if not (math.isfinite(self.depth_scale) and 0 < self.depth_scale < 1):
            problems.append(f"depth_scale = {self.depth_scale!r} must be a positive number of metres per unit")
        if problems:
            raise DepthfixError("invalid intrinsics", problems=problems,
                                hint="check the intrinsics file; values are in pixels")

    @property
    def matrix(self) -> np.ndarray:
        """(3, 3) float: the camera matrix K."""
        return np.array([[self.fx, 0, self.ppx], [0, self.fy, self.ppy], [0, 0, 1]], dtype=float)

    @property
    def distortion(self) -> np.ndarray:
        """(5,) float: OpenCV distortion coefficients (zeros when ``model`` is none)."""
        if self.model in ("none", "", None):
            return np.zeros(5)
        return np.asarray(self.coeffs, dtype=float)

    def project(self, points_mm: np.ndarray) -> np.ndarray:
        """Project camera-frame points to pixels (no distortion).

        Parameters
        ----------
        points_mm : (n, 3) float, mm
            Points in the camera frame, z > 0.

        Returns
        -------
        (n, 2) float, px
        """
        p = _points(points_mm)
        return np.column_stack((self.fx * p[:, 0] / p[:, 2] + self.ppx, self.fy * p[:, 1] / p[:, 2] + self.ppy))

    def rays(self, uv: np.ndarray) -> np.ndarray:
        """Ray directions through pixels, scaled to z = 1.

        Parameters
        ----------
        uv : (n, 2) float, px

        Returns
        -------
        (n, 3) float
            ``((u - ppx) / fx, (v - ppy) / fy, 1)``.
        """
        uv = np.asarray(uv, dtype=float)
        if uv.ndim != 2 or uv.shape[1] != 2:
            raise ValueError(f"uv must have shape (n, 2), got {uv.shape}")
        return np.column_stack(((uv[:, 0] - self.ppx) / self.fx, (uv[:, 1] - self.ppy) / self.fy, np.ones(len(uv))))

    def deproject(self, depth_mm: np.ndarray) -> np.ndarray:
        """Deproject a whole depth image (paper Eq. 4).

        Parameters
        ----------
        depth_mm : (height, width) float, mm
            z per pixel; 0 or NaN means no data.

        Returns
        -------
        (height, width, 3) float, mm
            Camera-frame points; NaN where there is no data.
        """
        d = np.asarray(depth_mm, dtype=float)
        if d.shape != (self.height, self.width):
            raise DepthfixError(f"depth image is {d.shape[1]}x{d.shape[0]} but the intrinsics say "
                                f"{self.width}x{self.height}", hint="use the intrinsics of the depth stream")
        d = np.where(d > 0, d, np.nan)
        u = (np.arange(self.width) - self.ppx) / self.fx
        v = (np.arange(self.height) - self.ppy) / self.fy
        return np.stack((d * u[None, :], d * v[:, None], d), axis=-1)

    def to_json(self) -> dict[str, Any]:
        """The ``intrinsics.json`` form."""
        d = asdict(self)
        d["coeffs"] = list(self.coeffs)
        return d


def _points(points_mm: np.ndarray) -> np.ndarray:
    p = np.asarray(points_mm, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape (n, 3), got {p.shape}")
    return p


def load_intrinsics(path: str | Path, *, width: int | None = None, height: int | None = None,
                    depth_scale: float | None = None) -> Intrinsics:
    """Read ``intrinsics.json`` or the published ``camera_matrix.json``.

    Parameters
    ----------
    path : path
        The JSON file.
    width, height : int, optional
        Image size, for files that lack it (``camera_matrix.json``).
    depth_scale : float, optional
        Metres per depth unit; overrides the file's value.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DepthfixError(f"intrinsics file {path} not found") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DepthfixError(f"cannot read intrinsics {path}: {exc}", hint="it must be a JSON object") from None
    if not isinstance(data, dict):
        raise DepthfixError(f"intrinsics {path} must be a JSON object")
    missing = [k for k in _REQUIRED if k not in data]
    if missing:
        raise DepthfixError(f"intrinsics {path} lack {', '.join(missing)}",
                            hint="it needs fx, fy, ppx, ppy (pixels), width, height and depth_scale")
    w = data.get("width", width)
    h = data.get("height", height)
    if w is None or h is None:
        raise DepthfixError(f"intrinsics {path} lack width and height", hint="give the image size")
    kwargs: dict[str, Any] = {}
    try:
        for k in _REQUIRED:
            kwargs[k] = float(data[k])
        kwargs["width"], kwargs["height"] = int(w), int(h)
        scale = depth_scale if depth_scale is not None else data.get("depth_scale")
        if scale is not None:
            kwargs["depth_scale"] = float(scale)
        if "model" in data:
            kwargs["model"] = str(data["model"])
        if "coeffs" in data:
            kwargs["coeffs"] = tuple(float(c) for c in data["coeffs"])
    except (TypeError, ValueError) as exc:
        raise DepthfixError(f"intrinsics {path} have a non-numeric field: {exc}") from None
    return Intrinsics(**kwargs)
