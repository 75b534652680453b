"""The observed point cloud, addressable by pixel.

A capture folder gives an organised cloud (a depth image); the published
layout gives an unorganised list of camera-frame points. :class:`PixelCloud`
offers both through one interface, so that corners and crops work alike:

- :meth:`PixelCloud.patch` returns the camera-frame points of a pixel
  rectangle, one per pixel (NaN where there is none). For a point list the
  points are rasterised: each point goes to the pixel whose centre is nearest
  its projection, and the nearest point wins a pixel.
- :meth:`PixelCloud.points_in_rect` returns *every* point whose projection
  falls into a pixel rectangle, which is what the metrics are computed on.

Depth images are deprojected lazily, rectangle by rectangle, so that a
1280 x 720 capture never pays for a full-frame deprojection it does not need.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from depthfix.camera import Intrinsics
from depthfix.errors import DepthfixError

__all__ = ["PixelCloud", "Rect"]

Rect = tuple[int, int, int, int]
"""A pixel rectangle ``(u0, v0, u1, v1)``: columns ``u0 <= u < u1``, rows ``v0 <= v < v1``."""


@dataclass(frozen=True, eq=False)
class PixelCloud:
    """Camera-frame points with their pixels. Build with :meth:`from_depth` or :meth:`from_points`.

    Attributes
    ----------
    intrinsics : Intrinsics
    depth_mm : (h, w) float, mm, or None
        z per pixel, NaN for no data (organised clouds).
    points_mm : (n, 3) float, mm, or None
        Camera-frame points (unorganised clouds).
    pixels : (n, 2) int, or None
        Column and row of the pixel nearest each point's projection.
    raster_mm : (h, w, 3) float, mm, or None
        The nearest point per pixel (unorganised clouds), NaN elsewhere.
    """

    intrinsics: Intrinsics
    depth_mm: np.ndarray | None = field(default=None, repr=False)
    points_mm: np.ndarray | None = field(default=None, repr=False)
    pixels: np.ndarray | None = field(default=None, repr=False)
    raster_mm: np.ndarray | None = field(default=None, repr=False)

    @classmethod
    def from_depth(cls, depth_mm: np.ndarray, intrinsics: Intrinsics) -> PixelCloud:
        """Wrap a depth image.

        A float64 image whose pixels are all positive or NaN (what
        :func:`depthfix.capture.depth_to_mm` gives) is wrapped as it is, not
        copied: the cloud reads it, and so must every later user.

        Parameters
        ----------
        depth_mm : (h, w) float, mm
            z per pixel; 0 or NaN for no data.
        intrinsics : Intrinsics
        """
        d = np.asarray(depth_mm, dtype=float)
        if d.shape != (intrinsics.height, intrinsics.width):
            raise DepthfixError(f"depth image is {d.shape[1]}x{d.shape[0]} but the intrinsics say "
                                f"{intrinsics.width}x{intrinsics.height}")
        if not (d.size and np.fmin.reduce(d, axis=None) > 0):  # the NaN-ignoring minimum: a tenth of the where
            d = np.where(d > 0, d, np.nan)
        return cls(intrinsics=intrinsics, depth_mm=d)

    @classmethod
    def from_points(cls, points_mm: np.ndarray, intrinsics: Intrinsics) -> PixelCloud:
        """Wrap an unorganised camera-frame cloud, rasterising it for pixel access.

        Parameters
        ----------
        points_mm : (n, 3) float, mm
            Finite camera-frame points; points with z <= 0 are dropped.
        intrinsics : Intrinsics
        """
        p = np.asarray(points_mm, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"points_mm must have shape (n, 3), got {p.shape}")
        p = p[np.isfinite(p).all(axis=1) & (p[:, 2] > 0)]
        uv = intrinsics.project(p) if len(p) else np.zeros((0, 2))
        pix = np.rint(uv).astype(np.int64)
        w, h = intrinsics.width, intrinsics.height
        inside = (pix[:, 0] >= 0) & (pix[:, 0] < w) & (pix[:, 1] >= 0) & (pix[:, 1] < h)
        raster = np.full((h, w, 3), np.nan)
        idx = np.flatnonzero(inside)
        if len(idx):
            flat = pix[idx, 1] * w + pix[idx, 0]
            # nearest point per pixel: sort by z descending so the nearest is written last
            order = np.argsort(-p[idx, 2], kind="stable")
            raster.reshape(-1, 3)[flat[order]] = np.take(p, idx[order], axis=0)
        return cls(intrinsics=intrinsics, points_mm=p, pixels=pix, raster_mm=raster)

    @property
    def organised(self) -> bool:
        """Whether the cloud is a depth image."""
        return self.depth_mm is not None

    @property
    def size(self) -> tuple[int, int]:
        """Image width and height, px."""
        return self.intrinsics.width, self.intrinsics.height

    def valid_count(self) -> int:
        """Number of points (valid depth pixels for a depth image)."""
        if self.depth_mm is not None:
            return int(np.count_nonzero(np.isfinite(self.depth_mm)))
        assert self.points_mm is not None
        return len(self.points_mm)

    def clip(self, rect: Rect) -> Rect:
        """``rect`` clipped to the image."""
        w, h = self.size
        u0, v0, u1, v1 = rect
        return max(0, u0), max(0, v0), min(w, u1), min(h, v1)

    def patch(self, rect: Rect) -> np.ndarray:
        """One camera-frame point per pixel of ``rect`` (clipped to the image).

        Returns
        -------
        (v1 - v0, u1 - u0, 3) float, mm
            NaN where there is no data.
        """
        u0, v0, u1, v1 = self.clip(rect)
        if u1 <= u0 or v1 <= v0:
            return np.zeros((0, 0, 3))
        if self.raster_mm is not None:
            return self.raster_mm[v0:v1, u0:u1]
        assert self.depth_mm is not None
        k = self.intrinsics
        d = self.depth_mm[v0:v1, u0:u1]
        if k.distorted:  # through the lens: the cached rays of the pixel centres
            return d[:, :, None] * k.ray_map()[v0:v1, u0:u1]
        x = (np.arange(u0, u1) - k.ppx) / k.fx
        y = (np.arange(v0, v1) - k.ppy) / k.fy
        return np.stack((d * x[None, :], d * y[:, None], d), axis=-1)

    def points_at(self, pixels: np.ndarray) -> np.ndarray:
        """The camera-frame point of each pixel (NaN where there is none).

        Parameters
        ----------
        pixels : (n, 2) int
            Columns and rows inside the image.

        Returns
        -------
        (n, 3) float, mm
            As :meth:`patch` gives them, one per pixel.

        Examples
        --------
        >>> from depthfix.camera import Intrinsics
        >>> k = Intrinsics(width=4, height=3, fx=500.0, fy=500.0, ppx=1.5, ppy=1.0)
        >>> cloud = PixelCloud.from_depth(np.full((3, 4), 600.0), k)
        >>> cloud.points_at(np.array([[3, 2], [0, 0]])).tolist()
        [[1.8, 1.2, 600.0], [-1.8, -1.2, 600.0]]
        """
        pix = np.asarray(pixels, dtype=np.int64).reshape(-1, 2)
        u, v = pix[:, 0], pix[:, 1]
        w, h = self.size
        if len(pix) and (u.min() < 0 or v.min() < 0 or u.max() >= w or v.max() >= h):
            raise ValueError("pixels must lie inside the image")
        if self.raster_mm is not None:
            return self.raster_mm[v, u]
        assert self.depth_mm is not None
        return _deproject(self.intrinsics, u, v, self.depth_mm[v, u])

    def points_in_rect(self, rect: Rect | None) -> tuple[np.ndarray, np.ndarray]:
        """Every valid point whose pixel lies in ``rect`` (``None``: all points).

        Returns
        -------
        points_mm : (n, 3) float, mm
            Camera-frame points.
        pixels : (n, 2) int
            Their pixel columns and rows (may lie outside the image for an
            unorganised cloud).
        """
        if self.depth_mm is not None:
            w, h = self.size
            u0, v0, u1, v1 = self.clip(rect if rect is not None else (0, 0, w, h))
            if u1 <= u0 or v1 <= v0:
                return np.zeros((0, 3)), np.zeros((0, 2), dtype=np.int64)
            d = self.depth_mm[v0:v1, u0:u1]
            vv, uu = np.nonzero(np.isfinite(d))
            z = d[vv, uu]
            u = uu + u0
            v = vv + v0
            return _deproject(self.intrinsics, u, v, z), np.column_stack((u, v)).astype(np.int64)
        assert self.points_mm is not None and self.pixels is not None
        if rect is None:
            return self.points_mm, self.pixels
        u0, v0, u1, v1 = rect
        pu, pv = self.pixels[:, 0], self.pixels[:, 1]
        m = (pu >= u0) & (pu < u1) & (pv >= v0) & (pv < v1)
        return np.compress(m, self.points_mm, axis=0), np.compress(m, self.pixels, axis=0)


def _deproject(k: Intrinsics, u: np.ndarray, v: np.ndarray, z: np.ndarray) -> np.ndarray:
    """(n, 3) camera-frame points of pixel centres ``u, v`` at depth ``z`` (mm), through the lens."""
    if k.distorted:
        return np.take(k.ray_map().reshape(-1, 3), v * k.width + u, axis=0) * z[:, None]  # rows, fast
    return np.column_stack(((u - k.ppx) / k.fx * z, (v - k.ppy) / k.fy * z, z))
