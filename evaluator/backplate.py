"""The camera's own error on the backplate: the control of the pattern check.

Every built-in fixture shares the backplate's flat front face, whose place
the markers fix. Rays are cast from the registered camera over the backplate;
where a ray first meets its front face, the measured point's distance from
that face is this camera's error here, registration included
(:func:`backplate_errors`). The same errors at neighbouring pixels give the
correlation a spatial filter leaves in the noise, and with it the filter's
width (:func:`spatial_spread_px`). :mod:`depthfix.evaluator.matching` uses
both.
"""

from __future__ import annotations

import math

import numpy as np

from depthfix.bundle import Bundle
from depthfix.evaluator.cloud import PixelCloud
from depthfix.pose import Pose
from depthfix.raycast import cast_rays, pixel_rays

__all__ = ["backplate_errors", "spatial_spread_px"]

_FRONT_NORMAL_Z = math.cos(math.radians(1.0))
_ON_FRONT_MM = 1e-3


def _front_faces(bundle: Bundle) -> tuple[np.ndarray, np.ndarray] | None:
    """``(mask of the backplate's front faces, their vertices (k, 3) mm)``, or None without any."""
    label = bundle.parts.get("backplate")
    if label is None:
        return None
    mesh = bundle.mesh
    sel = np.flatnonzero(bundle.face_labels == label)
    sel = sel[np.asarray(mesh.face_normals)[sel, 2] > _FRONT_NORMAL_Z]
    tri = np.asarray(mesh.vertices)[np.asarray(mesh.faces)[sel]]
    on = np.abs(tri[:, :, 2] - bundle.front_z_mm).max(axis=1) < _ON_FRONT_MM
    if not on.any():
        return None
    front = np.zeros(len(mesh.faces), dtype=bool)
    front[sel[on]] = True
    return front, tri[on].reshape(-1, 3)


def backplate_errors(bundle: Bundle, pose: Pose, cloud: PixelCloud, max_rays: int = 4000,
                     pair: bool = False) -> np.ndarray:
    """The measured points' distances from the backplate's front face, where the camera sees it.

    Parameters
    ----------
    bundle : Bundle
    pose : Pose
        The registration.
    cloud : PixelCloud
        The observed depth.
    max_rays : int
        Rays cast at most, on a regular pixel grid over the backplate.
    pair : bool
        Also measure each grid pixel's right-hand neighbour.

    Returns
    -------
    (n,) float, mm
        Signed distance of each measured point from the face its pixel's ray
        first hits (+ toward the camera), for pixels that should see the
        front face and have depth; with ``pair``, ``(2, n)``: the pixels' and
        their neighbours', where both do.

    Examples
    --------
    >>> from depthfix.bundle import load_bundle
    >>> from depthfix.capture import read_capture
    >>> bundle, capture = load_bundle(bundle_path), read_capture(capture_path)
    >>> e = backplate_errors(bundle, capture.truth.pose, PixelCloud.from_depth(capture.depth_mm, capture.intrinsics))
    >>> len(e) > 500, float(np.abs(e).max()) < 0.06  # depth quantised to 0.1 mm
    (True, True)
    """
    found = _front_faces(bundle)
    if found is None:
        return np.zeros((2, 0)) if pair else np.zeros(0)
    front, vertices = found
    cam = pose.to_camera(vertices)
    if np.any(cam[:, 2] <= 0):
        return np.zeros((2, 0)) if pair else np.zeros(0)
    uv = cloud.intrinsics.project(cam)
    u0, v0, u1, v1 = cloud.clip((int(np.floor(uv[:, 0].min())), int(np.floor(uv[:, 1].min())),
                                 int(np.ceil(uv[:, 0].max())) + 1, int(np.ceil(uv[:, 1].max())) + 1))
    if u1 <= u0 or v1 <= v0:
        return np.zeros((2, 0)) if pair else np.zeros(0)
    stride = max(1, math.ceil(math.sqrt((u1 - u0) * (v1 - v0) / max_rays)))
    vv, uu = np.mgrid[v0:v1:stride, u0:u1:stride]
    pix = np.column_stack((uu.ravel(), vv.ravel()))
    if pair:
        pix = pix[pix[:, 0] + 1 < cloud.size[0]]
        e0 = _front_errors(bundle, pose, cloud, pix, front)
        e1 = _front_errors(bundle, pose, cloud, pix + np.array([1, 0]), front)
        both = np.isfinite(e0) & np.isfinite(e1)
        return np.stack((e0[both], e1[both]))
    e = _front_errors(bundle, pose, cloud, pix, front)
    return e[np.isfinite(e)]


