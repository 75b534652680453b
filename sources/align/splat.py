"""The per-sample passes of depth reprojection, compiled with numba.

Single-threaded; for :mod:`depthfix.sources.align.reproject`.

- :func:`project_samples`: each valid depth pixel, deprojected at its centre,
  moved into the target camera; its normalised coordinates there (and its
  pixel, for a pinhole target).
- :func:`reach`: how far each sample's cell reaches toward its neighbours on
  the same surface, in target pixels (their median span is
  :func:`~depthfix.sources.align.medians.span_median`).
- :func:`splat_nearest`: the ``nearest`` rule's two z-buffer passes.
- :func:`footprint_corners`, :func:`fill_footprints`: librealsense's
  ``rs.align`` rule, in float32 and in the order of its SSE build.
- :func:`to_target_z`: depth-camera z written at target pixels, as
  target-camera z.

Every pass is a loop over samples or pixels with the arithmetic of the
vectorised implementation it replaced (same precision, same order), so the
results are the same numbers; numba's default (no fast-math) keeps IEEE
semantics, so no multiply-add is fused.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["fill_footprints", "footprint_corners", "project_samples", "reach", "splat_nearest", "to_target_z"]

_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}
_CLAMP_PX = 1e9  # pixel coordinates are clamped to this before they are made integers


@numba.njit(**_JIT)
def project_samples(depth: np.ndarray, rx: np.ndarray, ry: np.ndarray, R: np.ndarray, t: np.ndarray,
                    unit_mm: float, k: np.ndarray, pinhole: bool) -> tuple[np.ndarray, ...]:
    """Every valid depth pixel, deprojected at its centre and moved into the target camera (dense images).

    Parameters
    ----------
    depth : (h, w) uint16
    rx, ry : (h, w) float64
        The depth camera's normalised rays.
    R : (3, 3) float64
    t : (3,) float64, mm
        ``p_target = R @ p_depth + t``.
    unit_mm : float
    k : (4,) float64
        The target's ``fx, fy, ppx, ppy``.
    pinhole : bool
        The target has no distortion: compute its pixels here.

    Returns
    -------
    qz : (h, w) float64, mm
        z in the target camera; NaN where there is no depth or the point is
        not in front of the target camera (no sample).
    x, y : (h, w) float64
        Normalised coordinates in the target camera (lens targets; empty for pinholes).
    u, v : (h, w) float32, px
        The target pixel (pinhole targets; NaN where no sample, and for other targets).
    """
    h, w = depth.shape
    qz = np.empty((h, w))
    xs, ys = (np.empty((0, w)), np.empty((0, w))) if pinhole else (np.empty((h, w)), np.empty((h, w)))
    us, vs = np.empty((h, w), np.float32), np.empty((h, w), np.float32)
    rq, rx_, ry_ = np.empty(w), np.empty(w), np.empty(w)
    ru, rv = np.empty(w, np.float32), np.empty(w, np.float32)
    nan = np.nan
    for i in range(h):
        d_i, x_i, y_i = depth[i], rx[i], ry[i]
        for j in range(w):
            z = np.float64(d_i[j]) * unit_mm
            X = x_i[j] * z
            Y = y_i[j] * z
            qx = ((R[0, 0] * X + R[0, 1] * Y) + R[0, 2] * z) + t[0]
            qy = ((R[1, 0] * X + R[1, 1] * Y) + R[1, 2] * z) + t[1]
            q = ((R[2, 0] * X + R[2, 1] * Y) + R[2, 2] * z) + t[2]
            ok = (d_i[j] > 0) & (q > 0)
            x = qx / q
            y = qy / q
            rq[j] = q if ok else nan
            rx_[j] = x
            ry_[j] = y
            ru[j] = np.float32(k[0] * x + k[2]) if ok and pinhole else np.float32(nan)
            rv[j] = np.float32(k[1] * y + k[3]) if ok and pinhole else np.float32(nan)
        qz[i], us[i], vs[i] = rq, ru, rv
        if not pinhole:
            xs[i], ys[i] = rx_, ry_
    return qz, xs, ys, us, vs


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _clean(x: np.float32) -> np.float32:
    """``nan_to_num`` of a float32: NaN to 0, infinities to the largest float32."""
    big = np.float32(3.4028235e38)
    x = np.float32(0.0) if x != x else x
    return max(min(x, big), -big)


@numba.njit(**_JIT)
def _pair_rows(g: np.ndarray, same: np.ndarray, i: int, di: int, dj: int, out: np.ndarray) -> None:
    """``out[j] = g[next] - g[(i, j)]`` where the pair lies on one surface, NaN where not."""
    h, w = g.shape
    g_i, s_i = g[i], same[i]
    g_n = g[min(i + di, h - 1)]
    nan = np.float32(np.nan)
    for j in range(w - dj):
        out[j] = g_n[j + dj] - g_i[j] if s_i[j] else nan


@numba.njit(**_JIT)
def _accumulate(fwd: np.ndarray, back: np.ndarray, minus: np.ndarray, plus: np.ndarray) -> None:
    """Half of each neighbour's offset, toward + and toward -."""
    half, zero = np.float32(0.5), np.float32(0.0)
    for j in range(fwd.size):
        f, b = fwd[j], back[j]
        plus[j] += half * max(max(f, b), zero)
        minus[j] += half * max(max(-f, -b), zero)


