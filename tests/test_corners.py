import cv2
import numpy as np
import pytest

from depthfix.camera import Intrinsics
from depthfix.errors import ParameterError
from depthfix.evaluator.cloud import PixelCloud
from depthfix.evaluator.corners import PAPER_WINDOW_PX, corner_points, fit_plane
from depthfix.evaluator.markers import DetectedMarker, Detection

PLANE_MM = 1e-6  # plane fit on exact samples, mm
CORNER_MM = 1e-6  # a corner recovered from exact depth, mm
TRUE_INLIERS = 440  # 500 samples, 60 of them 15 mm off the plane
INTR = Intrinsics(width=320, height=240, fx=300.0, fy=300.0, ppx=159.5, ppy=119.5, depth_scale=0.0001)


def _pixel_rays(uv):
    """Rays through pixel positions, z = 1, by OpenCV's own undistortPoints (the convention's anchor)."""
    xy = cv2.undistortPoints(np.asarray(uv, np.float64).reshape(-1, 1, 2), INTR.matrix, np.zeros(5)).reshape(-1, 2)
    return np.column_stack((xy, np.ones(len(xy))))


def _plane_depth(normal, offset):
    """Exact depth image of the plane normal . p = offset: z of the ray through each integer pixel position."""
    v, u = np.mgrid[0:INTR.height, 0:INTR.width]
    rays = _pixel_rays(np.column_stack((u.ravel(), v.ravel()))).reshape(INTR.height, INTR.width, 3)
    return offset / (rays @ normal)


def _project(points):
    """Pixels of camera-frame points by cv2.projectPoints (identity pose, no distortion)."""
    return cv2.projectPoints(np.asarray(points, np.float64).reshape(-1, 1, 3), np.zeros(3), np.zeros(3), INTR.matrix,
                             np.zeros(5))[0].reshape(-1, 2)


def _detection(quads):
    return Detection(markers=tuple(DetectedMarker(i, q) for i, q in quads.items()), missing_ids=(),
                     stray_ids=(), duplicate_ids=(), image_size=(INTR.width, INTR.height))


def test_fit_plane_rejects_outliers(rng):
    n = np.array([0.1, -0.2, -1.0])
    n /= np.linalg.norm(n)
    pts = rng.uniform(-20, 20, (500, 3))
    pts -= np.outer(pts @ n - (-600.0), n)  # project onto the plane n.p = -600
    noisy = pts + rng.normal(0, 0.2, (500, 1)) * n
    noisy[:60] += 15.0 * n  # 12 % gross outliers
    fit = fit_plane(noisy, rng)
    np.testing.assert_allclose(fit.normal, n, atol=2e-3)
    np.testing.assert_allclose(fit.offset_mm, -600.0, atol=0.05)
    # every true inlier is kept (0.2 mm noise against a >= 1 mm threshold) and every outlier left out
    assert fit.inliers == TRUE_INLIERS and fit.samples == 500
    np.testing.assert_allclose(fit.rms_mm, np.std(noisy[60:] @ n - -600.0), rtol=0.05)


@pytest.mark.parametrize("tilt", [(0.05, 0.02), (-0.2, 0.1)])
def test_default_corners_are_the_3d_points_opencv_projects_to_the_subpixel_corners(tilt):
    n = np.array([tilt[0], tilt[1], -1.0])
    n /= np.linalg.norm(n)
    # four known 3D corners on the plane n . p = -500; OpenCV says where they appear
    xy = np.array([[-44.1, -40.3], [28.2, -39.7], [27.9, 32.4], [-44.6, 32.0]])
    z = (-500.0 - xy @ n[:2]) / n[2]
    corners_mm = np.column_stack((xy, z))
    quad = _project(corners_mm)
    cp = corner_points(_detection({5: quad}), PixelCloud.from_depth(_plane_depth(n, -500.0), INTR))
    np.testing.assert_allclose(cp.points_mm, corners_mm, atol=CORNER_MM)
    np.testing.assert_allclose(cp.planes[5].normal, n, atol=1e-9)
    assert cp.usable_ids == (5,)
    # the plane saw the pixels inside the quad, 1 px from its edges: about (side - 2)^2
    x, y = quad[:, 0], quad[:, 1]
    area = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    side = np.sqrt(area)
    np.testing.assert_allclose(cp.planes[5].samples, (side - 2) ** 2, rtol=0.05)


def test_paper_corners_average_the_window_at_truncated_pixels():
    n = np.array([0.3, 0.0, -1.0])
    n /= np.linalg.norm(n)
    depth = _plane_depth(n, -500.0)
    quad = np.array([[100.9, 80.9], [140.2, 81.1], [139.6, 120.9], [99.8, 120.4]])
    cp = corner_points(_detection({5: quad}), PixelCloud.from_depth(depth, INTR), method="paper")
    h = PAPER_WINDOW_PX
    for c in range(4):
        u, v = (int(x) for x in quad[c])
        vv, uu = np.mgrid[v - h:v + h + 1, u - h:u + h + 1]
        rays = _pixel_rays(np.column_stack((uu.ravel(), vv.ravel())))
        naive = (rays * (-500.0 / (rays @ n))[:, None]).mean(axis=0)  # the window's points, on the plane
        np.testing.assert_allclose(cp.points_mm[c], naive, atol=1e-9)
    # truncation moves corner 0 by almost a pixel from its true position
    true0 = _pixel_rays(quad[:1])[0] * (-500.0 / (_pixel_rays(quad[:1])[0] @ n))
    assert np.linalg.norm(cp.points_mm[0] - true0) > 1.0


