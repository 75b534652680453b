"""The RealSense Depth Quality Tool's figures as the tool itself prints them.

:mod:`depthfix.evaluator.metrology.dqt` computes the DQT's plane metrics exactly. This
module reproduces what librealsense's ``tools/depth-quality`` (read at commit
cacc8e70: ``depth-metrics.h``'s ``analyze_depth_image`` and the metric
callback and ``calculate_temporal_noise`` of ``rs-depth-quality.cpp``) prints
for the same depth image, so that a figure can be compared with one a user
read off the tool. What the tool does that an exact computation would not:

- every point, the plane (``float a, b, c, d``), its centroid (a sequential
  single-precision sum), the angle and each residual are single precision;
  the scatter sums and the two RMS sums are double;
- the plane's depth on the centre ray is found by halving [0, 1000] m until
  the interval is under 1 mm and keeping the far end (up to +0.95 mm);
- the subpixel RMS uses ``baseline_mm * fx * depth_scale`` as B f, right only
  for 1 mm depth units (10x too small at 0.1 mm units);
- the ground truth is a whole number of mm;
- the normal is not oriented: on planes steeper than about 45 degrees its
  distance can come out negative and the Z accuracy flips sign;
- the temporal noise needs 40 frames and then uses the last 39; pixels with
  no reading count as zero noise in its median.

The 0.5 % trim sorts with ``std::sort``, which is unstable: which of several
equal depths are dropped depends on its steps, and moves the RMS figures by
up to 3e-3 relative on a tilted plane, so :mod:`depthfix.evaluator.metrology.introsort`
performs GCC's sort step for step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from depthfix.camera import Intrinsics

__all__ = ["TOOL_TEMPORAL_FRAMES", "DqtToolFigures", "dqt_tool_figures", "tool_roi", "tool_temporal_noise_pct"]

_F = np.float32
TOOL_TEMPORAL_FRAMES = 39
"""Frames the tool's temporal noise uses: its FIFO holds 40 and drops one before computing."""


def tool_roi(width: int, height: int, fraction: float = 0.4) -> tuple[int, int, int, int]:
    """The tool's ROI: the centred ``fraction`` of each side, rounded as the tool rounds it.

    ``int(width * (0.5f - 0.5f * fraction))`` and so on, in single precision
    (``depth-quality-model.cpp``).

    Parameters
    ----------
    width, height : int, px
    fraction : float
        0.4 in the tool by default (its menu offers 0.2, 0.4, 0.6, 0.8).

    Returns
    -------
    (min_x, min_y, max_x, max_y) : int, px
        ``min <= u < max``.

    >>> tool_roi(848, 480)
    (254, 144, 593, 336)
    """
    p, half = _F(fraction), _F(0.5)
    lo, hi = _F(half - half * p), _F(half + half * p)
    return (int(_F(width) * lo), int(_F(height) * lo), int(_F(width) * hi), int(_F(height) * hi))


