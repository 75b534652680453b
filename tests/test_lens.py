"""Lens models against OpenCV (projectPoints, undistortPoints, cv2.fisheye) and librealsense (pyrealsense2)."""

import json

import cv2
import numpy as np
import pytest

from depthfix.camera import Intrinsics, load_intrinsics
from depthfix.errors import DepthfixError
from depthfix.lens import LENS_MODELS, find_lens_model

PROJECT_PX = 1e-9  # float64 against OpenCV's float64
RAY_TOL = 1e-9  # normalised units, our Newton inverse against OpenCV's iterated inverse
REALSENSE_PX = 5e-4  # librealsense computes in float32
REALSENSE_RAY = 1e-6
BC5 = (0.12, -0.3, 0.002, -0.001, 0.1)
BC8 = (0.5, -0.2, 0.002, -0.001, 0.05, 0.4, -0.1, 0.02)
KB4 = (0.05, -0.02, 0.003, -0.001)
SIZE = dict(width=1280, height=720, fx=640.0, fy=641.0, ppx=639.2, ppy=361.3)


def _points(rng, n=3000):
    return np.column_stack((rng.uniform(-300, 300, n), rng.uniform(-200, 200, n), rng.uniform(400, 900, n)))


def _undistort_iter(uv, k, dist):
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15)
    return cv2.undistortPoints(uv.reshape(-1, 1, 2), k, dist, None, None, None, crit).reshape(-1, 2)


@pytest.mark.parametrize("coeffs", [BC5, BC8])
def test_brown_conrady_projects_and_undistorts_as_opencv(rng, coeffs):
    k = Intrinsics(**SIZE, model="brown_conrady", coeffs=coeffs)
    p = _points(rng)
    oracle, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), k.matrix, np.array(coeffs))
    np.testing.assert_allclose(k.project(p), oracle.reshape(-1, 2), atol=PROJECT_PX, rtol=0)
    uv = np.column_stack((rng.uniform(0, 1279, 2000), rng.uniform(0, 719, 2000)))
    xy = _undistort_iter(uv, k.matrix, np.array(coeffs))
    np.testing.assert_allclose(k.rays(uv)[:, :2], xy, atol=RAY_TOL, rtol=0)
    np.testing.assert_allclose(k.distortion, coeffs)


def test_kannala_brandt_projects_and_undistorts_as_cv2_fisheye(rng):
    k = Intrinsics(**SIZE, model="kannala_brandt4", coeffs=KB4)
    p = _points(rng)
    oracle, _ = cv2.fisheye.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), k.matrix, np.array(KB4))
    np.testing.assert_allclose(k.project(p), oracle.reshape(-1, 2), atol=PROJECT_PX, rtol=0)
    uv = np.column_stack((rng.uniform(0, 1279, 2000), rng.uniform(0, 719, 2000)))
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15)
    xy = cv2.fisheye.undistortPoints(uv.reshape(-1, 1, 2), k.matrix, np.array(KB4), criteria=crit).reshape(-1, 2)
    np.testing.assert_allclose(k.rays(uv)[:, :2], xy, atol=RAY_TOL, rtol=0)


def test_kannala_brandt_is_never_taken_for_brown_conrady(rng):
    """Issue 13, 3b: a kannala_brandt4 file was read as Brown-Conrady."""
    fish = Intrinsics(**SIZE, model="kannala_brandt4", coeffs=KB4)
    assert fish.lens.name == "kannala_brandt4"
    with pytest.raises(DepthfixError, match="no OpenCV pinhole distortion"):
        _ = fish.distortion
    uv = np.array([[100.0, 80.0]])
    wrong = _undistort_iter(uv, fish.matrix, np.array([*KB4, 0.0]))
    assert np.abs(fish.rays(uv)[0, :2] - wrong[0]).max() > 0.01


def test_inverse_brown_conrady_radial_part_is_opencvs_radial_model(rng):
    radial = (0.12, -0.3, 0.0, 0.0, 0.1)
    k = Intrinsics(**SIZE, model="inverse_brown_conrady", coeffs=radial)
    p = _points(rng)
    oracle, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), k.matrix, np.array(radial))
    np.testing.assert_allclose(k.project(p), oracle.reshape(-1, 2), atol=PROJECT_PX, rtol=0)


