"""Tangent planes of a depth image, and which neighbouring pixels share a surface.

For :mod:`depthfix.sources.align.reproject`.

Each valid pixel gets the plane ``1/z = a x + b y + c`` of its surface, over
the depth camera's normalised rays ``(x, y)`` (so ``a X + b Y + c Z = 1`` in
the camera frame). Along each image axis the inverse depth's change is:

- where the whole 5 x 5 window around the pixel is valid and free of depth
  edges (*clean*), the least-squares slope over the window (a fifth of the
  noise of a one-pixel difference, so the camera's noise passes through a
  reprojection almost unchanged);
- else the central difference over two pixels each way when all four lie on
  the pixel's surface, else over one pixel each way, else one-sided; NaN
  where no neighbour does.

Two neighbours lie on one surface when their inverse depths differ by less
than a step that implies a surface turned more than ``edge_angle_deg`` from
facing the camera, or four times the frame's neighbour noise if more (from
the second differences' median absolute value). A clean window whose plane
does not fit (an edge within the noise, a tight curve) gets no plane: its
residual RMS at the eight neighbours along the axes, through their own rays
(exact for a plane under any lens model), exceeds twice the frame's median.

The per-pixel passes are compiled with numba (single-threaded); the 5 x 5
least-squares slopes are OpenCV's ``sepFilter2D``; the frame's medians are
:func:`~depthfix.sources.align.medians.median32`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np

from depthfix.sources.align.medians import median32

__all__ = ["Surfaces", "TangentTables", "tangent_planes", "tangent_tables"]

PLANE_FIT_SIGMAS = 2.0  # a clean window's plane fits when its RMS residual is below 2 x the frame's median
_LS_SLOPE = np.array([-2, -1, 0, 1, 2], np.float32) / np.float32(10.0)  # least-squares slope over 5 pixels
_LS_MEAN = np.full(5, 0.2, np.float32)
_F32_MAX = np.float32(np.finfo(np.float32).max)
_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}


def _filter(img: np.ndarray, kx: np.ndarray, ky: np.ndarray) -> np.ndarray:
    """Separable correlation of a float32 image (zero outside), OpenCV's sepFilter2D."""
    import cv2

    return cv2.sepFilter2D(np.ascontiguousarray(img, np.float32), cv2.CV_32F, kx, ky, borderType=cv2.BORDER_CONSTANT)


@dataclass(frozen=True, eq=False)
class TangentTables:
    """What the tangent planes need of the depth camera alone, computed once.

    Attributes
    ----------
    rx, ry : (h, w) float32
        The normalised rays of the pixel centres (through the lens model).
    ls : (4, h, w) float32
        The 5 x 5 least-squares slopes of ``rx`` and ``ry`` along u, then along v.
    focal_px : (2,) float
        ``fx``, ``fy``.
    unit_mm : float
        The depth unit, mm.
    """

    rx: np.ndarray = field(repr=False)
    ry: np.ndarray = field(repr=False)
    ls: np.ndarray = field(repr=False)
    focal_px: tuple[float, float]
    unit_mm: float


def tangent_tables(rays: np.ndarray, fx: float, fy: float, unit_mm: float) -> TangentTables:
    """The tables of a depth camera.

    Parameters
    ----------
    rays : (h, w, 2) float
        Normalised rays of the pixel centres.
    fx, fy : float, px
    unit_mm : float, mm
        One depth unit.

    Returns
    -------
    TangentTables
    """
    r32 = rays.astype(np.float32)
    rx, ry = np.ascontiguousarray(r32[..., 0]), np.ascontiguousarray(r32[..., 1])
    ls = np.stack([_filter(c, *k) for k in ((_LS_SLOPE, _LS_MEAN), (_LS_MEAN, _LS_SLOPE)) for c in (rx, ry)])
    return TangentTables(rx, ry, ls, (float(fx), float(fy)), float(unit_mm))


