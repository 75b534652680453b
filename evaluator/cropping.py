"""Crop the registered cloud to the test pattern.

The box is the pattern's ``roi`` from ``fixture.json`` grown by the crop
tolerance in every direction, but never past the window: not past its inner
edge in x and y, so the pattern plate's frame never enters the crop (it would
add points without adding pattern area, as in the published code), and not
behind the backplate's back face (z = 0, the window's far end), where the
background seen through the window begins, unless the pattern itself reaches
back there. So no tolerance, however large, lets the wall behind the fixture
in.

The crop works in image space: the part of the box in front of the camera is
projected into the image, and only the pixels of the rectangle that bounds it
are deprojected and transformed (the projection of a convex body in front of
the camera lies in the convex hull of its projected vertices), never the whole
frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from depthfix.bundle import Bundle
from depthfix.camera import Intrinsics
from depthfix.errors import DepthfixError
from depthfix.evaluator.cloud import PixelCloud, Rect
from depthfix.pose import Pose

__all__ = ["BACK_FACE_Z_MM", "NEAR_MM", "Crop", "CropBox", "crop", "crop_box", "projected_rect"]


@dataclass(frozen=True)
class CropBox:
    """An axis-aligned box in the fixture frame.

    Attributes
    ----------
    min_mm, max_mm : (3,) float, mm
    """

    min_mm: np.ndarray
    max_mm: np.ndarray

    def contains(self, points_mm: np.ndarray) -> np.ndarray:
        """(n, 3) fixture-frame points, mm -> (n,) bool."""
        p = np.asarray(points_mm, float)
        inside = (p >= self.min_mm) & (p <= self.max_mm)
        return inside[:, 0] & inside[:, 1] & inside[:, 2]  # np.all(axis=1), without its slow short-axis reduction

    def corners(self) -> np.ndarray:
        """(8, 3) float, mm: the box's corners."""
        lo, hi = self.min_mm, self.max_mm
        return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])

    def to_json(self) -> dict[str, list[float]]:
        """``{min, max}`` in mm."""
        return {"min": self.min_mm.tolist(), "max": self.max_mm.tolist()}


BACK_FACE_Z_MM = 0.0
"""z of the backplate's back face, the far end of the window (the fixture frame's origin), mm."""


def crop_box(bundle: Bundle, crop_tolerance_mm: float) -> CropBox:
    """The pattern's ``roi`` grown by ``crop_tolerance_mm``, never past the window.

    Clamped to the window's inner edge in x and y, and in z to the
    backplate's back face or the pattern's own back, whichever is further
    back (see the module docstring).

    Parameters
    ----------
    bundle : Bundle
    crop_tolerance_mm : float, mm
        Growth in every direction; >= 0.

    >>> from depthfix.bundle import load_bundle
    >>> b = load_bundle(bundle_path)
    >>> box = crop_box(b, 3.0)
    >>> box.min_mm.round(6).tolist(), box.max_mm.round(6).tolist()
    ([-40.275, -41.275, 3.35], [39.275, 41.275, 21.35])
    >>> crop_box(b, 1e308).min_mm.tolist()
    [-41.275, -41.275, 0.0]
    """
    if not (math.isfinite(crop_tolerance_mm) and crop_tolerance_mm >= 0):
        raise DepthfixError(f"crop tolerance {crop_tolerance_mm!r} mm must be a non-negative number")
    lo, hi = bundle.roi_mm
    wlo, whi = bundle.window_mm
    back = min(float(lo[2]), BACK_FACE_Z_MM)
    lo = lo - crop_tolerance_mm
    hi = hi + crop_tolerance_mm
    lo[:2] = np.maximum(lo[:2], wlo)
    hi[:2] = np.minimum(hi[:2], whi)
    lo[2] = max(float(lo[2]), back)
    return CropBox(lo, hi)


@dataclass(frozen=True)
class Crop:
    """The cropped, registered cloud.

    Attributes
    ----------
    box : CropBox
    points_mm : (n, 3) float, mm
        Fixture-frame points inside the box.
    pixels : (n, 2) int
        Their pixels.
    rect : (int, int, int, int)
        Pixel rectangle searched.
    candidates : int
        Points in the rectangle before the box test.
    """

    box: CropBox
    points_mm: np.ndarray
    pixels: np.ndarray
    rect: Rect
    candidates: int