def _rs_intrinsics(rs, model, coeffs):
    ri = rs.intrinsics()
    ri.width, ri.height, ri.fx, ri.fy, ri.ppx, ri.ppy = (SIZE[k] for k in ("width", "height", "fx", "fy", "ppx",
                                                                            "ppy"))
    ri.model = getattr(rs.distortion, model)
    ri.coeffs = [*coeffs, 0.0][:5]
    return ri


@pytest.mark.parametrize(("model", "coeffs"), [("brown_conrady", BC5), ("inverse_brown_conrady", BC5),
                                                ("modified_brown_conrady", BC5), ("kannala_brandt4", KB4)])
def test_realsense_models_agree_with_librealsense(rng, model, coeffs):
    import pyrealsense2 as rs  # test extra: the librealsense oracle
    k = Intrinsics(**SIZE, model=model, coeffs=coeffs)
    ri = _rs_intrinsics(rs, model, coeffs)
    p = _points(rng, 500)
    uv = k.project(p)
    oracle = np.array([rs.rs2_project_point_to_pixel(ri, list(map(float, q))) for q in p])
    np.testing.assert_allclose(uv, oracle, atol=REALSENSE_PX, rtol=0)
    if model != "modified_brown_conrady":  # librealsense cannot deproject it (it asserts)
        back = np.array([rs.rs2_deproject_pixel_to_point(ri, list(map(float, q)), 1.0) for q in uv])
        np.testing.assert_allclose(k.rays(uv), back, atol=REALSENSE_RAY, rtol=0)


def test_pixel_centres_and_deprojection_agree_with_opencv(rng):
    """Integer pixels are pixel centres: deprojected points project back onto them with cv2.projectPoints."""
    k = Intrinsics(width=64, height=48, fx=60.0, fy=61.0, ppx=31.5, ppy=23.5, model="brown_conrady", coeffs=BC5)
    depth = rng.uniform(300, 900, (48, 64))
    xyz = k.deproject(depth).reshape(-1, 3)
    uv, _ = cv2.projectPoints(xyz, np.zeros(3), np.zeros(3), k.matrix, np.array(BC5))
    v, u = np.mgrid[0:48, 0:64]
    np.testing.assert_allclose(uv.reshape(-1, 2), np.column_stack((u.ravel(), v.ravel())), atol=1e-8, rtol=0)
    np.testing.assert_allclose(xyz[:, 2], depth.ravel(), rtol=0, atol=0)
    assert k.ray_map() is k.ray_map() and not k.ray_map().flags.writeable  # computed once per intrinsics


def test_undistort_gives_the_pinhole_pixels_opencv_gives(rng):
    k = Intrinsics(**SIZE, model="brown_conrady", coeffs=BC5)
    uv = np.column_stack((rng.uniform(0, 1279, 200), rng.uniform(0, 719, 200)))
    oracle = cv2.undistortPoints(uv.reshape(-1, 1, 2), k.matrix, np.array(BC5), None, None, k.matrix,
                                 (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15)).reshape(-1, 2)
    np.testing.assert_allclose(k.undistort(uv), oracle, atol=1e-6, rtol=0)


def test_points_past_the_fold_do_not_land_on_pixels():
    k = Intrinsics(**SIZE, model="brown_conrady", coeffs=(-0.5, 0.0, 0.0, 0.0, 0.0))  # folds at r^2 = 2/3
    uv = k.project(np.array([[0.1, 0.0, 1.0], [1.0, 0.0, 1.0]]))
    assert np.isfinite(uv[0]).all() and np.isnan(uv[1]).all()


def test_every_model_inverts_its_forward_map(rng):
    for model in LENS_MODELS.values():
        coeffs = {5: BC5, 8: BC8, 4: KB4}[model.coefficient_counts[-1] if model.name == "brown_conrady"
                                         else model.coefficient_counts[0]]
        x, y = rng.uniform(-0.6, 0.6, 500), rng.uniform(-0.4, 0.4, 500)
        xd, yd = model.distort(coeffs, x, y)
        xu, yu = model.undistort(coeffs, xd, yd)
        np.testing.assert_allclose(np.column_stack((xu, yu)), np.column_stack((x, y)), atol=1e-11, err_msg=model.name)


