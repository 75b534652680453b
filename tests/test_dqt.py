"""The DQT's plane metrics against an independent port of librealsense's tools/depth-quality."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from depthfix.camera import Intrinsics
from depthfix.evaluator.dqt import dqt_metrics, dqt_plane_metrics, dqt_regions, plane_from_points

SAME = 1e-6  # issue 10: equal to the re-implementation within 1e-6
NOISE_REL = 0.03  # plane-fit and subpixel RMS against the stereo model's prediction

INTR = Intrinsics(width=640, height=480, fx=600.0, fy=600.0, ppx=319.5, ppy=239.5, depth_scale=0.001)


# ---- the oracle: librealsense tools/depth-quality, ported line by line (lengths in mm, not m) ----

def _deproject(intr, x, y, depth):
    """rs2_deproject_pixel_to_point for RS2_DISTORTION_NONE."""
    return [depth * (x - intr.ppx) / intr.fx, depth * (y - intr.ppy) / intr.fy, depth]


def _oracle_plane(points):
    """depth-metrics.h plane_from_points, then plane_from_point_and_normal."""
    n = len(points)
    sx = sum(p[0] for p in points)
    sy = sum(p[1] for p in points)
    sz = sum(p[2] for p in points)
    cx, cy, cz = sx / n, sy / n, sz / n
    xx = xy = xz = yy = yz = zz = 0.0
    for p in points:
        tx, ty, tz = p[0] - cx, p[1] - cy, p[2] - cz
        xx += tx * tx
        xy += tx * ty
        xz += tx * tz
        yy += ty * ty
        yz += ty * tz
        zz += tz * tz
    det_x = yy * zz - yz * yz
    det_y = xx * zz - xz * xz
    det_z = xx * yy - xy * xy
    det_max = max(det_x, det_y, det_z)
    if det_max <= 0:
        return (0.0, 0.0, 0.0, 0.0)
    if det_max == det_x:
        d = (1.0, (xz * yz - xy * zz) / det_x, (xy * yz - xz * yy) / det_x)
    elif det_max == det_y:
        d = ((yz * xz - xy * zz) / det_y, 1.0, (xy * xz - yz * xx) / det_y)
    else:
        d = ((yz * xy - xz * yy) / det_z, (xz * xy - yz * xx) / det_z, 1.0)
    length = math.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2)
    a, b, c = d[0] / length, d[1] / length, d[2] / length
    return (a, b, c, -(a * cx + b * cy + c * cz))


def _evaluate_pixel(pl, intr, x, y, distance):
    p = _deproject(intr, x, y, distance)
    return pl[0] * p[0] + pl[1] * p[1] + pl[2] * p[2] + pl[3], p


def _approximate_intersection(pl, intr, x, y, lo, hi, tol):
    """depth-metrics.h approximate_intersection (bisection; tolerance 1e-9 mm here, 1e-3 m in the DQT)."""
    f, point = _evaluate_pixel(pl, intr, x, y, hi)
    if abs(hi - lo) < tol:
        return point
    n, point = _evaluate_pixel(pl, intr, x, y, lo)
    if f * n > 0:
        return [0.0, 0.0, 0.0]
    avg = (hi + lo) / 2
    mid, point = _evaluate_pixel(pl, intr, x, y, avg)
    if mid * n < 0:
        return _approximate_intersection(pl, intr, x, y, lo, avg, tol)
    return _approximate_intersection(pl, intr, x, y, avg, hi, tol)


def _oracle(roi_pixels, depth, intr, ground_truth_mm, baseline_mm, focal_px):
    """analyze_depth_image + the rs-depth-quality.cpp on_frame callback, mm throughout."""
    points = [(float(u), float(v), float(z)) for (u, v), z in zip(roi_pixels, depth, strict=True) if z > 0]
    fill_rate = len(points) / float(len(roi_pixels)) * 100.0
    roi_deprojected = [_deproject(intr, u, v, z) for u, v, z in points]
    pl = _oracle_plane(roi_deprojected)
    pivot = _approximate_intersection(pl, intr, intr.width / 2.0, intr.height / 2.0, 0.0, 1e6, 1e-9)
    offset = pivot[2] - ground_truth_mm if ground_truth_mm > 0 else 0.0
    distance = -pl[3]
    angle = math.degrees(math.acos(abs(pl[2])))
    bf = baseline_mm * focal_px
    deprojected = sorted((_deproject(intr, u, v, z) for u, v, z in points), key=lambda p: p[2])
    outliers = len(deprojected) // 200
    deprojected = deprojected[outliers:len(deprojected) - outliers]
    distances, disparities, gt_errors = [], [], []
    for p in deprojected:
        d2p = pl[0] * p[0] + pl[1] * p[1] + pl[2] * p[2] + pl[3]
        inter = (p[0] - d2p * pl[0], p[1] - d2p * pl[1], p[2] - d2p * pl[2])
        distances.append(d2p)
        disparities.append(bf / math.sqrt(sum(c * c for c in p)) - bf / math.sqrt(sum(c * c for c in inter)))
        gt_errors.append(offset + d2p)
    gt_errors.sort()
    accuracy = 100.0 * gt_errors[len(gt_errors) // 2] / ground_truth_mm
    subpixel = math.sqrt(sum(d * d for d in disparities) / len(disparities))
    rms = math.sqrt(sum(d * d for d in distances) / len(distances))
    return {"fill_rate_pct": fill_rate, "plane": pl, "distance_mm": distance, "angle_deg": angle,
            "z_accuracy_pct": accuracy, "subpixel_rms_px": subpixel, "plane_fit_rms_mm": rms,
            "plane_fit_rms_pct": 100.0 * rms / distance, "points_used": len(deprojected)}


def _compare(roi_pixels, depth, intr, gt, baseline, focal):
    ours = dqt_plane_metrics(roi_pixels, depth, intr, ground_truth_mm=gt, baseline_mm=baseline, focal_px=focal)
    ref = _oracle(roi_pixels, depth, intr, gt, baseline, focal)
    for key in ("fill_rate_pct", "angle_deg", "z_accuracy_pct", "subpixel_rms_px", "plane_fit_rms_mm",
                "plane_fit_rms_pct"):
        np.testing.assert_allclose(getattr(ours, key), ref[key], rtol=0, atol=SAME, err_msg=key)
    np.testing.assert_allclose(ours.distance_mm, ref["distance_mm"], rtol=1e-12, atol=SAME)
    np.testing.assert_allclose(ours.plane_normal, ref["plane"][:3], atol=1e-12)
    assert ours.points_used == ref["points_used"]
    return ours, ref


def _synthetic_plane(rng, tilt_deg, z0, sigma, rect, drop=0.25, spikes=0.03, intr=INTR):
    u0, v0, u1, v1 = rect
    vv, uu = np.mgrid[v0:v1, u0:u1]
    uv = np.column_stack((uu.ravel(), vv.ravel()))
    rays = intr.rays(uv.astype(float))
    a = math.radians(tilt_deg)
    n = np.array([math.sin(a), 0.0, math.cos(a)])
    z = z0 / (rays @ n) * 1.0  # the ray (x, y, 1) meets n . p = z0 at s = z0 / (n . ray)
    z = z + rng.normal(0.0, sigma, size=len(z))
    spike = rng.random(len(z)) < spikes
    z[spike] += rng.choice([-30.0, 30.0], size=int(spike.sum()))
    z[rng.random(len(z)) < drop] = 0.0
    return uv, z


def test_the_dqt_formulas_on_a_noisy_tilted_plane(rng):
    uv, z = _synthetic_plane(rng, 20.0, 600.0, 0.8, (200, 150, 440, 330))
    ours, _ = _compare(uv, z, INTR, 598.0, 55.0, 1005.0)
    print(f"synthetic: rms {ours.plane_fit_rms_mm:.6f} mm ({ours.plane_fit_rms_pct:.6f} %), z accuracy "
          f"{ours.z_accuracy_pct:.6f} %, subpixel {ours.subpixel_rms_px:.6f} px, fill {ours.fill_rate_pct:.3f}")
    assert ours.trimmed_each_end == ours.valid_pixels // 200 > 0


def test_the_dqt_formulas_on_an_off_centre_plane(rng):
    # a plane that does not cover the image centre: the pivot is on its extension
    uv, z = _synthetic_plane(rng, -12.0, 450.0, 0.3, (20, 20, 180, 140), drop=0.05, spikes=0.0)
    _compare(uv, z, INTR, 455.0, 50.0, 600.0)


def test_known_answers():
    vv, uu = np.mgrid[100:200, 100:300]
    uv = np.column_stack((uu.ravel(), vv.ravel()))
    z = np.full(len(uv), 606.0)
    z[::4] = 0.0  # a quarter without depth
    p = dqt_plane_metrics(uv, z, INTR, ground_truth_mm=600.0)
    np.testing.assert_allclose(p.fill_rate_pct, 75.0, atol=1e-12)
    np.testing.assert_allclose(p.z_accuracy_pct, 1.0, atol=1e-9)  # the plane lies 6 mm beyond 600 mm
    np.testing.assert_allclose(p.distance_mm, 606.0, atol=1e-9)
    np.testing.assert_allclose(p.plane_fit_rms_mm, 0.0, atol=1e-9)
    assert p.subpixel_rms_px is None and any("baseline" in n for n in p.notes)
    # a plane 3 mm in front of the truth: negative
    q = dqt_plane_metrics(uv, np.full(len(uv), 597.0), INTR, ground_truth_mm=600.0)
    np.testing.assert_allclose(q.z_accuracy_pct, -0.5, atol=1e-9)


def test_steep_planes_keep_their_sign_where_the_dqt_flips(rng):
    # -60 degrees about y: the DQT's determinant rule picks x, and its normal then points toward the camera
    uv, z = _synthetic_plane(rng, -60.0, 300.0, 0.2, (250, 150, 400, 330), drop=0.0, spikes=0.0)
    ours = dqt_plane_metrics(uv, z, INTR, ground_truth_mm=600.0)
    ref = _oracle(uv, z, INTR, 600.0, 55.0, 1005.0)
    assert ref["distance_mm"] < 0 < ours.distance_mm  # the DQT reports a negative distance here
    np.testing.assert_allclose(ours.distance_mm, -ref["distance_mm"], rtol=1e-12)
    np.testing.assert_allclose(ours.plane_fit_rms_mm, ref["plane_fit_rms_mm"], atol=SAME)
    np.testing.assert_allclose(ours.distance_mm, 300.0, atol=0.05)


def test_too_few_points_and_empty_regions_give_notes():
    p = dqt_plane_metrics(np.array([[1, 1], [2, 2], [3, 3]]), np.array([500.0, 0.0, 500.0]), INTR)
    assert p.plane_fit_rms_mm is None and "too few points" in p.notes[0]
    np.testing.assert_allclose(p.fill_rate_pct, 200 / 3)
    e = dqt_plane_metrics(np.zeros((0, 2)), np.zeros(0), INTR)
    assert e.fill_rate_pct is None and "not visible" in e.notes[0]


def test_plane_from_points_orients_away_from_the_camera(rng):
    pts = np.column_stack((rng.uniform(-50, 50, 500), rng.uniform(-50, 50, 500), np.zeros(500)))
    tilt = math.radians(30.0)
    rot = np.array([[math.cos(tilt), 0, math.sin(tilt)], [0, 1, 0], [-math.sin(tilt), 0, math.cos(tilt)]])
    pts = pts @ rot.T + [0.0, 0.0, 700.0]
    n, d = plane_from_points(pts)
    np.testing.assert_allclose(np.abs(n), np.abs(rot[:, 2]), atol=1e-12)
    assert n[2] > 0 and d < 0
    np.testing.assert_allclose(-d, 700.0 * math.cos(tilt), atol=1e-9)
    assert plane_from_points(np.array([[0, 0, 1.0], [1, 1, 1], [2, 2, 1]])) is None  # collinear


@pytest.fixture(scope="module")
def stereo_plates(angled_plates_bundle):
    from depthfix.bundle import load_bundle
    from depthfix.simulator.pipeline import render_capture

    bundle = load_bundle(angled_plates_bundle)
    cap = render_capture(bundle, noise="stereo", seed=7)
    return bundle, cap


@pytest.mark.slow
def test_the_fixture_regions_through_both(stereo_plates):
    """Through the product: result.json's DQT figures equal the port of the C++ on the same pixels within 1e-6."""
    from depthfix.evaluator import evaluate

    bundle, cap = stereo_plates
    r = evaluate(cap, bundle)
    metrics = r.data["metrics"]
    pose = r.metrology.colour_pose  # the regions and the truth come from the colour-only pose
    intr = cap.intrinsics
    assert (intr.baseline_mm, intr.stereo_focal_px) == (55.0, 1005.0)  # the simulator writes the stereo pair's
    regions = {reg.name: reg for reg in dqt_regions(bundle, pose, intr)}
    assert list(regions) == ["backplate", "pattern-plate", "plate+45", "plate-60", "plate+22.5", "plate+0"]
    features = {f["label"]: f for f in metrics["features"]}
    for name in ("backplate", "pattern-plate", "plate+22.5", "plate+0"):  # the DQT's intended, camera-facing planes
        reg = regions[name]
        vv, uu = np.nonzero(reg.mask)
        depth = np.nan_to_num(cap.depth_mm[vv, uu], nan=0.0)
        ref = _oracle(np.column_stack((uu, vv)), depth, intr, reg.ground_truth_mm(pose, intr), 55.0, 1005.0)
        got = metrics["dqt"][name] if name in metrics["dqt"] else features[name]["dqt"]
        for key in ("fill_rate_pct", "angle_deg", "z_accuracy_pct", "subpixel_rms_px", "plane_fit_rms_mm",
                    "plane_fit_rms_pct", "distance_mm"):
            np.testing.assert_allclose(got[key], ref[key], rtol=0, atol=SAME, err_msg=f"{name} {key}")
        assert got["points_used"] == ref["points_used"] and got["roi_pixels"] > 1000
        assert (got["baseline_mm"], got["focal_px"]) == (55.0, 1005.0)
    assert set(metrics["dqt"]) == {"backplate", "pattern-plate"}  # plates report in their own feature entry


