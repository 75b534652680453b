"""Absolute accuracy under the colour-only pose: a depth scale the registration hides."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from conftest import COLOUR_POSE_MM

from depthfix.bundle import load_bundle
from depthfix.errors import DepthfixError
from depthfix.evaluator import evaluate, signed_distances
from depthfix.evaluator.markers import detect_markers
from depthfix.evaluator.metrology.absolute import (
    absolute_accuracy,
    absolute_from_detection,
    line_fit,
    range_fit,
    row_medians,
)
from depthfix.tolerances import DEFAULT_TOLERANCES

SCALE_PCT = 0.15  # issue 10: depth_scale_error_pct +1.00 +- 0.15
Z_ACC_PCT = 0.2  # issue 10: z_accuracy_pct +1.0 +- 0.2
PNP_MM = 0.2  # the colour-only pose's own range error at 610 mm (measured 0.10 mm)
SHAPE_REL = 0.1  # shape RMSE against the first-order similarity prediction
MAX_SE_PCT = DEFAULT_TOLERANCES.absolute_max_se_pct  # issue 17: a slope with a larger standard error is withheld
UNBOUNDED = replace(DEFAULT_TOLERANCES, absolute_max_se_pct=math.inf)  # every figure reported, to test the fit


@pytest.fixture(scope="module")
def scene(vertical_cylinders_bundle):
    from depthfix.simulator.pipeline import render_capture

    bundle = load_bundle(vertical_cylinders_bundle)
    cap = render_capture(bundle, noise="none", seed=1)
    return bundle, cap, detect_markers(cap.color, bundle)


@pytest.mark.slow
def test_a_depth_one_percent_long_is_seen_and_the_shape_hides_it(scene):
    """Through the product: ``evaluate`` of the capture with its depth x 1.01 (the declared scale unchanged)."""
    bundle, cap, det = scene
    r0 = evaluate(cap, bundle)
    long = replace(cap, depth_mm=cap.depth_mm * 1.01)
    r1 = evaluate(long, bundle)
    base, a = r0.data["metrics"]["absolute"], r1.data["metrics"]["absolute"]
    print(f"x1.00: bias {base['bias_mm']:+.4f} mm, z accuracy {base['z_accuracy_pct']:+.4f} %, scale "
          f"{base['depth_scale_error_pct']} (se {base['depth_scale_error_se_pct']:.4f}) %; x1.01: bias "
          f"{a['bias_mm']:+.4f} +- {a['bias_se_mm']:.4f} mm, z accuracy {a['z_accuracy_pct']:+.4f} +- "
          f"{a['z_accuracy_se_pct']:.4f} %, scale {a['depth_scale_error_pct']} % (se "
          f"{a['depth_scale_error_se_pct']:.4f}) over a {a['range_span_mm']:.1f} mm "
          f"span, {a['points']} points ({a['pattern_points']} pattern, {a['sticker_points']} sticker)")
    # the single frame's slope is withheld: the colour pose's 0.1 px floor makes its standard error 0.6 %
    assert a["depth_scale_error_pct"] is None and a["depth_scale_error_se_pct"] > MAX_SE_PCT
    assert any("depth_scale_error_pct withheld" in n for n in r1.data["notes"])
    np.testing.assert_allclose(a["z_accuracy_pct"], 1.0, atol=Z_ACC_PCT)
    module = absolute_from_detection(long, det, bundle)  # the module on its own gives the same figures
    np.testing.assert_allclose(a["bias_mm"], 0.01 * np.median(module.true_range_mm) + base["bias_mm"], atol=0.05)
    np.testing.assert_allclose([a["bias_mm"], a["depth_scale_error_se_pct"]],  # to what the colour pose can be
                               [module.bias_mm, module.depth_scale_error_se_pct], atol=COLOUR_POSE_MM)
    # the unscaled capture: only the colour pose's own error remains
    assert abs(base["bias_mm"]) < PNP_MM and base["depth_scale_error_pct"] is None
    np.testing.assert_allclose(base["z_accuracy_pct"], 100 * base["bias_mm"] / np.median(module.true_range_mm),
                               atol=0.01)
    assert a["sticker_points"] > 1000 and a["pattern_points"] > 1000
    # the DQT's Z accuracy on the backplate sees the same 1 %
    np.testing.assert_allclose(r1.data["metrics"]["dqt"]["backplate"]["z_accuracy_pct"], 1.0, atol=Z_ACC_PCT)

    # the depth-based registration absorbs it: the shape RMSE does not stay at the floor (0.0014 mm here) but
    # rises to what a 1 % similarity about the marker corners' centroid predicts to first order, 0.15 mm, far
    # below the 6 mm of range error (docs/metrics.md explains why)
    d = signed_distances(r0.points_mm, bundle.reference, bundle.face_labels)
    normals = np.asarray(bundle.reference.face_normals)[d.face]
    centroid = np.concatenate([m.corners_mm for m in bundle.markers]).mean(axis=0)
    e = 0.01 * np.einsum("ij,ij->i", r0.points_mm - centroid, normals)
    predicted = float(np.sqrt(np.mean(e**2)))
    print(f"shape rmse {r0.totals['rmse_mm']:.4f} -> {r1.totals['rmse_mm']:.4f} mm (predicted {predicted:.4f}); "
          f"registration scale {r1.data['registration']['scale']:.5f}, corner rms "
          f"{r1.data['registration']['rms_mm']:.3f} mm")
    assert r0.totals["rmse_mm"] < 0.01  # the floor of the unscaled capture
    np.testing.assert_allclose(r1.totals["rmse_mm"], predicted, rtol=SHAPE_REL)
    assert r1.totals["rmse_mm"] < 0.03 * a["bias_mm"]
    np.testing.assert_allclose(r1.data["registration"]["scale"], 1.01, atol=1e-3)


@pytest.mark.slow
def test_a_range_offset_is_not_a_scale_error(scene):
    bundle, cap, det = scene
    base = absolute_from_detection(cap, det, bundle, UNBOUNDED)
    from depthfix.raycast import pixel_rays

    length = np.linalg.norm(pixel_rays(cap.intrinsics), axis=1).reshape(cap.depth_mm.shape)
    shifted = replace(cap, depth_mm=cap.depth_mm + 1.0 / length)  # every range 1 mm longer
    a = absolute_from_detection(shifted, det, bundle, UNBOUNDED)
    np.testing.assert_allclose(a.offset_mm - base.offset_mm, 1.0, atol=0.05)
    np.testing.assert_allclose(a.depth_scale_error_pct - base.depth_scale_error_pct, 0.0, atol=0.02)
    np.testing.assert_allclose(a.bias_mm - base.bias_mm, 1.0, atol=0.01)


@pytest.mark.slow
def test_stereo_noise_leaves_the_medians_unbiased(vertical_cylinders_bundle, scene):
    from depthfix.simulator.pipeline import render_capture

    bundle, cap, det = scene
    from depthfix.evaluator.registration import pnp_pose

    pose, _ = pnp_pose(det, bundle, cap.intrinsics)  # one pose for both, so its error cancels: the fit's SE alone
    base = absolute_accuracy(cap.depth_mm, cap.intrinsics, bundle, pose, pose_covariance=None, tolerances=UNBOUNDED)
    noisy = render_capture(bundle, noise="stereo", seed=1)  # same pose and colour, stereo depth
    a = absolute_accuracy(noisy.depth_mm, noisy.intrinsics, bundle, pose, pose_covariance=None, tolerances=UNBOUNDED)
    print(f"stereo: bias {a.bias_mm:+.4f} (noise-free {base.bias_mm:+.4f}) mm, scale {a.depth_scale_error_pct:+.4f} "
          f"+- {a.depth_scale_error_se_pct:.4f} %, {a.points} of {a.candidates} points kept")
    # median of z = f B / d with d symmetric about the truth is unbiased; sigma_z / sqrt(n) ~ 0.005 mm
    np.testing.assert_allclose(a.bias_mm, base.bias_mm, atol=0.03)
    assert abs(a.depth_scale_error_pct - base.depth_scale_error_pct) < 4 * a.depth_scale_error_se_pct


def test_range_fit_known_answers_and_honest_standard_error(rng):
    t = rng.uniform(580.0, 640.0, 3000)
    m = 0.995 * t + 2.0
    m[:30] += rng.choice([-25.0, 40.0], 30)  # edges: outliers
    a, b, se, kept = range_fit(t, m)
    np.testing.assert_allclose([a, b], [0.995, 2.0], atol=1e-9)
    assert (~kept).sum() == 30 and not kept[:30].any()
    slopes, ses = [], []
    for _ in range(200):
        mm = 1.002 * t + rng.normal(0.0, 0.8, len(t))
        a, _, se, _ = range_fit(t, mm)
        slopes.append(a)
        ses.append(se)
    np.testing.assert_allclose(np.mean(slopes), 1.002, atol=3 * np.std(slopes) / math.sqrt(200))
    np.testing.assert_allclose(np.mean(ses), np.std(slopes), rtol=0.15)


def test_too_few_points_give_a_note_not_a_number(scene):
    bundle, cap, det = scene
    from depthfix.evaluator.registration import pnp_pose

    pose, _ = pnp_pose(det, bundle, cap.intrinsics)
    a = absolute_accuracy(np.zeros_like(cap.depth_mm), cap.intrinsics, bundle, pose, pose_covariance=None)
    assert a.bias_mm is None and a.z_accuracy_pct is None and "too few" in a.notes[0]
    assert a.to_json()["depth_scale_error_pct"] is None


def test_a_point_cloud_capture_is_refused(scene):
    bundle, cap, det = scene
    with pytest.raises(DepthfixError, match="needs a depth image"):
        absolute_from_detection(replace(cap, depth_mm=None, points_mm=np.zeros((10, 3))), det, bundle)


def test_the_hit_window_selects_what_the_whole_image_does(scene):
    """Candidates are read in the rendering's hit window; a naive pass over every pixel gives the same bits."""
    from depthfix.evaluator.registration import pnp_pose
    from depthfix.raycast import render_depth

    bundle, cap, det = scene
    pose, _ = pnp_pose(det, bundle, cap.intrinsics)
    true_z, face = render_depth(bundle.reference, cap.intrinsics, pose)
    a = absolute_accuracy(cap.depth_mm, cap.intrinsics, bundle, pose, pose_covariance=None, rendered=(true_z, face))
    labels = np.where(face >= 0, bundle.face_labels[np.maximum(face, 0)], -1)
    stickers = [v for k, v in bundle.parts.items() if k.startswith("marker-")]
    d = cap.depth_mm
    vv, uu = np.nonzero(np.isin(labels, [*bundle.feature_face_labels, *stickers]) & np.isfinite(d) & (d > 0))
    length = np.linalg.norm(cap.intrinsics.rays(np.column_stack((uu, vv)).astype(float)), axis=1)
    r_true, r_meas = true_z[vv, uu] * length, d[vv, uu] * length
    _, _, _, kept = range_fit(r_true, r_meas)
    assert a.candidates == len(r_true) > 5000
    np.testing.assert_array_equal(a.true_range_mm, r_true[kept])
    np.testing.assert_array_equal(a.error_mm, (r_meas - r_true)[kept])