def test_unknown_model_is_an_error_naming_the_supported_ones():
    with pytest.raises(DepthfixError) as err:
        find_lens_model("ftheta")
    assert "kannala_brandt4" in str(err.value) and "brown_conrady" in str(err.value)
    with pytest.raises(DepthfixError, match="unknown lens distortion model"):
        Intrinsics(**SIZE, model="opencv_magic", coeffs=BC5)


@pytest.mark.parametrize(("patch", "needles"), [
    ({"width": 1e400}, ["width = inf must be a whole number"]),
    ({"width": 1e20}, ["width = 100000000000000000000 must be between 1 and 100000"]),
    ({"fx": float("nan")}, ["fx = nan"]),
    ({"fx": "600"}, ["fx = '600' must be a number"]),
    ({"model": "brown_conrady", "coeffs": [0.1]}, ["takes 5 or 8 coeffs, got 1"]),
    ({"model": "brown_conrady", "coeffs": [0.0] * 20}, ["takes 5 or 8 coeffs, got 20"]),
    ({"model": "brown_conrady", "coeffs": [0.1, float("nan"), 0, 0, 0]}, ["coeffs[1] = nan must be a finite"]),
    ({"model": "kannala_brandt4", "coeffs": [0.1, 0, 0, 0, 0.2]}, ["a fifth must be 0"]),
    ({"model": "none", "coeffs": [0.1, 0, 0, 0, 0]}, ["non-zero coeffs"]),
    ({"coeffs": "0,0,0,0,0"}, ["must be a list of numbers"]),
    ({"ppx": 5000.0}, ["ppx = 5000 must be between -0.5 and 1279.5"]),
    ({"depth_scale": -1}, ["depth_scale = -1"]),
])
def test_bad_intrinsics_files_are_named_errors(tmp_path, patch, needles):
    data = {**SIZE, "depth_scale": 0.001, "model": "none", "coeffs": [0.0] * 5}
    text = json.dumps({**data, **patch}).replace("Infinity", "1e400").replace("NaN", "NaN")
    path = tmp_path / "intrinsics.json"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(DepthfixError) as err:
        load_intrinsics(path)
    for needle in needles:
        assert needle in str(err.value)
    assert str(path) in str(err.value)


def test_ros_names_are_read_under_their_canonical_name(tmp_path):
    path = tmp_path / "intrinsics.json"
    path.write_text(json.dumps({**SIZE, "depth_scale": 0.001, "model": "plumb_bob", "coeffs": list(BC5)}),
                    encoding="utf-8")
    k = load_intrinsics(path)
    assert k.model == "brown_conrady" and k.to_json()["model"] == "brown_conrady"
    assert load_intrinsics(path) == k


# End to end: noise-free simulated captures through each lens model, evaluated, against truth.json.
E2E_LENSES = {
    "inverse_brown_conrady": (-0.055, 0.065, 0.0005, 0.0009, -0.021),  # D415-colour-like (librealsense order)
    "brown_conrady": (0.08, -0.1, 0.0, 0.0, 0.0),
    "kannala_brandt4": (0.05, -0.02, 0.003, -0.001),
}
E2E_POSE_MM = 0.01  # registered pose against truth (measured 0.00003 to 0.0064 mm)
E2E_POSE_DEG = 0.01  # (measured 0.0002 to 0.0051 deg)
E2E_CORNER_PX = 0.15  # detected corners against truth projected through the lens, max (measured 0.055 to 0.11 px:
# the renderer's 3 x 3 supersampling, as without a lens: 0.05 px)
E2E_CORNER_RMS_PX = 0.07  # and RMS (measured 0.050 to 0.057 px; 0.040 without a lens)
E2E_RMSE_MARGIN_MM = 0.0015  # noise-free rmse_mm against the same scene without a lens (0.0233 mm; measured +0.0006)


@pytest.mark.slow
@pytest.mark.parametrize("model", [
    "inverse_brown_conrady", "brown_conrady", "kannala_brandt4"])
