"""The simulator's lateral blur against closed forms, and ``simulate --blur-px`` end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest

from depthfix.cli import main
from depthfix.sequence import read_sequence
from depthfix.simulator.blur import blur_depth
from depthfix.simulator.pipeline import render_capture

# The kernel is truncated at 4 sigma; the discrete sampled Gaussian departs from the continuous
# transfer function by far less than this at the periods tested (>= 4 sigma).
MODULATION_TOL = 2e-3


@pytest.mark.parametrize("sigma_px", [1.0, 1.5, 2.5])
@pytest.mark.parametrize("period_px", [10.0, 16.0, 40.0])
def test_blurred_cosine_keeps_the_gaussian_transfer_function(sigma_px, period_px):
    # A Gaussian of sigma multiplies a cosine of period p by exp(-2 pi^2 sigma^2 / p^2).
    x = np.arange(400)
    d = 600.0 + 2.0 * np.cos(2 * np.pi * x / period_px)
    b = blur_depth(np.tile(d, (30, 1)), sigma_px)[15, 100:300]
    design = np.column_stack([np.ones(200), np.cos(2 * np.pi * x[100:300] / period_px),
                              np.sin(2 * np.pi * x[100:300] / period_px)])
    coef = np.linalg.lstsq(design, b, rcond=None)[0]
    expected = np.exp(-2 * np.pi**2 * sigma_px**2 / period_px**2)
    np.testing.assert_allclose(np.hypot(coef[1], coef[2]) / 2.0, expected, atol=MODULATION_TOL)
    np.testing.assert_allclose(coef[0], 600.0, atol=1e-9)


def test_holes_neither_pull_the_depth_nor_get_filled(rng):
    # Normalised convolution: a flat surface with holes stays exactly flat, and the holes stay holes.
    d = np.full((60, 80), 750.0)
    holes = rng.random(d.shape) < 0.3
    d[holes] = np.nan
    d[5, 5] = 0.0
    b = blur_depth(d, 3.0)
    assert np.array_equal(np.isnan(b), holes | (d == 0))
    np.testing.assert_allclose(b[~np.isnan(b)], 750.0, rtol=1e-12)


def test_step_edge_becomes_the_error_function():
    # A step of h blurred by sigma reads h * Phi(x / sigma) at x pixels from the edge. The pixel sum is the
    # midpoint rule of that integral: its error, h * max|g'| / 24 = 5 * 0.06 / 24 ~ 0.013 mm at 2 px, sets
    # the margin.
    from scipy.stats import norm

    d = np.where(np.arange(100) < 50, 600.0, 605.0)[None, :].repeat(9, axis=0)
    b = blur_depth(d, 2.0)[4]
    x = np.arange(100) - 49.5
    np.testing.assert_allclose(b[40:60], 600.0 + 5.0 * norm.cdf(x[40:60] / 2.0), atol=0.02)


def test_blur_reduces_independent_noise_as_the_kernel_says(rng):
    # White noise of sigma_n through a unit-sum Gaussian of s px keeps sigma_n / (2 sqrt(pi) s).
    n = rng.normal(0.0, 1.0, (400, 400))
    b = blur_depth(700.0 + n, 2.0)[20:-20, 20:-20]
    np.testing.assert_allclose(np.std(b), 1.0 / (2 * np.sqrt(np.pi) * 2.0), rtol=0.05)


def test_render_blur_composes_with_noise_and_is_recorded(vertical_cylinders_bundle):
    sharp = render_capture(vertical_cylinders_bundle, noise="gaussian:0.5", seed=3)
    soft = render_capture(vertical_cylinders_bundle, noise="gaussian:0.5", seed=3, blur_px=1.5)
    # The same noise draw, blurred afterwards: identical to blurring the sharp capture's depth.
    np.testing.assert_allclose(soft.depth_mm, blur_depth(sharp.depth_mm, 1.5), equal_nan=True, atol=1e-9)
    assert soft.truth.record["blur"]["sigma_px"] == 1.5 and "blur" not in sharp.truth.record


def test_cli_blur_px_is_written_to_truth_and_capture_json(vertical_cylinders_bundle, tmp_path, capsys):
    out = tmp_path / "seq"
    assert main(["simulate", str(vertical_cylinders_bundle), "--out", str(out), "--sequence", "2",
                 "--blur-px", "2", "--noise", "stereo"]) == 0
    seq = read_sequence(out)
    assert [f["sigma_px"] for f in seq.info.filters] == [2.0]
    truth = json.loads((out / "frames" / "000000" / "truth.json").read_text(encoding="utf-8"))
    assert truth["blur"]["sigma_px"] == 2.0 and truth["noise"]["name"] == "stereo"


@pytest.mark.parametrize("value", ["-1", "nan", "80"])
def test_bad_blur_is_one_error_line_with_its_flag(vertical_cylinders_bundle, tmp_path, capsys, value):
    assert main(["simulate", str(vertical_cylinders_bundle), "--out", str(tmp_path / "c"),
                 "--blur-px", value]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --blur-px") and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []
