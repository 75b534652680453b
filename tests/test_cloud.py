"""evaluator/cloud.py: depth pixels to camera-frame points, through the lens, against OpenCV."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from depthfix.camera import Intrinsics
from depthfix.evaluator.cloud import PixelCloud

SIZE = dict(width=64, height=48, fx=40.0, fy=41.0, ppx=31.7, ppy=23.2)
SAME_MM = 1e-6  # against OpenCV's undistortion at 500-700 mm: both iterate to about 1e-12 in normalised units
LENSES = {"brown_conrady": (0.12, -0.3, 0.002, -0.001, 0.1), "kannala_brandt4": (0.05, -0.02, 0.003, -0.001),
          "kannala_brandt4-zero": (0.0, 0.0, 0.0, 0.0)}


def _opencv_points(k: Intrinsics, name: str, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
    """The points by OpenCV alone: cv2.undistortPoints, or cv2.fisheye's for Kannala-Brandt."""
    src = uv.reshape(-1, 1, 2).astype(np.float64)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-15)
    if name.startswith("kannala"):
        xy = cv2.fisheye.undistortPoints(src, k.matrix, np.array(LENSES[name], float), criteria=crit)
    else:
        xy = cv2.undistortPoints(src, k.matrix, np.array(LENSES[name], float), None, None, None, crit)
    xy = xy.reshape(-1, 2)
    return np.column_stack((xy * z[:, None], z))


@pytest.mark.parametrize("name", LENSES)
def test_every_access_deprojects_through_the_lens(name, rng):
    model = name.removesuffix("-zero")
    k = Intrinsics(**SIZE, model=model, coeffs=LENSES[name])
    assert k.distorted  # a zero-coefficient Kannala-Brandt lens is still equidistant, not a pinhole
    depth = rng.uniform(500.0, 700.0, (k.height, k.width))
    depth[rng.random(depth.shape) < 0.1] = 0.0
    cloud = PixelCloud.from_depth(depth, k)
    rect = (5, 3, 60, 44)
    pts, pix = cloud.points_in_rect(rect)
    z = depth[pix[:, 1], pix[:, 0]]
    assert len(pts) > 1500 and (z > 0).all()
    oracle = _opencv_points(k, name, pix.astype(float), z)
    np.testing.assert_allclose(pts, oracle, rtol=0, atol=SAME_MM)
    np.testing.assert_allclose(cloud.points_at(pix), oracle, rtol=0, atol=SAME_MM)
    patch = cloud.patch(rect)
    np.testing.assert_allclose(patch[pix[:, 1] - 3, pix[:, 0] - 5], oracle, rtol=0, atol=SAME_MM)
    # and the lens matters here: a pinhole deprojection is millimetres away at the corners
    pinhole = PixelCloud.from_depth(depth, Intrinsics(**SIZE)).points_in_rect(rect)[0]
    assert np.abs(pinhole - oracle).max() > 1.0


@pytest.mark.parametrize("bad", [None, 0.0, -5.0])
def test_no_depth_is_nan_whether_or_not_the_image_is_clean(rng, bad):
    """A clean image (positive or NaN) is taken as it is; a zero or negative pixel becomes NaN, the rest kept."""
    k = Intrinsics(**SIZE)
    depth = rng.uniform(400.0, 800.0, (k.height, k.width))
    depth[rng.random(depth.shape) < 0.1] = np.nan
    if bad is not None:
        depth[3, 4] = bad
    d = PixelCloud.from_depth(depth, k).depth_mm
    expected = np.where(depth > 0, depth, np.nan)
    np.testing.assert_array_equal(d, expected)
    assert bad is None or np.isnan(d[3, 4])
