"""Depth alignment: a depth image reprojected from one camera into another, z-buffered.

The one home of depth-to-colour alignment. Recordings that hold depth in the
depth camera's own frame (a ROS bag without ``aligned_depth_to_color``, an
Azure Kinect ``.mkv``, a RealSense file read without pyrealsense2) are
aligned here, given both cameras' intrinsics (with their lens models) and
the rigid transform ``color_from_depth``; depth that librealsense's
``rs.align`` aligned is converted to colour-camera z here too
(:meth:`DepthReprojector.target_z`).

Each valid depth pixel is deprojected through the depth camera's lens model
at its centre, moved into the target camera and projected through the target
camera's lens model. How the target pixels are then filled is the
``method``:

``"nearest"`` (the default)
    Each target pixel takes the depth sample whose projected centre is
    nearest to it, among the samples of the front-most surface (a z-buffer
    with a relative ``occlusion_fraction``) whose projected cell, grown by
    half a target pixel, covers it. The value is not the sample's own z but
    the z at the *target pixel's* ray of the sample's tangent plane
    (:mod:`depthfix.sources.align.tangents`): exact on a plane, wherever the plane is
    valid, with any lens models. Every target pixel carries one camera
    sample (nothing is averaged), so the camera's noise is kept: a
    barycentric interpolation between samples would lower the measured
    noise by up to 29 % on same-size images.
``"rs_align"``
    librealsense's ``rs.align`` rule, as its x86 build (SSE) runs it: each
    sample's pixel corners ``(u - 0.5, v - 0.5)`` and, when the depth image
    has fewer pixels per degree than the target, ``(u + 0.5, v + 0.5)``
    are projected at the sample's depth and truncated after adding 0.5;
    every target pixel of that rectangle (of the first corner alone
    otherwise), clipped to the image, gets the sample's value, the nearest
    winning. For pinhole cameras it computes in float32 in librealsense's
    order and gives pyrealsense2's ``rs.align`` output bit for bit; lens
    models are applied exactly (librealsense's SSE build projects every
    colour lens but ``modified_brown_conrady`` as a pinhole). The value is
    then converted from depth-camera to target-camera z on each target
    pixel's ray. On a slope it is off by up to the depth change over a
    pixel, and where footprints overlap the nearest of several noisy
    samples wins, which biases depth toward the camera.

Output values are raw depth units of ``output_depth_scale`` in the target
camera (0 = no data; depth beyond the 16-bit range is no data too). Where
depth and target are one camera (equal intrinsics, identity transform) the
depth passes through, in the output's units. The per-pixel passes are
compiled with numba (:mod:`depthfix.sources.align.splat`).

>>> import numpy as np
>>> from depthfix.camera import Intrinsics
>>> from depthfix.pose import Pose
>>> k = Intrinsics(8, 6, 10.0, 10.0, 3.5, 2.5, depth_scale=0.001)
>>> depth = np.full((6, 8), 600, np.uint16)
>>> out = reproject_depth(depth, k, k, Pose.identity())
>>> bool((out == 600).all())
True
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from depthfix.camera import Intrinsics
from depthfix.errors import DepthfixError
from depthfix.pose import Pose

__all__ = ["ALIGNED_DEPTH_SCALE", "METHODS", "DepthReprojector", "ReprojectParams", "alignment_record",
           "reproject_depth"]


METHODS = ("nearest", "rs_align")
ALIGNED_DEPTH_SCALE = 0.0001
"""Metres per unit the importers store depthfix-aligned depth in (0.1 mm, up to 6.5535 m): finer than the
cameras' 1 mm, so each sample's correction to the target pixel's ray is not rounded away again."""
_MAX_BLOCK = 9  # target pixels per axis one sample may fill (a 9x magnification)
_MARGIN_PX = 0.05  # a sample's cell grows by this much, so cells meet despite rounding
_UNITS_MAX = np.iinfo(np.uint16).max
_RS_DEGREES = np.float32(57.2957795)  # librealsense's rs2_fov
_RS_SPECIAL = (((640, 240), (320, 180)), ((640, 480), (640, 360)))  # sizes its SSE build fills as rectangles


@dataclass(frozen=True)
class ReprojectParams:
    """How :class:`DepthReprojector` fills target pixels.

    Attributes
    ----------
    method : str
        ``nearest`` or ``rs_align`` (see the module docstring).
    occlusion_fraction : float
        ``nearest``: a sample lies behind another surface when its z exceeds
        the front-most z at the target pixel by more than this fraction
        (0.01: 6 mm at 600 mm, above depth noise, below an object's depth).
    edge_angle_deg : float, degrees
        ``nearest``: neighbouring samples whose depth step implies a surface
        turned more than this from facing the camera belong to different
        surfaces and give no tangent (80: a step above 5.7 pixel widths,
        3.8 mm per pixel at 600 mm and f = 900).
    """

    method: str = "nearest"
    occlusion_fraction: float = 0.01
    edge_angle_deg: float = 80.0

    def __post_init__(self) -> None:
        from depthfix.bounds import check_number

        if self.method not in METHODS:
            raise DepthfixError(f"unknown alignment method {self.method!r}", hint=f"use one of {', '.join(METHODS)}")
        check_number("occlusion_fraction", self.occlusion_fraction, low=0.0, high=1.0)
        check_number("edge_angle_deg", self.edge_angle_deg, low=0.0, high=90.0, low_open=True, high_open=True)

    def to_json(self) -> dict[str, Any]:
        """The ``capture.json`` ``alignment`` parameters."""
        if self.method == "rs_align":
            return {"method": self.method}
        return {"method": self.method, "occlusion_fraction": self.occlusion_fraction,
                "edge_angle_deg": self.edge_angle_deg}


def alignment_record(method: str, color_from_depth: Pose, depth_intrinsics: Intrinsics,
                     **extra: Any) -> dict[str, Any]:
    """The ``capture.json`` ``alignment`` record, the same for every source.

    Parameters
    ----------
    method : str
        ``none`` (depth and colour are one camera), ``nearest`` or
        ``rs_align`` (depthfix), ``rs.align`` (librealsense).
    color_from_depth : Pose
        Depth camera to colour camera, mm.
    depth_intrinsics : Intrinsics
    **extra
        Added as they are (the parameters, the library, a note).

    Returns
    -------
    dict
    """
    return {"method": method, "to": "color", "z": "colour camera",
            "R_color_from_depth": np.asarray(color_from_depth.R_camera_from_fixture, dtype=float).tolist(),
            "t_color_from_depth_mm": np.asarray(color_from_depth.t_camera_from_fixture_mm, dtype=float).tolist(),
            "depth_intrinsics": depth_intrinsics.to_json(), **extra}


def _grid(width: int, height: int, offset: float = 0.0) -> np.ndarray:
    u, v = np.meshgrid(np.arange(width, dtype=float) + offset, np.arange(height, dtype=float) + offset)
    return np.column_stack((u.ravel(), v.ravel()))


def _pixels_per_degree(k: Intrinsics) -> tuple[np.float32, np.float32]:
    """The pixels per degree of librealsense's ``rs2_fov``, in float32 like it."""
    f32 = np.float32
    out = []
    for size, f, pp in ((k.width, k.fx, k.ppx), (k.height, k.fy, k.ppy)):
        edge = f32(pp) + f32(0.5)
        fov = (np.arctan2(edge, f32(f)) + np.arctan2(f32(size) - edge, f32(f))) * _RS_DEGREES
        out.append(f32(size) / fov)
    return out[0], out[1]