def test_simulated_capture_through_each_lens_registers_at_the_floor(model, tmp_path, vertical_cylinders_bundle,
                                                                    capture_dir):
    from depthfix.bundle import load_bundle
    from depthfix.capture import read_capture
    from depthfix.evaluator import evaluate
    from depthfix.evaluator.markers import detect_markers
    from depthfix.simulator.cameras import PRESETS
    from depthfix.simulator.pipeline import simulate

    bundle = load_bundle(vertical_cylinders_bundle)
    camera = tmp_path / "camera.json"
    camera.write_text(json.dumps(PRESETS["D415"].to_json() | {"name": f"D415-{model}", "lens_model": model,
                                                              "lens_coeffs": list(E2E_LENSES[model])}),
                      encoding="utf-8")
    path = simulate(vertical_cylinders_bundle, tmp_path / "capture", camera=camera, noise="none", seed=1)[0]
    cap = read_capture(path)
    assert cap.intrinsics.model == model and cap.intrinsics.distorted
    det = detect_markers(cap.color, bundle, intrinsics=cap.intrinsics)
    pose = cap.truth.pose
    err = np.concatenate([m.corners_px - cap.intrinsics.project(pose.to_camera(bundle.marker(m.id).corners_mm))
                          for m in det.markers])
    assert len(det.markers) == len(bundle.markers)
    assert np.abs(err).max() < E2E_CORNER_PX
    assert np.sqrt((err ** 2).sum(axis=1).mean()) < E2E_CORNER_RMS_PX
    r = evaluate(path, bundle).to_json()
    floor = evaluate(capture_dir("vertical-cylinders"), bundle).to_json()["metrics"]["totals"]["rmse_mm"]
    print(f"\n{model}: pose {r['truth']['pose_error_mm']:.5f} mm {r['truth']['pose_error_deg']:.5f} deg, rmse "
          f"{r['metrics']['totals']['rmse_mm']:.5f} mm (no lens {floor:.5f}), corners {np.abs(err).max():.3f} px")
    assert r["truth"]["pose_error_mm"] < E2E_POSE_MM
    assert r["truth"]["pose_error_deg"] < E2E_POSE_DEG
    np.testing.assert_allclose(r["metrics"]["totals"]["rmse_mm"], floor, atol=E2E_RMSE_MARGIN_MM, rtol=0)


@pytest.mark.parametrize("model", sorted(LENS_MODELS))
@pytest.mark.parametrize("strong", [False, True])
def test_the_ray_map_holds_every_pixel_centre_s_ray(model, strong):
    """``ray_map()`` (the whole image, written at once) and ``ray_window()`` are ``rays()`` of each pixel centre.

    Oracle: the per-pixel ``rays()``, which the tests above hold to OpenCV and librealsense; for the pinhole
    also the closed form ``((u - ppx) / fx, (v - ppy) / fy, 1)``. ``strong``: a k1 of -0.6 on a wide view,
    so that the lens has no inverse toward the corners (2817 and 9375 of the 14400 pixels).
    """
    base = {"none": (0.0,) * 5, "kannala_brandt4": KB4}.get(model, BC5)
    coeffs = (-0.6, *(0.0,) * (len(base) - 1)) if strong and model != "none" else base
    k = Intrinsics(width=160, height=90, fx=80.0, fy=81.0, ppx=79.3, ppy=44.6, model=model, coeffs=coeffs)
    v, u = np.mgrid[0:90, 0:160]
    per_pixel = k.rays(np.column_stack((u.ravel(), v.ravel())).astype(float)).reshape(90, 160, 3)
    np.testing.assert_array_equal(k.ray_map(), per_pixel)  # NaN where NaN, else the same float64 bits
    np.testing.assert_array_equal(k.ray_window(slice(3, 50), slice(7, 121)), per_pixel[3:50, 7:121])  # a window
    assert np.isnan(per_pixel[..., 0]).any() == (strong and model != "none")
    if model == "none":
        closed = np.dstack(((u - 79.3) / 80.0, (v - 44.6) / 81.0, np.ones((90, 160))))
        np.testing.assert_allclose(k.ray_map(), closed, rtol=0, atol=1e-15)