def test_one_pose_geometry_serves_every_frame_bit_for_bit(scene, rng):
    """A sequence's frames share the colour pose: its RangeGeometry made once gives each frame what its own does."""
    from depthfix.evaluator.metrology.poseuncertainty import pnp_covariance
    from depthfix.evaluator.metrology.rangegeometry import range_geometry
    from depthfix.evaluator.registration import pnp_pose

    bundle, cap, det = scene
    pose, _ = pnp_pose(det, bundle, cap.intrinsics)
    cov = pnp_covariance(det, bundle, cap.intrinsics, pose)
    geometry = range_geometry(cap.intrinsics, bundle, pose)
    for _ in range(2):  # two frames: noise, and holes in different places
        d = cap.depth_mm + rng.normal(0.0, 0.5, cap.depth_mm.shape)
        d[rng.random(d.shape) < 0.2] = 0.0
        own = absolute_accuracy(d, cap.intrinsics, bundle, pose, pose_covariance=cov, tolerances=UNBOUNDED)
        shared = absolute_accuracy(d, cap.intrinsics, bundle, pose, pose_covariance=cov, tolerances=UNBOUNDED,
                                   geometry=geometry)
        assert own.points > 5000
        assert own.to_json() == shared.to_json()
        np.testing.assert_array_equal(own.error_mm, shared.error_mm)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 101, 2000, 11746])