class DepthReprojector:
    """Reproject depth images of one camera into another.

    Everything that depends on the cameras alone is computed once.

    Parameters
    ----------
    depth_intrinsics : Intrinsics
        The depth camera; its ``depth_scale`` is that of the depth images.
    target_intrinsics : Intrinsics
        The camera to align to (the colour camera).
    color_from_depth : Pose
        Maps depth-camera points (mm) to target-camera points:
        ``p_target = R @ p_depth + t`` (``R_camera_from_fixture`` and
        ``t_camera_from_fixture_mm`` of the pose, the "fixture" being the
        depth camera).
    params : ReprojectParams, optional
    output_depth_scale : float, optional
        Metres per unit of the aligned depth (default: the input's). A finer
        unit keeps the sub-unit correction of each sample to the target
        pixel's ray, instead of rounding it to the input's unit again.

    Examples
    --------
    A plane seen by a depth camera 50 mm to the colour camera's right:

    >>> from depthfix.camera import Intrinsics
    >>> from depthfix.pose import Pose
    >>> k = Intrinsics(64, 48, 60.0, 60.0, 31.5, 23.5, depth_scale=0.0001)
    >>> r = DepthReprojector(k, k, Pose(np.eye(3), np.array([50.0, 0.0, 0.0])))
    >>> out = r(np.full((48, 64), 6000, np.uint16))
    >>> sorted(np.unique(out).tolist())
    [0, 6000]
    >>> int((out[:, :5] > 0).sum()), int((out[:, 10:] == 6000).all())
    (0, 1)
    """

    def __init__(self, depth_intrinsics: Intrinsics, target_intrinsics: Intrinsics, color_from_depth: Pose,
                 params: ReprojectParams | None = None, *, output_depth_scale: float | None = None) -> None:
        self.depth_intrinsics = kd = depth_intrinsics
        self.target_intrinsics = kt = target_intrinsics
        self.color_from_depth = color_from_depth
        self.params = params or ReprojectParams()
        self.output_depth_scale = float(output_depth_scale or depth_intrinsics.depth_scale)
        if not 0 < self.output_depth_scale <= depth_intrinsics.depth_scale:
            raise DepthfixError(f"output_depth_scale {output_depth_scale} must be positive and at most the input's "
                                f"{depth_intrinsics.depth_scale}")
        self._R = np.ascontiguousarray(color_from_depth.R_camera_from_fixture, np.float64)
        self._t = np.ascontiguousarray(color_from_depth.t_camera_from_fixture_mm, np.float64)
        keys = ("width", "height", "fx", "fy", "ppx", "ppy", "model", "coeffs")
        self.is_identity = (all(getattr(kd, k) == getattr(kt, k) for k in keys)
                            and np.array_equal(self._R, np.eye(3)) and not self._t.any())
        """Depth and target are one camera: depth passes through."""
        target_rays = kt.normalized(_grid(kt.width, kt.height))
        self._target_rays = target_rays.reshape(kt.height, kt.width, 2)
        self._denom: np.ndarray | None = None
        self._k = np.array([kt.fx, kt.fy, kt.ppx, kt.ppy], np.float64)
        if self.is_identity:
            return
        if self.params.method == "nearest":
            from depthfix.sources.align.tangents import tangent_tables

            rays = kd.normalized(_grid(kd.width, kd.height)).reshape(kd.height, kd.width, 2)
            self._rx, self._ry = np.ascontiguousarray(rays[..., 0]), np.ascontiguousarray(rays[..., 1])
            self._tables = tangent_tables(rays, kd.fx, kd.fy, kd.depth_scale * 1000.0)
            self._trx = np.ascontiguousarray(target_rays[:, 0], np.float32)
            self._try = np.ascontiguousarray(target_rays[:, 1], np.float32)
        else:
            self._init_rs_align()

    def _init_rs_align(self) -> None:
        kd, kt = self.depth_intrinsics, self.target_intrinsics
        f32 = np.float32
        d_ppd, t_ppd = _pixels_per_degree(kd), _pixels_per_degree(kt)
        special = ((kd.width, kd.height), (kt.width, kt.height)) in _RS_SPECIAL
        self._rect = bool(d_ppd[0] < t_ppd[0] or d_ppd[1] < t_ppd[1] or special)
        corners = []
        for offset in ((-0.5, 0.5) if self._rect else (-0.5,)):
            if kd.distorted:
                xy = kd.normalized(_grid(kd.width, kd.height, offset)).astype(f32)
                x, y = xy[:, 0].reshape(kd.height, kd.width), xy[:, 1].reshape(kd.height, kd.width)
            else:  # as librealsense precomputes them: ((float)u + offset - ppx) / fx, in float32
                u = np.arange(kd.width, dtype=f32) + f32(offset)
                v = np.arange(kd.height, dtype=f32) + f32(offset)
                x = np.broadcast_to((u - f32(kd.ppx)) / f32(kd.fx), (kd.height, kd.width))
                y = np.broadcast_to(((v - f32(kd.ppy)) / f32(kd.fy))[:, None], (kd.height, kd.width))
            corners.append((np.ascontiguousarray(x), np.ascontiguousarray(y)))
        self._corners = corners
        self._R32 = self._R.astype(f32)
        self._t32_m = (self._t / 1000.0).astype(f32)
        self._k32 = self._k.astype(f32)

    def to_json(self) -> dict[str, Any]:
        """The ``capture.json`` ``alignment`` record."""
        if self.is_identity:
            return alignment_record("none", self.color_from_depth, self.depth_intrinsics,
                                    note="depth and colour are one camera (same intrinsics, identity transform)")
        return alignment_record(**self.params.to_json(), color_from_depth=self.color_from_depth,
                                depth_intrinsics=self.depth_intrinsics,
                                implementation="depthfix.sources.align.reproject",
                                output_depth_scale=self.output_depth_scale)

    def __call__(self, depth: np.ndarray) -> np.ndarray:
        """Align one depth image.

        Parameters
        ----------
        depth : (h, w) uint16
            Raw depth units of the depth camera (0 = no data).

        Returns
        -------
        (target height, target width) uint16
            Raw depth units of ``output_depth_scale`` in the target camera.
        """
        kd = self.depth_intrinsics
        depth = np.asarray(depth)
        if depth.shape != (kd.height, kd.width) or depth.dtype != np.uint16:
            raise DepthfixError(f"depth image is {depth.dtype} {depth.shape[::-1]} but the depth camera is uint16 "
                                f"{kd.width}x{kd.height}", hint="give the depth stream's own intrinsics")
        depth = np.ascontiguousarray(depth)
        if self.is_identity:
            return self._rescale(depth)
        if self.params.method == "rs_align":
            return self.target_z(self._rs_align(depth))
        return self._nearest(depth)

    def _rescale(self, depth: np.ndarray) -> np.ndarray:
        ratio = self.depth_intrinsics.depth_scale / self.output_depth_scale
        if ratio == 1.0:
            return depth.copy()
        out = np.rint(depth * ratio)
        return np.where(out <= _UNITS_MAX, out, 0).astype(np.uint16)

    def target_z(self, source_z: np.ndarray) -> np.ndarray:
        """Convert depth-camera z written at target pixels to target-camera z, in output units.

        The input is the ``rs_align`` rule's or librealsense's ``rs.align``'s output.

        The point lies on the target pixel's ray (through the target's lens
        model) and its depth-camera z is known; the two differ when the
        transform rotates or moves along z (a D415's colour imager: a few
        tenths of a millimetre at half a metre).

        Parameters
        ----------
        source_z : (target height, target width) uint16
            Depth-camera z in the depth images' units; 0 = no data.

        Returns
        -------
        (target height, target width) uint16
            Rounded to the nearest output unit; 0 where there is no data or
            z leaves the 16-bit range.
        """
        from depthfix.sources.align.splat import to_target_z

        kt = self.target_intrinsics
        source_z = np.asarray(source_z)
        if source_z.shape != (kt.height, kt.width) or source_z.dtype != np.uint16:
            raise DepthfixError(f"aligned depth is {source_z.dtype} {source_z.shape[::-1]} but the target camera is "
                                f"uint16 {kt.width}x{kt.height}")
        if self.is_identity:
            return self._rescale(source_z)
        c = self._R[:, 2]
        if self._denom is None:
            rays = self._target_rays
            self._denom = np.ascontiguousarray(c[0] * rays[..., 0] + c[1] * rays[..., 1] + c[2])
        unit_mm = self.output_depth_scale * 1000.0
        shift = (c[0] * self._t[0] + c[1] * self._t[1] + c[2] * self._t[2]) / unit_mm
        return to_target_z(np.ascontiguousarray(source_z), self._denom,
                           self.depth_intrinsics.depth_scale / self.output_depth_scale, shift)

    # -- the nearest-sample rule -------------------------------------------------------------
    def _nearest(self, depth: np.ndarray) -> np.ndarray:
        from depthfix.sources.align.medians import span_median
        from depthfix.sources.align.splat import project_samples, reach, splat_nearest
        from depthfix.sources.align.tangents import tangent_planes

        kd, kt, p = self.depth_intrinsics, self.target_intrinsics, self.params
        pinhole = not kt.distorted
        qz, x, y, u, v = project_samples(depth, self._rx, self._ry, self._R, self._t, kd.depth_scale * 1000.0,
                                         self._k, pinhole)
        if not pinhole:
            sample = np.isfinite(qz)
            uv = kt.project_normalized(np.column_stack((x[sample], y[sample]))).astype(np.float32)
            u[sample], v[sample] = uv[:, 0], uv[:, 1]
        surfaces = tangent_planes(depth, self._tables, p.edge_angle_deg, self._R, self._t)
        *reach_px, lone_u, lone_v = reach(u, v, surfaces.same_u, surfaces.same_v)
        # a sample with no neighbour along an axis reaches half the frame's median span both ways
        lone = tuple(span_median(reach_px[2 * c], reach_px[2 * c + 1]) / 2 if any_lone else 0.5
                     for c, any_lone in enumerate((lone_u, lone_v)))
        # No correction beyond the steepest surface's change over the distance (in depth pixels, plus one).
        slope = math.tan(math.radians(p.edge_angle_deg))
        f_d, f_t = min(kd.fx, kd.fy), min(kt.fx, kt.fy)
        return splat_nearest(u, v, qz, surfaces.planes, tuple(reach_px), lone, self._trx, self._try,
                             (kt.height, kt.width), np.float32(slope * 2.0 / f_d), np.float32(f_d / f_t),
                             np.float32(1.0 + p.occlusion_fraction), np.float32(self.output_depth_scale * 1000.0),
                             np.float32(_MARGIN_PX), np.float32(_MAX_BLOCK / 2.0))

    # -- librealsense's rule -------------------------------------------------------------------
    def _rs_align(self, depth: np.ndarray) -> np.ndarray:
        """Depth-camera z (input units) at target pixels, by librealsense's footprint rule."""
        from depthfix.sources.align.splat import fill_footprints, footprint_corners

        kd, kt = self.depth_intrinsics, self.target_intrinsics
        pinhole = not kt.distorted
        ends = []
        for xs, ys in self._corners:
            cu, cv = footprint_corners(depth, xs, ys, np.float32(kd.depth_scale), self._R32, self._t32_m,
                                       self._k32, pinhole)
            if not pinhole:
                ok = np.isfinite(cu)
                uv = kt.project_normalized(np.column_stack((cu[ok], cv[ok])))
                cu, cv = np.full(cu.shape, np.nan), np.full(cv.shape, np.nan)
                cu[ok], cv[ok] = uv[:, 0] + 0.5, uv[:, 1] + 0.5
            ends.append((cu, cv))
        (u0, v0), (u1, v1) = ends[0], ends[-1]
        return fill_footprints(depth, u0, v0, u1, v1, (kt.height, kt.width))


def reproject_depth(depth: np.ndarray, depth_intrinsics: Intrinsics, target_intrinsics: Intrinsics,
                    color_from_depth: Pose, *, method: str = "nearest") -> np.ndarray:
    """Align one depth image to another camera (see :class:`DepthReprojector` for many frames).

    Parameters
    ----------
    depth : (h, w) uint16
        Raw depth of the depth camera.
    depth_intrinsics, target_intrinsics : Intrinsics
    color_from_depth : Pose
        ``p_target = R @ p_depth + t``, mm.
    method : str
        ``nearest`` or ``rs_align``.

    Returns
    -------
    (target height, target width) uint16
    """
    return DepthReprojector(depth_intrinsics, target_intrinsics, color_from_depth, ReprojectParams(method))(depth)