@dataclass(frozen=True)
class DqtToolFigures:
    """What the tool prints for one frame (``None`` where it prints nothing).

    Attributes
    ----------
    fill_rate_pct : float or None, %
    distance_mm : float or None, mm
    angle_deg : float or None, degrees
    plane_fit_rms_mm : float or None, mm
    plane_fit_rms_pct : float or None, %
    z_accuracy_pct : float or None, %
    subpixel_rms_px : float or None, px
    """

    fill_rate_pct: float | None = None
    distance_mm: float | None = None
    angle_deg: float | None = None
    plane_fit_rms_mm: float | None = None
    plane_fit_rms_pct: float | None = None
    z_accuracy_pct: float | None = None
    subpixel_rms_px: float | None = None

    def to_json(self) -> dict[str, Any]:
        """The figures as ``metrics.dqt_tool`` holds them."""
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def _normalized32(intrinsics: Intrinsics, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``rs2_deproject_pixel_to_point``'s x/z and y/z in single precision (no distortion)."""
    if intrinsics.distorted:  # the tool's distortion loops are not reproduced: depthfix's lens, rounded
        xy = intrinsics.normalized(np.column_stack((u, v)).astype(float)).astype(_F)
        return xy[:, 0], xy[:, 1]
    return ((u.astype(_F) - _F(intrinsics.ppx)) / _F(intrinsics.fx),
            (v.astype(_F) - _F(intrinsics.ppy)) / _F(intrinsics.fy))


def _plane(points: np.ndarray) -> np.ndarray | None:
    """``plane_from_points``: (a, b, c, d) float32, ``None`` for the tool's zero plane."""
    centroid = np.cumsum(points, axis=0, dtype=_F)[-1] / _F(len(points))  # a sequential float sum
    q = (points - centroid).astype(_F)
    x, y, z = q[:, 0], q[:, 1], q[:, 2]

    def s(a: np.ndarray, b: np.ndarray) -> float:
        return float(np.sum((a * b).astype(np.float64)))  # float products, double sums

    xx, xy, xz, yy, yz, zz = s(x, x), s(x, y), s(x, z), s(y, y), s(y, z), s(z, z)
    det_x, det_y, det_z = yy * zz - yz * yz, xx * zz - xz * xz, xx * yy - xy * xy
    det_max = max(det_x, det_y, det_z)
    if det_max <= 0:
        return None
    if det_max == det_x:
        d = (_F(1), _F((xz * yz - xy * zz) / det_x), _F((xy * yz - xz * yy) / det_x))
    elif det_max == det_y:
        d = (_F((yz * xz - xy * zz) / det_y), _F(1), _F((xy * xz - yz * xx) / det_y))
    else:
        d = (_F((yz * xy - xz * yy) / det_z), _F((xz * xy - yz * xx) / det_z), _F(1))
    length = _F(np.sqrt(_F(_F(d[0] * d[0] + d[1] * d[1]) + d[2] * d[2])))
    n = [_F(c / length) for c in d]
    off = _F(-_F(_F(_F(n[0] * centroid[0]) + _F(n[1] * centroid[1])) + _F(n[2] * centroid[2])))
    return np.array([*n, off], dtype=_F)


def _evaluate(plane: np.ndarray, x: np.float32, y: np.float32, depth: np.float32) -> tuple[float, np.float32]:
    """``evaluate_pixel``: the plane at the deprojected point, and that point's z."""
    px, py = _F(depth * x), _F(depth * y)
    val = _F(_F(_F(plane[0] * px) + _F(plane[1] * py)) + _F(plane[2] * depth)) + plane[3]
    return float(_F(val)), depth


def _intersection_z_m(plane: np.ndarray, x: np.float32, y: np.float32) -> float:
    """``approximate_intersection`` on [0, 1000] m: z of the far end once the interval is under 1 mm (0: none)."""
    lo, hi = _F(0.0), _F(1000.0)
    while True:
        f, z = _evaluate(plane, x, y, hi)
        if abs(float(_F(hi - lo))) < 1e-3:
            return float(z)
        n, _ = _evaluate(plane, x, y, lo)
        if f * n > 0:
            return 0.0
        avg = _F(_F(hi + lo) / _F(2))
        mid, _ = _evaluate(plane, x, y, avg)
        if mid * n < 0:
            hi = avg
        else:
            lo = avg


def _length(p: np.ndarray) -> np.ndarray:
    return np.sqrt(((p[:, 0] * p[:, 0] + p[:, 1] * p[:, 1]) + p[:, 2] * p[:, 2]).astype(_F))


def dqt_tool_figures(raw: np.ndarray, intrinsics: Intrinsics, roi: tuple[int, int, int, int], *,
                     ground_truth_mm: int | None = None, baseline_mm: float | None = None,
                     focal_px: float | None = None) -> DqtToolFigures:
    """The tool's figures of one depth image (see the module docstring).

    Parameters
    ----------
    raw : (h, w) uint16
        Depth units; 0 = no data.
    intrinsics : Intrinsics
        Of the depth stream; ``depth_scale`` (m per unit) is the tool's ``units``.
    roi : (min_x, min_y, max_x, max_y) int, px
        ``min <= u < max``, inside the image.
    ground_truth_mm : int, optional, mm
        The tool's ground truth (a whole number); enables ``z_accuracy_pct``.
    baseline_mm : float, optional, mm
        Enables ``subpixel_rms_px``.
    focal_px : float, optional, px
        The depth stream's fx (default ``intrinsics.fx``).

    Returns
    -------
    DqtToolFigures
        Only ``fill_rate_pct`` when the ROI holds fewer than 3 points or they
        span no plane (the tool prints nothing else then).
    """
    x0, y0, x1, y1 = roi
    block = np.asarray(raw)[y0:y1, x0:x1]
    vv, uu = np.nonzero(block)  # row-major: the tool's loop order
    dist = block[vv, uu].astype(_F) * _F(intrinsics.depth_scale)
    xn, yn = _normalized32(intrinsics, uu + x0, vv + y0)
    pts = np.column_stack((dist * xn, dist * yn, dist)).astype(_F)
    fill = float(_F(_F(len(pts)) / _F((x1 - x0) * (y1 - y0))) * _F(100))
    plane = _plane(pts) if len(pts) >= 3 else None
    if plane is None:
        return DqtToolFigures(fill_rate_pct=fill)
    a, b, c, d = plane
    cx, cy = _normalized32(intrinsics, np.array([intrinsics.width / 2.0]), np.array([intrinsics.height / 2.0]))
    distance = _F(_F(-d) * _F(1000))
    angle = float(_F(float(np.arccos(np.abs(c))) / math.pi * 180.0))
    from depthfix.evaluator.metrology.introsort import (
        std_sort_order,  # numba: compiled code loads only where it is used
    )

    kept = pts[std_sort_order(pts[:, 2])]
    k = len(kept) // 200
    kept = kept[k:len(kept) - k]
    d2p = (_F(_F(a * kept[:, 0] + b * kept[:, 1]) + c * kept[:, 2]) + d).astype(_F)
    foot = (kept - d2p[:, None] * plane[:3]).astype(_F)
    dist_mm = (d2p * _F(1000)).astype(_F)
    rms = _F(math.sqrt(float(np.sum((dist_mm * dist_mm).astype(np.float64))) / len(dist_mm)))
    acc = None
    if ground_truth_mm:
        pivot_z = _F(_intersection_z_m(plane, cx[0], cy[0]))
        errors = np.sort((_F(_F(pivot_z * _F(1000)) - _F(ground_truth_mm)) + dist_mm).astype(_F))
        acc = float(_F(100) * _F(errors[len(errors) // 2] / _F(ground_truth_mm)))
    sub = None
    if baseline_mm is not None:
        f = intrinsics.fx if focal_px is None else focal_px
        bf = _F(_F(_F(baseline_mm) * _F(f)) * _F(intrinsics.depth_scale))
        disp = (bf / _length(kept) - bf / _length(foot)).astype(_F)
        sub = float(_F(math.sqrt(float(np.sum((disp * disp).astype(np.float64))) / len(disp))))
    return DqtToolFigures(fill_rate_pct=fill, distance_mm=float(distance), angle_deg=angle,
                          plane_fit_rms_mm=float(rms), plane_fit_rms_pct=float(_F(100) * _F(rms / distance)),
                          z_accuracy_pct=acc, subpixel_rms_px=sub)


def tool_temporal_noise_pct(raws: np.ndarray, depth_scale: float) -> float | None:
    """The tool's temporal noise over the last :data:`TOOL_TEMPORAL_FRAMES` frames of a ROI.

    Per pixel, the population standard deviation of its non-zero readings over
    their median (even counts: the mean of the two middle ones); then the
    median of that over every ROI pixel, a pixel without readings counting as
    0; times 100. Single precision throughout, as the tool computes it.

    Parameters
    ----------
    raws : (k, h, w) uint16
        The ROI of each frame whose plane the tool fitted, in order.
    depth_scale : float
        Metres per unit.

    Returns
    -------
    float or None, %
        ``None`` for fewer than 40 frames (the tool shows no temporal noise
        before it has 40).
    """
    if len(raws) < TOOL_TEMPORAL_FRAMES + 1:
        return None
    r = np.asarray(raws[-TOOL_TEMPORAL_FRAMES:])
    v = (r.astype(_F) * _F(depth_scale)).astype(_F) * _F(1000)
    ok = r > 0
    cnt = ok.sum(axis=0)
    have = cnt > 0
    safe = np.maximum(cnt, 1).astype(_F)
    mean = np.cumsum(v, axis=0, dtype=_F)[-1] / safe
    dev = np.where(ok, v - mean, _F(0)).astype(_F)
    std = np.sqrt(np.cumsum(dev * dev, axis=0, dtype=_F)[-1] / safe).astype(_F)
    srt = np.sort(np.where(ok, v, np.inf).astype(_F), axis=0)
    hi_i = (cnt // 2)[None]
    lo_i = np.maximum(cnt // 2 - 1, 0)[None]
    upper = np.take_along_axis(srt, np.minimum(hi_i, len(r) - 1), axis=0)[0]
    lower = np.take_along_axis(srt, lo_i, axis=0)[0]
    median = np.where(cnt % 2 == 0, _F(lower + upper) / _F(2), upper).astype(_F)
    ratio = np.where(have & (median != 0), std / np.where(have, median, _F(1)), _F(0)).astype(_F).ravel()
    ratio.sort()
    m = len(ratio)
    mid = _F(_F(ratio[m // 2 - 1] + ratio[m // 2]) / _F(2)) if m % 2 == 0 else ratio[m // 2]
    return float(_F(mid) * _F(100))