@pytest.mark.slow
def test_stereo_noise_gives_the_model_figures(stereo_plates):
    """Plane-fit RMS = sigma_z trimmed; subpixel RMS = the disparity noise, seen through the DQT's formula."""
    from depthfix.simulator.cameras import PRESETS

    bundle, cap = stereo_plates
    cam = PRESETS["D415"].stereo
    res = dqt_metrics(cap.depth_mm, cap.intrinsics, bundle, cap.truth.pose, baseline_mm=cam.baseline_mm,
                      focal_px=cam.ir_focal_px)
    back = res["backplate"]
    sigma_d = math.hypot(cam.subpixel_sigma_px, cam.disparity_step_px / math.sqrt(12.0))
    c = stats.norm.ppf(0.995)  # the 0.5 % trim at each end of a Gaussian keeps |x| < c
    trim = math.sqrt(1.0 - 2.0 * c * stats.norm.pdf(c) / (2.0 * stats.norm.cdf(c) - 1.0))
    sigma_z = back.distance_mm**2 * sigma_d / (cam.ir_focal_px * cam.baseline_mm)
    reg = next(r for r in dqt_regions(bundle, cap.truth.pose, cap.intrinsics) if r.name == "backplate")
    vv, uu = np.nonzero(reg.mask)
    rays = cap.intrinsics.rays(np.column_stack((uu, vv)).astype(float))
    cos3 = float(np.mean((1.0 / np.linalg.norm(rays, axis=1)) ** 3))  # |p| - |foot| = dz cos(theta)
    print(f"backplate: rms {back.plane_fit_rms_mm:.4f} mm vs {sigma_z * trim:.4f}; subpixel "
          f"{back.subpixel_rms_px:.4f} px vs {sigma_d * trim * cos3:.4f}; fill {back.fill_rate_pct:.1f} %; "
          f"z accuracy {back.z_accuracy_pct:+.4f} %")
    np.testing.assert_allclose(back.plane_fit_rms_mm, sigma_z * trim, rtol=NOISE_REL)
    np.testing.assert_allclose(back.subpixel_rms_px, sigma_d * trim * cos3, rtol=NOISE_REL)
    assert abs(back.z_accuracy_pct) < 0.05  # the true pose: unbiased stereo noise
    # a rendering the caller already has (the absolute group's) gives the same regions
    from depthfix.raycast import render_depth

    pose = cap.truth.pose
    shared = render_depth(bundle.reference, cap.intrinsics, pose.R_camera_from_fixture, pose.t_camera_from_fixture_mm)
    again = dqt_metrics(cap.depth_mm, cap.intrinsics, bundle, pose, baseline_mm=cam.baseline_mm,
                        focal_px=cam.ir_focal_px, rendered=shared)
    assert again["backplate"].to_json() == back.to_json()
