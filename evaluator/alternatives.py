"""How well each pattern explains a capture: the relative half of the pattern check.

A camera that smooths its edges, or a stereo matcher whose window locks on to
a feature a few pixels away, reports at a pixel a depth from the surface
*around* it: a mix (a box, Gaussian or bilateral filter), one of its values (a
median filter, a matcher's lock), plus noise. Such a capture can leave many of
its points far from the right reference, so an absolute band cannot tell it
from a wrong one. This module scores a reference by how likely it makes the
capture under one model of all of these, and
:mod:`depthfix.evaluator.matching` compares the claimed bundle's score with
every alternative's (:mod:`depthfix.evaluator.patternmeshes`) at the same
registration, with the same model.

**The model.** The depth measured at pixel ``p`` is the reference's depth at a
point of a footprint around ``p`` (a ``(2 rx + 1) x (2 ry + 1)`` pixel box),
plus the camera's noise: it has the footprint's mean ``m`` and variance
``v + s^2`` (``v`` the reference depth's variance over the footprint, ``s`` the
camera's noise, measured on the backplate: 1.4826 times its median ``|error|``,
with ``noise_floor_mm`` added in quadrature). Each measured ``z`` costs the
Gaussian negative log-likelihood ``0.5 ln((v + s^2) / s^2) + min((z - m)^2 /
(2 (v + s^2)), cap)`` nats, the constant of the sharp, noise-only model taken
out and the misfit capped (``cost_cap_nats``: a flying pixel or a blur with the
room behind an opening costs no more than an unexplained point). A wide
footprint explains mixes and locks but pays for its spread; the sharp
reference is the footprint 0. A pixel where the capture sees the room through
a part the reference says is solid
(:func:`~depthfix.evaluator.smoothing.see_through_pixels`, over the rectangle the footprints reach) costs the
cap. The
reference's score is the mean cost over the cropped points and those pixels,
at the footprint that minimises it (``footprints_px``: squares, and boxes
tall across the baseline, where a horizontal-baseline matcher locks on to
features along the column on horizontal structure).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from depthfix.evaluator.cloud import PixelCloud
from depthfix.evaluator.options import MatchLimits
from depthfix.evaluator.smoothing import reference_depths, through_count, through_reach_px
from depthfix.pose import Pose

if TYPE_CHECKING:
    from collections.abc import Mapping

    from depthfix.evaluator.smoothing import RayImage, Reference

__all__ = ["Explanation", "explain", "explain_all", "footprint_costs", "noise_variance_mm2"]


@dataclass(frozen=True)
class Explanation:
    """How well one reference explains a capture (:func:`explain`).

    Attributes
    ----------
    name : str
        The reference: the claimed bundle's name or an alternative's.
    score_nats : float, nats per point
        Mean cost of the points (lower explains better; 0: as well as the
        sharp reference with the backplate's noise explains a perfect
        capture; ``cost_cap_nats``: nothing explained).
    footprint_px : (2,) int, pixels
        The ``(rx, ry)`` half-widths of the footprint that gave it.
    see_through : int
        Pixels where the capture sees the room through this reference's solid
        parts (each costs the cap).
    """

    name: str
    score_nats: float
    footprint_px: tuple[int, int]
    see_through: int

    def to_json(self) -> dict[str, Any]:
        """One entry of ``pattern_check.alternatives`` in ``result.json``."""
        return {"name": self.name, "score_nats": round(self.score_nats, 6), "footprint_px": list(self.footprint_px),
                "see_through": self.see_through}


def noise_variance_mm2(control_mm: float, lim: MatchLimits) -> float:
    """``s^2``: the camera's noise variance from the backplate's median ``|error|``, mm².

    Parameters
    ----------
    control_mm : float, mm
        The backplate's median ``|error|`` (a half-normal's median is 0.6745 sigma).
    lim : MatchLimits
        ``noise_floor_mm`` is added in quadrature.

    Returns
    -------
    float, mm²

    Examples
    --------
    >>> round(noise_variance_mm2(0.6745, MatchLimits(noise_floor_mm=0.001)), 4)
    1.0
    """
    return (control_mm / 0.6745) ** 2 + lim.noise_floor_mm ** 2


def footprint_costs(ref: np.ndarray, hit: np.ndarray, at: tuple[np.ndarray, np.ndarray], z: np.ndarray,
                     var0: float, lim: MatchLimits) -> np.ndarray:
    """The summed cost of the points at each footprint of ``lim.footprints_px`` (the module docstring's model).

    The footprint's moments are taken over the pixels where the reference has
    a surface (a camera fills an opening from the surfaces around it, or sees
    the room beyond the points weighed); a footprint that meets none gives the
    back face's depth (``ref`` there). The median misfit of the points on the
    reference's surface is taken out as an offset along z (a registration or
    depth-scale error moves a pattern's depth as a whole). A point measured where the reference has an
    opening, in front of the back face, is a surface the camera made up (a
    fill): it costs ``fill_cost_nats`` more.

    Parameters
    ----------
    ref : (h, w) float, mm
        The reference's depth over a rectangle (the back face's where it has
        no surface).
    hit : (h, w) bool
        Where it has a surface.
    at : ((n,) int, (n,) int)
        The points' rows and columns in the rectangle.
    z : (n,) float, mm
        Their measured depths.
    var0 : float, mm²
        The camera's noise variance.
    lim : MatchLimits

    Returns
    -------
    (k,) float, nats
        Summed over the points, one per footprint.
    """
    centre = float(np.mean(ref[hit])) if hit.any() else float(np.mean(ref))
    r = ref - centre  # moments about the mean: no cancellation in the variance
    w = hit.astype(np.float64)
    rw, r2w = r * w, r * r * w
    own = hit[at]
    fill = float(np.count_nonzero(~own)) * lim.fill_cost_nats  # points where the reference has an opening
    offset = float(np.median((z - ref[at])[own])) if own.any() else 0.0
    out = np.empty(len(lim.footprints_px))
    for i, (rx, ry) in enumerate(lim.footprints_px):
        size = (2 * rx + 1, 2 * ry + 1)  # OpenCV's (width, height)
        if rx == 0 and ry == 0:
            n, s1, s2 = w[at], rw[at], r2w[at]
        else:
            n, s1, s2 = (cv2.boxFilter(x, -1, size, normalize=False, borderType=cv2.BORDER_REPLICATE)[at]
                         for x in (w, rw, r2w))
        some = n > 0.5
        with np.errstate(invalid="ignore", divide="ignore"):
            m = np.where(some, s1 / n, r[at])
            v = np.where(some, np.maximum(s2 / n - m * m, 0.0), 0.0)
        total = v + var0
        e = z - centre - m - offset
        out[i] = fill + float(np.sum(0.5 * np.log(total / var0) + np.minimum(e * e / (2 * total), lim.cost_cap_nats)))
    return out


def explain(name: str, mesh: Reference, pose: Pose, cloud: PixelCloud, pixels: np.ndarray, var0_mm2: float,
            beyond_mm: float, lim: MatchLimits) -> Explanation:
    """Score one reference against the capture (see the module docstring).

    Parameters
    ----------
    name : str
        What to call the reference.
    mesh : trimesh.Trimesh, MeshRecord or tuple of them
        The reference, fixture frame, mm (a tuple: layers whose union it is, :func:`explain_all`).
    pose : Pose
        The registration.
    cloud : PixelCloud
        The observed depth (an organised depth image).
    pixels : (n, 2) int
        The cropped points' pixels (columns, rows), n >= 1.
    var0_mm2 : float, mm²
        The camera's noise variance (:func:`noise_variance_mm2`).
    beyond_mm : float, mm
        How far behind the back face a depth sees the room (the check's threshold).
    lim : MatchLimits

    Returns
    -------
    Explanation

    Examples
    --------
    A noise-free capture is explained by its own bundle at the sharp footprint,
    and far better than by a flat plate:

    >>> from depthfix.bundle import load_bundle
    >>> from depthfix.capture import read_capture
    >>> from depthfix.evaluator.patternmeshes import alternative_layers
    >>> bundle, capture = load_bundle(bundle_path), read_capture(capture_path)
    >>> cloud = PixelCloud.from_depth(capture.depth_mm, capture.intrinsics)
    >>> vv, uu = np.mgrid[330:390, 610:670]
    >>> pix = np.column_stack((uu.ravel(), vv.ravel()))
    >>> pix = pix[capture.depth_mm[pix[:, 1], pix[:, 0]] < 620]  # the pattern, not the room behind it
    >>> own = explain("own", bundle.mesh, capture.truth.pose, cloud, pix, 0.01, 1.0, MatchLimits())
    >>> flat = explain("flat", alternative_layers(bundle)["flat-plate"], capture.truth.pose, cloud, pix, 0.01, 1.0,
    ...                MatchLimits())
    >>> own.footprint_px, own.score_nats < 0.1, flat.score_nats > own.score_nats + 1  # depth steps of 0.1 mm
    ((0, 0), True, True)
    """
    return explain_all({name: mesh}, pose, cloud, pixels, var0_mm2, beyond_mm, lim)[0]


def explain_all(references: Mapping[str, Reference], pose: Pose, cloud: PixelCloud, pixels: np.ndarray,
                var0_mm2: float, beyond_mm: float, lim: MatchLimits) -> list[Explanation]:
    """:func:`explain` for several references at once, over the same pixels, in their order.

    The rays are cast once over the rectangle; a reference given as layers (a
    tuple of meshes: the claimed bundle's backplate shared by every
    alternative, and the alternative's features) is their union, each shared
    layer cast once (:func:`~depthfix.evaluator.smoothing.reference_depths`).

    Parameters
    ----------
    references : mapping of str to mesh or tuple of meshes
        ``{name: reference}``, fixture frame, mm.
    pose, cloud, pixels, var0_mm2, beyond_mm, lim
        As :func:`explain`.

    Returns
    -------
    list of Explanation
        One per reference, in ``references``' order.
    """
    assert cloud.depth_mm is not None
    pix = np.asarray(pixels, dtype=np.int64).reshape(-1, 2)
    # The rectangle grows by the blur's reach (the see-through count needs it); a taller footprint meets the
    # backplate around the pattern there, and the border's replica beyond it (its flat face again).
    images = reference_depths(references, pose, cloud, pix, through_reach_px(lim.max_edge_spread_px))
    z = cloud.depth_mm[pix[:, 1], pix[:, 0]]
    return [_explained(name, image, cloud, pix, z, var0_mm2, beyond_mm, lim) for name, image in images.items()]


def _explained(name: str, image: RayImage, cloud: PixelCloud,
               pix: np.ndarray, z: np.ndarray, var0_mm2: float, beyond_mm: float, lim: MatchLimits) -> Explanation:
    """One reference's :class:`Explanation` from its ray-cast ``image`` (:func:`reference_depths`'s)."""
    assert cloud.depth_mm is not None
    (v0, u0), hit, surface, back = image
    ref = np.where(hit, surface, back)  # a miss sees the room: the back face's plane bounds it
    if not np.isfinite(ref).all():
        ref = np.where(np.isfinite(ref), ref, float(np.nanmax(ref)) if np.isfinite(ref).any() else 0.0)
    costs = footprint_costs(ref, hit, (pix[:, 1] - v0, pix[:, 0] - u0), z, var0_mm2, lim)
    z_seen = cloud.depth_mm[v0:v0 + hit.shape[0], u0:u0 + hit.shape[1]]
    through = through_count(z_seen, hit, surface, back, lim.max_edge_spread_px, beyond_mm)
    scores = (costs + through * lim.cost_cap_nats) / (len(pix) + through)
    best = int(np.argmin(scores))  # the first, i.e. the narrowest footprint, among equals
    rx, ry = lim.footprints_px[best]
    return Explanation(name, float(scores[best]), (int(rx), int(ry)), int(through))
