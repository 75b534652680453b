"""Depth noise models: ``none``, ``gaussian:SIGMA_MM``, ``stereo`` and ``sgbm``.

``none``
    The exact z of the ray hit at each pixel centre.
``gaussian:SIGMA_MM``
    Each point moves along its pixel's ray by a normal error of standard
    deviation ``SIGMA_MM`` (so z changes by that error times ``z / range``).
``stereo``
    The analytic stereo model. Disparity ``d = f B / z`` (f the IR focal
    length, B the baseline) gets a normal error of ``subpixel_sigma_px`` and
    is quantised to ``disparity_step_px``, so ``sigma_z = z**2 sigma_d / (f B)``.
    Pixels are dropped where the disparity leaves the matcher's range, where
    the surface is seen at a grazing angle (a linear ramp of drop probability
    between ``grazing_start_deg`` and ``grazing_end_deg`` from the normal),
    and where either stereo imager, or the projector of an active camera,
    cannot see the point (a shadow ray from the hit point to its centre).
    The error moves the point along its output pixel's ray.
``sgbm``
    Left and right IR images are rendered and matched with OpenCV's
    StereoSGBM (see :mod:`depthfix.simulator.sgbm`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from depthfix.errors import DepthfixError
from depthfix.raycast import cast_rays
from depthfix.simulator.cameras import CameraModel
from depthfix.simulator.scene import Scene

__all__ = [
    "GaussianNoise",
    "NoNoise",
    "NoiseModel",
    "SgbmNoise",
    "StereoNoise",
    "apply_gaussian",
    "apply_stereo",
    "parse_noise",
    "visible_from",
]

_SHADOW_T_MIN_MM = 0.01


@dataclass(frozen=True)
class NoNoise:
    """Exact depth."""

    name: str = "none"

    def to_json(self) -> dict[str, Any]:
        """Parameters as recorded in ``truth.json``."""
        return asdict(self)


@dataclass(frozen=True)
class GaussianNoise:
    """Normal error along the ray.

    Attributes
    ----------
    sigma_mm : float
        Standard deviation of the error along the ray, mm.
    """

    sigma_mm: float
    name: str = "gaussian"

    def to_json(self) -> dict[str, Any]:
        """Parameters as recorded in ``truth.json``."""
        return asdict(self)


@dataclass(frozen=True)
class StereoNoise:
    """The analytic stereo model (disparity noise, quantisation, dropouts).

    Attributes
    ----------
    grazing_start_deg : float
        Angle between the surface normal and the line of sight where dropouts
        start, degrees.
    grazing_end_deg : float
        Angle where every pixel is dropped, degrees.
    occlusion : bool
        Drop pixels that a stereo imager (or the projector) cannot see.
    """

    grazing_start_deg: float = 70.0
    grazing_end_deg: float = 85.0
    occlusion: bool = True
    name: str = "stereo"

    def to_json(self) -> dict[str, Any]:
        """Parameters as recorded in ``truth.json``."""
        return asdict(self)


@dataclass(frozen=True)
class SgbmNoise:
    """Rendered IR stereo pair matched by OpenCV StereoSGBM.

    Attributes
    ----------
    block_size_px : int
        SGBM matching block size, px (odd).
    uniqueness_ratio : int
        SGBM uniqueness margin, percent.
    speckle_window_px : int
        Largest speckle (in pixels) that SGBM's filter removes.
    speckle_range_px : int
        Disparity variation allowed inside a speckle, px.
    dot_count : int
        Number of projected dots over the projector's field of view (active
        cameras). An approximation: chosen so that a matching block at about
        600 mm sees about one dot, which with the ambient IR texture is what
        makes a D400 match.
    dot_gain : float
        Brightness of a dot relative to a white surface under the room light.
    ir_noise_dn : float
        Standard deviation of the IR sensor noise, DN (8-bit).
    """

    block_size_px: int = 5
    uniqueness_ratio: int = 10
    speckle_window_px: int = 100
    speckle_range_px: int = 2
    dot_count: int = 20000
    dot_gain: float = 1.2
    ir_noise_dn: float = 1.5
    name: str = "sgbm"

    def to_json(self) -> dict[str, Any]:
        """Parameters as recorded in ``truth.json``."""
        return asdict(self)


NoiseModel = NoNoise | GaussianNoise | StereoNoise | SgbmNoise
_KNOWN = "none, gaussian:SIGMA_MM (e.g. gaussian:0.5), stereo, sgbm"


def parse_noise(spec: str | NoiseModel) -> NoiseModel:
    """A noise model from its command-line form.

    Parameters
    ----------
    spec : str or noise model
        ``"none"``, ``"gaussian:SIGMA_MM"``, ``"stereo"`` or ``"sgbm"``; a
        model is returned as is.

    Raises
    ------
    DepthfixError
        For an unknown model or a bad sigma.
    """
    if isinstance(spec, NoNoise | GaussianNoise | StereoNoise | SgbmNoise):
        return spec
    text = str(spec).strip().lower()
    name, _, arg = text.partition(":")
    if name == "gaussian":
        try:
            sigma = float(arg)
        except ValueError:
            raise DepthfixError(f"--noise {spec!r} needs a sigma in mm", hint=f"known: {_KNOWN}") from None
        if not (math.isfinite(sigma) and sigma >= 0):
            raise DepthfixError(f"--noise {spec!r}: sigma must be a non-negative number of mm",
                                hint=f"known: {_KNOWN}")
        return GaussianNoise(sigma_mm=sigma)
    if arg:
        raise DepthfixError(f"--noise {spec!r}: model {name!r} takes no parameter", hint=f"known: {_KNOWN}")
    models: dict[str, NoiseModel] = {"none": NoNoise(), "stereo": StereoNoise(), "sgbm": SgbmNoise()}
    if name not in models:
        raise DepthfixError(f"unknown noise model {spec!r}", hint=f"known: {_KNOWN}")
    return models[name]


def visible_from(scene: Scene, points_mm: np.ndarray, target_mm: np.ndarray) -> np.ndarray:
    """Whether the segment from each point to a target is free of the fixture.

    Only the fixture can come between a point of the scene and a camera or
    projector in front of it (the wall and table are planes the target is in
    front of), so only segments that cross the fixture's bounding box are
    ray cast.

    Parameters
    ----------
    scene : Scene
    points_mm : (n, 3) float, mm
        Points on surfaces, fixture frame.
    target_mm : (3,) float, mm
        An imager's or projector's centre, fixture frame.

    Returns
    -------
    (n,) bool
        True where nothing lies between the point and the target.
    """
    p = np.asarray(points_mm, dtype=float)
    target = np.asarray(target_mm, dtype=float)
    lo, hi = scene.fixture_mesh.bounds
    # Slab test of the segment p + s (target - p), s in [0, 1], against the grown box.
    s_lo = np.zeros(len(p))
    s_hi = np.ones(len(p))
    with np.errstate(divide="ignore", invalid="ignore"):
        for k in range(3):
            dk = target[k] - p[:, k]
            inv = 1.0 / dk
            a = (lo[k] - 0.1 - p[:, k]) * inv
            b = (hi[k] + 0.1 - p[:, k]) * inv
            s_lo = np.fmax(s_lo, np.fmin(a, b))
            s_hi = np.fmin(s_hi, np.fmax(a, b))
    cand = np.flatnonzero(s_lo <= s_hi)
    visible = np.ones(len(p), dtype=bool)
    if len(cand):
        d = target[None, :] - p[cand]
        length = np.sqrt(np.einsum("ij,ij->i", d, d))
        u = d / np.maximum(length, 1e-12)[:, None]
        hits = cast_rays(scene.fixture_mesh, p[cand], u, t_min=_SHADOW_T_MIN_MM)
        visible[cand] = ~(hits.hit & (hits.t < length - _SHADOW_T_MIN_MM))
    return visible


def apply_gaussian(z_mm: np.ndarray, rays_cam: np.ndarray, model: GaussianNoise,
                   rng: np.random.Generator) -> np.ndarray:
    """Move points along their rays by a normal error.

    Parameters
    ----------
    z_mm : (n,) float, mm
        True z of valid pixels.
    rays_cam : (n, 3) float
        Their camera-frame rays scaled to z = 1.
    model : GaussianNoise
    rng : numpy.random.Generator

    Returns
    -------
    (n,) float, mm
        Noisy z.
    """
    along_mm = rng.normal(0.0, model.sigma_mm, size=len(z_mm))
    return z_mm + along_mm / np.sqrt(np.einsum("ij,ij->i", rays_cam, rays_cam))


def apply_stereo(scene: Scene, camera: CameraModel, model: StereoNoise, z_mm: np.ndarray,
                 points_mm: np.ndarray, faces: np.ndarray, R_camera_from_fixture: np.ndarray,
                 t_camera_from_fixture_mm: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The analytic stereo model (see the module docstring).

    Parameters
    ----------
    scene : Scene
    camera : CameraModel
    model : StereoNoise
    z_mm : (n,) float, mm
        True z of valid pixels in the output frame.
    points_mm : (n, 3) float, mm
        Their hit points, fixture frame.
    faces : (n,) int
        Faces hit.
    R_camera_from_fixture : (3, 3) float
    t_camera_from_fixture_mm : (3,) float, mm
    rng : numpy.random.Generator

    Returns
    -------
    (n,) float, mm
        Noisy z; NaN for dropped pixels.
    """
    R = np.asarray(R_camera_from_fixture, dtype=float)
    t = np.asarray(t_camera_from_fixture_mm, dtype=float)
    n = len(z_mm)
    left_fix = R.T @ (camera.left_mm - t)
    z_left = z_mm - camera.left_mm[2]
    fb = camera.ir_focal_px * camera.baseline_mm
    disparity = fb / z_left + rng.normal(0.0, camera.subpixel_sigma_px, size=n)
    step = camera.disparity_step_px
    if step > 0:
        disparity = np.round(disparity / step) * step
    in_range = (disparity >= fb / camera.max_depth_mm) & (disparity <= fb / camera.min_depth_mm)
    with np.errstate(divide="ignore"):
        z_noisy = z_mm * (fb / disparity) / z_left
    # Grazing angle, seen from the left imager.
    view = left_fix[None, :] - points_mm
    cos_angle = np.abs(np.einsum("ij,ij->i", scene.mesh.face_normals[faces], view))
    cos_angle /= np.sqrt(np.einsum("ij,ij->i", view, view))
    angle_deg = np.degrees(np.arccos(np.clip(cos_angle, 0.0, 1.0)))
    span = max(model.grazing_end_deg - model.grazing_start_deg, 1e-9)
    p_drop = np.clip((angle_deg - model.grazing_start_deg) / span, 0.0, 1.0)
    keep = in_range & (rng.random(n) >= p_drop)
    if model.occlusion:
        targets = [camera.left_mm, camera.right_mm] + ([camera.projector] if camera.active else [])
        for target in targets:
            idx = np.flatnonzero(keep)
            keep[idx] = visible_from(scene, points_mm[idx], R.T @ (target - t))
    return np.where(keep, z_noisy, np.nan)
