import numpy as np

from depthfix.camera import Intrinsics
from depthfix.evaluator.cloud import PixelCloud
from depthfix.evaluator.corners import PAPER_WINDOW_PX, corner_points, fit_plane
from depthfix.evaluator.markers import DetectedMarker, Detection

PLANE_MM = 1e-6  # plane fit on exact samples, mm
INTR = Intrinsics(width=320, height=240, fx=300.0, fy=300.0, ppx=159.5, ppy=119.5, depth_scale=0.0001)


def _plane_depth(normal, offset):
    """Exact depth image of the plane normal . p = offset."""
    v, u = np.mgrid[0:INTR.height, 0:INTR.width]
    rays = np.stack(((u - INTR.ppx) / INTR.fx, (v - INTR.ppy) / INTR.fy, np.ones_like(u, float)), axis=-1)
    return offset / (rays @ normal)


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
    assert fit.inliers <= 440


def test_default_corners_lie_on_the_plane_at_the_subpixel_rays():
    n = np.array([0.05, 0.02, -1.0])
    n /= np.linalg.norm(n)
    depth = _plane_depth(n, -500.0)
    quad = np.array([[100.3, 80.7], [140.2, 81.1], [139.6, 120.9], [99.8, 120.4]])
    cp = corner_points(_detection({5: quad}), PixelCloud.from_depth(depth, INTR))
    rays = INTR.rays(quad)
    np.testing.assert_allclose(cp.points_mm @ n, -500.0, atol=PLANE_MM)
    np.testing.assert_allclose(cp.points_mm / cp.points_mm[:, 2:], rays, atol=1e-12)
    assert cp.usable_ids == (5,)
    assert cp.planes[5].samples > 1000


def test_paper_corners_average_the_window_at_truncated_pixels():
    n = np.array([0.3, 0.0, -1.0])
    n /= np.linalg.norm(n)
    depth = _plane_depth(n, -500.0)
    quad = np.array([[100.9, 80.9], [140.2, 81.1], [139.6, 120.9], [99.8, 120.4]])
    cp = corner_points(_detection({5: quad}), PixelCloud.from_depth(depth, INTR), method="paper")
    xyz = INTR.deproject(depth)
    h = PAPER_WINDOW_PX
    for c in range(4):
        u, v = (int(x) for x in quad[c])
        naive = xyz[v - h:v + h + 1, u - h:u + h + 1].reshape(-1, 3).mean(axis=0)
        np.testing.assert_allclose(cp.points_mm[c], naive, atol=1e-9)
    # truncation moves corner 0 by almost a pixel from its true position
    true0 = INTR.rays(quad[:1])[0] * (-500.0 / (INTR.rays(quad[:1])[0] @ n))
    assert np.linalg.norm(cp.points_mm[0] - true0) > 1.0


def test_unorganised_cloud_gives_the_same_default_corners():
    n = np.array([0.0, 0.1, -1.0])
    n /= np.linalg.norm(n)
    depth = _plane_depth(n, -450.0)
    quad = np.array([[100.3, 80.7], [140.2, 81.1], [139.6, 120.9], [99.8, 120.4]])
    det = _detection({9: quad})
    organised = corner_points(det, PixelCloud.from_depth(depth, INTR))
    pts = INTR.deproject(depth).reshape(-1, 3)
    shuffled = pts[np.random.default_rng(0).permutation(len(pts))]
    unorganised = corner_points(det, PixelCloud.from_points(shuffled, INTR))
    np.testing.assert_allclose(unorganised.points_mm, organised.points_mm, atol=1e-6)


def test_marker_without_depth_is_unusable():
    depth = np.full((INTR.height, INTR.width), np.nan)
    quad = np.array([[100.3, 80.7], [140.2, 81.1], [139.6, 120.9], [99.8, 120.4]])
    cp = corner_points(_detection({3: quad}), PixelCloud.from_depth(depth, INTR))
    assert cp.usable_ids == ()
    assert "valid depth pixels" in cp.unusable[3]