@dataclass(frozen=True, eq=False)
class Surfaces:
    """One frame's tangent planes and surface neighbours.

    Attributes
    ----------
    planes : (3, h, w) float32
        ``A``, ``B``, ``C`` of each pixel's plane in the target camera,
        ``1/z = A x + B y + C`` over the target's normalised coordinates (z
        in mm); NaN where the pixel has none (no valid neighbour, a clean
        window the plane does not fit, or a plane through the target's
        centre).
    same_u : (h, w) bool
        Pixel ``(i, j)`` and ``(i, j + 1)`` lie on one surface (False in the last column).
    same_v : (h, w) bool
        Pixel ``(i, j)`` and ``(i + 1, j)`` lie on one surface (False in the last row).
    """

    planes: np.ndarray = field(repr=False)
    same_u: np.ndarray = field(repr=False)
    same_v: np.ndarray = field(repr=False)


# -- the passes ---------------------------------------------------------------------------------------------

@numba.njit(**_JIT)
def _inverse(depth: np.ndarray, c0: np.float32) -> tuple[np.ndarray, np.ndarray]:
    """Inverse depth (1/mm, NaN where 0) and the same with 0 for no data."""
    h, w = depth.shape
    inv = np.empty((h, w), np.float32)
    inv0 = np.empty((h, w), np.float32)
    for i in range(h):
        for j in range(w):
            d = depth[i, j]
            if d > 0:
                x = c0 / np.float32(d)
                inv[i, j] = x
                inv0[i, j] = x
            else:
                inv[i, j] = np.nan
                inv0[i, j] = 0
    return inv, inv0