def test_unorganised_cloud_gives_the_same_default_corners():
    n = np.array([0.0, 0.1, -1.0])
    n /= np.linalg.norm(n)
    depth = _plane_depth(n, -450.0)
    quad = np.array([[100.3, 80.7], [140.2, 81.1], [139.6, 120.9], [99.8, 120.4]])
    det = _detection({9: quad})
    organised = corner_points(det, PixelCloud.from_depth(depth, INTR))
    v, u = np.mgrid[0:INTR.height, 0:INTR.width]
    pts = _pixel_rays(np.column_stack((u.ravel(), v.ravel()))) * depth.reshape(-1, 1)
    shuffled = pts[np.random.default_rng(0).permutation(len(pts))]
    unorganised = corner_points(det, PixelCloud.from_points(shuffled, INTR))
    np.testing.assert_allclose(unorganised.points_mm, organised.points_mm, atol=1e-6)


def test_marker_without_depth_is_unusable():
    depth = np.full((INTR.height, INTR.width), np.nan)
    quad = np.array([[100.3, 80.7], [140.2, 81.1], [139.6, 120.9], [99.8, 120.4]])
    cp = corner_points(_detection({3: quad}), PixelCloud.from_depth(depth, INTR))
    assert cp.usable_ids == ()
    assert "valid depth pixels" in cp.unusable[3]


def test_unknown_method_names_the_parameter():
    quad = np.array([[100.3, 80.7], [140.2, 81.1], [139.6, 120.9], [99.8, 120.4]])
    cloud = PixelCloud.from_depth(np.full((INTR.height, INTR.width), 500.0), INTR)
    for bad in ("ransac", "Default"):
        with pytest.raises(ParameterError) as exc:
            corner_points(_detection({3: quad}), cloud, method=bad)
        assert exc.value.param == "method" and "default, joint, paper" in str(exc.value)


def _fit_plane_with_svd(points_mm, rng, floor_mm=None):
    """fit_plane as it was before the 3 x 3 eigenproblem and the (m, 3) @ (3, n) RANSAC product: the oracle."""
    from depthfix.tolerances import DEFAULT_TOLERANCES

    def lsq(q):
        c = q.mean(axis=0)
        n = np.linalg.svd(q - c, full_matrices=False)[2][2]
        n = -n if n[2] > 0 else n
        return n, float(n @ c)

    p = np.asarray(points_mm, dtype=float)
    floor = DEFAULT_TOLERANCES.corner_plane_inlier_mm if floor_mm is None else floor_mm
    idx = rng.integers(0, len(p), size=(64, 3))
    a, b, c = p[idx[:, 0]], p[idx[:, 1]], p[idx[:, 2]]
    nrm = np.cross(b - a, c - a)
    length = np.linalg.norm(nrm, axis=1)
    ok = length > 1e-9
    mask = np.ones(len(p), dtype=bool)
    if ok.any():
        nrm = nrm[ok] / length[ok, None]
        res = np.abs(p @ nrm.T - np.einsum("ij,ij->i", nrm, a[ok])[None, :])
        mask = res[:, int(np.argmax((res < floor).sum(axis=0)))] < floor
        if mask.sum() < 3:
            mask = np.ones(len(p), dtype=bool)
    normal, offset = lsq(p[mask])
    for _ in range(3):
        r = p @ normal - offset
        new = np.abs(r) < max(floor, 3.0 * 1.4826 * float(np.median(np.abs(r - np.median(r)))))
        if new.sum() < 3:
            break
        same = np.array_equal(new, mask)
        mask = new
        normal, offset = lsq(p[mask])
        if same:
            break
    return normal, offset, int(mask.sum())


SAME_PLANE = 1e-12  # unit normal and offset (mm) of the eigenproblem against the SVD: the same to round-off


@pytest.mark.parametrize("noise", ["none", "stereo", "gaussian:1"])
def test_fit_plane_equals_the_svd_fit_it_replaced(noise, capture_dir, vertical_cylinders_bundle, monkeypatch,
                                                  same_results):
    """The plane of every marker's depth pixels, and the full evaluation's result.json, as before."""
    import depthfix.evaluator.corners as corners
    from depthfix import load_bundle
    from depthfix.capture import read_capture
    from depthfix.evaluator import evaluate
    from depthfix.evaluator.markers import detect_markers

    b = load_bundle(vertical_cylinders_bundle)
    cap = read_capture(capture_dir("vertical-cylinders", noise))
    cloud = PixelCloud.from_depth(cap.depth_mm, cap.intrinsics)
    for m in detect_markers(cap.color, b).markers:
        u0, v0 = np.floor(m.corners_px.min(axis=0)).astype(int)
        u1, v1 = np.ceil(m.corners_px.max(axis=0)).astype(int)
        pts = cloud.patch((u0 + 3, v0 + 3, u1 - 2, v1 - 2)).reshape(-1, 3)
        pts = pts[np.isfinite(pts[:, 2])]
        fit = fit_plane(pts, np.random.default_rng(7))
        normal, offset, inliers = _fit_plane_with_svd(pts, np.random.default_rng(7))
        np.testing.assert_allclose(fit.normal, normal, rtol=0, atol=SAME_PLANE)
        np.testing.assert_allclose(fit.offset_mm, offset, rtol=0, atol=SAME_PLANE * abs(offset))
        assert fit.inliers == inliers and fit.samples == len(pts) > 300
    now = evaluate(cap, b).to_json()

    def old_fit_plane(points_mm, rng, tolerances=None):
        n, off, k = _fit_plane_with_svd(points_mm, rng)
        return corners.PlaneFit(normal=n, offset_mm=off, samples=len(points_mm), inliers=k,
                                rms_mm=float("nan"), threshold_mm=float("nan"))

    monkeypatch.setattr(corners, "fit_plane", old_fit_plane)
    before = evaluate(cap, b).to_json()
    same_results(now, before)
