"""The ``window`` noise model: the analytic stereo model with the matching window's effects.

A block matcher (the D4 ASIC's census, StereoSGBM, the ZED SDK's) does not
measure the disparity of a pixel but of the texture its window sees. Where
that texture is a few projector dots, or a few texture features, the match
locks on to one of them: the pixel reports the disparity of a point up to half
a window away. On a flat, fronto-parallel surface that changes nothing; on a
slope, a curved surface or next to a depth edge it moves depth by the
disparity difference across the window (depth smearing, edge fattening).

The left-right consistency check of a horizontal baseline catches only part
of this. The right-to-left match of the same point sees the same rows but
locks on to its own feature along the row: where disparity changes along x
(a vertical edge, the flanks of a vertical cylinder, the half-occluded band
beside a foreground object) the two matches disagree by more than
``StereoRig.lr_check_px`` and the pixel is invalidated; where it changes only along y
(a horizontal edge, a horizontal cylinder) both matches agree and the wrong
depth survives. That is the weakness on horizontal structure.

Per hit pixel: a feature offset ``(ox, oy)``, uniform over the window
(``StereoRig.window_px``), gives the locked disparity ``D(u + ox, v + oy)`` of
the exact disparity image ``D = f B / z``; the right-to-left match, a second
``ox'`` on the same row, gives ``D(u + ox', v + oy)``; the pixel is dropped
when they differ by more than ``lr_check_px``. Where the shading a window sees
changes along y but not along x above the IR noise (:func:`epipolar_texture`
against :func:`texture_threshold`: a horizontal cylinder or edge, not a
vertical one, a sphere's face or a flat surface) the lock reaches
``StereoRig.feature_spacing_px`` farther along y. The locked
disparity then gets the camera's disparity noise, ``subpixel_sigma_px`` in a
window that sees enough texture and ``weak_sigma_px`` in the ``weak_fraction``
that does not (an active camera's windows without a projector dot), and the
analytic model's quantisation, range, grazing-angle and occlusion dropouts
(:func:`~depthfix.simulator.stereo.apply_stereo`). The model works on the
output frame's pixel grid (the IR grid of a camera whose output frame is its
left imager; an approximation for the D400s, whose colour imager sits about
15 mm from the left imager).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import cv2
import numpy as np

from depthfix.simulator.stereo import apply_stereo

if TYPE_CHECKING:
    from depthfix.simulator.noise import Rendering, WindowNoise

__all__ = ["IR_LEVEL_DN", "IR_NOISE_DN", "epipolar_texture", "locked_disparity", "texture_threshold", "window_depth"]

IR_NOISE_DN = 1.5
"""IR sensor noise, DN (8-bit): the ``sgbm`` model's default ``ir_noise_dn``."""
IR_LEVEL_DN = 128.0
"""Brightness of a mid-grey surface in the IR image, DN (8-bit)."""


def epipolar_texture(normals: np.ndarray, window_px: int) -> tuple[np.ndarray, np.ndarray]:
    """The shading texture along x (the baseline) and along y that each pixel's window sees.

    Parameters
    ----------
    normals : (h, w, 3) float
        Unit surface normal per pixel; NaN where the pixel sees nothing.
    window_px : int
        The matching window, px: the squared normal changes are summed over it.

    Returns
    -------
    gx, gy : (h, w) float
        The window sums of ``|dn/du|^2`` and ``|dn/dv|^2`` (per px). Shading
        ``I`` is about proportional to ``n . l``, so a change ``dn`` makes a
        contrast of about ``|dn| I``. A horizontal cylinder has ``gx`` 0 and
        ``gy`` large; a vertical one the reverse; a sphere both; a flat surface
        neither.
    """
    n = np.nan_to_num(normals)
    gu = np.zeros(n.shape[:2])
    gv = np.zeros(n.shape[:2])
    gu[:, 1:] = np.sum((n[:, 1:] - n[:, :-1]) ** 2, axis=2)
    gv[1:, :] = np.sum((n[1:] - n[:-1]) ** 2, axis=2)
    size = (int(window_px) | 1, int(window_px) | 1)
    return tuple(cv2.boxFilter(g, -1, size, normalize=False, borderType=cv2.BORDER_REPLICATE)  # type: ignore[return-value]
                 for g in (gu, gv))