def test_the_pose_steps_medians_are_numpys_bit_for_bit(rng, n):
    """Oracle: np.median of each row, for rows near a base (the pose's moves), far from it, with ties and NaN.

    Row 3 puts every 16th value far above the others: the strided sample's bracket misses the middle,
    and the row's whole median is taken.
    """
    for trial in range(20):
        base = rng.normal(0.0, 0.5, n)
        rows = base + rng.normal(0.0, [[1e-4], [0.3], [5.0], [0.0]]) + rng.normal(0.0, 1e-3 * trial, (4, n))
        rows[1] = np.round(rows[1], 1)  # ties
        if trial % 3 == 0:
            rows[2, n // 2] = np.nan
        rows[3, ::16] += 100.0
        np.testing.assert_array_equal(row_medians(rows), np.median(rows, axis=1))


FEW = 6  # points: n - 2 = 4 and n - 1 = 5 degrees of freedom give standard errors 11 % apart
OLS_REL = 1e-9  # the closed form is a few sums of squares: agreement to round-off


def test_the_fit_standard_error_has_n_minus_2_degrees_of_freedom(rng):
    """Oracle: scipy.stats.linregress (slope and intercept standard errors with n - 2 dof) on planted data."""
    from scipy.stats import linregress

    t = np.sort(rng.uniform(400.0, 800.0, FEW))
    m = 1.01 * t - 2.0 + rng.normal(0.0, 0.3, FEW)  # scatter well inside the outlier gate's 1 mm floor
    ref = linregress(t, m)
    a, b, se_a, se_b = line_fit(t, m)
    np.testing.assert_allclose([a, b, se_a, se_b], [ref.slope, ref.intercept, ref.stderr, ref.intercept_stderr],
                               rtol=OLS_REL)
    a, b, se, kept = range_fit(t, m)
    assert kept.all()
    np.testing.assert_allclose([a, b, se], [ref.slope, ref.intercept, ref.stderr], rtol=OLS_REL)
    # the closed form written out: s^2 = RSS / (n - 2), se = s / sqrt(Sxx)
    rss = float(np.sum((m - ref.slope * t - ref.intercept) ** 2))
    np.testing.assert_allclose(se, math.sqrt(rss / (FEW - 2) / np.sum((t - t.mean()) ** 2)), rtol=OLS_REL)
    assert math.isnan(line_fit(t[:2], m[:2])[2])  # two points: a line, and no error left to estimate
