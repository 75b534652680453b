"""The pattern check: a capture evaluated against the wrong bundle is refused, the right one never."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from depthfix.cli import main
from depthfix.evaluator import EvaluateOptions, PatternMismatchError, evaluate, load
from depthfix.evaluator.backplate import backplate_errors
from depthfix.evaluator.cloud import PixelCloud
from depthfix.evaluator.matching import check_pattern
from depthfix.evaluator.options import MatchLimits

BUILTINS = ("vertical-cylinders", "horizontal-cylinders", "angled-plates", "spheres")
LIMITS = MatchLimits()
# measured over the 4 x 4 pairings below (noise none and stereo, D415 at 610 mm):
MATCH_MAX_FRACTION = 0.01  # a right bundle leaves at most 0.01 % unexplained
MISMATCH_MIN_FRACTION = 0.25  # a wrong one at least 26.8 % (angled plates as horizontal cylinders, stereo); limit 15 %
BACKPLATE_NOISE_FREE_MM = 0.05  # depth quantised to 0.1 mm: the exact backplate is within half a step


def _unexplained(result_or_error):
    check = result_or_error.pattern_check if hasattr(result_or_error, "pattern_check") else result_or_error.check
    return check.unexplained_fraction


@pytest.mark.slow
def test_every_pairing_of_the_builtins_is_told_apart(capture_dir, bundle_dir):
    """The 4 x 4 capture/bundle pairings under none and stereo noise: the measured separation."""
    rows = []
    for noise in ("none", "stereo"):
        for cap_name in BUILTINS:
            cap = capture_dir(cap_name, noise)
            for bundle_name in BUILTINS:
                inp = load(cap, bundle_dir(bundle_name))
                try:
                    r = evaluate(inp)
                    outcome = r.pattern_check
                except PatternMismatchError as exc:
                    outcome = exc.check
                rows.append((noise, cap_name, bundle_name, outcome))
    print("\nnoise   capture               bundle                backplate c50  threshold  unexplained")
    for noise, c, b, chk in rows:
        print(f"{noise:<7} {c:<21} {b:<21} {chk.control_mm:9.3f} mm {chk.threshold_mm:7.2f} mm "
              f"{100 * chk.unexplained_fraction:9.1f} %{'  refused' if chk.mismatch else ''}")
    matching = [chk.unexplained_fraction for _, c, b, chk in rows if c == b]
    wrong = [chk.unexplained_fraction for _, c, b, chk in rows if c != b]
    print(f"matching: at most {100 * max(matching):.2f} %; wrong: at least {100 * min(wrong):.1f} %; "
          f"limits {100 * LIMITS.max_unexplained_fraction_alone:g} % alone, "
          f"{100 * LIMITS.max_unexplained_fraction:g} % weighed")
    assert all(chk.skipped is None for *_, chk in rows)
    assert max(matching) <= MATCH_MAX_FRACTION
    assert min(wrong) >= MISMATCH_MIN_FRACTION
    assert all(chk.mismatch == (c != b) for _, c, b, chk in rows)


@pytest.mark.slow
@pytest.mark.parametrize(("captured", "given"), [("angled-plates", "vertical-cylinders"),
                                                 ("horizontal-cylinders", "vertical-cylinders"),
                                                 ("vertical-cylinders", "spheres")])
def test_a_wrong_fixture_is_refused_unless_allowed(captured, given, capture_dir, bundle_dir, tmp_path, capsys):
    cap, bundle = capture_dir(captured, "stereo"), bundle_dir(given)
    out = tmp_path / "out"
    assert main(["evaluate", str(cap), "--fixture", str(bundle), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert lines[0].startswith(f"error: the capture does not look like fixture {given!r}: ")
    assert "--fixture" in lines[-1] and "--allow-mismatch" in lines[-1] and len(lines) == 2
    assert not out.exists()
    # the library raises its own error class, with the numbers
    with pytest.raises(PatternMismatchError) as exc:
        evaluate(cap, bundle)
    assert exc.value.check.mismatch and exc.value.fixture == given
    assert exc.value.check.unexplained_fraction >= MISMATCH_MIN_FRACTION
    # the override evaluates, and says so in result.json
    assert main(["evaluate", str(cap), "--fixture", str(bundle), "--out", str(out), "--allow-mismatch"]) == 0
    data = json.loads((out / "result.json").read_text())
    assert data["parameters"]["allow_mismatch"] is True
    assert data["pattern_check"]["mismatch"] is True and data["pattern_check"]["allowed_mismatch"] is True
    assert any(n.startswith("evaluated although the capture does not look like this fixture") for n in data["notes"])
    np.testing.assert_allclose(data["pattern_check"]["unexplained_fraction"], exc.value.check.unexplained_fraction,
                               atol=1e-6)


@pytest.mark.slow
def test_noisy_sgbm_captures_of_the_right_fixture_pass(tmp_path, bundle_dir):
    """Real stereo matching (edge fattening, holes) on the right bundle is no mismatch."""
    from depthfix.simulator import simulate

    # the paper's Table II case, at the seed whose registration is worst (1.8 mm off): 19 % of the points beyond
    # 2 x the backplate's error + 0.5 mm, which is why the check does not use that threshold
    cap = tmp_path / "hc-d415-sgbm"
    simulate(bundle_dir("horizontal-cylinders"), cap, camera="D415", noise="sgbm", seed=5)
    for corners in ("default", "joint"):
        r = evaluate(cap, bundle_dir("horizontal-cylinders"), EvaluateOptions(corners=corners))
        print(f"horizontal cylinders, D415 SGBM, corners {corners}: {r.pattern_check.describe()}")
        assert not r.pattern_check.mismatch
        assert r.pattern_check.unexplained_fraction < LIMITS.max_unexplained_fraction_alone / 2
        assert r.pattern_check.margin_nats >= LIMITS.min_margin_nats


@pytest.mark.slow
def test_a_batch_with_a_wrong_mapping_records_the_mismatch_per_capture(capture_dir, bundle_dir, tmp_path):
    from depthfix.campaign.batch import BatchOptions, evaluate_batch

    root = tmp_path / "root"
    for name in ("vertical-cylinders", "angled-plates"):
        shutil.copytree(capture_dir(name, "stereo"), root / "D415" / name / "000")
    (root / "campaign.toml").write_text('[fixtures]\n"vertical-cylinders" = "angled-plates"\n'
                                        '"angled-plates" = "vertical-cylinders"\n', encoding="utf-8")
    summary = evaluate_batch(root, bundle_dir("vertical-cylinders").parent, tmp_path / "results",
                             BatchOptions(workers=1, progress=False))
    assert summary.count("failed") == 2 and summary.count("ok") == 0
    for name in ("vertical-cylinders", "angled-plates"):
        err = json.loads((tmp_path / "results" / "D415" / name / "000" / "error.json").read_text())["error"]
        assert err["type"] == "PatternMismatchError" and "does not look like fixture" in err["message"]
        assert "--fixture" in err["hint"]


def test_backplate_errors_are_exact_on_a_noise_free_capture(capture_dir, vertical_cylinders_bundle):
    inp = load(capture_dir("vertical-cylinders"), vertical_cylinders_bundle)
    cloud = PixelCloud.from_depth(inp.capture.depth_mm, inp.capture.intrinsics)
    e = backplate_errors(inp.bundle, inp.capture.truth.pose, cloud)
    assert len(e) >= LIMITS.min_control_pixels
    assert np.abs(e).max() <= BACKPLATE_NOISE_FREE_MM
    # a depth 1 % too far puts the backplate (about 610 mm away) 6 mm behind its face
    far = PixelCloud.from_depth(inp.capture.depth_mm * 1.01, inp.capture.intrinsics)
    np.testing.assert_allclose(np.median(backplate_errors(inp.bundle, inp.capture.truth.pose, far)), -6.1, atol=0.2)


def test_the_check_is_skipped_and_says_so_without_backplate_depth(capture_dir, vertical_cylinders_bundle):
    inp = load(capture_dir("vertical-cylinders"), vertical_cylinders_bundle)
    pose = inp.capture.truth.pose
    for depth in (np.full_like(inp.capture.depth_mm, np.nan), np.zeros_like(inp.capture.depth_mm)):
        cloud = PixelCloud.from_depth(depth, inp.capture.intrinsics)
        chk = check_pattern(inp.bundle, pose, cloud, np.full(100, 5.0))
        assert chk.skipped is not None and not chk.mismatch and "backplate" in chk.describe()
        assert chk.to_json()["checked"] is False


def test_the_threshold_follows_the_backplate_and_the_limit(capture_dir, vertical_cylinders_bundle, rng):
    inp = load(capture_dir("vertical-cylinders"), vertical_cylinders_bundle)
    pose = inp.capture.truth.pose
    noisy = inp.capture.depth_mm + rng.normal(0, 1.0, inp.capture.depth_mm.shape)  # 1 mm along z everywhere
    cloud = PixelCloud.from_depth(noisy, inp.capture.intrinsics)
    half_normal_median = 0.6745  # median of |N(0, 1)|
    fraction = 0.14
    errors = np.r_[np.full(int(1000 * (1 - fraction)), 0.1), np.full(int(1000 * fraction), 8.0)]
    chk = check_pattern(inp.bundle, pose, cloud, errors)
    np.testing.assert_allclose(chk.control_mm, half_normal_median, rtol=0.1)
    np.testing.assert_allclose(chk.threshold_mm, 5 * chk.control_mm + 0.5, rtol=1e-12)
    assert chk.unexplained_fraction == pytest.approx(fraction) and not chk.mismatch
    assert check_pattern(inp.bundle, pose, cloud, errors, MatchLimits(max_unexplained_fraction_alone=0.1)).mismatch


# --- A camera that smooths its edges (issue 17 item 4): the capture blurred laterally by a Gaussian after its
# noise (simulate --blur-px), 0.5-3 px, 0-1 mm, 0-10 deg. Measured over 4 captures x 4 bundles x blur
# {0.5, 1.5, 3} px x noise {0, 1} mm x tilt {0, 10} deg (evaluator/matching.py): a right bundle leaves at most
# 6.6 % unexplained (the sharp check left up to 85 %), a wrong one at least 18.5 % (the star read as horizontal
# cylinders at 0.5 px and 1 mm); read as siemens-star, whose base closes the window, at least 32.6 %.
BLUR_RIGHT_MAX = 0.08  # a right bundle under blur (measured 6.6 % at worst); the limit is 15 %
BLUR_WRONG_MIN = 0.16  # a wrong one under blur (measured 18.5 % at worst); the limit is 15 %
SPREAD_TOL_PX = 0.5  # the measured edge spread against the blur applied (a step of 0.25 px; registration)


def _check_of(capture, bundle, bundle_name: str):
    from depthfix.evaluator.engine import Clock, shape_stages
    from depthfix.evaluator.references.loading import load_references

    opt = EvaluateOptions(allow_mismatch=True)
    return shape_stages(capture, bundle, load_references(bundle, opt), opt, Clock(), check=True).pattern_check


@pytest.fixture(scope="module")
def loaded_builtins(bundle_dir):
    from depthfix.bundle import load_bundle

    return {name: load_bundle(bundle_dir(name)) for name in (*BUILTINS, "siemens-star")}


@pytest.mark.parametrize(("blur_px", "noise_mm", "tilt_deg"), [(0.7, 0.5, 0.0), (2.5, 0.0, 10.0)])
def test_a_blurred_capture_of_the_right_fixture_is_accepted_and_its_spread_measured(
        vertical_cylinders_bundle, blur_px, noise_mm, tilt_deg):
    from depthfix.bundle import load_bundle
    from depthfix.simulator.pipeline import render_capture

    b = load_bundle(vertical_cylinders_bundle)
    cap = render_capture(b, noise=f"gaussian:{noise_mm}", blur_px=blur_px, tilt_y_deg=tilt_deg, seed=4)
    chk = _check_of(cap, b, "vertical-cylinders")
    sharp = check_pattern(b, cap.truth.pose, PixelCloud.from_depth(cap.depth_mm, cap.intrinsics),
                          np.zeros(0), MatchLimits(max_edge_spread_px=0.0))
    assert sharp.edge_spread_px == 0.0
    assert not chk.mismatch and chk.unexplained_fraction <= BLUR_RIGHT_MAX
    if blur_px >= 1.0:  # below a pixel the sharp mesh explains everything and no spread is needed
        assert abs(chk.edge_spread_px - blur_px) <= SPREAD_TOL_PX
        assert chk.to_json()["edge_spread_px"] == chk.edge_spread_px


@pytest.mark.slow
def test_every_wrong_pairing_is_refused_and_the_right_one_accepted_under_blur(loaded_builtins):
    """Each built-in at 3 px of blur, 1 mm noise, 10 deg, and at 1.5 px noise-free; the closest wrong case."""
    from depthfix.simulator.pipeline import render_capture

    rows = []
    for blur_px, noise, tilt, captures, givens in (
            (3.0, "gaussian:1.0", 10.0, BUILTINS, BUILTINS), (1.5, "none", 0.0, BUILTINS, BUILTINS),
            (0.5, "gaussian:1.0", 0.0, ("angled-plates", "siemens-star"), BUILTINS),  # the closest cases
            (0.5, "gaussian:1.0", 0.0, ("angled-plates", "spheres"), ("siemens-star",))):  # seen through the star
        for captured in captures:
            cap = render_capture(loaded_builtins[captured], noise=noise, blur_px=blur_px, tilt_y_deg=tilt, seed=2)
            for given in givens:
                rows.append((blur_px, captured, given, _check_of(cap, loaded_builtins[given], given)))
    for blur_px, c, g, chk in rows:
        print(f"blur {blur_px} px  {c:<21} as {g:<21} {100 * chk.unexplained_fraction:5.1f} % "
              f"(spread {chk.edge_spread_px:g} px)")
    right = [chk.unexplained_fraction for _, c, g, chk in rows if c == g]
    wrong = [chk.unexplained_fraction for _, c, g, chk in rows if c != g]
    assert max(right) <= BLUR_RIGHT_MAX
    assert min(wrong) >= BLUR_WRONG_MIN
    assert all(chk.mismatch == (c != g) for _, c, g, chk in rows)


def test_the_room_seen_through_a_solid_bundle_is_counted(capture_dir, vertical_cylinders_bundle, bundle_dir):
    from depthfix.bundle import load_bundle
    from depthfix.evaluator.smoothing import see_through_pixels

    inp = load(capture_dir("vertical-cylinders"), vertical_cylinders_bundle)
    cloud = PixelCloud.from_depth(inp.capture.depth_mm, inp.capture.intrinsics)
    pose = inp.capture.truth.pose
    k = inp.capture.intrinsics
    # the window's pixels, from the projected corners of its square
    corners = pose.to_camera(np.array([[x, y, 6.35] for x in (-41.0, 41.0) for y in (-41.0, 41.0)]))
    uv = k.project(corners)
    uu, vv = np.meshgrid(np.arange(int(uv[:, 0].min()), int(uv[:, 0].max())),
                         np.arange(int(uv[:, 1].min()), int(uv[:, 1].max())))
    pixels = np.column_stack((uu.ravel(), vv.ravel()))
    # its own bundle has its openings where the wall is seen: nothing is seen through a solid part
    assert see_through_pixels(inp.bundle.mesh, pose, cloud, pixels, 4.0, 0.5) == 0
    # the star's base closes the window: every opening pixel farther than the blur's reach from a cylinder
    # edge sees the wall (150 mm behind) through it
    star = load_bundle(bundle_dir("siemens-star"))
    through = see_through_pixels(star.mesh, pose, cloud, pixels, 0.0, 0.5)
    wall = np.count_nonzero(inp.capture.depth_mm[pixels[:, 1], pixels[:, 0]] > 700.0)
    assert wall > 1000 and through == wall


@pytest.mark.parametrize("sigma_px", [0.5, 1.5, 3.0])
def test_the_blur_and_max_filter_are_scipys(rng, sigma_px):
    """Oracle: scipy.ndimage (the evaluator uses OpenCV's filters so that it does not import it)."""
    from scipy import ndimage

    from depthfix.evaluator.smoothing import max_filter
    from depthfix.simulator.blur import gaussian_blur

    image = rng.normal(size=(61, 47))
    np.testing.assert_allclose(gaussian_blur(image, sigma_px), ndimage.gaussian_filter(image, sigma_px, mode="mirror"),
                               rtol=0, atol=1e-12)
    seen = np.where(rng.random(image.shape) < 0.3, -np.inf, image)
    size = 2 * int(np.ceil(3 * sigma_px)) + 1
    np.testing.assert_array_equal(max_filter(seen, size), ndimage.grey_dilation(seen, size=size))
    mask = rng.random(image.shape) < 0.05
    np.testing.assert_array_equal(max_filter(mask.astype(np.uint8), size).astype(bool),
                                  ndimage.maximum_filter(mask, size=size, mode="nearest"))


# --- Weighed against the alternatives (issue 17 item 4): refused when another built-in pattern explains the capture
# better than the claimed bundle by more than min_margin_nats (0.05 nats per point). Measured with
# evaluator/alternatives.py's model over: the calibrated presets (D415, D435, ZEDM, `window` noise) x the five
# built-ins read as each of the five x tilt 0/10 deg x seeds 1-3 (450 checks); blur 0.5/1.5/3 px x noise 0/1 mm x
# tilt 0/10 (D415, 300 checks; right at least +0.32, wrong at most -0.25); OpenCV's box, Gaussian, bilateral and
# median filters on D415 `stereo` depth (200 checks); D415 `sgbm` and D435 `stereo` (50 checks; right at least
# +0.59, wrong at most -0.61). Every right bundle was accepted and every wrong one refused, none within 0.05.
# The margins below are what the checks here must show; the measured figures beside each.
WINDOW_RIGHT_MIN_NATS = 0.06  # a right bundle under the window model: measured +0.119 at least (the star, D435,
# against the horizontal cylinders); 55 % of its points unexplained at most (horizontal cylinders, D415)
WINDOW_WRONG_MAX_NATS = -0.06  # a wrong one: measured -0.125 at most (the star read as horizontal cylinders, D435)
FILTER_RIGHT_MIN_NATS = 0.5  # OpenCV's filters on stereo depth: a right bundle measured +1.22 at least
FILTER_WRONG_MAX_NATS = -0.5  # and a wrong one -1.15 at most
PRESETS = ("D415", "D435", "ZEDM")
ALL = (*BUILTINS, "siemens-star")


def _weighed(rows):
    """The rows' right and wrong claims, each (margin, decision, unexplained share), printed."""
    for cam, c, g, chk in rows:
        print(f"{cam:<5} {c:<21} as {g:<21} {chk.decision:<36} margin {chk.margin_nats:+.3f} "
              f"(best alternative {chk.alternatives[0].name}), {100 * chk.unexplained_fraction:.1f} % unexplained")
    right = [chk for _, c, g, chk in rows if c == g]
    wrong = [chk for _, c, g, chk in rows if c != g]
    assert all(chk.weighed for chk in right + wrong)
    return right, wrong


@pytest.mark.slow
def test_every_calibrated_preset_is_accepted_on_its_bundle_and_refused_on_every_other(loaded_builtins):
    """Each built-in under the D435 (the closest margins) and the D415 or the ZED Mini in turn, seeds 1-3, tilt 0/10.

    Checked against all five built-ins. (The whole grid, every preset x built-in x tilt x three seeds, is the
    measurement quoted above; this is a third of it, to keep the suite fast.)
    """
    from depthfix.simulator.pipeline import render_capture

    rows = []
    for j, captured in enumerate(ALL):
        for i, cam in enumerate(("D435", PRESETS[0] if j % 2 == 0 else PRESETS[2])):
            cap = render_capture(loaded_builtins[captured], camera=cam, noise="window", seed=1 + (i + j) % 3,
                                 tilt_y_deg=10.0 * ((i + j) % 2))
            rows += [(cam, captured, given, _check_of(cap, loaded_builtins[given], given)) for given in ALL]
    right, wrong = _weighed(rows)
    assert not any(chk.mismatch for chk in right)
    assert min(chk.margin_nats for chk in right) >= WINDOW_RIGHT_MIN_NATS
    assert max(chk.unexplained_fraction for chk in right) <= LIMITS.max_unexplained_fraction
    assert all(chk.mismatch for chk in wrong)
    assert max(chk.margin_nats for chk in wrong) <= WINDOW_WRONG_MAX_NATS
    # the old absolute check alone (15 %) refused the right bundle here: the relative one is what accepts it
    assert max(chk.unexplained_fraction for chk in right) > LIMITS.max_unexplained_fraction_alone


def _filtered(depth_mm: np.ndarray, kind: str) -> np.ndarray:
    """The depth through one of OpenCV's filters, holes (NaN) kept out of the average (normalised convolution)."""
    import cv2

    d = np.nan_to_num(depth_mm, nan=0.0).astype(np.float32)
    valid = (d > 0).astype(np.float32)
    if kind == "median":
        out = cv2.medianBlur(d, 5)
        return np.where(out > 0, out, np.nan).astype(float)
    if kind == "bilateral":  # edge-preserving: 7 px, 5 mm in range, 3 px in space
        return np.where(valid > 0, cv2.bilateralFilter(d, 7, 5.0, 3.0), np.nan).astype(float)
    num, den = (cv2.blur(d, (5, 5)), cv2.blur(valid, (5, 5))) if kind == "box" else \
        (cv2.GaussianBlur(d, (0, 0), 2.0), cv2.GaussianBlur(valid, (0, 0), 2.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0.5, num / den, np.nan).astype(float)


@pytest.mark.slow
def test_a_camera_filtering_its_depth_is_no_mismatch_and_a_wrong_bundle_still_is(loaded_builtins):
    """Stereo depth through OpenCV's box (5 px), Gaussian (2 px), bilateral and median (5 px) filters."""
    import dataclasses

    from depthfix.simulator.pipeline import render_capture

    rows = []
    for kind, captured, tilt in (("box", "vertical-cylinders", 0.0), ("gaussian", "horizontal-cylinders", 10.0),
                                 ("bilateral", "angled-plates", 10.0), ("median", "siemens-star", 0.0)):
        cap = render_capture(loaded_builtins[captured], noise="stereo", seed=3, tilt_y_deg=tilt)
        cap = dataclasses.replace(cap, depth_mm=_filtered(cap.depth_mm, kind))
        rows += [(kind, captured, given, _check_of(cap, loaded_builtins[given], given)) for given in ALL]
    right, wrong = _weighed(rows)
    assert not any(chk.mismatch for chk in right) and all(chk.mismatch for chk in wrong)
    assert min(chk.margin_nats for chk in right) >= FILTER_RIGHT_MIN_NATS
    assert max(chk.margin_nats for chk in wrong) <= FILTER_WRONG_MAX_NATS


def test_result_json_records_what_the_check_weighed(capture_dir, vertical_cylinders_bundle):
    """result.json's pattern_check: the claimed bundle's score, every alternative's, the margin and the decision."""
    from depthfix.generator import builtin_names

    chk = evaluate(capture_dir("vertical-cylinders", "stereo"), vertical_cylinders_bundle).pattern_check
    data = json.loads(json.dumps(chk.to_json()))
    assert data["decision"] == "accepted" and data["mismatch"] is False
    names = [a["name"] for a in data["alternatives"]]
    assert sorted(names) == sorted({*builtin_names(), "flat-plate"} - {"vertical-cylinders"})
    scores = [a["score_nats"] for a in data["alternatives"]]
    assert scores == sorted(scores)  # best first
    assert data["own"]["name"] == "vertical-cylinders"
    rival = next(a["score_nats"] for a in data["alternatives"] if a["name"] != "flat-plate")
    np.testing.assert_allclose(data["margin_nats"], rival - data["own"]["score_nats"], atol=2e-6)
    flat = next(a["score_nats"] for a in data["alternatives"] if a["name"] == "flat-plate")
    np.testing.assert_allclose(data["flat_plate_margin_nats"], flat - data["own"]["score_nats"], atol=2e-6)
    assert data["margin_nats"] >= LIMITS.min_margin_nats
    assert data["limits"]["min_margin_nats"] == LIMITS.min_margin_nats


def test_the_footprint_costs_are_the_likelihood_of_the_windows_moments(rng):
    """Oracle: the footprint's mean and variance over the surface's pixels, summed by explicit loops."""
    from depthfix.evaluator.alternatives import footprint_costs

    h, w = 23, 31
    ref = 600.0 + rng.normal(0, 3.0, (h, w))
    hit = rng.random((h, w)) > 0.2
    vv, uu = np.mgrid[2:h - 2:3, 3:w - 3:4]
    at = (vv.ravel(), uu.ravel())
    z = ref[at] + rng.normal(0, 1.0, len(at[0])) + 0.7
    var0, lim = 1.3, MatchLimits(footprints_px=((0, 0), (1, 2), (3, 1)), cost_cap_nats=3.0, fill_cost_nats=0.4)
    got = footprint_costs(ref, hit, at, z, var0, lim)
    own = hit[at]
    offset = np.median((z - ref[at])[own])
    padded_ref = np.pad(ref, 3, mode="edge")  # OpenCV's BORDER_REPLICATE
    padded_hit = np.pad(hit, 3, mode="edge")
    for k, (rx, ry) in enumerate(lim.footprints_px):
        total = 0.4 * np.count_nonzero(~own)
        for v, u, zz in zip(*at, z, strict=True):
            win = padded_ref[v + 3 - ry:v + 4 + ry, u + 3 - rx:u + 4 + rx]
            sel = padded_hit[v + 3 - ry:v + 4 + ry, u + 3 - rx:u + 4 + rx]
            m, var = (win[sel].mean(), win[sel].var()) if sel.any() else (ref[v, u], 0.0)
            t = var + var0
            total += 0.5 * np.log(t / var0) + min((zz - m - offset) ** 2 / (2 * t), 3.0)
        np.testing.assert_allclose(got[k], total, rtol=1e-9)