@numba.njit(**_JIT)
def reach(u: np.ndarray, v: np.ndarray, same_u: np.ndarray, same_v: np.ndarray) -> tuple[np.ndarray, ...]:
    """How far each sample's cell reaches toward ``-x/-y`` and ``+x/+y``, before margins.

    Half the offset of each neighbour on the same surface, summed over both image axes.

    Toward each neighbouring sample on the same surface, half the distance
    to its projection (the cells of neighbours then meet); past the
    image's border the surface is taken to go on, so the cell is mirrored.

    Parameters
    ----------
    u, v : (h, w) float32, px
        The samples' target pixels (NaN: no sample).
    same_u, same_v : (h, w) bool
        Surface neighbours (:class:`depthfix.sources.align.tangents.Surfaces`).

    Returns
    -------
    minus_u, plus_u, minus_v, plus_v : (h, w) float32, px
        Reach of each sample's cell along the target's x (``u``) and y (``v``).
    lone_u, lone_v : bool
        Some sample has no neighbour along u (v): its reach there is 0 both ways.
    """
    h, w = u.shape
    out = (np.zeros((h, w), np.float32), np.zeros((h, w), np.float32), np.zeros((h, w), np.float32),
           np.zeros((h, w), np.float32))
    fwd, back = np.zeros(w, np.float32), np.zeros(w, np.float32)
    d_dn, d_up = np.empty(w, np.float32), np.empty(w, np.float32)
    lone = np.zeros(2, np.int64)
    for ch in range(2):
        g = u if ch == 0 else v
        minus, plus = out[2 * ch], out[2 * ch + 1]
        for i in range(h):
            m_i, p_i = minus[i], plus[i]
            if w >= 2:  # along u: the pair (j, j + 1) toward the next neighbour, mirrored at the last column
                _pair_rows(g, same_u, i, 0, 1, d_dn)
                for j in range(w - 1):
                    fwd[j] = _clean(d_dn[j])
                    back[j + 1] = _clean(-d_dn[j])
                fwd[w - 1], back[0] = -back[w - 1], -fwd[0]
                _accumulate(fwd, back, m_i, p_i)
            if h >= 2:  # along v: the pairs (i, i + 1) and (i - 1, i), mirrored at the first and last rows
                _pair_rows(g, same_v, min(i, h - 2), 1, 0, d_dn)
                _pair_rows(g, same_v, max(i - 1, 0), 1, 0, d_up)
                for j in range(w):
                    fwd[j] = _clean(d_dn[j])
                    back[j] = _clean(-d_up[j])
                _accumulate(fwd, back, m_i, p_i)
            g_i = g[i]
            n = 0
            for j in range(w):
                n += (p_i[j] == 0) & (m_i[j] == 0) & np.isfinite(g_i[j])
            lone[ch] += n
    return out[0], out[1], out[2], out[3], lone[0] > 0, lone[1] > 0


