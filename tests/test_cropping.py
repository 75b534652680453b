import numpy as np
import pytest

from depthfix import load_bundle
from depthfix.camera import Intrinsics
from depthfix.errors import DepthfixError
from depthfix.evaluator.cloud import PixelCloud
from depthfix.evaluator.cropping import NEAR_MM, crop, crop_box, projected_rect
from depthfix.pose import Pose

INTR = Intrinsics(width=640, height=480, fx=465.0, fy=465.0, ppx=319.5, ppy=239.5, depth_scale=0.0001)
FRONTAL = Pose(np.diag([1.0, -1.0, -1.0]), np.array([0.0, 0.0, 616.35]))


def test_crop_box_grows_but_stops_at_the_window(vertical_cylinders_bundle):
    b = load_bundle(vertical_cylinders_bundle)
    lo, hi = b.roi_mm
    wlo, whi = b.window_mm
    box = crop_box(b, 3.0)
    np.testing.assert_allclose(box.min_mm, [max(lo[0] - 3, wlo[0]), max(lo[1] - 3, wlo[1]), lo[2] - 3])
    np.testing.assert_allclose(box.max_mm, [min(hi[0] + 3, whi[0]), min(hi[1] + 3, whi[1]), hi[2] + 3])
    assert box.min_mm[1] == wlo[1]  # the cylinders span the window in y
    with pytest.raises(DepthfixError):
        crop_box(b, -1.0)


def test_crop_equals_brute_force_on_the_whole_frame(vertical_cylinders_bundle, rng):
    b = load_bundle(vertical_cylinders_bundle)
    box = crop_box(b, 3.0)
    # a random scene around the pattern: depth from 590 to 620 mm everywhere
    depth = rng.uniform(590, 620, (INTR.height, INTR.width))
    depth[rng.random(depth.shape) < 0.1] = np.nan
    cloud = PixelCloud.from_depth(depth, INTR)
    got = crop(cloud, FRONTAL, box)
    allpts = FRONTAL.to_fixture(INTR.deproject(depth).reshape(-1, 3))
    allpts = allpts[np.isfinite(allpts[:, 2])]
    naive = allpts[box.contains(allpts)]
    assert len(got.points_mm) == len(naive) > 1000
    np.testing.assert_allclose(np.sort(got.points_mm, axis=0), np.sort(naive, axis=0), atol=1e-9)
    # the unorganised cloud crops the same points
    pts = INTR.deproject(depth).reshape(-1, 3)
    got2 = crop(PixelCloud.from_points(pts[np.isfinite(pts[:, 2])], INTR), FRONTAL, box)
    np.testing.assert_allclose(np.sort(got2.points_mm, axis=0), np.sort(naive, axis=0), atol=1e-9)


def test_empty_crop_names_the_cause(vertical_cylinders_bundle):
    b = load_bundle(vertical_cylinders_bundle)
    box = crop_box(b, 3.0)
    wall = PixelCloud.from_depth(np.full((INTR.height, INTR.width), 800.0), INTR)
    with pytest.raises(DepthfixError, match=r"fixture z = -18[0-9.]+ mm"):
        crop(wall, FRONTAL, box)
    holes = PixelCloud.from_depth(np.full((INTR.height, INTR.width), np.nan), INTR)
    with pytest.raises(DepthfixError, match="no depth data where the pattern should be"):
        crop(holes, FRONTAL, box)


def test_no_tolerance_takes_the_crop_past_the_window(vertical_cylinders_bundle, angled_plates_bundle):
    b = load_bundle(vertical_cylinders_bundle)
    wlo, whi = b.window_mm
    for tol in (3.0, 50.0, 1e6, 1e308):
        box = crop_box(b, tol)
        assert np.all(box.min_mm[:2] >= wlo) and np.all(box.max_mm[:2] <= whi)
        assert box.min_mm[2] >= 0.0  # never behind the backplate's back face, where the wall is seen
        assert np.isfinite(box.max_mm).all()
    # a pattern that reaches behind the back face keeps its own depth, and no more
    b = load_bundle(angled_plates_bundle)
    lo, _ = b.roi_mm
    assert lo[2] < 0
    np.testing.assert_allclose(crop_box(b, 3.0).min_mm[2], lo[2])
    np.testing.assert_allclose(crop_box(b, 1e308).min_mm[2], lo[2])


def test_projected_rect_holds_the_box_seen_from_anywhere(vertical_cylinders_bundle, rng):
    b = load_bundle(vertical_cylinders_bundle)
    for tol in (3.0, 1e308):
        box = crop_box(b, tol)
        rect = projected_rect(box, FRONTAL, INTR)
        # oracle: random points in the box (depth capped so they can be drawn), in front of the camera
        hi = np.minimum(box.max_mm, [np.inf, np.inf, 700.0])
        p = rng.uniform(box.min_mm, hi, (200_000, 3))
        cam = FRONTAL.to_camera(p)
        cam = cam[cam[:, 2] > NEAR_MM]
        uv = INTR.project(cam)
        uv = uv[(uv[:, 0] >= 0) & (uv[:, 0] < INTR.width) & (uv[:, 1] >= 0) & (uv[:, 1] < INTR.height)]
        u0, v0, u1, v1 = rect
        assert np.all((uv[:, 0] >= u0) & (uv[:, 0] < u1) & (uv[:, 1] >= v0) & (uv[:, 1] < v1))
        if tol == 3.0:  # tight: the box's own projection, within the rounding
            assert u0 >= np.floor(uv[:, 0].min()) - 2 and u1 <= np.ceil(uv[:, 0].max()) + 3
    # a box wholly behind the camera projects to nothing
    behind = Pose(np.eye(3), np.array([0.0, 0.0, -1000.0]))
    u0, v0, u1, v1 = projected_rect(crop_box(b, 3.0), behind, INTR)
    assert u1 <= u0 and v1 <= v0


@pytest.mark.slow
def test_a_huge_crop_tolerance_measures_what_the_default_does(capture_dir, vertical_cylinders_bundle):
    from depthfix.evaluator import EvaluateOptions, evaluate, load

    inp = load(capture_dir("vertical-cylinders", "none"), vertical_cylinders_bundle)
    default = evaluate(inp.capture, inp.bundle)
    huge = evaluate(inp.capture, inp.bundle, EvaluateOptions(crop_tolerance_mm=25.0))  # the largest allowed
    assert huge.points_mm[:, 2].min() >= 0.0  # the wall, 180 mm behind, stays out
    # the only extra points are the window's walls (x, y within 3 mm of its edge), not the background
    assert huge.totals["points"] >= default.totals["points"]
    np.testing.assert_allclose(huge.totals["rmse_mm"], default.totals["rmse_mm"], rtol=0.05)
