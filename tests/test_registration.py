import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from depthfix import load_bundle
from depthfix.camera import Intrinsics
from depthfix.errors import DepthfixError, ParameterError
from depthfix.evaluator.corners import CornerPoints
from depthfix.evaluator.markers import DetectedMarker, Detection
from depthfix.evaluator.registration import pnp_pose, register, umeyama
from depthfix.evaluator.stickerdiagnosis import diagnose_markers
from depthfix.pose import Pose

EXACT_MM = 1e-9
INTR = Intrinsics(width=1280, height=720, fx=930.0, fy=930.0, ppx=639.5, ppy=359.5, depth_scale=0.0001)
LIMIT_PX = 2.0  # Tolerances.pnp_max_reprojection_px, the diagnosis' fit limit


def _pose(rng):
    R = Rotation.from_euler("xyz", rng.uniform(-8, 8, 3), degrees=True).as_matrix() @ np.diag([1, -1, -1])
    return Pose(R, np.array([5.0, -3.0, 612.0]) + rng.normal(0, 2, 3))


def _inputs(bundle, pose, noise_mm=0.0, rng=None, arrange=None):
    """Detection and exact 3D corners of the bundle's markers; ``arrange(k, corners) -> corners`` moves stickers."""
    model = np.concatenate([m.corners_mm for m in bundle.markers])
    cam = pose.to_camera(model)
    pix = INTR.project(cam)
    if arrange is not None:
        idx = np.concatenate([arrange(k, np.arange(4 * k, 4 * k + 4)) for k in range(len(bundle.markers))])
        cam, pix = cam[idx], pix[idx]
    if noise_mm:
        cam = cam + rng.normal(0, noise_mm, cam.shape)
    ids = np.repeat([m.id for m in bundle.markers], 4)
    det = Detection(tuple(DetectedMarker(m.id, pix[4 * k:4 * k + 4]) for k, m in enumerate(bundle.markers)),
                    (), (), (), (INTR.width, INTR.height))
    cp = CornerPoints("default", ids, np.tile(np.arange(4), len(bundle.markers)), pix, cam)
    return det, cp


def test_umeyama_recovers_rigid_and_scale(rng):
    src = rng.uniform(-50, 50, (16, 3))
    R = Rotation.from_rotvec(rng.normal(0, 0.5, 3)).as_matrix()
    t = rng.normal(0, 100, 3)
    r, tt, s = umeyama(src, src @ R.T + t)
    np.testing.assert_allclose(r, R, atol=EXACT_MM)
    np.testing.assert_allclose(tt, t, atol=1e-8)
    assert s == 1.0
    _, _, s2 = umeyama(src, 1.02 * src @ R.T + t, with_scale=True)
    np.testing.assert_allclose(s2, 1.02, rtol=1e-12)


def test_register_exact_and_rejects_an_outlier(vertical_cylinders_bundle, rng):
    b = load_bundle(vertical_cylinders_bundle)
    truth = _pose(rng)
    det, cp = _inputs(b, truth)
    reg = register(det, cp, b, INTR)
    dt, dr = reg.pose.error_to(truth)
    assert dt < 1e-8 and dr < 1e-6
    np.testing.assert_allclose(reg.reprojection_rms_px, 0.0, atol=1e-6)
    assert reg.markers_used == tuple(m.id for m in b.markers) and reg.rejected == []
    pts = cp.points_mm.copy()
    pts[5] += [0.0, 0.0, 6.0]  # one corner 6 mm off (a bad depth pixel)
    cp_bad = CornerPoints("default", cp.marker_ids, cp.corner_index, cp.pixels, pts)
    reg = register(det, cp_bad, b, INTR)
    assert not reg.used[5] and reg.used.sum() == 15
    assert reg.rejected == [{"id": int(cp.marker_ids[5]), "corner": 1, "residual_mm": pytest.approx(6.0, abs=0.05)}]
    np.testing.assert_allclose(reg.residuals_mm[5], 6.0, atol=0.05)
    assert reg.pose.error_to(truth)[0] < 1e-6
    per = reg.per_marker()[int(cp.marker_ids[5])]
    assert per["corners_used"] == 3 and per["max_mm"] == pytest.approx(6.0, abs=0.05)


def test_registration_result_keeps_full_precision_and_rounds_only_in_json(vertical_cylinders_bundle, rng):
    b = load_bundle(vertical_cylinders_bundle)
    det, cp = _inputs(b, _pose(rng), noise_mm=0.05, rng=rng)
    reg = register(det, cp, b, INTR)
    # the object holds the exact residuals; the JSON rounds them to 6 digits, and nothing else differs
    naive = np.linalg.norm(reg.pose.to_camera(np.concatenate([m.corners_mm for m in b.markers])) - cp.points_mm,
                           axis=1)
    np.testing.assert_allclose(reg.residuals_mm, naive, rtol=1e-12)
    j = reg.to_json()
    assert [c["residual_mm"] for c in j["corners"]] == [round(float(r), 6) for r in naive]
    assert j["rms_mm"] == round(float(np.sqrt(np.mean(naive**2))), 6) != reg.rms_mm
    assert j["markers_used"] == [m.id for m in b.markers] and j["method"] == "umeyama"
    np.testing.assert_allclose(j["pose"]["t_camera_from_fixture_mm"], reg.pose.t_camera_from_fixture_mm, rtol=0)


