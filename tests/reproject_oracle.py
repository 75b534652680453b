"""The vectorised ``nearest`` rule that ``depthfix.sources.align.reproject`` replaced, kept as the oracle of
its compiled passes (``tests/test_reproject.py`` checks that both give the same images).

This is ``depthfix/reproject.py`` (now ``sources/align/reproject.py``) as merged before the compiled passes
(h-ros, commit f945aba), the ``rs_align`` rule removed; it is slow (0.6 s a 1280 x 720 frame) and is not used
by depthfix itself.
"""

from __future__ import annotations

import math

import numpy as np

from depthfix.camera import Intrinsics
from depthfix.pose import Pose
from depthfix.sources.align.reproject import ReprojectParams

_MAX_BLOCK = 9  # target pixels per axis one sample may fill (a 9x magnification)
_MARGIN_PX = 0.05  # a sample's cell grows by this much, so cells meet despite rounding
_UNITS_MAX = np.iinfo(np.uint16).max


def _grid(width: int, height: int, offset: float = 0.0) -> np.ndarray:
    u, v = np.meshgrid(np.arange(width, dtype=float) + offset, np.arange(height, dtype=float) + offset)
    return np.column_stack((u.ravel(), v.ravel()))


_PLANE_FIT_SIGMAS = 2.0  # planar: the tangent plane's RMS residual at 8 neighbours below 2 x the frame's median
_LS_SLOPE = np.array([-2, -1, 0, 1, 2], np.float32) / np.float32(10.0)  # least-squares slope over 5 pixels
_LS_MEAN = np.full(5, 0.2, np.float32)
_LS_ONES = np.ones(5, np.float32)


def _pair_noise(d: np.ndarray, inv: np.ndarray, axis: int) -> float:
    """Relative noise of a neighbour difference of inverse depth, robustly from the second differences.

    On smooth surfaces the second difference is noise alone, sqrt(3) times a
    neighbour difference's; its median absolute value x 1.4826 estimates it.
    """
    dd = np.diff(d, axis=axis)
    base = inv[:, 1:-1] if axis == 1 else inv[1:-1]
    rel = np.abs(dd[::3, ::3] / base[::3, ::3]).ravel()
    rel = rel[np.isfinite(rel)]
    if rel.size < 100:
        return 0.0
    return float(1.4826 * np.median(rel) / math.sqrt(3.0))


def _filter(img: np.ndarray, kx: np.ndarray, ky: np.ndarray) -> np.ndarray:
    """Separable correlation of a float32 image (zero outside), OpenCV's sepFilter2D."""
    import cv2

    return cv2.sepFilter2D(np.ascontiguousarray(img, np.float32), cv2.CV_32F, kx, ky, borderType=cv2.BORDER_CONSTANT)


