"""VDI/VDE 2634-2 figures on simulated captures of bundles built off-nominal, evaluated against the nominal.

Through the product: each capture goes through :func:`depthfix.evaluator.evaluate` and the figures are read
from its ``result.json`` content.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from depthfix.bundle import load_bundle
from depthfix.evaluator import evaluate
from depthfix.evaluator.metrology.featurefits import fit_feature, hull_lines
from depthfix.evaluator.references.asbuilt import FeatureReference
from depthfix.tolerances import DEFAULT_TOLERANCES

SIZE_MM = 0.03  # issue 10: size_error_mm +0.20 +- 0.03 for d >= 10 mm, noise-free
SPACING_MM = 0.05  # issue 10: spacing error_mm +1.00 +- 0.05
ANGLE_DEG = 0.05  # issue 10: angle_error_deg +1.00 +- 0.05
FLATNESS_MM = 0.05  # issue 10: flatness_mm <= 0.05 noise-free
GEOMETRY_MM = 0.01  # against the planted geometry (the reference mesh's sag is under 0.01 mm)
STEREO_REL = 0.03  # plane-fit RMS against z^2 sigma_d / (f B), trimmed

NOMINAL_D = [38.0, 28.0, 20.0, 14.0, 10.0, 6.0]
NOMINAL_X = [-20.0, 20.0, -28.0, -6.0, 12.0, 28.0]
PLANTED_D = [d + 0.2 for d in NOMINAL_D]
PLANTED_X = [-20.5, 20.5, -28.0, -6.0, 12.0, 28.0]  # the two spheres of row 0 each 0.5 mm farther out


def _centres(diameters, xs, front=6.35, rod_r=2.0, embed=1.0, rows=(0, 0, 1, 1, 1, 1), rod_y=(19.0, -22.0)):
    """Sphere centres by the spheres definition: on its rod, sunk in by embed_mm."""
    return np.array([[x, rod_y[row], front + 2 * rod_r + d / 2 - embed]
                     for d, x, row in zip(diameters, xs, rows, strict=True)])


def _feature(data, label):
    """``metrics.features[i]`` of ``label`` in a result.json dict."""
    return next(f for f in data["metrics"]["features"] if f["label"] == label)


@pytest.fixture(scope="module")
def off_nominal(off_nominal_bundles, spheres_bundle, angled_plates_bundle):
    """Captures of the off-nominal bundles (conftest), each evaluated against its nominal bundle: ``{key: data}``."""
    from depthfix.simulator.pipeline import render_capture

    params = load_bundle(off_nominal_bundles["spheres"]).meta["parameters"]
    assert (params["diameters_mm"], params["centers_x_mm"]) == (PLANTED_D, PLANTED_X)  # the truth planted here
    out = {}
    for key, nominal in (("spheres", spheres_bundle), ("plates", angled_plates_bundle)):
        cap = render_capture(load_bundle(off_nominal_bundles[key]), noise="none", seed=1)  # in memory: unquantised
        out[key] = evaluate(cap, load_bundle(nominal)).data  # through the product: result.json's content
    return out


@pytest.mark.slow
def test_spheres_0_2_mm_larger_give_size_error_0_2(off_nominal):
    data = off_nominal["spheres"]
    planted, nominal = _centres(PLANTED_D, PLANTED_X), _centres(NOMINAL_D, NOMINAL_X)
    for i, d in enumerate(NOMINAL_D):
        f = _feature(data, f"sphere-d{d:g}")["fit"]
        print(f"sphere-d{d:g}: {f['status']}, {f['points']} points, PS {f['size_error_mm']:+.4f}, "
              f"PF {f['form_error_mm']:.4f}, centre {f['center_error_mm']:.4f} mm, "
              f"cap {f['measured']['arc_half_angle_deg']:.0f} deg")
        assert f["status"] == "ok"
        if d >= 10:
            np.testing.assert_allclose(f["size_error_mm"], 0.20, atol=SIZE_MM)
        np.testing.assert_allclose(f["size_error_mm"], 0.20, atol=GEOMETRY_MM)
        np.testing.assert_allclose(f["center_error_mm"], np.linalg.norm(planted[i] - nominal[i]), atol=GEOMETRY_MM)
        assert f["form_error_mm"] <= 2 * GEOMETRY_MM
        assert f["excluded_points"] == math.floor(0.003 * f["points"])
        assert f["reference"]["sources"]["diameter_mm"] == "nominal"
    assert data["references"]["distances"].startswith("nominal")


@pytest.mark.slow
def test_two_spheres_moved_out_give_their_spacing_error(off_nominal):
    data = off_nominal["spheres"]
    planted, nominal = _centres(PLANTED_D, PLANTED_X), _centres(NOMINAL_D, NOMINAL_X)
    labels = [f"sphere-d{d:g}" for d in NOMINAL_D]
    got = {tuple(s["features"]): s for s in data["metrics"]["spacing"]}
    assert len(got) == 15
    for (i, a), (j, b) in itertools.combinations(enumerate(labels), 2):
        s = got[(a, b)]
        expected = np.linalg.norm(planted[i] - planted[j]) - np.linalg.norm(nominal[i] - nominal[j])
        np.testing.assert_allclose(s["nominal_mm"], np.linalg.norm(nominal[i] - nominal[j]), atol=1e-9)
        np.testing.assert_allclose(s["error_mm"], expected, atol=GEOMETRY_MM)
    moved = got[("sphere-d38", "sphere-d28")]
    print(f"d38-d28: nominal {moved['nominal_mm']:.4f}, measured {moved['measured_mm']:.4f}, SD "
          f"{moved['error_mm']:+.4f} mm (1.00 along x; 0.992 along their centre line, which also rises 5 mm)")
    np.testing.assert_allclose(moved["error_mm"], 1.00, atol=SPACING_MM)
    np.testing.assert_allclose(data["metrics"]["spacing_max_abs_error_mm"], abs(moved["error_mm"]), atol=1e-9)


@pytest.mark.slow
def test_plates_turned_46_deg_give_angle_error_1(off_nominal):
    data = off_nominal["plates"]
    for label in ("plate+45", "plate-60", "plate+22.5", "plate+0"):
        f = _feature(data, label)["fit"]
        print(f"{label}: {f['points']} points, angle error {f['angle_error_deg']:+.4f} deg, F {f['flatness_mm']:.4f}, "
              f"rms {f['plane_fit_rms_mm']:.4f} mm")
        assert f["status"] == "ok" and f["flatness_mm"] <= FLATNESS_MM
        np.testing.assert_allclose(f["angle_error_deg"], 1.0 if label == "plate+45" else 0.0, atol=ANGLE_DEG)
        np.testing.assert_allclose(f["measured"]["tilt_deg"], 0.0, atol=ANGLE_DEG)
        assert _feature(data, label)["dqt"]["region"] == label  # each plate is a DQT region of its own


@pytest.mark.slow
def test_a_plate_turned_away_is_hidden_with_a_note(angled_plates_bundle):
    from depthfix.simulator.pipeline import render_capture

    nom = load_bundle(angled_plates_bundle)
    data = evaluate(render_capture(nom, noise="none", tilt_y_deg=35.0), nom).data
    f = _feature(data, "plate-60")["fit"]
    assert f["status"] == "hidden" and f["angle_error_deg"] is None and f["flatness_mm"] is None
    assert "front face turns" in f["notes"][0]
    assert any(n.startswith("fit of plate-60: hidden: hidden from view") for n in data["notes"])
    assert _feature(data, "plate+45")["fit"]["status"] == "ok"


def test_bad_fits_say_why_and_give_no_number(rng):
    ref = FeatureReference("s", "sphere", diameter_mm=10.0, center_mm=np.zeros(3), sources={})
    few = fit_feature(rng.normal(size=(10, 3)), ref)
    assert few.status == "too_few_points" and few.size_error_mm is None and "10, need 30" in few.notes[0]
    hidden = fit_feature(rng.normal(size=(100, 3)), ref, expected_pixels=0)
    assert hidden.status == "hidden" and "no pixel" in hidden.notes[0]
    # a 12-degree cap: the radius is not separable from the distance
    cos_t = rng.uniform(math.cos(math.radians(12.0)), 1.0, 400)
    phi = rng.uniform(0, 2 * math.pi, 400)
    sin_t = np.sqrt(1 - cos_t**2)
    cap = 5.0 * np.column_stack((sin_t * np.cos(phi), sin_t * np.sin(phi), cos_t)) + rng.normal(0, 0.02, (400, 3))
    ill = fit_feature(cap, ref)
    assert ill.status == "ill_conditioned" and ill.size_error_mm is None and "cap of half-angle" in ill.notes[0]
    assert ill.to_json()["size_error_mm"] is None
    odd = fit_feature(rng.normal(size=(100, 3)), FeatureReference("t", "torus"))
    assert odd.status == "unsupported" and "no analytic fit for a torus" in odd.notes[0]


@pytest.mark.slow
def test_resolved_is_the_smallest_feature_within_the_bound(capture_dir, vertical_cylinders_bundle):
    from depthfix.simulator.pipeline import render_capture

    nom = load_bundle(vertical_cylinders_bundle)
    exact = evaluate(render_capture(nom, noise="none", seed=1), nom).data  # in memory: not quantised to 0.1 mm
    assert exact["metrics"]["resolved"]["cylinder"]["diameter_mm"] == 2.0
    assert exact["metrics"]["resolved"]["cylinder"]["unresolved"] == []
    for f in exact["metrics"]["features"]:
        np.testing.assert_allclose(f["fit"]["size_error_mm"], 0.0, atol=GEOMETRY_MM)
        np.testing.assert_allclose(f["fit"]["axis_angle_error_deg"], 0.0, atol=0.01)
        np.testing.assert_allclose(f["fit"]["center_error_mm"], 0.0, atol=GEOMETRY_MM)
    k = DEFAULT_TOLERANCES.resolved_size_error_fraction
    for noise in ("none", "gaussian:2"):  # written captures: depth quantised to 0.1 mm, then noise
        data = evaluate(capture_dir("vertical-cylinders", noise), nom).data
        fits = {f["label"]: f["fit"] for f in data["metrics"]["features"]}
        ok = sorted((f["reference"]["diameter_mm"], label) for label, f in fits.items()
                    if f["status"] == "ok" and abs(f["size_error_mm"]) <= k * f["reference"]["diameter_mm"])
        res = data["metrics"]["resolved"]["cylinder"]
        print(noise, {label: (f["status"], f["size_error_mm"]) for label, f in fits.items()}, "resolved",
              res["diameter_mm"])
        assert (res["diameter_mm"], res["feature"]) == (ok[0] if ok else (None, None))
        assert set(res["resolved"]) | set(res["unresolved"]) == set(fits)


@pytest.mark.slow
def test_stereo_plane_fit_follows_the_disparity_model(angled_plates_bundle):
    """plate+0's plane-fit RMS is sigma_z = z^2 sigma_d / (f B), less the 0.3 % of the worst points.

    In memory: a written capture also rounds depth to 0.1 mm, which on top of the model's own
    1/32 px disparity steps (0.21 mm of depth at 607 mm) changes the RMS by a few per cent.
    """
    from scipy import stats

    from depthfix.simulator.cameras import PRESETS
    from depthfix.simulator.pipeline import render_capture

    nom = load_bundle(angled_plates_bundle)
    cap = render_capture(nom, noise="stereo", seed=1)
    f = _feature(evaluate(cap, nom).data, "plate+0")["fit"]
    cam = PRESETS["D415"].stereo
    sigma_d = math.hypot(cam.subpixel_sigma_px, cam.disparity_step_px / math.sqrt(12.0))
    z = cap.truth.pose.to_camera(np.array([f["reference"]["center_mm"]]))[0, 2]
    c = stats.norm.ppf(1.0 - DEFAULT_TOLERANCES.fit_form_exclusion_fraction / 2)
    trim = math.sqrt(1.0 - 2.0 * c * stats.norm.pdf(c) / (2.0 * stats.norm.cdf(c) - 1.0))
    predicted = z**2 * sigma_d / (cam.ir_focal_px * cam.baseline_mm) * trim
    print(f"plate+0 under stereo: rms {f['plane_fit_rms_mm']:.4f} mm, predicted {predicted:.4f} at z {z:.1f} mm; "
          f"F {f['flatness_mm']:.3f} mm over {f['points']} points")
    np.testing.assert_allclose(f["plane_fit_rms_mm"], predicted, rtol=STEREO_REL)


def test_the_hull_lines_are_qhulls_equations():
    rng = np.random.default_rng(3)
    for k in range(50):
        pts = rng.normal(size=(40, 2)) * 30.0
        pts = pts[::-1] if k % 2 else pts  # either winding of the input
        oracle, lines = ConvexHull(pts).equations, hull_lines(pts)
        assert lines is not None and len(lines) == len(oracle)
        nearest = np.abs(oracle[:, None, :] - lines[None, :, :]).max(axis=2).min(axis=1)
        assert nearest.max() < 1e-12  # the same lines to float64 rounding of 30 mm coordinates
    assert hull_lines(np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]])) is None  # no area
    square = hull_lines(np.array([[0.0, 0.0], [0.0, 2.0], [2.0, 2.0], [2.0, 0.0], [1.0, 1.0]]))
    assert square is not None and (np.array([1.0, 1.0]) @ square[:, :2].T + square[:, 2]).tolist() == [-1.0] * 4
