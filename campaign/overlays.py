"""The report's drawings on the camera's image, with OpenCV: the crop, the overlay, the error raster.

For :mod:`depthfix.campaign.figures` (which also exports these names): fixture
points projected through the pose and the lens model (:func:`project`), the
magnified crop around the backplate (:class:`View`, :func:`view_for`), the
detected and reprojected markers, outlines and features drawn over the colour
image (:func:`overlay_png`), and each cropped point's signed error put back at
its pixel (:func:`error_raster`). Pixel coordinates follow OpenCV (integer
pixels are pixel centres); ``R, t`` are as ``result.json`` holds them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import cv2
import numpy as np

from depthfix.bundle import Bundle
from depthfix.camera import Intrinsics

__all__ = ["View", "error_raster", "overlay_png", "project", "view_for"]

_MARKER_BGR = (40, 200, 40)
_REPROJ_BGR = (255, 0, 255)
_OUTLINE_BGR = (0, 200, 255)
_FEATURE_BGR = (255, 160, 0)


def project(points_fixture_mm: np.ndarray, R: np.ndarray, t: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Project fixture-frame points into the image, with the camera's distortion.

    Parameters
    ----------
    points_fixture_mm : (n, 3) float, mm
    R : (3, 3) float
        ``R_camera_from_fixture``.
    t : (3,) float, mm
        ``t_camera_from_fixture_mm``.
    intrinsics : Intrinsics

    Returns
    -------
    (n, 2) float, px
    """
    p = np.asarray(points_fixture_mm, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        return np.zeros((0, 2))
    camera = p @ np.asarray(R, dtype=np.float64).T + np.asarray(t, dtype=np.float64).reshape(3)
    return intrinsics.project(camera)  # through the lens model


@dataclass(frozen=True)
class View:
    """A crop of the image, magnified: ``view = (pixel - (x0, y0)) * scale``.

    Attributes
    ----------
    x0, y0, x1, y1 : int
        The crop in image pixels (x1, y1 exclusive).
    scale : float
        Magnification.
    """

    x0: int
    y0: int
    x1: int
    y1: int
    scale: float

    def to_view(self, uv: np.ndarray) -> np.ndarray:
        """(n, 2) image pixels -> (n, 2) view pixels (pixel centres map to centres)."""
        return (np.asarray(uv, float) - np.array([self.x0, self.y0], float) + 0.5) * self.scale - 0.5

    def crop(self, image: np.ndarray) -> np.ndarray:
        """The magnified crop of ``image`` (nearest neighbour, so pixels stay pixels)."""
        part = image[self.y0:self.y1, self.x0:self.x1]
        size = (round((self.x1 - self.x0) * self.scale), round((self.y1 - self.y0) * self.scale))
        return cv2.resize(part, size, interpolation=cv2.INTER_NEAREST)


def view_for(bundle: Bundle, R: np.ndarray, t: np.ndarray, intrinsics: Intrinsics, width_px: int = 900) -> View:
    """The crop around the backplate's projection, magnified to about ``width_px`` wide."""
    w = float(bundle.meta.get("parameters", {}).get("plate_width_mm", 0.0)) / 2 or 80.0
    h = float(bundle.meta.get("parameters", {}).get("plate_height_mm", 0.0)) / 2 or 80.0
    z = bundle.front_z_mm
    uv = project(np.array([[-w, -h, z], [w, -h, z], [w, h, z], [-w, h, z]]), R, t, intrinsics)
    margin = 0.06 * float(np.ptp(uv[:, 0]))
    x0 = int(max(0, math.floor(uv[:, 0].min() - margin)))
    y0 = int(max(0, math.floor(uv[:, 1].min() - margin)))
    x1 = int(min(intrinsics.width, math.ceil(uv[:, 0].max() + margin) + 1))
    y1 = int(min(intrinsics.height, math.ceil(uv[:, 1].max() + margin) + 1))
    if x1 - x0 < 8 or y1 - y0 < 8:
        x0, y0, x1, y1 = 0, 0, intrinsics.width, intrinsics.height
    scale = max(1.0, min(8.0, width_px / (x1 - x0)))
    return View(x0, y0, x1, y1, scale)


def _polyline(img: np.ndarray, view: View, uv: np.ndarray, color: tuple[int, int, int], closed: bool = True,
              thickness: int = 2) -> None:
    pts = np.rint(view.to_view(uv) * 16).astype(np.int32).reshape(-1, 1, 2)
    cv2.polylines(img, [pts], closed, color, thickness, cv2.LINE_AA, shift=4)


def overlay_png(color: np.ndarray, bundle: Bundle, R: np.ndarray, t: np.ndarray, intrinsics: Intrinsics,
                detected: Mapping[int, np.ndarray], view: View) -> bytes:
    """The colour image with the detected markers and the reprojected fixture drawn on it.

    Parameters
    ----------
    color : (h, w, 3) uint8 RGB or (h, w) uint8
    bundle : Bundle
    R, t : pose ``R_camera_from_fixture``, ``t_camera_from_fixture_mm`` (mm)
    intrinsics : Intrinsics
    detected : mapping
        ``{marker id: (4, 2) float px}``: detected corners in OpenCV order.
    view : View

    Returns
    -------
    bytes
        PNG. Green: detected markers (id at corner 0); magenta: the bundle's
        marker squares reprojected with the pose; orange: backplate and
        window; blue: the outline of each pattern feature as the pose sees it.
    """
    from depthfix.pose import Pose
    from depthfix.raycast import render_depth

    rgb = color if color.ndim == 3 else cv2.cvtColor(color, cv2.COLOR_GRAY2RGB)
    img = cv2.cvtColor(view.crop(rgb), cv2.COLOR_RGB2BGR)
    z = bundle.front_z_mm
    params = bundle.meta.get("parameters", {})
    w, h = float(params.get("plate_width_mm", 0)) / 2, float(params.get("plate_height_mm", 0)) / 2
    if w > 0 and h > 0:
        _polyline(img, view, project(np.array([[-w, -h, z], [w, -h, z], [w, h, z], [-w, h, z]]), R, t, intrinsics),
                  _OUTLINE_BGR)
    (wx0, wy0), (wx1, wy1) = bundle.window_mm
    _polyline(img, view, project(np.array([[wx0, wy0, z], [wx1, wy0, z], [wx1, wy1, z], [wx0, wy1, z]]), R, t,
                                 intrinsics), _OUTLINE_BGR)
    _, face = render_depth(bundle.reference, intrinsics, Pose(R, t))
    labels = np.where(face >= 0, bundle.face_labels[np.maximum(face, 0)], -1)
    for spec in bundle.features:
        mask = (labels[view.y0:view.y1, view.x0:view.x1] == spec.face_label).astype(np.uint8)
        if not mask.any():
            continue
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        for cnt in contours:
            uv = cnt.reshape(-1, 2).astype(float) + np.array([view.x0, view.y0], float)
            _polyline(img, view, uv, _FEATURE_BGR, thickness=1)
    for m in bundle.markers:
        _polyline(img, view, project(m.corners_mm, R, t, intrinsics), _REPROJ_BGR, thickness=1)
    font_scale = max(0.4, 0.25 * view.scale)
    for marker_id, corners in sorted(detected.items()):
        c = np.asarray(corners, float).reshape(-1, 2)
        _polyline(img, view, c, _MARKER_BGR)
        p = view.to_view(c[:1])[0]
        cv2.circle(img, (round(p[0]), round(p[1])), max(3, round(view.scale)), _MARKER_BGR, -1, cv2.LINE_AA)
        cv2.putText(img, str(marker_id), (round(p[0]) + 6, round(p[1]) - 6), cv2.FONT_HERSHEY_SIMPLEX, font_scale,
                    _MARKER_BGR, 2, cv2.LINE_AA)
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def error_raster(points_fixture_mm: np.ndarray, signed_mm: np.ndarray, R: np.ndarray, t: np.ndarray,
                 intrinsics: Intrinsics) -> np.ndarray:
    """Each point's signed error at the pixel it was measured at.

    The points are the evaluator's cropped cloud in the fixture frame; mapped
    back with the registered pose and projected, each lands on the pixel its
    depth came from.

    Parameters
    ----------
    points_fixture_mm : (n, 3) float, mm
    signed_mm : (n,) float, mm
    R, t : the registered pose (mm)
    intrinsics : Intrinsics

    Returns
    -------
    (height, width) float, mm
        NaN where no cropped point lies.
    """
    uv = np.rint(project(points_fixture_mm, R, t, intrinsics)).astype(np.int64)
    raster = np.full((intrinsics.height, intrinsics.width), np.nan)
    ok = (uv[:, 0] >= 0) & (uv[:, 0] < intrinsics.width) & (uv[:, 1] >= 0) & (uv[:, 1] < intrinsics.height)
    raster[uv[ok, 1], uv[ok, 0]] = np.asarray(signed_mm, float)[ok]
    return raster