def _front_errors(bundle: Bundle, pose: Pose, cloud: PixelCloud, pix: np.ndarray, front: np.ndarray) -> np.ndarray:
    """(n,) float, mm: each pixel's measured distance from the front face its ray meets; NaN where none."""
    out = np.full(len(pix), np.nan)
    d = pixel_rays(cloud.intrinsics, pix.astype(float)) @ pose.R_camera_from_fixture
    origin = np.broadcast_to(pose.camera_center_mm, d.shape)
    hits = cast_rays(bundle.mesh, origin, d)
    on_front = hits.hit.copy()
    on_front[on_front] = front[hits.face[on_front]]
    if not on_front.any():
        return out
    measured = cloud.points_at(pix[on_front])
    good = np.isfinite(measured).all(axis=1)
    at = hits.points(origin, d)[on_front][good]
    normal = np.asarray(bundle.mesh.face_normals)[hits.face[on_front][good]]
    idx = np.flatnonzero(on_front)[good]
    out[idx] = np.einsum("ij,ij->i", pose.to_fixture(measured[good]) - at, normal)
    return out


def spatial_spread_px(pairs_mm: np.ndarray, white_var_mm2: float = 0.0) -> float:
    """The Gaussian filter width that the correlation of neighbouring pixels' errors implies, pixels.

    Parameters
    ----------
    pairs_mm : (2, n) float, mm
        Backplate errors at pixels and at their right-hand neighbours
        (:func:`backplate_errors` with ``pair=True``).
    white_var_mm2 : float, mm²
        Variance added after the filter, independent per pixel (a depth
        unit's rounding, ``q² / 12``): taken out before the correlation.

    Returns
    -------
    float, pixels
        White noise through a Gaussian of sigma ``s`` px has a correlation
        ``rho = exp(-1 / (4 s^2))`` between neighbours (estimated from robust
        variances of the errors and of their differences), so
        ``s = sqrt(-1 / (4 ln rho))``; 0 for uncorrelated errors, infinite
        when they are perfectly correlated or too few to tell.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> from scipy.ndimage import gaussian_filter1d
    >>> e = gaussian_filter1d(rng.normal(size=200_000), 2.0)
    >>> round(spatial_spread_px(np.stack((e[:-1], e[1:]))), 1)
    2.0
    """
    if pairs_mm.shape[1] < 3:
        return math.inf
    # Robust scales (1.4826 MAD): the pixels beside the backplate's edges, where a blur mixes in the room, are
    # outliers. Var(e1 - e0) = 2 var (1 - rho).
    var = _robust_var(pairs_mm.ravel()) - white_var_mm2
    if var <= 0:
        return math.inf
    rho = 1 - _robust_var(pairs_mm[1] - pairs_mm[0]) / (2 * var)
    if rho <= 0:
        return 0.0
    return math.inf if rho >= 1 else math.sqrt(-1 / (4 * math.log(rho)))


def _robust_var(x: np.ndarray) -> float:
    """The variance from the median absolute deviation (a normal distribution's, 1.4826 MAD squared)."""
    return float((1.4826 * np.median(np.abs(x - np.median(x)))) ** 2)