@numba.njit(**_JIT)
def _block(x: np.float32, r_minus: np.float32, r_plus: np.float32, size: int) -> tuple[int, int]:
    """The first target pixel and the count of target pixels whose centres lie in ``(x - r_minus, x + r_plus)``."""
    lo_f = np.floor(min(max(x - r_minus, np.float32(-_CLAMP_PX)), np.float32(_CLAMP_PX)))
    hi_f = np.ceil(min(max(x + r_plus, np.float32(-_CLAMP_PX)), np.float32(_CLAMP_PX)))
    lo = max(int(lo_f) + 1, 0)
    return lo, max(min(int(hi_f) - 1, size - 1) - lo + 1, 0)


@numba.njit(**_JIT)
def splat_nearest(u: np.ndarray, v: np.ndarray, qz: np.ndarray, planes: np.ndarray,
                  reach_px: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], lone_px: tuple[float, float],
                  trx: np.ndarray,
                  try_: np.ndarray, shape: tuple[int, int], per_px: np.float32, ratio: np.float32,
                  occlusion: np.float32, unit_out: np.float32, margin: np.float32,
                  cap_px: np.float32) -> np.ndarray:
    """The ``nearest`` rule: each target pixel takes the nearest sample of the front-most surface covering it.

    Parameters
    ----------
    u, v, qz : (h, w)
        The samples (:func:`project_samples`; NaN: none).
    planes : (3, h, w) float32
        Their tangent planes in the target frame (NaN: none).
    reach_px : 4 x (h, w) float32, px
        ``minus_u, plus_u, minus_v, plus_v`` (:func:`reach`).
    lone_px : (2,) float, px
        The reach both ways of a sample with none along u, and along v (half
        the frame's median span, :func:`~depthfix.sources.align.medians.span_median`).
    trx, try_ : (H * W,) float32
        The target pixels' normalised rays.
    shape : (H, W)
    per_px, ratio : float32
        The steepest surface's relative depth change per depth pixel, and
        depth pixels per target pixel.
    occlusion : float32
        ``1 + occlusion_fraction``.
    unit_out : float32, mm
        The output's depth unit.
    margin, cap_px : float32, px
        Each cell's growth, and its largest reach.

    Returns
    -------
    (H, W) uint16
        Depth units of ``unit_out``, 0 = no data.
    """
    H, W = shape
    h, w = qz.shape
    minus_u, plus_u, minus_v, plus_v = reach_px
    lone_u, lone_v = np.float32(lone_px[0]), np.float32(lone_px[1])
    ratio64 = np.float64(ratio)
    # Pass 1: every (sample, target pixel) candidate, in sample order: its depth, and the front-most per pixel.
    block = np.zeros((h, w), np.int64)  # lox | nx << 24 | loy << 28 | ny << 52, 0: no candidates
    zc = np.empty(2 * h * w, np.float32)
    zmin = np.full(H * W, np.inf, np.float32)
    n = 0
    for i in range(h):
        for j in range(w):
            uu, vv = u[i, j], v[i, j]
            if not (np.isfinite(uu) and np.isfinite(vv)):  # no sample, or past the target lens model's domain
                continue
            mu, pu, mv, pv = minus_u[i, j], plus_u[i, j], minus_v[i, j], plus_v[i, j]
            if mu == 0 and pu == 0:
                mu = pu = lone_u
            if mv == 0 and pv == 0:
                mv = pv = lone_v
            x0, cx = _block(uu, min(mu + margin, cap_px), min(pu + margin, cap_px), W)
            y0, cy = _block(vv, min(mv + margin, cap_px), min(pv + margin, cap_px), H)
            if cx == 0 or cy == 0:
                continue
            block[i, j] = x0 | (cx << 24) | (y0 << 28) | (cy << 52)
            if n + cx * cy > zc.size:
                zc = np.concatenate((zc, np.empty(zc.size, np.float32)))
            pa, pb, pc = planes[0, i, j], planes[1, i, j], planes[2, i, j]
            zq = np.float32(qz[i, j])
            if np.isnan(pa):  # no tangent plane: the sample's own z everywhere
                pa, pb, pc = np.float32(0.0), np.float32(0.0), np.float32(1.0 / qz[i, j])
            cap0 = np.float64(per_px * zq)
            u64, v64 = np.float64(uu), np.float64(vv)
            for a in range(cx):
                tx = x0 + a
                dx = abs(np.float64(tx) - u64)
                for b in range(cy):
                    ty = y0 + b
                    d = max(dx, abs(np.float64(ty) - v64))
                    tgt = ty * W + tx
                    z = np.float32(1.0) / ((pa * trx[tgt] + pb * try_[tgt]) + pc)
                    # no correction beyond the steepest surface's change over the distance
                    z = z if abs(z - zq) <= cap0 * (1.0 + d * ratio64) else zq
                    zc[n] = z
                    n += 1
                    zmin[tgt] = min(zmin[tgt], z)
    # Pass 2: among the front-most surface's candidates the nearest sample wins; on a tie, the last in the order
    # of the vectorised passes (block column, block row, sample), as an assignment in that order would leave it:
    # samples come in order here, so a tied later sample wins unless its (column, row) in its block is smaller.
    dmin = np.full(H * W, np.inf)
    zbest = np.empty(H * W, np.float32)  # read only where dmin was set, which sets it too
    rank = np.empty(H * W, np.uint8)  # a * 16 + b of the winner
    n = 0
    for i in range(h):
        for j in range(w):
            bl = block[i, j]
            if bl == 0:
                continue
            x0, cx, y0, cy = bl & 0xFFFFFF, (bl >> 24) & 0xF, (bl >> 28) & 0xFFFFFF, bl >> 52
            u64, v64 = np.float64(u[i, j]), np.float64(v[i, j])
            for a in range(cx):
                tx = x0 + a
                dx = abs(np.float64(tx) - u64)
                for b in range(cy):
                    ty = y0 + b
                    tgt = ty * W + tx
                    z = zc[n]
                    n += 1
                    if not z <= zmin[tgt] * occlusion:
                        continue
                    d = max(dx, abs(np.float64(ty) - v64))
                    ab = a * 16 + b
                    if d < dmin[tgt] or (d == dmin[tgt] and ab >= rank[tgt]):
                        dmin[tgt] = d
                        zbest[tgt] = z
                        rank[tgt] = ab
    out = np.empty(H * W, np.uint16)
    for q in range(H * W):
        units = np.rint(zbest[q] / unit_out)
        ok = (dmin[q] < np.inf) & (units >= 1) & (units <= 65535)
        out[q] = np.uint16(units if ok else 0)
    return out.reshape(H, W)


