"""The ``sgbm`` noise model: a rendered IR stereo pair matched by OpenCV StereoSGBM.

Both imagers of the rectified pair are ray cast (:mod:`depthfix.raycast`) with
the camera's IR intrinsics from their own centres. An active camera's
projector throws a fixed random dot pattern; a dot lands on the surface point
the projector ray hits, so both views see it on the same point (consistent
texture), and it is missing where the projector is shadowed. A passive camera
sees only the room light on the surface texture and shading, so a surface that
does not change along the epipolar (horizontal) lines, such as a horizontal
cylinder, gives the matcher nothing to lock on to.

StereoSGBM's disparity becomes depth in the left imager's frame,
``z = f B / d``; the points are then moved into the output (colour) frame and
splatted with a z-buffer onto its pixels, as a RealSense "align to colour"
does, so edge fattening, holes and mismatches land where real stereo puts them.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import cv2
import numpy as np

from depthfix.camera import Intrinsics
from depthfix.pose import Pose
from depthfix.raycast import cast_pixels, pixel_rays
from depthfix.simulator.cameras import CameraModel
from depthfix.simulator.paint import albedo, render_image, shade, to_uint8
from depthfix.simulator.scene import visible_from

if TYPE_CHECKING:
    from depthfix.simulator.noise import Rendering, SgbmNoise

__all__ = ["DOT_SIGMA_PX", "SgbmResult", "disparity_to_output_depth", "dot_pattern", "render_ir_pair", "sgbm_depth"]

_PROJECTOR_FOV_SCALE = 0.8  # projector focal / IR focal: the pattern overfills the IR view
DOT_SIGMA_PX = 1.6  # dot radius in the projector image (twice the IR resolution)
_PATTERN_SEED = 415  # the projector's pattern is a fixed physical property
_LUMA = np.array([0.299, 0.587, 0.114])


@functools.lru_cache(maxsize=4)
def dot_pattern(width: int, height: int, dot_count: int) -> np.ndarray:
    """The projector's fixed dot image.

    Parameters
    ----------
    width, height : int
        Size of the projector image, px.
    dot_count : int
        Number of dots.

    Returns
    -------
    (height, width) float32
        Dot intensity, 1 at a dot's centre.
    """
    rng = np.random.default_rng(_PATTERN_SEED)
    img = np.zeros((height, width), dtype=np.float32)
    x = rng.integers(0, width, dot_count)
    y = rng.integers(0, height, dot_count)
    img[y, x] = 1.0
    img = cv2.GaussianBlur(img, (0, 0), DOT_SIGMA_PX)
    return img / max(float(img.max()), 1e-12)


def _projector_intrinsics(camera: CameraModel) -> Intrinsics:
    w, h = 2 * camera.width, 2 * camera.height
    assert camera.stereo is not None
    f = 2.0 * _PROJECTOR_FOV_SCALE * camera.stereo.ir_focal_px
    return Intrinsics(width=w, height=h, fx=f, fy=f, ppx=(w - 1) / 2.0, ppy=(h - 1) / 2.0)


def _sample(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear lookup of ``img`` at (n, 2) pixel positions, 0 outside."""
    h, w = img.shape
    u, v = uv[:, 0], uv[:, 1]
    inside = (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    u = np.clip(np.nan_to_num(u, nan=-1.0), 0, w - 1.001)
    v = np.clip(np.nan_to_num(v, nan=-1.0), 0, h - 1.001)
    u0, v0 = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
    fu, fv = u - u0, v - v0
    val = ((img[v0, u0] * (1 - fu) + img[v0, u0 + 1] * fu) * (1 - fv)
           + (img[v0 + 1, u0] * (1 - fu) + img[v0 + 1, u0 + 1] * fu) * fv)
    return np.where(inside, val, 0.0)


def _imager_pose(pose: Pose, centre_mm: np.ndarray) -> Pose:
    """The pose of an imager at ``centre_mm`` in the output frame, with its orientation."""
    return Pose(pose.R_camera_from_fixture, pose.t_camera_from_fixture_mm - centre_mm)


def render_ir_pair(rendering: Rendering, model: SgbmNoise, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Render the left and right 8-bit IR images of the stereo pair.

    Parameters
    ----------
    rendering : Rendering
        Of a stereo camera; the imagers share the output frame's orientation,
        and the room light sits where ``rendering.lighting`` puts it in the
        output frame.
    model : SgbmNoise
    rng : numpy.random.Generator
        Sensor noise.

    Returns
    -------
    left, right : (h, w) uint8
        Rectified IR images at :meth:`CameraModel.ir_intrinsics`.
    """
    scene, stickers, camera, lighting, pose = (rendering.scene, rendering.stickers, rendering.camera,
                                               rendering.lighting, rendering.pose)
    ir = camera.ir_intrinsics()
    light = pose.to_fixture(np.asarray(lighting.light_offset_mm, dtype=float)[None, :])[0]
    projector = pose.to_fixture(camera.projector[None, :])[0]
    projector_pose = _imager_pose(pose, camera.projector)
    proj_intr = _projector_intrinsics(camera)
    pattern = dot_pattern(proj_intr.width, proj_intr.height, model.dot_count)
    room = 0.5 if camera.active else 1.0  # an IR-pass filter sees less of the room light

    def radiance(p: np.ndarray, f: np.ndarray, d: np.ndarray) -> np.ndarray:
        alb = albedo(scene, stickers, p, f)
        out = room * (shade(scene, stickers, p, f, d, light, lighting, surface_albedo=alb) @ _LUMA)
        if camera.active:
            # rows R @ p + t; einsum, not Pose.to_camera's matmul: no BLAS threads for a skinny product
            pc = (np.einsum("ij,kj->ik", p, projector_pose.R_camera_from_fixture)
                  + projector_pose.t_camera_from_fixture_mm)
            front = pc[:, 2] > 1e-6
            uv = np.full((len(p), 2), -1.0)
            uv[front] = proj_intr.project(np.compress(front, pc, axis=0))  # compress: pc[front], faster
            dots = _sample(pattern, uv)
            lit = np.flatnonzero(dots > 1e-3)
            if len(lit):
                dots[lit] *= visible_from(scene, p[lit], projector)
                to_p = projector - p[lit]
                to_p /= np.linalg.norm(to_p, axis=1, keepdims=True)
                cos = np.abs(np.einsum("ij,ij->i", scene.mesh.face_normals[f[lit]], to_p))
                dots[lit] *= cos * (alb[lit] @ _LUMA)
            out = out + model.dot_gain * dots
        return out[:, None]

    images = []
    for centre in (camera.left_mm, camera.right_mm):
        cast = cast_pixels(scene.mesh, ir, _imager_pose(pose, centre))
        img = render_image(scene, cast, radiance, 1)[:, :, 0]
        images.append(to_uint8(img, rng, model.ir_noise_dn, gamma=1.0))
    return images[0], images[1]


def _num_disparities(camera: CameraModel) -> int:
    assert camera.stereo is not None
    d_max = camera.stereo.ir_focal_px * camera.stereo.baseline_mm / camera.min_depth_mm
    return int(min(16 * math.ceil(d_max / 16.0), 16 * (camera.width // 32)))


def disparity_to_output_depth(disparity_px: np.ndarray, camera: CameraModel,
                              intrinsics: Intrinsics) -> np.ndarray:
    """Turn a left-imager disparity map into depth on the output frame's pixels.

    Parameters
    ----------
    disparity_px : (h, w) float, px
        Disparity at the left IR imager's pixels; NaN or <= 0 where invalid.
    camera : CameraModel
        A stereo camera.
    intrinsics : Intrinsics
        The output frame (its lens is applied when the points are projected).

    Returns
    -------
    (height, width) float, mm
        z in the output frame, NaN where no point lands; the nearest point
        wins where several land on one pixel.
    """
    assert camera.stereo is not None
    ir = camera.ir_intrinsics()
    valid = np.isfinite(disparity_px) & (disparity_px > 0)
    v, u = np.nonzero(valid)
    z_left = camera.stereo.ir_focal_px * camera.stereo.baseline_mm / disparity_px[v, u]
    keep = (z_left >= camera.min_depth_mm) & (z_left <= camera.max_depth_mm)
    u, v, z_left = u[keep], v[keep], z_left[keep]
    p = pixel_rays(ir, np.column_stack((u, v)).astype(float)) * z_left[:, None] + camera.left_mm
    out = np.full((intrinsics.height, intrinsics.width), np.nan)
    p = np.compress(p[:, 2] > 0, p, axis=0)  # compress: the rows a mask selects, faster than p[mask]
    uv = intrinsics.project(p)
    good = np.isfinite(uv).all(axis=1)
    uv = np.rint(np.compress(good, uv, axis=0)).astype(np.int64)
    p = np.compress(good, p, axis=0)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < intrinsics.width) & (uv[:, 1] >= 0) & (uv[:, 1] < intrinsics.height)
    lin = uv[inside, 1] * intrinsics.width + uv[inside, 0]
    z = p[inside, 2]
    order = np.argsort(z, kind="stable")
    first_lin, first = np.unique(lin[order], return_index=True)
    out.reshape(-1)[first_lin] = z[order][first]
    return out


@dataclass(frozen=True, eq=False)
class SgbmResult:
    """What the ``sgbm`` model computed.

    Attributes
    ----------
    depth_mm : (height, width) float, mm
        Output-frame depth, NaN where there is none.
    left, right : (h, w) uint8
        The IR images that were matched.
    disparity_px : (h, w) float, px
        StereoSGBM's disparity at the left imager's pixels, NaN where invalid.
    """

    depth_mm: np.ndarray = field(repr=False)
    left: np.ndarray = field(repr=False)
    right: np.ndarray = field(repr=False)
    disparity_px: np.ndarray = field(repr=False)


def sgbm_depth(rendering: Rendering, model: SgbmNoise, rng: np.random.Generator) -> SgbmResult:
    """Depth from a rendered IR pair matched by StereoSGBM.

    Parameters
    ----------
    rendering : Rendering
        Of a stereo camera.
    model : SgbmNoise
    rng : numpy.random.Generator

    Returns
    -------
    SgbmResult
    """
    left, right = render_ir_pair(rendering, model, rng)
    bs = int(model.block_size_px) | 1
    matcher = cv2.StereoSGBM.create(
        minDisparity=0, numDisparities=_num_disparities(rendering.camera), blockSize=bs,
        P1=8 * bs * bs, P2=32 * bs * bs, disp12MaxDiff=1, preFilterCap=63,
        uniquenessRatio=int(model.uniqueness_ratio), speckleWindowSize=int(model.speckle_window_px),
        speckleRange=int(model.speckle_range_px), mode=cv2.STEREO_SGBM_MODE_SGBM)
    raw = matcher.compute(left, right).astype(np.float64) / 16.0
    disparity = np.where(raw > 0, raw, np.nan)
    depth = disparity_to_output_depth(disparity, rendering.camera, rendering.intrinsics)
    return SgbmResult(depth_mm=depth, left=left, right=right, disparity_px=disparity)