NEAR_MM = 1.0
"""Nearest depth a point can have and still be seen, mm: the box is cut there before it is projected."""

_EDGES = [(i, j) for i in range(8) for j in range(i + 1, 8) if bin(i ^ j).count("1") == 1]


def projected_rect(box: CropBox, pose: Pose, intrinsics: Intrinsics) -> Rect:
    """The image's pixel rectangle that holds the projection of every point of the box in front of the camera.

    Parameters
    ----------
    box : CropBox
    pose : Pose
    intrinsics : Intrinsics

    Returns
    -------
    (u0, v0, u1, v1)
        Within one pixel of the image; empty (``u1 <= u0``) when the box is
        behind the camera.
    """
    cam = pose.to_camera(box.corners())
    z = cam[:, 2]
    if np.all(z > NEAR_MM):
        pts = cam
    else:  # cut the box at z = NEAR_MM: the corners in front and where its edges cross that plane
        cuts = []
        for i, j in _EDGES:
            if (z[i] > NEAR_MM) != (z[j] > NEAR_MM):
                s = (NEAR_MM / 2 - z[i] / 2) / (z[j] / 2 - z[i] / 2)  # halves: no overflow for huge boxes
                cuts.append(cam[i] * (1 - s) + cam[j] * s)
        pts = np.concatenate((cam[z > NEAR_MM], np.reshape(cuts, (-1, 3))))
        if len(pts) == 0:
            return 0, 0, 0, 0
        pts[:, 2] = np.maximum(pts[:, 2], NEAR_MM)
    w, h = intrinsics.width, intrinsics.height
    with np.errstate(over="ignore", invalid="ignore"):
        uv = np.nan_to_num(intrinsics.project(pts), nan=0.0)
    uv = np.clip(uv, [-2.0, -2.0], [w + 2.0, h + 2.0])
    lo = np.floor(uv.min(axis=0)).astype(int) - 1
    hi = np.ceil(uv.max(axis=0)).astype(int) + 2
    return int(lo[0]), int(lo[1]), int(hi[0]), int(hi[1])


def crop(cloud: PixelCloud, pose: Pose, box: CropBox) -> Crop:
    """Points of ``cloud`` inside ``box`` once registered.

    Parameters
    ----------
    cloud : PixelCloud
    pose : Pose
        Registration: fixture to camera.
    box : CropBox

    Returns
    -------
    Crop

    Raises
    ------
    DepthfixError
        When no point falls inside the box, naming the likely cause.
    """
    rect = projected_rect(box, pose, cloud.intrinsics)
    pts_cam, pix = cloud.points_in_rect(rect)
    pts = pose.to_fixture(pts_cam) if len(pts_cam) else np.zeros((0, 3))
    inside = box.contains(pts)
    if not inside.any():
        lo, hi = box.min_mm, box.max_mm
        if len(pts) == 0 and _empty(cloud.clip(rect)):
            cause = "the pattern lies outside the image"
            hint = "frame the whole fixture"
        elif len(pts) == 0:
            cause = "there is no depth data where the pattern should be"
            hint = "is the depth stream aligned to colour and the pattern inside its field of view?"
        else:
            in_xy = np.all((pts[:, :2] >= lo[:2]) & (pts[:, :2] <= hi[:2]), axis=1)
            z = float(np.median(pts[in_xy, 2])) if in_xy.any() else float(np.median(pts[:, 2]))
            cause = (f"the points behind the window lie at fixture z = {z:.1f} mm, outside "
                     f"{lo[2]:.1f} to {hi[2]:.1f} mm")
            hint = ("is the pattern plate mounted? is this the right --fixture, and the depth scale right? "
                    "a larger --crop-tolerance includes more")
        raise DepthfixError(f"the crop to the pattern is empty: {cause}", hint=hint)
    # np.compress: the rows pts[inside] selects, in order, three times faster
    return Crop(box=box, points_mm=np.compress(inside, pts, axis=0), pixels=np.compress(inside, pix, axis=0),
                rect=rect, candidates=len(pts))


def _empty(rect: Rect) -> bool:
    u0, v0, u1, v1 = rect
    return u1 <= u0 or v1 <= v0