# -- librealsense's rule ------------------------------------------------------------------------------------

@numba.njit(**_JIT)
def footprint_corners(depth: np.ndarray, xs: np.ndarray, ys: np.ndarray, scale: np.float32, R: np.ndarray,
                      t: np.ndarray, k: np.ndarray, pinhole: bool) -> tuple[np.ndarray, np.ndarray]:
    """One corner of every depth pixel in the target image, as ``rs.align``'s SSE build computes it.

    In float32: ``d = raw * scale``, ``p = d (x, y, 1)``,
    ``q_x = R00 p_x + (R01 p_y + (R02 d + t_x))``, ``u = (q_x / q_z) fx + ppx``,
    and 0.5 added.

    Parameters
    ----------
    depth : (h, w) uint16
    xs, ys : (h, w) float32
        The corner's normalised ray in the depth camera.
    scale : float32, m
        Metres per depth unit.
    R : (3, 3) float32
    t : (3,) float32, m
    k : (4,) float32
        The target's ``fx, fy, ppx, ppy`` (pinhole targets).
    pinhole : bool
        Return pixels (else the normalised coordinates ``q_x / q_z``,
        ``q_y / q_z``, for the lens model to project).

    Returns
    -------
    cu, cv : (h, w) float32
        The pixel plus 0.5 (librealsense's rounding adds it in float32 and
        truncates), or the normalised coordinates; NaN where there is no
        depth or the corner is behind the target camera.
    """
    h, w = depth.shape
    cu = np.full((h, w), np.nan, np.float32)
    cv = np.full((h, w), np.nan, np.float32)
    for i in range(h):
        for j in range(w):
            raw = depth[i, j]
            if raw == 0:
                continue
            d = np.float32(np.int32(raw)) * scale
            px = d * xs[i, j]
            py = d * ys[i, j]
            qx = R[0, 0] * px + (R[0, 1] * py + (R[0, 2] * d + t[0]))
            qy = R[1, 0] * px + (R[1, 1] * py + (R[1, 2] * d + t[1]))
            qz = R[2, 0] * px + (R[2, 1] * py + (R[2, 2] * d + t[2]))
            if not qz > 0:
                continue
            x = qx / qz
            y = qy / qz
            if pinhole:
                cu[i, j] = (x * k[0] + k[2]) + np.float32(0.5)
                cv[i, j] = (y * k[1] + k[3]) + np.float32(0.5)
            else:
                cu[i, j] = x
                cv[i, j] = y
    return cu, cv


