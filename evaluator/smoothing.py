"""A camera that smooths its edges, and the room seen through a pattern: the pattern check's camera model.

A spatial or hole-filling filter blurs depth laterally: near a step each pixel
reads a mix of the near and the far surface, a depth no point of the mesh has.
:func:`blurred_depth_residuals` models the camera as the reference seen through
a lateral point-spread function: the reference's depth is ray-cast from the
registered camera over the pattern and blurred by a Gaussian of ``s`` pixels
(normalised over the pixels the mesh covers, the convolution
:mod:`depthfix.simulator.blur` applies), with the room seen through the
pattern's openings bounded. :func:`see_through_pixels` counts the pixels where
a capture sees the room through a part the reference says is solid.
:mod:`depthfix.evaluator.matching` uses both.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import cv2
import numpy as np

from depthfix.evaluator.cloud import PixelCloud
from depthfix.pose import Pose
from depthfix.raycast import Spheres, cast_rays, cast_spheres, pixel_rays
from depthfix.simulator.blur import gaussian_blur

if TYPE_CHECKING:
    from collections.abc import Mapping

    from depthfix.raycast import Mesh

    Reference = Mesh | Spheres | tuple[Mesh | Spheres, ...]
    RayImage = tuple[tuple[int, int], np.ndarray, np.ndarray, np.ndarray]  # reference_depth's

__all__ = ["blurred_depth_residuals", "max_filter", "reference_depth", "reference_depths", "see_through_pixels",
           "through_count", "through_reach_px"]


def blurred_depth_residuals(mesh: Mesh, pose: Pose, cloud: PixelCloud, pixels: np.ndarray,
                            spreads_px: np.ndarray) -> np.ndarray | None:
    """How far each measured depth lies outside what the reference, blurred laterally by each spread, allows.

    The reference's depth is ray-cast from ``pose`` over the pixels around
    the points. Through the pattern's openings the camera sees the room (a
    wall, a table) at a depth the bundle does not know, and a blur mixes it
    into the pattern's edges: there the background is bounded, between the
    backplate's back face (fixture z = 0) and the farthest depth the capture
    shows behind it within three spreads (a grey dilation; the capture's own
    background beside an edge is pulled toward the pattern by the very blur
    being modelled). Blurring is linear in the depth, so the blurred reference
    lies between the blurs of those two bounds; where the footprint meets no
    opening the two coincide and the test is exact.

    Parameters
    ----------
    mesh : trimesh.Trimesh or MeshRecord
        The reference (a bundle's ``mesh``), fixture frame, mm.
    pose : Pose
        The registration.
    cloud : PixelCloud
        The observed depth (an organised depth image).
    pixels : (n, 2) int
        The cropped points' pixels (columns, rows).
    spreads_px : (k,) float, pixels
        Gaussian sigmas; 0 is the sharp reference.

    Returns
    -------
    (k, n) float, mm, or None
        ``z_measured`` minus the nearest depth of that interval (0 inside it;
        NaN where the footprint meets nothing known); None for a cloud that is
        not a depth image.

    Examples
    --------
    A noise-free capture is its own sharp reference, to the 0.1 mm depth step:

    >>> from depthfix.bundle import load_bundle
    >>> from depthfix.capture import read_capture
    >>> bundle, capture = load_bundle(bundle_path), read_capture(capture_path)
    >>> cloud = PixelCloud.from_depth(capture.depth_mm, capture.intrinsics)
    >>> pix = np.array([[640, 360], [600, 380]])
    >>> r = blurred_depth_residuals(bundle.mesh, capture.truth.pose, cloud, pix, np.array([0.0, 2.0]))
    >>> r.shape, bool(np.abs(r[0]).max() < 0.06)
    ((2, 2), True)
    """
    pix = np.asarray(pixels, dtype=np.int64).reshape(-1, 2)
    if cloud.depth_mm is None or len(pix) == 0:
        return None
    pad = math.ceil(4 * float(np.max(spreads_px, initial=0.0))) + 1  # the kernel's reach
    (v0, u0), hit, surface, back = reference_depth(mesh, pose, cloud, pix, pad)
    z_seen = cloud.depth_mm[v0:v0 + hit.shape[0], u0:u0 + hit.shape[1]]
    with np.errstate(invalid="ignore"):
        seen = np.where(~hit & (z_seen > back), z_seen, -np.inf)
    z_meas = cloud.depth_mm[pix[:, 1], pix[:, 0]]
    at = (pix[:, 1] - v0, pix[:, 0] - u0)
    out = np.empty((len(spreads_px), len(pix)))
    for i, s in enumerate(np.asarray(spreads_px, dtype=float)):
        far = max_filter(seen, 2 * math.ceil(3 * s) + 1) if s > 0 else seen
        opening = ~hit & np.isfinite(far) & np.isfinite(back)
        w = (hit | opening).astype(float)
        bounds = []
        for bg in (back, far):
            depth = np.where(hit, surface, np.where(opening, bg, 0.0))
            with np.errstate(invalid="ignore", divide="ignore"):
                bounds.append(gaussian_blur(depth, s)[at] / gaussian_blur(w, s)[at])
        lo, hi = bounds
        out[i] = z_meas - np.clip(z_meas, lo, hi)
    return out


def reference_depth(mesh: Reference, pose: Pose, cloud: PixelCloud, pix: np.ndarray,
                    pad: int | tuple[int, int]) -> RayImage:
    """The reference ray-cast over the pixels' rectangle grown by ``pad``.

    Parameters
    ----------
    mesh : trimesh.Trimesh, MeshRecord or tuple of them
        The reference, in the fixture frame, mm: one mesh, or layers cast
        apart whose nearest hit is the reference's (:func:`reference_depths`).
    pose : Pose
        The registration.
    cloud : PixelCloud
        The observed depth (its intrinsics and size).
    pix : (n, 2) int
        Pixels (columns, rows).
    pad : int or (int, int), pixels
        Growth of their bounding rectangle (in x and y), clipped to the image.

    Returns
    -------
    corner : (2,) int
        ``(v0, u0)``, the rectangle's first row and column.
    hit : (h, w) bool
        Whether a pixel's ray meets the mesh.
    surface : (h, w) float, mm
        The depth where it does (0 where not).
    back : (h, w) float, mm
        The depth of the back face's plane (fixture z = 0; NaN where the ray
        does not go toward it).
    """
    return reference_depths({"": mesh}, pose, cloud, pix, pad)[""]


def reference_depths(references: Mapping[str, Reference], pose: Pose, cloud: PixelCloud, pix: np.ndarray,
                     pad: int | tuple[int, int]) -> dict[str, RayImage]:
    """:func:`reference_depth` of several references over one rectangle, each mesh cast once.

    A reference given as layers (a tuple of meshes and
    :class:`~depthfix.raycast.Spheres`, e.g. the claimed bundle's backplate
    and an alternative pattern's features) is the union of their surfaces:
    a ray's first hit is the nearest of its hits on the layers, which is the
    hit on the joined mesh. A layer shared by several references
    (the same object) is cast once, so weighing alternatives that differ only
    in their features pays for the backplate once.

    Parameters
    ----------
    references : mapping of str to a mesh, Spheres or a tuple of them
        The references, fixture frame, mm.
    pose, cloud, pix, pad
        As :func:`reference_depth`.

    Returns
    -------
    dict
        ``{name: (corner, hit, surface, back)}``, :func:`reference_depth`'s for each.
    """
    px, py = (pad, pad) if isinstance(pad, int) else pad
    u0, v0, u1, v1 = cloud.clip((int(pix[:, 0].min()) - px, int(pix[:, 1].min()) - py,
                                 int(pix[:, 0].max()) + px + 1, int(pix[:, 1].max()) + py + 1))
    vv, uu = np.mgrid[v0:v1, u0:u1]
    uv = np.column_stack((uu.ravel(), vv.ravel())).astype(float)
    d = pixel_rays(cloud.intrinsics, uv) @ pose.R_camera_from_fixture  # z = 1 in the camera: t is the depth
    origin = pose.camera_center_mm
    with np.errstate(divide="ignore", invalid="ignore"):
        back = np.where(d[:, 2] < 0, -origin[2] / d[:, 2], np.nan).reshape(vv.shape)
    cast: dict[int, np.ndarray] = {}  # id of a layer -> its hit depths (inf: a miss); the layers outlive the loop
    out = {}
    for name, reference in references.items():
        t = np.full(len(d), np.inf)
        for layer in reference if isinstance(reference, tuple) else (reference,):
            if id(layer) not in cast and isinstance(layer, Spheres):
                cast[id(layer)] = cast_spheres(layer, origin, d)
            elif id(layer) not in cast:
                hits = cast_rays(layer, origin, d)
                cast[id(layer)] = np.where(hits.hit, hits.t, np.inf)
            t = np.minimum(t, cast[id(layer)])
        hit = np.isfinite(t).reshape(vv.shape)
        out[name] = ((v0, u0), hit, np.where(hit, t.reshape(vv.shape), 0.0), back)
    return out


def see_through_pixels(mesh: Mesh, pose: Pose, cloud: PixelCloud, pixels: np.ndarray, reach_px: float,
                       beyond_mm: float) -> int:
    """Pixels where the camera sees through a solid part of the pattern, farther than any blur explains.

    Parameters
    ----------
    mesh : trimesh.Trimesh or MeshRecord
        The reference (a bundle's ``mesh``), fixture frame, mm.
    pose : Pose
        The registration.
    cloud : PixelCloud
        The observed depth (an organised depth image).
    pixels : (n, 2) int
        The cropped points' pixels: the pattern's rectangle.
    reach_px : float, pixels
        The widest blur modelled (a Gaussian's sigma).
    beyond_mm : float, mm
        How far behind the backplate's back face a depth must lie.

    Returns
    -------
    int
        Pixels whose ray meets the reference mesh, with no opening of the
        mesh within 4 ``reach_px`` (so no lateral blur of the room seen
        through one can reach them), where the capture's depth lies more than
        ``beyond_mm`` behind both that surface and the back face (fixture
        z = 0): the capture sees
        the room where the bundle is solid.
    """
    pix = np.asarray(pixels, dtype=np.int64).reshape(-1, 2)
    if cloud.depth_mm is None or len(pix) == 0:
        return 0
    pad = through_reach_px(reach_px)
    (v0, u0), hit, surface, back = reference_depth(mesh, pose, cloud, pix, pad)
    return through_count(cloud.depth_mm[v0:v0 + hit.shape[0], u0:u0 + hit.shape[1]], hit, surface, back, reach_px,
                         beyond_mm)


def through_reach_px(reach_px: float) -> int:
    """How far from an opening a blur of ``reach_px`` (a Gaussian's sigma) can carry the room, pixels: 4 sigma + 1."""
    return math.ceil(4 * reach_px) + 1


def through_count(z_seen: np.ndarray, hit: np.ndarray, surface: np.ndarray, back: np.ndarray, reach_px: float,
                  beyond_mm: float) -> int:
    """The count of :func:`see_through_pixels` over a reference already cast (:func:`reference_depth`).

    Parameters
    ----------
    z_seen : (h, w) float, mm
        The capture's depth over the reference's rectangle (NaN: none).
    hit, surface, back : (h, w)
        :func:`reference_depth`'s.
    reach_px : float, pixels
        The widest blur modelled.
    beyond_mm : float, mm
        How far behind the back face a depth must lie.

    Returns
    -------
    int
    """
    open_near = max_filter((~hit).astype(np.uint8), 2 * through_reach_px(reach_px) - 1).astype(bool)
    with np.errstate(invalid="ignore"):  # behind the surface the ray meets, and behind the back face
        through = ~open_near & (z_seen > np.maximum(back, surface) + beyond_mm)
    return int(np.count_nonzero(through))


def max_filter(image: np.ndarray, size: int) -> np.ndarray:
    """The maximum over a ``size`` x ``size`` square about each pixel, over the pixels inside the image.

    ``scipy.ndimage.maximum_filter`` (or ``grey_dilation``) with any border mode that repeats the image's own
    values, with OpenCV's dilation.
    """
    return cv2.dilate(np.ascontiguousarray(image), np.ones((size, size), np.uint8), borderType=cv2.BORDER_REPLICATE)