def _rigid(R: np.ndarray, t: np.ndarray, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """(n, 3) ``R @ p + t`` of points given by their coordinates, without a slow (n, 3) @ (3, 3) product."""
    out = np.empty((len(x), 3))
    for i in range(3):
        out[:, i] = R[i, 0] * x + R[i, 1] * y + R[i, 2] * z + t[i]
    return out


def _shift(a: np.ndarray, axis: int, k: int) -> np.ndarray:
    """``out[i] = a[i - k]`` along ``axis`` (NaN where that falls outside)."""
    out = np.full_like(a, np.nan)
    n = a.shape[axis]
    src = [slice(None)] * a.ndim
    dst = [slice(None)] * a.ndim
    if k >= 0:
        src[axis], dst[axis] = slice(0, n - k), slice(k, n)
    else:
        src[axis], dst[axis] = slice(-k, n), slice(0, n + k)
    out[tuple(dst)] = a[tuple(src)]
    return out


def _ray_steps(rays: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Forward, backward and central differences of a (h, w, 2) ray table along ``axis`` (NaN past the edge)."""
    d = np.diff(rays, axis=axis)
    fwd = np.full_like(rays, np.nan)
    back = np.full_like(rays, np.nan)
    if axis == 1:
        fwd[:, :-1], back[:, 1:] = d, d
    else:
        fwd[:-1], back[1:] = d, d
    return fwd, back, (fwd + back) * np.float32(0.5)


class OracleReprojector:
    """The old ``DepthReprojector`` (``nearest`` only): same parameters, same output."""

    def __init__(self, depth_intrinsics: Intrinsics, target_intrinsics: Intrinsics, color_from_depth: Pose,
                 params: ReprojectParams | None = None, *, output_depth_scale: float | None = None) -> None:
        self.depth_intrinsics = depth_intrinsics
        self.target_intrinsics = target_intrinsics
        self.color_from_depth = color_from_depth
        self.params = params or ReprojectParams()
        self.output_depth_scale = float(output_depth_scale or depth_intrinsics.depth_scale)
        kd, kt = depth_intrinsics, target_intrinsics
        self._rays = kd.normalized(_grid(kd.width, kd.height)).reshape(kd.height, kd.width, 2)
        self._target_rays = kt.normalized(_grid(kt.width, kt.height)).reshape(kt.height, kt.width, 2)
        self._rays32 = self._rays.astype(np.float32)
        self._ray_steps = {axis: _ray_steps(self._rays32, axis) for axis in (1, 0)}
        self._ray_ls = {axis: tuple(_filter(self._rays32[..., c], *((_LS_SLOPE, _LS_MEAN) if axis == 1 else
                                                                    (_LS_MEAN, _LS_SLOPE))) for c in (0, 1))
                        for axis in (1, 0)}
        self._ray_wide = {axis: (_shift(self._rays32, axis, -2) - _shift(self._rays32, axis, 2)) * np.float32(0.25)
                          for axis in (1, 0)}
        self._target_rx = np.ascontiguousarray(self._target_rays[..., 0].ravel(), np.float32)
        self._target_ry = np.ascontiguousarray(self._target_rays[..., 1].ravel(), np.float32)

    def __call__(self, depth: np.ndarray) -> np.ndarray:
        """Align one (h, w) uint16 depth image; (H, W) uint16 out."""
        return self._nearest(np.asarray(depth))

    # -- the nearest-sample rule -------------------------------------------------------------
    def _planes(self, depth: np.ndarray) -> np.ndarray:
        """(h, w, 3) float32 tangent planes ``(a, b, c)`` in the depth frame, ``1/z = a x + b y + c``.

        ``(x, y)`` is a pixel's normalised ray, so the plane is
        ``a X + b Y + c Z = 1``. Along each image axis the inverse depth's
        change is the central difference over two pixels each way when all
        four lie on the same surface as the pixel (a step below
        ``edge_angle_deg``), else over one pixel each way, else one-sided;
        NaN where no neighbour does.
        """
        h, w = depth.shape
        inv = np.full(depth.shape, np.nan, np.float32)
        ok = depth > 0
        inv[ok] = np.float32(1.0 / (self.depth_intrinsics.depth_scale * 1000.0)) / depth[ok].astype(np.float32)
        slope = math.tan(math.radians(self.params.edge_angle_deg))
        kd = self.depth_intrinsics
        diffs = []
        self._same = {}
        for axis in (1, 0):
            # |d(1/z)| = |dz| / z^2 and a step of slope * z / f in z: slope / (f z) in inverse depth
            d = np.diff(inv, axis=axis)
            # ... or four times the depth noise between neighbours, if more (from the second differences' MAD)
            pair = _pair_noise(d, inv, axis)
            tol = np.float32(max(slope / (kd.fx if axis == 1 else kd.fy), 4.0 * pair)) * inv
            tol_pair = tol[:, :-1] if axis == 1 else tol[:-1]
            self._same[axis] = np.abs(d) <= tol_pair  # pixel i and i + 1 lie on the same surface
            fwd = np.full((h, w), np.nan, np.float32)
            back = np.full((h, w), np.nan, np.float32)
            if axis == 1:
                fwd[:, :-1], back[:, 1:] = d, d
            else:
                fwd[:-1], back[1:] = d, d
            ok_f = np.abs(fwd) <= tol
            ok_b = np.abs(back) <= tol
            both = ok_f & ok_b
            rf, rb, rc = self._ray_steps[axis]
            dw = np.where(both, (fwd + back) * np.float32(0.5), np.where(ok_f, fwd, back))
            dw[~(ok_f | ok_b)] = np.nan
            dx = np.where(both, rc[..., 0], np.where(ok_f, rf[..., 0], rb[..., 0]))
            dy = np.where(both, rc[..., 1], np.where(ok_f, rf[..., 1], rb[..., 1]))
            # Two neighbours each way on the same surface: the +-2 central difference, half the noise.
            fwd1, back1 = _shift(fwd, axis, -1), _shift(back, axis, 1)
            wide = both & (np.abs(fwd1) <= tol) & (np.abs(back1) <= tol)
            dw = np.where(wide, (fwd + back + fwd1 + back1) * np.float32(0.25), dw)
            rw = self._ray_wide[axis]
            dx = np.where(wide, rw[..., 0], dx)
            dy = np.where(wide, rw[..., 1], dy)
            diffs.append((dw, dx, dy))
        (wu, xu, yu), (wv, xv, yv) = diffs
        # Where a whole 5 x 5 window lies on one surface: least-squares slopes over it (a fifth of the
        # noise of a 1-pixel central difference, so the camera's noise passes through almost unchanged).
        clean = self._clean_windows(inv, ok)
        if clean.any():
            inv0 = np.where(ok, inv, np.float32(0))
            for axis, (dw, dx, dy) in ((1, diffs[0]), (0, diffs[1])):
                kx, ky = (_LS_SLOPE, _LS_MEAN) if axis == 1 else (_LS_MEAN, _LS_SLOPE)
                slope = _filter(inv0, kx, ky)
                rx, ry = self._ray_ls[axis]
                dw[clean], dx[clean], dy[clean] = slope[clean], rx[clean], ry[clean]
            (wu, xu, yu), (wv, xv, yv) = diffs

        det = xu * yv - yu * xv
        a = (wu * yv - yu * wv) / det
        b = (xu * wv - wu * xv) / det
        rays = self._rays32
        c = inv - a * rays[..., 0] - b * rays[..., 1]
        planes = np.dstack((a, b, c))
        if clean.any():
            # A window the plane does not fit (an edge within the noise, a tight curve) gets no correction: the
            # nearest sample's own depth is the better estimate there. The fit is judged by the plane's
            # prediction at the eight neighbours along the axes, through their rays (exact for a plane under
            # any lens), against the frame's own median.
            ss = np.zeros(depth.shape, np.float32)
            for axis in (1, 0):
                for k in (-2, -1, 1, 2):
                    nb_inv, nb_x, nb_y = (_shift(x, axis, k) for x in (inv, rays[..., 0], rays[..., 1]))
                    ss += np.nan_to_num((nb_inv - (a * nb_x + b * nb_y + c)) ** 2)
            rms_rel = np.sqrt(ss / np.float32(8.0)) / np.where(ok, inv, np.float32(1))
            typical = float(np.median(rms_rel[clean][::7])) if clean.sum() > 700 else 0.0
            unit_rel = (kd.depth_scale * 1000.0) * inv
            limit = np.float32(_PLANE_FIT_SIGMAS) * np.maximum(np.float32(typical), unit_rel)
            planes[clean & (rms_rel > limit)] = np.nan
        return planes

    def _clean_windows(self, inv: np.ndarray, ok: np.ndarray) -> np.ndarray:
        """(h, w) bool: the 5 x 5 window around the pixel is all valid, with no pair of neighbours across an edge."""
        good = ok.copy()
        for axis in (1, 0):
            same = self._same[axis]
            if axis == 1:
                good[:, :-1] &= same
                good[:, 1:] &= same
            else:
                good[:-1] &= same
                good[1:] &= same
        # 25 good pixels (zero outside the image): the window is inside, valid and free of edges
        return _filter(good.astype(np.float32), _LS_ONES, _LS_ONES) > 24.5

    def _nearest(self, depth: np.ndarray) -> np.ndarray:
        kt, p = self.target_intrinsics, self.params
        R = self.color_from_depth.R_camera_from_fixture
        t = self.color_from_depth.t_camera_from_fixture_mm
        flat_idx = np.flatnonzero(depth > 0)
        rows, cols = np.divmod(flat_idx, depth.shape[1])
        z = depth.ravel()[flat_idx] * (self.depth_intrinsics.depth_scale * 1000.0)
        rays = self._rays.reshape(-1, 2)
        Q = _rigid(R, t, rays[flat_idx, 0] * z, rays[flat_idx, 1] * z, z)
        front = Q[:, 2] > 0
        if not front.all():
            rows, cols, Q = rows[front], cols[front], Q[front]
        uv = kt.project_normalized(Q[:, :2] / Q[:, 2:3]).astype(np.float32)
        # Each sample's plane in the target frame, 1/z = A x + B y + C over the target's normalised rays:
        # n . X_depth = 1 with X_depth = R^T (X - t) gives (R n) . X = 1 + (R n) . t.
        pl = self._planes(depth).reshape(-1, 3)[flat_idx[front] if not front.all() else flat_idx]
        n_t = _rigid(R, np.zeros(3), pl[:, 0].astype(np.float64), pl[:, 1].astype(np.float64),
                     pl[:, 2].astype(np.float64))
        with np.errstate(divide="ignore", invalid="ignore"):
            plane = n_t / (1.0 + n_t[:, 0] * t[0] + n_t[:, 1] * t[1] + n_t[:, 2] * t[2])[:, None]
        flat = ~np.isfinite(plane).all(axis=1)
        plane[flat] = 0.0
        plane[flat, 2] = 1.0 / Q[flat, 2]
        r_minus, r_plus = self._radius(depth.shape, rows, cols, uv)
        ux, uy = uv[:, 0], uv[:, 1]
        lox = np.maximum(np.floor(ux - r_minus[:, 0]).astype(np.int32) + 1, 0)
        loy = np.maximum(np.floor(uy - r_minus[:, 1]).astype(np.int32) + 1, 0)
        nx = np.maximum(np.minimum(np.ceil(ux + r_plus[:, 0]).astype(np.int32) - 1, kt.width - 1) - lox + 1, 0)
        ny = np.maximum(np.minimum(np.ceil(uy + r_plus[:, 1]).astype(np.int32) - 1, kt.height - 1) - loy + 1, 0)
        pa, pb, pc = (np.ascontiguousarray(plane[:, i], np.float32) for i in range(3))
        zq_all = Q[:, 2].astype(np.float32)
        parts = []
        col = np.flatnonzero((nx > 0) & (ny > 0))  # the samples that fill a target column a pixels to the right
        a = 0
        while col.size:
            s = col
            b = 0
            while s.size:  # ... and b pixels down: each pass handles only the samples that reach that far
                tx, ty = lox[s] + a, loy[s] + b
                parts.append((s, tx, ty, np.maximum(np.abs(tx - ux[s]), np.abs(ty - uy[s]))))
                b += 1
                s = s[ny[s] > b]
            a += 1
            col = col[nx[col] > a]
        if not parts:
            return np.zeros((kt.height, kt.width), np.uint16)
        sample, tx, ty, dist = (np.concatenate(x) for x in zip(*parts, strict=True))
        target = ty * kt.width + tx
        rx = self._target_rx[target]
        ry = self._target_ry[target]
        inv = pa[sample] * rx + pb[sample] * ry + pc[sample]
        zq = zq_all[sample]
        with np.errstate(divide="ignore", invalid="ignore"):
            zc = np.float32(1.0) / inv
        # No correction beyond the steepest surface's change over the distance (in depth pixels, plus one).
        slope = math.tan(math.radians(p.edge_angle_deg))
        kd = self.depth_intrinsics
        per_px = np.float32(slope * 2.0 / min(kd.fx, kd.fy))
        cap = per_px * zq * (np.float32(1.0) + dist * np.float32(min(kd.fx, kd.fy) / min(kt.fx, kt.fy)))
        zc = np.where(np.abs(zc - zq) <= cap, zc, zq)
        size = kt.width * kt.height
        zmin = np.full(size, np.inf, np.float32)
        np.minimum.at(zmin, target, zc)
        keep = zc <= zmin[target] * np.float32(1.0 + p.occlusion_fraction)
        target, zc, dist = target[keep], zc[keep], dist[keep]
        dmin = np.full(size, np.inf)  # float64: the old float32 buffer lost winners whose distance is no float32
        np.minimum.at(dmin, target, dist)
        win = dist == dmin[target]
        return self._quantise(target[win], zc[win], size)

    def _radius(self, shape: tuple[int, int], rows: np.ndarray, cols: np.ndarray,
                uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """How far each sample's cell reaches, in target pixels: ``(toward -x/-y, toward +x/+y)``, each (n, 2).

        Toward each neighbouring sample on the same surface, half the
        distance to its projection (the cells of neighbours then meet; past
        the image's border, the cell is mirrored); toward a depth edge or a
        hole, only a small margin, so a
        sample is never spread over target pixels that may see past the edge
        (they stay empty rather than wrong). A sample with no neighbour along
        an axis keeps the frame's median reach on both sides.
        """
        n = len(uv)
        minus = np.zeros((n, 2), np.float32)
        plus = np.zeros((n, 2), np.float32)
        for ch in (0, 1):
            g = np.full(shape, np.nan, np.float32)
            g[rows, cols] = uv[:, ch]
            for axis in (1, 0):
                d = np.where(self._same[axis], np.diff(g, axis=axis), np.float32(np.nan))  # g[i+1] - g[i]
                fwd = np.full(shape, np.nan, np.float32)  # offset of the next neighbour
                back = np.full(shape, np.nan, np.float32)  # offset of the previous neighbour
                if axis == 1:  # past the image's border the surface is taken to go on: the cell is mirrored
                    fwd[:, :-1], back[:, 1:] = d, -d
                    fwd[:, -1], back[:, 0] = -back[:, -1], -fwd[:, 0]
                else:
                    fwd[:-1], back[1:] = d, -d
                    fwd[-1], back[0] = -back[-1], -fwd[0]
                f, b = np.nan_to_num(fwd[rows, cols]), np.nan_to_num(back[rows, cols])
                half = np.float32(0.5)
                plus[:, ch] += half * np.maximum(np.maximum(f, b), 0)
                minus[:, ch] += half * np.maximum(np.maximum(-f, -b), 0)
        alone = (plus == 0) & (minus == 0)
        if alone.any():
            both = (plus > 0) & (minus > 0)
            med = np.array([np.median((plus + minus)[both[:, c], c]) / 2 if both[:, c].any() else 0.5
                            for c in (0, 1)], np.float32)
            plus = np.where(alone, med[None, :], plus)
            minus = np.where(alone, med[None, :], minus)
        cap = np.float32(_MAX_BLOCK / 2.0)
        return np.minimum(minus + np.float32(_MARGIN_PX), cap), np.minimum(plus + np.float32(_MARGIN_PX), cap)

    def _quantise(self, target: np.ndarray, z_mm: np.ndarray, size: int) -> np.ndarray:
        kt = self.target_intrinsics
        units = np.rint(z_mm / (self.output_depth_scale * 1000.0))
        units = np.where((units >= 1) & (units <= _UNITS_MAX), units, 0)
        out = np.zeros(size, np.uint16)
        out[target] = units.astype(np.uint16)
        return out.reshape(kt.height, kt.width)

