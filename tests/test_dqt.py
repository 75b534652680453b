"""The DQT's plane metrics (exact, depthfix.evaluator.metrology.dqt) against closed forms and the stereo model."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import ndimage, stats

from depthfix.camera import Intrinsics
from depthfix.evaluator.metrology.dqt import dqt_metrics, dqt_plane_metrics, dqt_regions, erode_disk, plane_from_points
from depthfix.evaluator.metrology.dqttool import dqt_tool_figures

NOISE_REL = 0.03  # plane-fit and subpixel RMS against the stereo model's prediction
SE_MARGIN = 5.0  # closed forms of a planted plane: within 5 standard errors of the noise
SLANT_BIAS_MM = 0.25  # the stereo simulator's bias on a plate slanted 22.5 deg (measured 0.18 mm)
ANGLE_DEG = 0.1  # the stereo simulator's planes' tilt against the true pose (measured 0.05 deg)

INTR = Intrinsics(width=640, height=480, fx=600.0, fy=600.0, ppx=319.5, ppy=239.5, depth_scale=0.001)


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


def test_the_rois_rays_given_once_change_no_bit(rng):
    """A sequence passes each ROI's rays once for every frame: the figures are those of the rays made here."""
    uv, z = _synthetic_plane(rng, 20.0, 600.0, 0.5, (200, 100, 500, 400), drop=0.2, spikes=0.01)
    rays = INTR.rays(uv.astype(float))
    for _ in range(2):  # two frames: their own noise and holes
        zf = np.where(rng.random(len(z)) < 0.1, 0.0, z + rng.normal(0.0, 0.3, len(z)))
        own = dqt_plane_metrics(uv, zf, INTR, ground_truth_mm=600.0, baseline_mm=55.0)
        given = dqt_plane_metrics(uv, zf, INTR, ground_truth_mm=600.0, baseline_mm=55.0, rays=rays)
        assert own.valid_pixels > 50000 and own.to_json() == given.to_json()


def test_steep_planes_keep_their_sign_where_the_dqt_flips(rng):
    # -60 degrees about y: the tool's determinant rule picks x, and its normal (+x) then points toward the camera
    uv, z = _synthetic_plane(rng, -60.0, 300.0, 0.2, (250, 150, 400, 330), drop=0.0, spikes=0.0)
    ours = dqt_plane_metrics(uv, z, INTR, ground_truth_mm=600.0)
    raw = np.zeros((INTR.height, INTR.width), np.uint16)
    raw[uv[:, 1], uv[:, 0]] = np.round(z).astype(np.uint16)
    tool = dqt_tool_figures(raw, INTR, (250, 150, 400, 330), ground_truth_mm=600)
    np.testing.assert_allclose(ours.distance_mm, 300.0, atol=0.05)  # the planted plane n . p = 300
    np.testing.assert_allclose(tool.distance_mm, -300.0, atol=0.1)  # the tool reports it negative
    np.testing.assert_allclose(ours.angle_deg, 60.0, atol=0.01)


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
def test_the_fixture_regions_through_the_product(stereo_plates):
    """result.json's DQT figures: the true planes' distance and tilt under the true pose, and the region's pixels."""
    from depthfix.evaluator import evaluate

    bundle, cap = stereo_plates
    r = evaluate(cap, bundle)
    metrics = r.data["metrics"]
    intr = cap.intrinsics
    assert (intr.baseline_mm, intr.stereo_focal_px) == (55.0, 1005.0)  # the simulator writes the stereo pair's
    regions = {reg.name: reg for reg in dqt_regions(bundle, r.metrology.colour_pose, intr)}
    assert list(regions) == ["backplate", "pattern-plate", "plate+45", "plate-60", "plate+22.5", "plate+0"]
    assert set(metrics["dqt"]) == {"backplate", "pattern-plate"}  # plates report in their own feature entry
    features = {f["label"]: f for f in metrics["features"]}
    truth = cap.truth.pose
    for name in ("backplate", "pattern-plate", "plate+0", "plate+22.5"):  # the DQT's camera-facing planes
        got = metrics["dqt"][name] if name in metrics["dqt"] else features[name]["dqt"]
        reg = regions[name]
        n = truth.R_camera_from_fixture @ reg.normal_mm
        p = truth.to_camera(reg.point_mm.reshape(1, 3))[0]
        sigma_z = got["distance_mm"] ** 2 * 0.08 / (1005.0 * 55.0)  # D415 stereo: ~0.08 px of disparity noise
        se = sigma_z / math.sqrt(got["valid_pixels"])
        # + 0.02 mm of mesh and ray-cast rounding; the simulated matcher reads the 22.5 deg slant 0.18 mm far
        slant = SLANT_BIAS_MM if name == "plate+22.5" else 0.0
        np.testing.assert_allclose(got["distance_mm"], abs(float(n @ p)), atol=SE_MARGIN * se + 0.02 + slant,
                                   err_msg=name)
        np.testing.assert_allclose(got["angle_deg"], math.degrees(math.acos(abs(float(n[2])))), atol=ANGLE_DEG,
                                   err_msg=name)
        assert got["roi_pixels"] == int(reg.mask.sum()) > 1000 and got["points_used"] > 0.9 * got["roi_pixels"]
        assert (got["baseline_mm"], got["focal_px"]) == (55.0, 1005.0)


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
    shared = render_depth(bundle.reference, cap.intrinsics, pose)
    again = dqt_metrics(cap.depth_mm, cap.intrinsics, bundle, pose, baseline_mm=cam.baseline_mm,
                        focal_px=cam.ir_focal_px, rendered=shared)
    assert again["backplate"].to_json() == back.to_json()