@numba.njit(**_JIT)
def _pixel(x: np.float64) -> int:
    """``int(x + 0.5)`` as librealsense truncates it (x already has the 0.5 added)."""
    return int(np.trunc(min(max(x, -_CLAMP_PX), _CLAMP_PX)))


@numba.njit(**_JIT)
def fill_footprints(depth: np.ndarray, u0: np.ndarray, v0: np.ndarray, u1: np.ndarray, v1: np.ndarray,
                    shape: tuple[int, int]) -> np.ndarray:
    """Write each depth pixel's raw value over the target pixels of its footprint; the nearest wins.

    Parameters
    ----------
    depth : (h, w) uint16
    u0, v0, u1, v1 : (h, w) float32 or float64, px
        The footprint's first and last target pixel coordinates plus 0.5
        (truncated to integers here); NaN: the pixel writes nothing.
    shape : (H, W)

    Returns
    -------
    (H, W) uint16
        Raw depth units (the depth camera's z) at target pixels; 0 = none.
        The footprint is clipped to the image, as librealsense's SSE build does.
    """
    H, W = shape
    h, w = depth.shape
    out = np.zeros((H, W), np.uint16)
    for i in range(h):
        for j in range(w):
            raw = depth[i, j]
            if raw == 0 or not (np.isfinite(u0[i, j]) and np.isfinite(v0[i, j]) and np.isfinite(u1[i, j])
                                and np.isfinite(v1[i, j])):
                continue
            x0 = max(_pixel(u0[i, j]), 0)
            y0 = max(_pixel(v0[i, j]), 0)
            x1 = min(_pixel(u1[i, j]), W - 1)
            y1 = min(_pixel(v1[i, j]), H - 1)
            for y in range(y0, y1 + 1):
                for x in range(x0, x1 + 1):
                    cur = out[y, x]
                    if cur == 0 or raw < cur:
                        out[y, x] = raw
    return out


@numba.njit(**_JIT)
def to_target_z(raw: np.ndarray, denom: np.ndarray, ratio: float, shift: float) -> np.ndarray:
    """Depth-camera z written at target pixels as target-camera z.

    The point lies on the target pixel's ray, ``p = s (x, y, 1)``, and its
    depth-camera z is known: ``z_d = c . (p - t)`` with ``c`` the third
    column of R, so ``s = (z_d + c . t) / (c . (x, y, 1))``.

    Parameters
    ----------
    raw : (H, W) uint16
        Depth-camera z in input units (0 = none).
    denom : (H, W) float64
        ``c . (x, y, 1)`` of each target pixel's ray.
    ratio : float
        Input units per output unit.
    shift : float
        ``c . t`` in output units.

    Returns
    -------
    (H, W) uint16
        Target-camera z in output units, rounded; 0 where none, or beyond the 16-bit range.
    """
    H, W = raw.shape
    out = np.zeros((H, W), np.uint16)
    for i in range(H):
        for j in range(W):
            r = raw[i, j]
            if r == 0:
                continue
            z = np.rint((np.float64(r) * ratio + shift) / denom[i, j])
            if z > 0 and z <= 65535:
                out[i, j] = np.uint16(z)
    return out