def texture_threshold(window_px: int) -> float:
    """The least :func:`epipolar_texture` a window can match on: its contrast above the IR sensor noise.

    ``window_px**2 (noise / level)**2`` with the ``sgbm`` model's IR noise of
    1.5 DN on a mid-grey surface of 128 DN: below it the shading the window
    sees along x is lost in the noise.
    """
    return float(window_px) ** 2 * (IR_NOISE_DN / IR_LEVEL_DN) ** 2


def locked_disparity(disparity_px: np.ndarray, window_px: int, lr_check_px: float, rng: np.random.Generator,
                     reach_px: np.ndarray | float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The disparity each pixel's window locks on to, and the pixels the left-right check invalidates.

    Parameters
    ----------
    disparity_px : (h, w) float, px
        Exact disparity image; NaN where the pixel sees nothing.
    window_px : int
        Width (and height) of the matching window, px; 1 locks every pixel on to itself.
    lr_check_px : float, px
        Largest disagreement of the left-to-right and right-to-left matches that passes; 0: no check.
    rng : numpy.random.Generator
        Draws the feature offsets (three per finite pixel, in this order: ox, oy, ox').
    reach_px : (h, w) float or float, px
        How much farther than half a window, along y, the lock can land (a
        window without texture along x takes its disparity from the nearest
        feature in its column band).

    Returns
    -------
    locked : (n,) float, px
        The locked disparity of each finite pixel of ``disparity_px``, row-major order.
    invalid : (n,) bool
        Pixels the left-right check drops.
    """
    h, w = disparity_px.shape
    v, u = np.nonzero(np.isfinite(disparity_px))
    n = len(u)
    half = int(window_px) // 2
    ox = rng.integers(-half, half + 1, size=n)
    reach = half + np.broadcast_to(np.asarray(reach_px, dtype=float), (h, w))[v, u]
    oy = np.rint(rng.uniform(-1.0, 1.0, size=n) * reach).astype(np.int64)
    ox2 = rng.integers(-half, half + 1, size=n)
    vv = np.clip(v + oy, 0, h - 1)
    left = disparity_px[vv, np.clip(u + ox, 0, w - 1)]
    right = disparity_px[vv, np.clip(u + ox2, 0, w - 1)]
    own = disparity_px[v, u]
    left = np.where(np.isfinite(left), left, own)  # a feature off every surface: the window keeps its own
    right = np.where(np.isfinite(right), right, own)
    return left, (np.abs(left - right) > lr_check_px) if lr_check_px > 0 else np.zeros(n, dtype=bool)


def window_depth(rendering: Rendering, model: WindowNoise, rng: np.random.Generator) -> np.ndarray:
    """The ``window`` model's depth image (see the module docstring).

    Parameters
    ----------
    rendering : Rendering
        Of a stereo camera.
    model : WindowNoise
    rng : numpy.random.Generator

    Returns
    -------
    (height, width) float, mm
        z per output pixel, NaN where there is none.
    """
    cast, camera = rendering.cast, rendering.camera
    rig = camera.stereo
    assert rig is not None
    hit = cast.hits.hit
    fb = rig.ir_focal_px * rig.baseline_mm
    exact = np.full(hit.shape, np.nan)
    exact[hit] = fb / (cast.hits.t[hit] - camera.left_mm[2])
    shape = cast.depth_mm.shape
    reach: np.ndarray | float = 0.0
    if rig.feature_spacing_px > 0:
        normals = np.full((hit.size, 3), np.nan)
        normals[hit] = np.take(rendering.scene.mesh.face_normals, cast.hits.face[hit], axis=0)  # take: rows, fast
        gx, gy = epipolar_texture(normals.reshape(*shape, 3), rig.window_px)
        least = texture_threshold(rig.window_px)
        starved = (gx < least) & (gy >= least)  # horizontal structure: texture along y only
        reach = np.where(starved, rig.feature_spacing_px, 0.0)
    locked, invalid = locked_disparity(exact.reshape(shape), rig.window_px, rig.lr_check_px, rng, reach)
    weak = rng.random(len(locked)) < rig.weak_fraction
    sigma = np.where(weak, rig.weak_sigma_px, rig.subpixel_sigma_px)
    return apply_stereo(rendering, model, rng, sigma_px=sigma, disparity_px=locked, drop=invalid)
