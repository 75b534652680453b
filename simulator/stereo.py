"""The analytic stereo model's depth: disparity noise, quantisation, range, grazing and occlusion dropouts.

The ``stereo`` noise model (:class:`~depthfix.simulator.noise.StereoNoise`) is
this function alone; the ``window`` model (:mod:`depthfix.simulator.window`)
calls it with the disparity its matching window locks on to. It lives apart
from the registry in :mod:`depthfix.simulator.noise` so that the window model
uses it without importing the registry that lists the window model.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from depthfix.simulator.noise import Rendering, StereoNoise

__all__ = ["apply_stereo"]


def apply_stereo(rendering: Rendering, model: StereoNoise, rng: np.random.Generator, *,
                 sigma_px: float | np.ndarray | None = None, disparity_px: np.ndarray | None = None,
                 drop: np.ndarray | None = None) -> np.ndarray:
    """The analytic stereo model (see :mod:`depthfix.simulator.noise`).

    Parameters
    ----------
    rendering : Rendering
        Of a stereo camera.
    model : StereoNoise
        Its grazing-angle ramp and occlusion switch (a ``WindowNoise`` is one).
    rng : numpy.random.Generator
    sigma_px : float or (n,) float, px, optional
        Disparity noise (of each hit pixel); the rig's ``subpixel_sigma_px`` by default.
    disparity_px : (n,) float, px, optional
        The noise-free disparity of each hit pixel (``cast.hits.hit`` order)
        the matcher locks on to; ``f B / z`` of the pixel's own hit by default.
    drop : (n,) bool, optional
        Hit pixels the matcher invalidates besides the model's own dropouts.

    Returns
    -------
    (height, width) float, mm
        Noisy z; NaN for dropped pixels.
    """
    from depthfix.simulator.scene import visible_from

    cast, camera, scene = rendering.cast, rendering.camera, rendering.scene
    rig = camera.stereo
    assert rig is not None
    pose = cast.pose
    ok = np.flatnonzero(cast.hits.hit)
    z_mm = cast.hits.t[ok]
    points_mm = cast.points_mm(ok)
    faces = cast.hits.face[ok]
    n = len(ok)
    left_fix = pose.to_fixture(camera.left_mm[None, :])[0]
    z_left = z_mm - camera.left_mm[2]
    fb = rig.ir_focal_px * rig.baseline_mm
    exact = fb / z_left if disparity_px is None else disparity_px
    sigma = rig.subpixel_sigma_px if sigma_px is None else sigma_px
    disparity = exact + rng.normal(0.0, sigma, size=n)
    step = rig.disparity_step_px
    if step > 0:
        disparity = np.round(disparity / step) * step
    in_range = (disparity >= fb / camera.max_depth_mm) & (disparity <= fb / camera.min_depth_mm)
    with np.errstate(divide="ignore"):
        z_noisy = z_mm * (fb / disparity) / z_left
    view = left_fix[None, :] - points_mm
    cos_angle = np.abs(np.einsum("ij,ij->i", np.take(scene.mesh.face_normals, faces, axis=0), view))
    cos_angle /= np.sqrt(np.einsum("ij,ij->i", view, view))
    angle_deg = np.degrees(np.arccos(np.clip(cos_angle, 0.0, 1.0)))
    span = max(model.grazing_end_deg - model.grazing_start_deg, 1e-9)
    p_drop = np.clip((angle_deg - model.grazing_start_deg) / span, 0.0, 1.0)
    keep = in_range & (rng.random(n) >= p_drop)
    if drop is not None:
        keep &= ~drop
    if model.occlusion:
        targets = [camera.left_mm, camera.right_mm] + ([camera.projector] if camera.active else [])
        for target in targets:
            idx = np.flatnonzero(keep)
            keep[idx] = visible_from(scene, np.take(points_mm, idx, axis=0), pose.to_fixture(target[None, :])[0])
    depth = np.full(cast.hits.t.shape, np.nan)
    depth[ok] = np.where(keep, z_noisy, np.nan)
    return depth.reshape(cast.depth_mm.shape)
