"""The colour pose's covariance and what it does to the absolute figures (issue 17, item 2)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from depthfix.bundle import load_bundle
from depthfix.evaluator.markers import detect_markers
from depthfix.evaluator.metrology.absolute import absolute_from_detection
from depthfix.evaluator.metrology.poseuncertainty import pnp_covariance, range_jacobian
from depthfix.evaluator.registration import pnp_correspondences, pnp_pose
from depthfix.pose import Pose
from depthfix.raycast import render_depth
from depthfix.tolerances import DEFAULT_TOLERANCES

SIGMA_PX = 0.1  # the corner noise the Monte Carlo draws, px (the floor's value)
MC_DRAWS = 1000
MC_WHITE = 0.15  # whitened covariance within 0.15 of the identity: sampling sd sqrt(2 / 1000) = 0.045 (3.3 sd)
SECOND_ORDER_MM = 0.02  # a 0.33 deg turn at 650 mm: |omega|^2 r = 0.02 mm left over by a first-order row
SCALE_PCT = 0.15  # issue 17: a single frame reports +1.00 +- 0.15 or withholds it
Z_ACC_PCT = 0.2  # z accuracy 1 % long, +- 0.2 (issue 10's margin)
COVERAGE_SE = 3.0  # every withheld slope lies within 3 of its standard errors of the truth
ROTATION_DEG = (0.1, 0.5)  # issue 17: ~0.3 deg of rotation for 0.1 px of corner error at 600 mm
SLOPE_SE_PCT = (0.4, 1.0)  # README: at 610 mm that rotation makes one frame's slope uncertain by 0.5 to 0.8 %


@pytest.fixture(scope="module")
def bundle(vertical_cylinders_bundle):
    return load_bundle(vertical_cylinders_bundle)


@pytest.fixture(scope="module")
def scene(bundle):
    from depthfix.simulator.pipeline import render_capture

    cap = render_capture(bundle, noise="none", seed=1)
    return cap, detect_markers(cap.color, bundle)


def _motion(a: Pose, b: Pose) -> np.ndarray:
    """(6,) (omega, tau) with b = a moved by p -> exp(omega) p + tau, camera frame."""
    rot = b.R_camera_from_fixture @ a.R_camera_from_fixture.T
    omega = Rotation.from_matrix(rot).as_rotvec()
    return np.concatenate([omega, b.t_camera_from_fixture_mm - rot @ a.t_camera_from_fixture_mm])


def test_the_covariance_is_what_pnp_does_with_noisy_corners(bundle, scene, rng):
    """Oracle: OpenCV's PnP itself, run on exact corners with 0.1 px of Gaussian noise, 1000 times."""
    cap, det = scene
    truth, intr = cap.truth.pose, cap.intrinsics
    model, _ = pnp_correspondences(det, bundle)
    exact = intr.project(truth.to_camera(model))
    markers = [replace(m, corners_px=exact[4 * k:4 * k + 4]) for k, m in enumerate(det.markers)]
    clean = replace(det, markers=tuple(markers))
    pose0, _ = pnp_pose(clean, bundle, intr)
    cov = pnp_covariance(clean, bundle, intr, pose0, tolerances=replace(DEFAULT_TOLERANCES,
                                                                         pnp_corner_floor_px=SIGMA_PX))
    assert cov.residual_sigma_px < 1e-6 and cov.sigma_px == SIGMA_PX  # exact corners: the floor is used
    draws = []
    for _ in range(MC_DRAWS):
        noisy = exact + rng.normal(0.0, SIGMA_PX, exact.shape)
        pose, _ = pnp_pose(replace(det, markers=tuple(replace(m, corners_px=noisy[4 * k:4 * k + 4])
                                                      for k, m in enumerate(det.markers))), bundle, intr)
        draws.append(_motion(pose0, pose))
    draws = np.array(draws)
    white = np.linalg.inv(np.linalg.cholesky(cov.covariance))
    w = draws @ white.T
    print(f"rotation sd {cov.rotation_sd_deg:.3f} deg, translation sd {cov.translation_sd_mm:.3f} mm; whitened "
          f"Monte Carlo covariance diagonal {np.round(np.diag(np.cov(w.T)), 3).tolist()}")
    np.testing.assert_allclose(np.cov(w.T), np.eye(6), atol=MC_WHITE)
    assert ROTATION_DEG[0] < cov.rotation_sd_deg < ROTATION_DEG[1]


def test_the_range_rows_predict_a_rerender(bundle, scene):
    """Oracle: the ray caster under a pose turned by 0.33 deg and moved by 0.6 mm."""
    cap, _ = scene
    pose, intr = cap.truth.pose, cap.intrinsics
    theta = np.array([0.004, -0.003, 0.002, 0.3, -0.2, 0.5])
    rot = Rotation.from_rotvec(theta[:3]).as_matrix()
    moved = Pose(rot @ pose.R_camera_from_fixture, rot @ pose.t_camera_from_fixture_mm + theta[3:])
    z0, f0 = render_depth(bundle.reference, intr, pose)
    z1, f1 = render_depth(bundle.reference, intr, moved)
    vv, uu = np.nonzero((f0 >= 0) & (f0 == f1))
    rays = intr.rays(np.column_stack((uu, vv)).astype(float))
    length = np.linalg.norm(rays, axis=1)
    r0, r1 = z0[vv, uu] * length, z1[vv, uu] * length
    normals = np.asarray(bundle.reference.face_normals)[f0[vv, uu]] @ pose.R_camera_from_fixture.T
    predicted = range_jacobian(rays / length[:, None] * r0[:, None], normals) @ theta
    resid = np.abs(r1 - r0 - predicted)
    print(f"{len(r0)} pixels: range moves {np.median(np.abs(r1 - r0)):.3f} mm (median), first-order row leaves "
          f"{np.percentile(resid, 95):.4f} mm (p95)")
    assert np.median(np.abs(r1 - r0)) > 10 * SECOND_ORDER_MM  # the motion is far larger than what is left
    assert np.percentile(resid, 95) < SECOND_ORDER_MM


