"""The depth MTF on the Siemens star against the Gaussian closed form, the Nyquist limit and synthetic stars."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from depthfix.bundle import FeatureSpec, load_bundle
from depthfix.camera import Intrinsics
from depthfix.cli import main
from depthfix.evaluator import EvaluateOptions
from depthfix.evaluator.engine import Clock, shape_stages
from depthfix.evaluator.metrology.resolution import measure_resolution
from depthfix.evaluator.references.loading import load_references
from depthfix.pose import Pose
from depthfix.simulator.pipeline import render_capture

MTF50_REL_TOL = 0.10  # the issue's acceptance: the MTF50 period within 10 % of pi sigma sqrt(2 / ln 2)
MODULATION_TOL = 0.05  # M(r) against exp(-2 pi^2 sigma^2 / p^2) where 0.1 < M < 0.9
STAR_MID_HEIGHT_MM = 2.0 + 2.5  # the base plate, then half the 5 mm step: the star's depth is 4.5 mm nearer


def _star(bundle):
    return next(f for f in bundle.features if f.kind == "siemens-star")


def _measure(bundle, **render):
    cap = render_capture(bundle, seed=3, **render)
    opt = EvaluateOptions()
    st = shape_stages(cap, bundle, load_references(bundle, opt), opt, Clock(), check=True)
    return measure_resolution(st.crop.points_mm, _star(bundle), st.registration.pose, cap.intrinsics), cap


@pytest.fixture(scope="module")
def star_bundle(bundle_dir):
    return load_bundle(bundle_dir("siemens-star"))


@pytest.mark.parametrize(("blur_px", "noise_mm"), [(1.0, 0.0), (1.0, 1.0), (1.5, 0.5), (2.5, 1.0)])
def test_mtf50_follows_the_gaussian_closed_form(star_bundle, blur_px, noise_mm):
    res, cap = _measure(star_bundle, distance_mm=610.0, blur_px=blur_px,
                        noise=f"gaussian:{noise_mm}" if noise_mm else "none")
    k = cap.intrinsics
    sigma_mm = blur_px * (610.0 - STAR_MID_HEIGHT_MM) / ((k.fx + k.fy) / 2)  # the blur's footprint at the star
    expected = math.pi * sigma_mm * math.sqrt(2 / math.log(2))
    print(f"blur {blur_px} px, noise {noise_mm} mm: MTF50 period {res.lateral_mtf50_period_mm:.3f} "
          f"+- {res.lateral_mtf50_period_se_mm:.3f} mm, closed form {expected:.3f} mm")
    assert res.lateral_mtf50_period_mm == pytest.approx(expected, rel=MTF50_REL_TOL)
    assert res.lateral_resolution_mm == pytest.approx(res.lateral_mtf50_period_mm / 2)
    assert 0 < res.lateral_mtf50_period_se_mm < 0.05 * expected
    closed = np.array([math.exp(-2 * math.pi**2 * sigma_mm**2 / m.period_mm**2) for m in res.mtf])
    measured = np.array([m.modulation for m in res.mtf])
    inside = (closed > 0.1) & (closed < 0.9)
    assert inside.sum() >= 10
    np.testing.assert_allclose(measured[inside], closed[inside], atol=MODULATION_TOL)
    assert res.notes == ()


def test_without_blur_the_figure_is_bounded_by_the_nyquist_period(tmp_path):
    # A finer printer (0.3 mm) shrinks the central disc so the annuli reach the Nyquist radius at 610 mm.
    from depthfix.generator import build_bundle

    b = load_bundle(build_bundle("siemens-star", tmp_path, ["min_feature_thickness_mm=0.3"]))
    res, _ = _measure(b, distance_mm=610.0)
    one_annulus = 2 * math.pi * res.annulus_width_mm / _star(b).params["sectors"]
    assert res.lateral_mtf50_period_mm is None and res.lateral_resolution_mm is None
    assert res.mtf50_period_bound_mm <= res.nyquist_period_mm + one_annulus
    assert any("the Nyquist period" in n for n in res.notes)
    assert min(m.modulation for m in res.mtf) > 0.9


def _synthetic(n_points: int, rng, *, phase_deg: float = 10.0, coverage: float = 2 * math.pi):
    """Points on an ideal star (N = 24, h = 5 mm) seen from 600 mm by a 600 px lens: 1 mm pixels."""
    params = {"center_mm": [0.0, 0.0, 8.35], "axis": [0.0, 0.0, 1.0], "sectors": 24, "step_height_mm": 5.0,
              "phase_deg": phase_deg, "outer_radius_mm": 40.0, "inner_radius_mm": 6.0}
    r = np.sqrt(rng.uniform(6.0**2, 40.0**2, n_points))
    t = rng.uniform(0, coverage, n_points)
    raised = np.cos(24 * (t - math.radians(phase_deg))) > 0
    pts = np.column_stack((r * np.cos(t), r * np.sin(t), 8.35 + 5.0 * raised))
    pose = Pose(np.eye(3), np.array([0.0, 0.0, 600.0 - 8.35]))
    k = Intrinsics(width=640, height=480, fx=600.0, fy=600.0, ppx=320.0, ppy=240.0)
    return pts, FeatureSpec("star", "siemens-star", params, 2), pose, k


def test_an_ideal_square_wave_reads_one_and_a_wrong_phase_does_not(rng):
    pts, star, pose, k = _synthetic(200_000, rng)
    res = measure_resolution(pts, star, pose, k)
    # the fundamental of the ideal square wave is exactly 2h/pi: M = 1 to the sampling's scatter
    np.testing.assert_allclose([m.modulation for m in res.mtf], 1.0, atol=0.03)
    assert res.lateral_mtf50_period_mm is None and res.mtf50_period_bound_mm is not None
    # a half-period phase error flips the sign: the known phase is used, not fitted
    off = FeatureSpec("star", "siemens-star", {**star.params, "phase_deg": 10.0 + 7.5}, 2)
    np.testing.assert_allclose([m.modulation for m in measure_resolution(pts, off, pose, k).mtf], -1.0, atol=0.03)


def test_a_star_seen_in_part_says_so(rng):
    pts, star, pose, k = _synthetic(100_000, rng, coverage=math.pi)
    res = measure_resolution(pts, star, pose, k)
    assert res.mtf == () and res.lateral_mtf50_period_mm is None
    assert any("not seen whole" in n for n in res.notes)


def test_evaluate_writes_metrics_resolution(star_bundle, bundle_dir, tmp_path, capsys):
    cap, out = tmp_path / "cap", tmp_path / "res"
    assert main(["simulate", str(bundle_dir("siemens-star")), "--out", str(cap), "--blur-px", "1.5"]) == 0
    assert main(["evaluate", str(cap), "--fixture", str(bundle_dir("siemens-star")), "--out", str(out)]) == 0
    r = json.loads((out / "result.json").read_text(encoding="utf-8"))["metrics"]["resolution"]
    assert r["feature"] == "star" and len(r["mtf"]) > 20
    assert set(r["mtf"][0]) == {"radius_mm", "period_mm", "modulation", "modulation_se", "points"}
    periods = [m["period_mm"] for m in r["mtf"]]
    assert periods == sorted(periods, reverse=True)  # from the outside in
    np.testing.assert_allclose(r["lateral_resolution_mm"], r["lateral_mtf50_period_mm"] / 2, atol=1e-5)
    np.testing.assert_allclose(r["lateral_mtf50_period_mm"], 5.21, rtol=MTF50_REL_TOL)  # 5.336 sigma, 1.5 px
    # the report draws the curve and tables the figures, with the value result.json holds
    report = tmp_path / "report.html"
    assert main(["report", str(out), "--out", str(report)]) == 0
    text = report.read_text(encoding="utf-8")
    assert 'alt="depth MTF"' in text and f"lateral resolution {r['lateral_resolution_mm']:.2f} mm" in text
    assert 'data-metric="resolution.lateral_resolution_mm"' in text


@pytest.mark.slow
def test_compare_ranks_cameras_by_lateral_resolution(bundle_dir, tmp_path, capsys):
    """The same 1.5 px filter is 1.5 z / f mm at the star: the D435's shorter focal length blurs it more."""
    from depthfix.simulator import load_camera

    star = bundle_dir("siemens-star")
    expected = {}
    for cam in ("D415", "D435"):
        out = tmp_path / "caps" / cam / "siemens-star" / "000"
        assert main(["simulate", str(star), "--out", str(out), "--camera", cam, "--blur-px", "1.5"]) == 0
        k = load_camera(cam).intrinsics()
        expected[cam] = math.pi * 1.5 * 605.5 / ((k.fx + k.fy) / 2) * math.sqrt(2 / math.log(2)) / 2
    assert main(["evaluate-batch", str(tmp_path / "caps"), "--fixtures", str(star.parent),
                 "--out", str(tmp_path / "results")]) == 0
    capsys.readouterr()
    assert main(["compare", str(tmp_path / "results"), "--by", "camera",
                 "--metrics", "resolution.lateral_resolution_mm"]) == 0
    row = next(line for line in capsys.readouterr().out.splitlines() if "lateral_resolution_mm" in line)
    cells = [c.strip().strip("*") for c in row.strip("|").split("|")][2:]
    np.testing.assert_allclose([float(c) for c in cells], [expected["D415"], expected["D435"]], rtol=MTF50_REL_TOL)
    assert row.split("|")[3].strip().startswith("**")  # the D415 marked best


def test_live_shows_the_lateral_resolution_of_each_frame(star_bundle, bundle_dir, tmp_path, capsys):
    from depthfix.simulator import simulate

    seq, out = tmp_path / "seq", tmp_path / "out"
    simulate(star_bundle, seq, sequence=True, n=2, blur_px=1.5, noise="gaussian:0.5")
    assert main(["live", str(seq), "--fixture", str(bundle_dir("siemens-star")), "--out", str(out)]) == 0
    assert "lateral_resolution_mm" in capsys.readouterr().out
    lines = [json.loads(x) for x in (out / "live.jsonl").read_text(encoding="utf-8").splitlines()]
    assert len(lines) == 2
    for line in lines:  # each frame's own figure, against 5.336 sigma at 1.5 px
        np.testing.assert_allclose(line["resolution"]["lateral_mtf50_period_mm"], 5.21, rtol=MTF50_REL_TOL)