@numba.njit(**_JIT)
def _second_differences(inv: np.ndarray, axis: int) -> np.ndarray:
    """``|second difference / centre|`` along ``axis`` on every third row and column, the finite ones."""
    h, w = inv.shape
    out = np.empty(((h + 2) // 3) * ((w + 2) // 3), np.float32)
    n = 0
    for i in range(0, h if axis == 1 else h - 2, 3):
        for j in range(0, w - 2 if axis == 1 else w, 3):
            if axis == 1:
                a, b, c = inv[i, j], inv[i, j + 1], inv[i, j + 2]
            else:
                a, b, c = inv[i, j], inv[i + 1, j], inv[i + 2, j]
            r = abs(((c - b) - (b - a)) / b)
            if np.isfinite(r):
                out[n] = r
                n += 1
    return out[:n]


@numba.njit(**_JIT)
def _edges(inv: np.ndarray, tol_u: np.float32, tol_v: np.float32) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Surface neighbours along u and v, and the clean 5 x 5 windows."""
    h, w = inv.shape
    same_u = np.zeros((h, w), np.bool_)
    same_v = np.zeros((h, w), np.bool_)
    for i in range(h):
        for j in range(w):
            x = inv[i, j]
            if j + 1 < w:
                same_u[i, j] = abs(inv[i, j + 1] - x) <= tol_u * x
            if i + 1 < h:
                same_v[i, j] = abs(inv[i + 1, j] - x) <= tol_v * x
    good = np.zeros((h, w), np.int32)
    for i in range(h):
        for j in range(w):
            g = np.isfinite(inv[i, j])
            if j + 1 < w:
                g = g and same_u[i, j]
            if j > 0:
                g = g and same_u[i, j - 1]
            if i + 1 < h:
                g = g and same_v[i, j]
            if i > 0:
                g = g and same_v[i - 1, j]
            good[i, j] = g
    clean = np.zeros((h, w), np.bool_)
    rows = np.zeros((h, w), np.int32)  # good pixels over the 5 columns around (i, j)
    for i in range(h):
        for j in range(2, w - 2):
            rows[i, j] = good[i, j - 2] + good[i, j - 1] + good[i, j] + good[i, j + 1] + good[i, j + 2]
    for i in range(2, h - 2):
        for j in range(2, w - 2):
            clean[i, j] = rows[i - 2, j] + rows[i - 1, j] + rows[i, j] + rows[i + 1, j] + rows[i + 2, j] == 25
    return same_u, same_v, clean


@numba.njit(**_JIT)
def _step(inv: np.ndarray, rx: np.ndarray, ry: np.ndarray, i: int, j: int, di: int, dj: int,
          tol: np.float32) -> tuple[np.float32, np.float32, np.float32]:
    """The inverse depth's change along one axis and the rays' (``dw, dx, dy``) from neighbour differences."""
    h, w = inv.shape
    nan = np.float32(np.nan)
    x0 = inv[i, j]
    ok_n = 0 <= i + di < h and 0 <= j + dj < w
    ok_p = 0 <= i - di < h and 0 <= j - dj < w
    fwd = inv[i + di, j + dj] - x0 if ok_n else nan
    back = x0 - inv[i - di, j - dj] if ok_p else nan
    ok_f = abs(fwd) <= tol
    ok_b = abs(back) <= tol
    rfx = rx[i + di, j + dj] - rx[i, j] if ok_n else nan
    rfy = ry[i + di, j + dj] - ry[i, j] if ok_n else nan
    rbx = rx[i, j] - rx[i - di, j - dj] if ok_p else nan
    rby = ry[i, j] - ry[i - di, j - dj] if ok_p else nan
    if ok_f and ok_b:
        half = np.float32(0.5)
        dw, dx, dy = (fwd + back) * half, (rfx + rbx) * half, (rfy + rby) * half
        if 0 <= i + 2 * di < h and 0 <= j + 2 * dj < w and 0 <= i - 2 * di < h and 0 <= j - 2 * dj < w:
            fwd1 = inv[i + 2 * di, j + 2 * dj] - inv[i + di, j + dj]
            back1 = inv[i - di, j - dj] - inv[i - 2 * di, j - 2 * dj]
            if abs(fwd1) <= tol and abs(back1) <= tol:  # two neighbours each way: the +-2 difference, half the noise
                q = np.float32(0.25)
                dw = (((fwd + back) + fwd1) + back1) * q
                dx = (rx[i + 2 * di, j + 2 * dj] - rx[i - 2 * di, j - 2 * dj]) * q
                dy = (ry[i + 2 * di, j + 2 * dj] - ry[i - 2 * di, j - 2 * dj]) * q
        return dw, dx, dy
    if ok_f:
        return fwd, rfx, rfy
    if ok_b:
        return back, rbx, rby
    return nan, rbx, rby


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _diff_select(x0: np.float32, xn: np.float32, xp: np.float32, xn2: np.float32, xp2: np.float32, rx0: np.float32,
                 rxn: np.float32, rxp: np.float32, rxn2: np.float32, rxp2: np.float32, ry0: np.float32,
                 ryn: np.float32, ryp: np.float32, ryn2: np.float32, ryp2: np.float32,
                 tol: np.float32) -> tuple[np.float32, np.float32, np.float32]:
    """:func:`_step` away from the borders, branch-free (so the row loop vectorises)."""
    half, quarter = np.float32(0.5), np.float32(0.25)
    fwd, back = xn - x0, x0 - xp
    fwd1, back1 = xn2 - xn, xp - xp2
    ok_f, ok_b = abs(fwd) <= tol, abs(back) <= tol
    both = ok_f & ok_b
    wide = both & (abs(fwd1) <= tol) & (abs(back1) <= tol)
    rfx, rbx, rfy, rby = rxn - rx0, rx0 - rxp, ryn - ry0, ry0 - ryp
    dw = back if ok_b else np.float32(np.nan)
    dw = fwd if ok_f else dw
    dw = (fwd + back) * half if both else dw
    dw = (((fwd + back) + fwd1) + back1) * quarter if wide else dw
    dx = rfx if ok_f else rbx
    dx = (rfx + rbx) * half if both else dx
    dx = (rxn2 - rxp2) * quarter if wide else dx
    dy = rfy if ok_f else rby
    dy = (rfy + rby) * half if both else dy
    dy = (ryn2 - ryp2) * quarter if wide else dy
    return dw, dx, dy


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _sq_residual(r: np.float32) -> np.float32:
    """``nan_to_num(r ** 2)``."""
    r2 = r * r
    r2 = np.float32(0.0) if r2 != r2 else r2
    return min(r2, _F32_MAX)


@numba.njit(**_JIT)
def _border_planes(inv: np.ndarray, rx: np.ndarray, ry: np.ndarray, tol_u: np.float32, tol_v: np.float32,
                   planes: np.ndarray) -> None:
    """The planes of the two-pixel border (never clean), pixel by pixel with :func:`_step`."""
    h, w = inv.shape
    for i in range(h):
        inner_row = 2 <= i < h - 2
        for j in range(w):
            if inner_row and 2 <= j < w - 2:
                continue
            x0 = inv[i, j]
            if not np.isfinite(x0):
                planes[0, i, j] = planes[1, i, j] = planes[2, i, j] = np.nan
                continue
            wu, xu, yu = _step(inv, rx, ry, i, j, 0, 1, tol_u * x0)
            wv, xv, yv = _step(inv, rx, ry, i, j, 1, 0, tol_v * x0)
            det = xu * yv - yu * xv
            a = (wu * yv - yu * wv) / det
            b = (xu * wv - wu * xv) / det
            planes[0, i, j] = a
            planes[1, i, j] = b
            planes[2, i, j] = x0 - a * rx[i, j] - b * ry[i, j]


@numba.njit(**_JIT)
def _planes(inv: np.ndarray, clean: np.ndarray, slope_u: np.ndarray, slope_v: np.ndarray, rx: np.ndarray,
            ry: np.ndarray, ls: np.ndarray, tol_u: np.float32, tol_v: np.float32) -> tuple[np.ndarray, np.ndarray]:
    """Every valid pixel's plane (NaN elsewhere), and the relative RMS residual of each clean window's plane.

    Each interior row is computed in simple loops over fresh row buffers,
    which the compiler vectorises: the least-squares plane and its residual
    everywhere, the neighbour differences along both axes everywhere, then
    the difference planes written over the pixels that are not clean. The
    two-pixel border (never clean) goes pixel by pixel with :func:`_step`.
    """
    h, w = inv.shape
    planes = np.empty((3, h, w), np.float32)  # every pixel is written: the interior rows below, the border after
    rms = np.empty((h, w), np.float32)  # read only where clean, which is interior
    du0 = np.empty(w, np.float32)
    du1 = np.empty(w, np.float32)
    du2 = np.empty(w, np.float32)
    dv0 = np.empty(w, np.float32)
    dv1 = np.empty(w, np.float32)
    dv2 = np.empty(w, np.float32)
    ra, rb, rc, rr = np.empty(w, np.float32), np.empty(w, np.float32), np.empty(w, np.float32), np.empty(w, np.float32)
    eight = np.float32(8.0)
    lux, luy, lvx, lvy = ls[0], ls[1], ls[2], ls[3]
    for i in range(2, h - 2):
        i0, im1, im2, ip1, ip2 = inv[i], inv[i - 1], inv[i - 2], inv[i + 1], inv[i + 2]
        x0r, xm1, xm2, xp1, xp2 = rx[i], rx[i - 1], rx[i - 2], rx[i + 1], rx[i + 2]
        y0r, ym1, ym2, yp1, yp2 = ry[i], ry[i - 1], ry[i - 2], ry[i + 1], ry[i + 2]
        cl, su, sv, lux_i, luy_i, lvx_i, lvy_i = clean[i], slope_u[i], slope_v[i], lux[i], luy[i], lvx[i], lvy[i]
        for j in range(2, w - 2):  # the least-squares plane, and its prediction at the eight axis neighbours
            x0 = i0[j]
            wu, xu, yu = su[j], lux_i[j], luy_i[j]
            wv, xv, yv = sv[j], lvx_i[j], lvy_i[j]
            det = xu * yv - yu * xv
            a = (wu * yv - yu * wv) / det
            b = (xu * wv - wu * xv) / det
            c = x0 - a * x0r[j] - b * y0r[j]
            ra[j] = a
            rb[j] = b
            rc[j] = c
            ss = _sq_residual(i0[j + 2] - ((a * x0r[j + 2] + b * y0r[j + 2]) + c))
            ss += _sq_residual(i0[j + 1] - ((a * x0r[j + 1] + b * y0r[j + 1]) + c))
            ss += _sq_residual(i0[j - 1] - ((a * x0r[j - 1] + b * y0r[j - 1]) + c))
            ss += _sq_residual(i0[j - 2] - ((a * x0r[j - 2] + b * y0r[j - 2]) + c))
            ss += _sq_residual(ip2[j] - ((a * xp2[j] + b * yp2[j]) + c))
            ss += _sq_residual(ip1[j] - ((a * xp1[j] + b * yp1[j]) + c))
            ss += _sq_residual(im1[j] - ((a * xm1[j] + b * ym1[j]) + c))
            ss += _sq_residual(im2[j] - ((a * xm2[j] + b * ym2[j]) + c))
            rr[j] = np.sqrt(ss / eight) / x0
        for j in range(2, w - 2):
            x0 = i0[j]
            du = _diff_select(x0, i0[j + 1], i0[j - 1], i0[j + 2], i0[j - 2], x0r[j], x0r[j + 1], x0r[j - 1],
                              x0r[j + 2], x0r[j - 2], y0r[j], y0r[j + 1], y0r[j - 1], y0r[j + 2], y0r[j - 2],
                              tol_u * x0)
            du0[j] = du[0]
            du1[j] = du[1]
            du2[j] = du[2]
        for j in range(2, w - 2):
            x0 = i0[j]
            dv = _diff_select(x0, ip1[j], im1[j], ip2[j], im2[j], x0r[j], xp1[j], xm1[j], xp2[j], xm2[j], y0r[j],
                              yp1[j], ym1[j], yp2[j], ym2[j], tol_v * x0)
            dv0[j] = dv[0]
            dv1[j] = dv[1]
            dv2[j] = dv[2]
        for j in range(2, w - 2):
            if cl[j]:
                continue
            wu, xu, yu, wv, xv, yv = du0[j], du1[j], du2[j], dv0[j], dv1[j], dv2[j]
            det = xu * yv - yu * xv
            a = (wu * yv - yu * wv) / det
            b = (xu * wv - wu * xv) / det
            ra[j] = a
            rb[j] = b
            rc[j] = i0[j] - a * x0r[j] - b * y0r[j]
        planes[0, i, 2:w - 2] = ra[2:w - 2]
        planes[1, i, 2:w - 2] = rb[2:w - 2]
        planes[2, i, 2:w - 2] = rc[2:w - 2]
        rms[i, 2:w - 2] = rr[2:w - 2]
    _border_planes(inv, rx, ry, tol_u, tol_v, planes)
    return planes, rms


@numba.njit(**_JIT)
def _every_seventh_clean(rms: np.ndarray, clean: np.ndarray) -> np.ndarray:
    """The clean windows' residuals, every seventh in raster order."""
    out = np.empty(rms.size // 7 + 1, np.float32)
    n = m = 0
    flat_rms, flat_clean = rms.ravel(), clean.ravel()
    for p in range(flat_rms.size):
        if flat_clean[p]:
            if n % 7 == 0:
                out[m] = flat_rms[p]
                m += 1
            n += 1
    return out[:m]


@numba.njit(**_JIT)
def _finish(planes: np.ndarray, inv: np.ndarray, clean: np.ndarray, rms: np.ndarray, typical: np.float32,
            unit_mm: np.float32, sigmas: np.float32, R: np.ndarray, t: np.ndarray) -> None:
    """Reject the planes that do not fit and move the others into the target frame, in place.

    A clean window whose RMS residual exceeds ``sigmas`` x max(the median,
    one depth unit) gets no plane; a plane that is not finite in the target
    frame neither (NaN).
    """
    h, w = inv.shape
    ra, rb, rc = np.empty(w, np.float32), np.empty(w, np.float32), np.empty(w, np.float32)
    nan = np.float32(np.nan)
    for i in range(h):
        pa_i, pb_i, pc_i, cl_i, rms_i, inv_i = planes[0, i], planes[1, i], planes[2, i], clean[i], rms[i], inv[i]
        for j in range(w):
            a, b, c = np.float64(pa_i[j]), np.float64(pb_i[j]), np.float64(pc_i[j])
            # n . X_depth = 1 with X_depth = R^T (X - t) gives (R n) . X = 1 + (R n) . t
            n0 = ((R[0, 0] * a + R[0, 1] * b) + R[0, 2] * c) + 0.0
            n1 = ((R[1, 0] * a + R[1, 1] * b) + R[1, 2] * c) + 0.0
            n2 = ((R[2, 0] * a + R[2, 1] * b) + R[2, 2] * c) + 0.0
            den = ((1.0 + n0 * t[0]) + n1 * t[1]) + n2 * t[2]
            A, B, C = n0 / den, n1 / den, n2 / den
            ok = np.isfinite(A) & np.isfinite(B) & np.isfinite(C)
            ra[j] = np.float32(A) if ok else nan
            rb[j] = np.float32(B) if ok else nan
            rc[j] = np.float32(C) if ok else nan
        for j in range(w):
            if cl_i[j] and rms_i[j] > sigmas * max(typical, unit_mm * inv_i[j]):
                ra[j] = rb[j] = rc[j] = nan
        pa_i[:], pb_i[:], pc_i[:] = ra, rb, rc


def _pair_noise(inv: np.ndarray, axis: int) -> float:
    """Relative noise of a neighbour difference of inverse depth, robustly from the second differences.

    On smooth surfaces the second difference is noise alone, sqrt(3) times a
    neighbour difference's; its median absolute value x 1.4826 estimates it.
    """
    rel = _second_differences(inv, axis)
    if rel.size < 100:
        return 0.0
    return float(1.4826 * float(median32(rel)) / math.sqrt(3.0))


def tangent_planes(depth: np.ndarray, tables: TangentTables, edge_angle_deg: float, R: np.ndarray,
                   t: np.ndarray) -> Surfaces:
    """The tangent planes and surface neighbours of one depth image, the planes moved into a target camera.

    Parameters
    ----------
    depth : (h, w) uint16
        Raw depth units (0 = no data).
    tables : TangentTables
        Of the depth camera.
    edge_angle_deg : float, degrees
        Neighbours whose depth step implies a surface turned more than this
        from facing the camera lie on different surfaces.
    R : (3, 3) float64
    t : (3,) float64, mm
        The target camera, ``p_target = R @ p_depth + t``.

    Returns
    -------
    Surfaces
    """
    inv, inv0 = _inverse(depth, np.float32(1.0 / tables.unit_mm))
    slope = math.tan(math.radians(edge_angle_deg))
    # |d(1/z)| = |dz| / z^2, and a step of slope * z / f in z is slope / (f z) in inverse depth;
    # or four times the depth noise between neighbours, if more
    tol_u, tol_v = (np.float32(max(slope / f, 4.0 * _pair_noise(inv, axis)))
                    for f, axis in zip(tables.focal_px, (1, 0), strict=True))
    same_u, same_v, clean = _edges(inv, tol_u, tol_v)
    if clean.any():
        slope_u, slope_v = _filter(inv0, _LS_SLOPE, _LS_MEAN), _filter(inv0, _LS_MEAN, _LS_SLOPE)
    else:
        slope_u = slope_v = inv0
    planes, rms = _planes(inv, clean, slope_u, slope_v, tables.rx, tables.ry, tables.ls, tol_u, tol_v)
    n_clean = int(clean.sum())
    typical = median32(_every_seventh_clean(rms, clean)) if n_clean > 700 else np.float32(0.0)
    _finish(planes, inv, clean, rms, np.float32(typical), np.float32(tables.unit_mm), np.float32(PLANE_FIT_SIGMAS),
            np.ascontiguousarray(R, np.float64), np.ascontiguousarray(t, np.float64))
    return Surfaces(planes, same_u, same_v)