@pytest.mark.slow
@pytest.mark.parametrize(("tilt_x", "tilt_y"), [(0.0, 0.0), (-5.0, 0.0), (-8.0, 0.0), (0.0, 10.0)])
def test_a_single_frame_one_percent_long_reports_the_scale_or_withholds_it(bundle, tilt_x, tilt_y):
    """Issue 17's acceptance, on renders whose depth is exactly 1 % long, 0 to 10 deg from facing."""
    from depthfix.simulator.pipeline import render_capture

    cap = render_capture(bundle, noise="none", seed=1, tilt_x_deg=tilt_x, tilt_y_deg=tilt_y)
    long = replace(cap, depth_mm=cap.depth_mm * 1.01)
    det = detect_markers(long.color, bundle)
    a = absolute_from_detection(long, det, bundle)
    fitted = absolute_from_detection(long, det, bundle, replace(DEFAULT_TOLERANCES, absolute_max_se_pct=math.inf))
    print(f"tilt {tilt_x:+g}/{tilt_y:+g} deg: scale {a.depth_scale_error_pct} (fit reads "
          f"{fitted.depth_scale_error_pct:+.3f} +- {a.depth_scale_error_se_pct:.3f} %), z accuracy "
          f"{a.z_accuracy_pct:+.3f} +- {a.z_accuracy_se_pct:.3f} %, bias {a.bias_mm:+.3f} +- {a.bias_se_mm:.3f} mm; "
          f"pose sd {a.pose_covariance.rotation_sd_deg:.3f} deg")
    if a.depth_scale_error_pct is not None:
        np.testing.assert_allclose(a.depth_scale_error_pct, 1.0, atol=SCALE_PCT)
    else:
        assert a.depth_scale_error_se_pct > DEFAULT_TOLERANCES.absolute_max_se_pct
        assert any("depth_scale_error_pct withheld" in n for n in a.notes)
    assert SLOPE_SE_PCT[0] < a.depth_scale_error_se_pct < SLOPE_SE_PCT[1]
    # the standard error is honest: the figure it would have printed lies within 3 of it
    assert abs(fitted.depth_scale_error_pct - 1.0) < COVERAGE_SE * a.depth_scale_error_se_pct
    np.testing.assert_allclose(a.z_accuracy_pct, 1.0, atol=Z_ACC_PCT)
    assert a.z_accuracy_se_pct < Z_ACC_PCT and abs(a.z_accuracy_pct - 1.0) < COVERAGE_SE * a.z_accuracy_se_pct + 0.05


def _image_formations(color: np.ndarray):
    """What real cameras and other renderers do to the markers' edges and depthfix's simulator does not."""
    import cv2

    yield "gamma 2.2", (255 * (color / 255.0) ** (1 / 2.2)).round().astype(np.uint8)
    yield "blur 1.2 px", cv2.GaussianBlur(color, (0, 0), 1.2)
    soft = cv2.GaussianBlur(color, (0, 0), 1.0).astype(float)
    yield "unsharp mask", np.clip(color + (color - soft), 0, 255).astype(np.uint8)
    yield "motion 3 px", cv2.filter2D(color, -1, np.ones((1, 3)) / 3)


@pytest.mark.slow
@pytest.mark.parametrize("tilt_x", [0.0, -8.0])
def test_the_standard_error_covers_what_other_image_formation_does_to_the_pose(bundle, tilt_x):
    """Gamma, blur, sharpening and motion move the colour pose by up to 0.4 deg and the slope by up to 1.5 %.

    The depth is the same exactly 1 % long depth in every case; only the
    colour image, and so the corners and the pose, differ. The slope each
    would print lies within 3 of its standard errors, and every one is withheld.
    """
    from depthfix.simulator.pipeline import render_capture

    cap = render_capture(bundle, noise="none", seed=1, tilt_x_deg=tilt_x)
    long = replace(cap, depth_mm=cap.depth_mm * 1.01)
    unbounded = replace(DEFAULT_TOLERANCES, absolute_max_se_pct=math.inf)
    for name, color in _image_formations(cap.color):
        det = detect_markers(color, bundle)
        a = absolute_from_detection(long, det, bundle, unbounded)
        dt, dr = a.pose.error_to(cap.truth.pose)
        z = (a.depth_scale_error_pct - 1.0) / a.depth_scale_error_se_pct
        print(f"tilt {tilt_x:+g}, {name}: pose off by {dr:.3f} deg {dt:.2f} mm (corner residual "
              f"{a.pose_covariance.residual_sigma_px:.3f} px); slope {a.depth_scale_error_pct:+.3f} +- "
              f"{a.depth_scale_error_se_pct:.3f} % ({z:+.2f} se); z accuracy {a.z_accuracy_pct:+.3f} %")
        assert abs(z) < COVERAGE_SE
        assert a.depth_scale_error_se_pct > DEFAULT_TOLERANCES.absolute_max_se_pct  # so the product withholds it
        np.testing.assert_allclose(a.z_accuracy_pct, 1.0, atol=Z_ACC_PCT)
