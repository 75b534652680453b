"""Temporal statistics of sequences: planted noise, the DQT's form, the median frame."""

from __future__ import annotations

import math
import warnings
from dataclasses import replace

import numpy as np
import pytest
from scipy import stats

from depthfix.camera import Intrinsics
from depthfix.capture import Capture
from depthfix.errors import DepthfixError
from depthfix.evaluator.metrology.temporal import (
    median_capture,
    median_sd_factor,
    min_valid_frames,
    summarize,
    summarize_frames,
    temporal_median,
    temporal_noise,
    temporal_spread,
)
from depthfix.tolerances import DEFAULT_TOLERANCES

ACCEPT_MM = 0.05  # issue 10: 10 frames of sigma = 1 mm give noise_median_mm 1.00 +- 0.05
PREDICTED_MM = 0.004  # against sigma * median_sd_factor(10), over 100k pixels (standard error ~0.001)
STEREO_REL = 0.05  # temporal sigma against z^2 sigma_d / (f B) under the stereo model


def _dqt_relative_pct(stack: np.ndarray, need: int) -> float:
    """The DQT's temporal noise, ported loop by loop from rs-depth-quality.cpp (calculate_temporal_noise).

    Zeros are removed per pixel; std with ``variance /= size``; median with the
    mean of the middle two for even sizes; the division matrix's median x 100.
    One change, stated in the module: pixels with fewer than ``need`` values
    are skipped instead of contributing a 0.
    """
    n, h, w = stack.shape
    ratios = []
    for y in range(h):
        for x in range(w):
            vals = [float(stack[k, y, x]) for k in range(n) if stack[k, y, x] != 0.0]
            if len(vals) < need:
                continue
            mean = sum(vals) / len(vals)
            var = sum((v - mean) ** 2 for v in vals) / len(vals)
            s = sorted(vals)
            med = (s[len(s) // 2 - 1] + s[len(s) // 2]) / 2 if len(s) % 2 == 0 else s[len(s) // 2]
            ratios.append(math.sqrt(var) / med)
    ratios.sort()
    m = len(ratios)
    mid = (ratios[m // 2 - 1] + ratios[m // 2]) / 2 if m % 2 == 0 else ratios[m // 2]
    return mid * 100.0


def test_ten_frames_of_one_mm_gaussian_give_one_mm(rng):
    sigma = 1.0
    truth = 600.0 + 20.0 * rng.random((1, 250, 400))  # a surface with relief; noise is what is measured
    stack = truth + rng.normal(0.0, sigma, size=(10, 250, 400))
    t = temporal_noise(stack)
    factor = median_sd_factor(10)
    print(f"noise_median_mm {t.noise_median_mm:.4f}, predicted {sigma * factor:.4f} (ddof=1 median bias "
          f"{factor:.4f}); acceptance 1.00 +- {ACCEPT_MM}")
    assert t.frames == 10 and t.pixels == t.pixels_measured == 100_000
    np.testing.assert_allclose(t.noise_median_mm, sigma, atol=ACCEPT_MM)
    # the honest oracle: the chi-square median of the ddof=1 estimator
    np.testing.assert_allclose(t.noise_median_mm, sigma * factor, atol=PREDICTED_MM)
    assert t.valid_fraction == 1.0


def test_median_sd_factor_is_the_chi_square_median(rng):
    # closed form against a Monte Carlo of the estimator itself
    draws = rng.normal(size=(200_000, 10)).std(axis=1, ddof=1)
    np.testing.assert_allclose(np.median(draws), median_sd_factor(10), atol=0.003)
    np.testing.assert_allclose(median_sd_factor(10), 0.9628, atol=1e-4)
    np.testing.assert_allclose(median_sd_factor(40), 0.9914, atol=1e-4)
    np.testing.assert_allclose(median_sd_factor(2), math.sqrt(stats.chi2.ppf(0.5, 1)), rtol=1e-12)


def test_dropouts_are_removed_and_counted(rng):
    n, h, w = 10, 60, 80
    stack = 500.0 + rng.normal(0.0, 2.0, size=(n, h, w))
    drop = rng.random((n, h, w)) < 0.2
    stack[drop] = 0.0
    stack[:, 0, 0] = np.nan  # a pixel that never has depth
    stack[2:, 0, 1] = 0.0  # a pixel with 2 frames only
    t = temporal_noise(stack)
    need = min_valid_frames(n)
    assert need == 5
    count = (np.isfinite(stack) & (stack > 0)).sum(axis=0)
    assert t.pixels_measured == int((count >= need).sum())
    assert np.isnan(t.sigma_mm[0, 0]) and np.isnan(t.sigma_mm[0, 1])
    np.testing.assert_allclose(t.valid_fraction, count.sum() / (n * h * w), rtol=1e-12)
    # per-pixel sigma against a direct loop with ddof=1 on the non-zero values
    y, x = 7, 11
    vals = stack[:, y, x][stack[:, y, x] > 0]
    np.testing.assert_allclose(t.sigma_mm[y, x], np.sqrt(((vals - vals.mean()) ** 2).sum() / (len(vals) - 1)),
                               rtol=1e-12)
    # the mm figure is 2 mm x the ddof=1 median bias for ~8 frames, within sampling error
    np.testing.assert_allclose(t.noise_median_mm, 2.0 * median_sd_factor(8), rtol=0.03)


def test_relative_noise_matches_a_port_of_the_dqt(rng):
    n, h, w = 12, 30, 40
    z = 400.0 + 300.0 * rng.random((1, h, w))
    stack = z + rng.normal(0.0, 1.0, size=(n, h, w)) * (z / 400.0) ** 2
    stack[rng.random((n, h, w)) < 0.1] = 0.0
    t = temporal_noise(stack)
    np.testing.assert_allclose(t.noise_relative_pct, _dqt_relative_pct(stack, t.min_valid_frames), rtol=1e-9)


def test_mask_limits_the_pixels(rng):
    stack = 700.0 + rng.normal(0.0, 1.0, size=(6, 20, 20))
    stack[:, :, 10:] += rng.normal(0.0, 5.0, size=(6, 20, 10))  # the right half is noisier
    mask = np.zeros((20, 20), dtype=bool)
    mask[:, :10] = True
    t = temporal_noise(stack, mask)
    assert t.pixels == 200 and t.pixels_measured == 200
    assert t.noise_median_mm < 1.3
    assert np.isnan(t.sigma_mm[:, 10:]).all()
    assert np.isfinite(t.median_mm).all()  # the median frame covers every pixel, not only the mask


@pytest.mark.parametrize("raw", [False, True])
def test_the_sigma_map_of_every_pixel_comes_in_the_same_pass(rng, raw):
    """Oracle: numpy.nanstd (ddof = 1) of each pixel's valid frames; the mask's figures are the maskless call's."""
    stack = 7000.0 + rng.normal(0.0, 10.0, size=(9, 30, 40))
    stack[rng.random(stack.shape) < 0.3] = 0.0  # dropouts: some pixels keep too few frames
    stack = np.rint(stack).astype(np.uint16) if raw else stack
    scale = 0.1 if raw else None
    mask = rng.random((30, 40)) < 0.4
    both = temporal_noise(stack, mask, scale_mm=scale, sigma_everywhere=True)
    alone = temporal_noise(stack, mask, scale_mm=scale)
    everywhere = temporal_noise(stack, None, scale_mm=scale).sigma_mm
    np.testing.assert_array_equal(both.sigma_all_mm, everywhere)
    assert both.to_json() == alone.to_json() and alone.sigma_all_mm is None
    np.testing.assert_array_equal(both.sigma_mm, alone.sigma_mm)
    mm = np.where(stack > 0, stack * (scale or 1.0), np.nan)
    enough = np.isfinite(mm).sum(axis=0) >= both.min_valid_frames
    assert 0 < enough.sum() < enough.size
    np.testing.assert_allclose(both.sigma_all_mm[enough], np.nanstd(mm, axis=0, ddof=1)[enough], rtol=1e-12)
    assert np.isnan(both.sigma_all_mm[~enough]).all()
    sel = mask & enough  # the DQT's relative form: each pixel's ddof = 0 deviation over its median, bit for bit
    with np.errstate(all="ignore"):
        rel = np.nanstd(mm[:, sel], axis=0, ddof=0) / np.nanmedian(mm[:, sel], axis=0)
    assert both.noise_relative_pct == float(np.median(rel) * 100.0)
    assert both.noise_median_mm == float(np.median(np.nanstd(mm[:, sel], axis=0, ddof=1)))


@pytest.mark.parametrize("raw", [False, True])
def test_a_spread_computed_first_gives_the_deviations_and_figures_of_one_call(rng, raw):
    """Oracle: np.nanstd (ddof = 1 and 0) of each pixel's valid frames. A sequence computes the spread while its
    median frame is evaluated and hands it over with that frame's depth: the figures must be one call's, exactly."""
    stack = 7000.0 + rng.normal(0.0, 10.0, size=(8, 20, 30))
    stack[rng.random(stack.shape) < 0.3] = 0.0
    stack = np.rint(stack).astype(np.uint16) if raw else stack
    scale = 0.1 if raw else None
    mask = rng.random((20, 30)) < 0.5
    spread = temporal_spread(stack, scale_mm=scale)
    mm = np.where(stack > 0, stack * (scale or 1.0), np.nan)
    enough = np.isfinite(mm).sum(axis=0) >= spread.min_valid_frames
    assert 0 < enough.sum() < enough.size
    np.testing.assert_array_equal(spread.count, np.isfinite(mm).sum(axis=0))
    for got, ddof in ((spread.sd_mm, 1), (spread.sd0_mm, 0)):
        np.testing.assert_allclose(got[enough], np.nanstd(mm[:, enough], axis=0, ddof=ddof), rtol=1e-12)
        assert np.isnan(got[~enough]).all()
    masked = temporal_spread(stack, scale_mm=scale, where=mask)  # only the mask's pixels
    assert np.isnan(masked.sd_mm[~mask]).all()
    np.testing.assert_array_equal(masked.sd_mm[mask], spread.sd_mm[mask])
    median = temporal_median(stack, spread.min_valid_frames, scale_mm=scale)
    handed = temporal_noise(stack, mask, scale_mm=scale, sigma_everywhere=True, spread=spread, median_mm=median)
    one = temporal_noise(stack, mask, scale_mm=scale, sigma_everywhere=True)
    assert handed.to_json() == one.to_json()
    for name in ("sigma_mm", "median_mm", "count", "sigma_all_mm"):
        np.testing.assert_array_equal(getattr(handed, name), getattr(one, name))
    with pytest.raises(ValueError, match="spread"):
        temporal_noise(stack[:, :10], mask[:10], scale_mm=scale, spread=spread)
    with pytest.raises(ValueError, match="where"):
        temporal_spread(stack, scale_mm=scale, where=mask[:10])


def test_a_pixel_with_one_frame_of_depth_has_no_deviation_and_raises_no_warning():
    """Oracle: np.nanstd (ddof = 1) of one reading is NaN; of 600, 601, 602 mm exactly 1 mm. Tolerances that let one
    frame count (a user's) must not turn the deviation's missing degree of freedom into a warning or a number."""
    tol = replace(DEFAULT_TOLERANCES, temporal_min_valid_frames=1, temporal_min_valid_fraction=0.0)
    stack = np.full((3, 2, 2), np.nan)
    stack[0] = 600.0
    stack[:, 1, 1] = [600.0, 601.0, 602.0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        t = temporal_noise(stack, tolerances=tol, sigma_everywhere=True)
    assert np.isnan(t.sigma_mm[0, 0]) and np.isnan(t.sigma_all_mm[0, 0]) and t.sigma_mm[1, 1] == 1.0
    assert t.median_mm[0, 0] == 600.0 and t.median_mm[1, 1] == 601.0


def test_too_few_frames_is_an_error():
    with pytest.raises(DepthfixError, match="at least 2 frames"):
        temporal_noise(np.full((1, 4, 4), 500.0))


def test_no_measured_pixel_gives_none_not_a_number():
    stack = np.zeros((5, 3, 3))
    stack[0] = 500.0
    t = temporal_noise(stack)
    assert t.noise_median_mm is None and t.noise_relative_pct is None and t.pixels_measured == 0
    np.testing.assert_allclose(t.valid_fraction, 1 / 5)


def test_temporal_median_known_values():
    stack = np.array([[[1.0, 0.0]], [[3.0, 5.0]], [[2.0, np.nan]], [[10.0, 7.0]]])  # (4, 1, 2)
    np.testing.assert_array_equal(temporal_median(stack), [[2.5, 6.0]])
    out = temporal_median(stack, min_frames=3)
    assert out[0, 0] == 2.5 and np.isnan(out[0, 1])


def test_min_valid_frames_rule():
    assert [min_valid_frames(n) for n in (2, 3, 6, 7, 10, 40)] == [3, 3, 3, 4, 5, 20]
    assert DEFAULT_TOLERANCES.temporal_min_valid_frames == 3


def test_summaries_known_answers():
    assert summarize([5.0, 1.0, 4.0, 2.0, 3.0]) == {"median": 3.0, "p5": 1.2, "p95": 4.8, "frames": 5}
    assert summarize([None, float("nan")]) == {"median": None, "p5": None, "p95": None, "frames": 0}
    rows = [{"rmse_mm": 1.0, "points": 10, "flag": True}, {"rmse_mm": 3.0, "points": 30}, {"rmse_mm": None}]
    out = summarize_frames(rows)
    assert set(out) == {"rmse_mm", "points"}
    assert out["rmse_mm"] == {"median": 2.0, "p5": 1.1, "p95": 2.9, "frames": 2}


def test_median_capture(rng):
    intr = Intrinsics(width=4, height=3, fx=500.0, fy=500.0, ppx=1.5, ppy=1.0, depth_scale=0.0001)
    frames = []
    for k in range(5):
        depth = np.full((3, 4), 600.0 + k)
        if k < 3:
            depth[0, 0] = np.nan  # present in 2 of 5 frames only: below the 3-frame minimum
        color = np.full((3, 4, 3), 100 + 10 * k, dtype=np.uint8)
        frames.append(Capture(color=color, depth_mm=depth, intrinsics=intr))
    cap = median_capture(frames)
    assert cap.intrinsics == intr
    assert np.isnan(cap.depth_mm[0, 0])
    np.testing.assert_array_equal(cap.depth_mm[1:], 602.0)
    assert cap.color.dtype == np.uint8 and (cap.color == 120).all()


@pytest.mark.slow
def test_stereo_noise_follows_the_disparity_model(vertical_cylinders_bundle):
    """Temporal sigma under the ``stereo`` model is z^2 sigma_d / (f B), times the ddof=1 median bias."""
    from depthfix.bundle import load_bundle
    from depthfix.raycast import render_depth
    from depthfix.simulator.cameras import PRESETS
    from depthfix.simulator.noise import StereoNoise
    from depthfix.simulator.pipeline import render_capture

    bundle = load_bundle(vertical_cylinders_bundle)
    n = 10
    model = StereoNoise(occlusion=False)  # the shadow rays only drop pixels; sigma is what is checked
    caps = [render_capture(bundle, noise=model, seed=100 + k) for k in range(n)]
    pose = caps[0].truth.pose
    true_z, face = render_depth(bundle.reference, caps[0].intrinsics, pose)
    mask = np.isin(bundle.face_labels[face], bundle.feature_face_labels) & (face >= 0)
    t = temporal_noise(np.stack([c.depth_mm for c in caps]), mask)
    cam = PRESETS["D415"].stereo
    # disparity noise plus the uniform quantisation of disparity_step_px, in quadrature
    sigma_d = math.hypot(cam.subpixel_sigma_px, cam.disparity_step_px / math.sqrt(12.0))
    zsel = true_z[np.isfinite(t.sigma_mm)]
    per_pixel = zsel**2 * sigma_d / (cam.ir_focal_px * cam.baseline_mm)
    predicted = float(np.median(per_pixel)) * median_sd_factor(n)
    print(f"stereo: noise_median_mm {t.noise_median_mm:.4f}, predicted {predicted:.4f} at median z "
          f"{np.median(zsel):.1f} mm over {t.pixels_measured} of {t.pixels} pixels; "
          f"valid fraction {t.valid_fraction:.3f}")
    np.testing.assert_allclose(t.noise_median_mm, predicted, rtol=STEREO_REL)