@pytest.fixture(scope="module")
def facing_regions(vertical_cylinders_bundle):
    """The backplate region seen from 600 mm, turned 5 deg about y, with the rendering's face labels."""
    from depthfix.bundle import load_bundle
    from depthfix.pose import Pose
    from depthfix.raycast import render_depth

    bundle = load_bundle(vertical_cylinders_bundle)
    a = math.radians(5.0)
    turn = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    R = turn @ np.diag([1.0, -1.0, -1.0])  # fixture +z toward the camera, +y up
    pose = Pose(R, np.array([0.0, 0.0, 600.0 + bundle.front_z_mm]))
    intr = Intrinsics(width=848, height=480, fx=900.0, fy=900.0, ppx=423.5, ppy=239.5, depth_scale=0.001)
    z, face = render_depth(bundle.reference, intr, pose)
    back = next(r for r in dqt_regions(bundle, pose, intr) if r.name == "backplate")
    assert back.mask.sum() > 2000
    return bundle, pose, intr, back, z, face


def test_the_backplate_region_leaves_out_the_stickers(facing_regions):
    """Every pixel of the region sees the front face at least dqt_sticker_margin_mm from every sticker."""
    from depthfix.tolerances import DEFAULT_TOLERANCES

    bundle, pose, intr, back, _, _ = facing_regions
    vv, uu = np.nonzero(back.mask)
    rays = pose.R_camera_from_fixture.T @ intr.rays(np.column_stack((uu, vv)).astype(float)).T  # fixture frame
    centre = pose.camera_center_mm
    s = (bundle.front_z_mm - centre[2]) / rays[2]
    hit = centre[:2, None] + s * rays[:2]  # where each ray meets the front plane z = front_z
    margin = DEFAULT_TOLERANCES.dqt_sticker_margin_mm
    assert bundle.markers
    for m in bundle.markers:
        lo, hi = m.corners_mm[:, :2].min(axis=0) - margin, m.corners_mm[:, :2].max(axis=0) + margin
        inside = np.all((hit >= lo[:, None]) & (hit <= hi[:, None]), axis=0)
        assert not inside.any(), f"marker {m.id}: {int(inside.sum())} region pixels on or beside its sticker"


def test_the_backplate_region_keeps_clear_of_its_edges(facing_regions):
    """The region is eroded: every pixel is dqt_edge_margin_mm (in pixels at its depth) from any other face."""
    from scipy import ndimage

    from depthfix.tolerances import DEFAULT_TOLERANCES

    bundle, _, intr, back, z, face = facing_regions
    on_face = face >= 0
    on_face[on_face] = bundle.face_labels[face[on_face]] == bundle.parts["backplate"]
    clear_px = ndimage.distance_transform_edt(np.pad(on_face, 1))[1:-1, 1:-1]  # to the nearest pixel off the face
    need = DEFAULT_TOLERANCES.dqt_edge_margin_mm * intr.fx / float(np.max(z[back.mask]))
    assert need > 2.5
    assert float(clear_px[back.mask].min()) > need


@pytest.mark.parametrize("radius", [0, 1, 2, 3, 6])
def test_the_edge_margin_erosion_is_scipys_binary_erosion_by_a_disk(radius):
    rng = np.random.default_rng(radius)
    mask = rng.random((40, 57)) < 0.93
    mask[5:35, 8:50] = True  # a large region with speckle around it, touching nothing but the array's edge
    mask[:, :3] = True
    yy, xx = np.mgrid[-radius:radius + 1, -radius:radius + 1]
    disk = (xx**2 + yy**2) <= radius * radius
    oracle = ndimage.binary_erosion(mask, structure=disk) if radius else mask
    assert np.array_equal(erode_disk(mask, radius), oracle)