def test_register_refuses_a_wrong_depth_scale_with_its_hint(vertical_cylinders_bundle, rng):
    b = load_bundle(vertical_cylinders_bundle)
    det, cp = _inputs(b, _pose(rng))
    for factor in (1.1, 0.9):
        scaled = CornerPoints("default", cp.marker_ids, cp.corner_index, cp.pixels, cp.points_mm * factor)
        with pytest.raises(DepthfixError) as exc:
            register(det, scaled, b, INTR)
        text = str(exc.value)
        assert "exceeds 2" in text and "--depth-scale" in text and f"{factor:.3f} times" in text
        assert "swapped" not in text


def _swap(a, b):
    return lambda k, idx: idx + 4 * ((b - a) if k == a else (a - b) if k == b else 0)


SWAPS = [(_swap(0, 1), "the stickers of markers 123 and 231 are swapped"),
         (_swap(1, 3), "the stickers of markers 123 and 141 are swapped")]
TURNS = [(lambda k, idx: np.roll(idx, -1) if k == 2 else idx,
          "the sticker of marker 114 is turned 90 degrees clockwise"),
         (lambda k, idx: np.roll(idx, 1) if k == 0 else idx,
          "the sticker of marker 231 is turned 270 degrees clockwise")]


@pytest.mark.parametrize(("arrange", "expect"), SWAPS + TURNS)
@pytest.mark.parametrize("method", ["umeyama", "pnp"])
def test_swapped_or_turned_stickers_are_named_not_a_depth_scale(arrange, expect, method,
                                                               vertical_cylinders_bundle, rng):
    b = load_bundle(vertical_cylinders_bundle)
    det, cp = _inputs(b, _pose(rng), arrange=arrange)
    assert diagnose_markers(det, b, INTR, LIMIT_PX)[0].startswith(expect)
    if method == "umeyama" and "turned" in expect:
        # one turned sticker: its four corners are rejected and the other three markers register exactly
        reg = register(det, cp, b, INTR, method=method)
        assert reg.used.sum() == 12 and reg.rms_mm < 1e-6
        assert reg.diagnosis[0].startswith(expect)
        return
    with pytest.raises(DepthfixError) as exc:
        register(det, cp, b, INTR, method=method)
    text = str(exc.value)
    assert expect in text, text
    assert "depth scale" not in text and "stickers.pdf" in text


def test_diagnosis_is_silent_when_the_stickers_are_right_or_nothing_explains(vertical_cylinders_bundle, rng):
    b = load_bundle(vertical_cylinders_bundle)
    det, _ = _inputs(b, _pose(rng))
    assert diagnose_markers(det, b, INTR, LIMIT_PX) == []
    scrambled = Detection(tuple(DetectedMarker(m.id, m.corners_px + rng.uniform(-30, 30, (4, 2)))
                                for m in det.markers), (), (), (), det.image_size)
    assert diagnose_markers(scrambled, b, INTR, LIMIT_PX) == []


def test_pnp_pose_matches_truth_and_keeps_depth_bias(vertical_cylinders_bundle, rng):
    b = load_bundle(vertical_cylinders_bundle)
    truth = _pose(rng)
    det, cp = _inputs(b, truth)
    pose, reproj = pnp_pose(det, b, INTR)
    dt, dr = pose.error_to(truth)
    assert dt < 1e-6 and dr < 1e-7
    assert reproj.max() < 1e-6
    shifted = cp.points_mm + np.array([0.0, 0.0, 1.5])
    biased = CornerPoints("default", cp.marker_ids, cp.corner_index, cp.pixels, shifted)
    reg = register(det, biased, b, INTR, method="pnp")
    np.testing.assert_allclose(reg.residuals_mm, 1.5, atol=1e-6)  # the bias is kept, not registered away
    assert reg.pose.error_to(truth)[0] < 1e-6


def test_unknown_method_names_the_parameter(vertical_cylinders_bundle, rng):
    b = load_bundle(vertical_cylinders_bundle)
    det, cp = _inputs(b, _pose(rng))
    for bad in ("ransac", ""):
        with pytest.raises(ParameterError) as exc:
            register(det, cp, b, INTR, method=bad)
        assert exc.value.param == "method" and "umeyama, pnp" in str(exc.value)
