"""``depthfix plane``: dqt_tool against the real Depth Quality Tool's figures, dqt against the planted planes.

tests/data/dqt-reference holds six depth images of planted planes and what librealsense's own
tools/depth-quality code (compiled unchanged) prints for each (its README says how they were made).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from depthfix.camera import Intrinsics
from depthfix.cli import main
from depthfix.evaluator.metrology.dqttool import TOOL_TEMPORAL_FRAMES, tool_roi
from depthfix.evaluator.metrology.flatplane import DQT_FIGURES, measure_plane
from depthfix.images import read_image_file, write_png

REFERENCE = Path(__file__).parent / "data" / "dqt-reference"
CASES = sorted(p.name for p in REFERENCE.iterdir() if (p / "case.json").is_file())
TOOL_REL = 1e-4  # dqt_tool against the tool's printed figures, relative
TOOL_Z_PTS = 0.002  # ... and its Z accuracy, in points of percent
SE_MARGIN = 5.0  # exact figures against the planted plane: within 5 standard errors of its noise
FLOAT_MM = 0.02  # the tool's single-precision plane (its centroid is a float sum): up to 0.012 mm seen
TRIM_REL = 5e-3  # the tool's unstable sort and a stable one trim different points of equal depth: 3e-3 seen
ALIGNED_MM, ALIGNED_DEG = 1.5, 0.1  # the recording's tilted plane after alignment to colour (1.35 mm, 0.07 deg)
Z_SHIFT_PTS = (0.035, 0.155)  # the tool's Z accuracy above the exact one on these six images (README)
BISECT_MM = 1e6 / 2**20  # the tool's bisection of [0, 1000] m stops under 1 mm: at 0.954 mm


def _case(name: str) -> dict:
    return json.loads((REFERENCE / name / "case.json").read_text(encoding="utf-8"))


def _capture(tmp_path: Path, name: str) -> Path:
    """The case as a depth-only capture: depth.png and intrinsics.json, no colour."""
    folder = tmp_path / name
    folder.mkdir()
    (folder / "depth.png").write_bytes((REFERENCE / name / "depth.png").read_bytes())
    (folder / "intrinsics.json").write_text(json.dumps(_case(name)["intrinsics"]), encoding="utf-8")
    return folder


def _measure(tmp_path: Path, name: str, **kw):
    c = _case(name)
    roi = tuple(c["roi"]) if c["roi_given"] else None
    return measure_plane(_capture(tmp_path, name), roi=roi, baseline_mm=c["baseline_mm"],
                         ground_truth_mm=kw.pop("ground_truth_mm", c["ground_truth_mm"]), **kw)


@pytest.mark.parametrize("name", CASES)
def test_dqt_tool_prints_what_the_tool_prints(tmp_path, name):
    c = _case(name)
    m = _measure(tmp_path, name)
    assert m.roi == tuple(c["roi"])  # the default is the tool's 40 %, rounded as the tool rounds it
    for key in DQT_FIGURES:
        want, got = c["dqt"][key], m.dqt_tool[key]
        if key == "z_accuracy_pct":
            np.testing.assert_allclose(got, want, rtol=0, atol=TOOL_Z_PTS, err_msg=key)
        else:
            np.testing.assert_allclose(got, want, rtol=TOOL_REL, atol=0 if want else 1e-12, err_msg=key)


def _planted(c: dict, intr: Intrinsics) -> tuple[np.ndarray, float, np.ndarray]:
    """The planted plane's unit normal, its distance from the camera, and the centre ray."""
    pl = c["plane"]
    tx, ty = math.radians(pl["tilt_x_deg"]), math.radians(pl["tilt_y_deg"])
    rx = np.array([[1, 0, 0], [0, math.cos(tx), -math.sin(tx)], [0, math.sin(tx), math.cos(tx)]])
    ry = np.array([[math.cos(ty), 0, math.sin(ty)], [0, 1, 0], [-math.sin(ty), 0, math.cos(ty)]])
    n = ry @ rx @ np.array([0.0, 0.0, 1.0])  # through (0, 0, D), turned about x, then y
    return n, pl["distance_mm"] * float(n[2]), intr.rays(np.array([[intr.width / 2.0, intr.height / 2.0]]))[0]


@pytest.mark.parametrize("name", CASES)
def test_exact_figures_are_the_planted_planes(tmp_path, name):
    c = _case(name)
    intr = Intrinsics(**c["intrinsics"])
    n, distance, centre = _planted(c, intr)
    gt = distance / float(n @ centre)  # the planted plane's z on the centre ray
    m = _measure(tmp_path, name, ground_truth_mm=gt)
    raw = read_image_file(REFERENCE / name / "depth.png", depth=16)
    x0, y0, x1, y1 = c["roi"]
    vv, uu = np.nonzero(raw[y0:y1, x0:x1])
    rays = intr.rays(np.column_stack((uu + x0, vv + y0)).astype(float))
    nr = rays @ n
    unit = intr.depth_scale * 1000.0
    sigma = math.hypot(c["plane"]["sigma_mm"], unit / math.sqrt(12.0))  # noise in z and the depth unit's rounding
    count, roi_px = len(nr), (x1 - x0) * (y1 - y0)
    e = m.dqt
    holes = c["plane"]["holes"]
    np.testing.assert_allclose(e["fill_rate_pct"], 100 * count / roi_px, rtol=1e-12)
    np.testing.assert_allclose(e["fill_rate_pct"], 100 * (1 - holes),
                               atol=SE_MARGIN * 100 * math.sqrt(holes * (1 - holes) / roi_px))
    se_n = sigma * math.sqrt(np.mean(nr**2)) / math.sqrt(count)  # a z error moves a point by dz (n . ray) off the plane
    np.testing.assert_allclose(e["distance_mm"], distance, atol=SE_MARGIN * se_n)
    pts = rays * (distance / nr)[:, None]
    spread = min(np.std(pts[:, 0]), np.std(pts[:, 1]))
    np.testing.assert_allclose(e["angle_deg"], math.degrees(math.acos(abs(float(n[2])))),
                               atol=math.degrees(SE_MARGIN * se_n / spread))  # the slope's standard error
    # the median of the residuals adds sqrt(pi / 2) times the mean's standard error
    np.testing.assert_allclose(e["z_accuracy_pct"], 0.0,
                               atol=100 * SE_MARGIN * se_n * math.sqrt(1 + math.pi / 2) / gt)
    # RMS: residual dz (n . ray); disparity B f dz (n . ray)^4 / (|ray|^3 z_n^2). Trimming 0.5 % of a
    # Gaussian's tails at each end leaves 0.962 of its RMS (a facing plane); a tilted plane trims its far edges.
    c99 = stats.norm.ppf(0.995)
    trim = math.sqrt(1.0 - 2.0 * c99 * stats.norm.pdf(c99) / (2.0 * stats.norm.cdf(c99) - 1.0))
    stat = SE_MARGIN / math.sqrt(2.0 * count)
    rms = sigma * math.sqrt(np.mean(nr**2))
    sub = c["baseline_mm"] * intr.fx * sigma / distance**2 * math.sqrt(np.mean(nr**8 / np.linalg.norm(rays, axis=1)**6))
    for key, model in (("plane_fit_rms_mm", rms), ("subpixel_rms_px", sub)):
        assert trim * (1 - stat) <= e[key] / model <= 1 + stat, (key, e[key] / model)
    np.testing.assert_allclose(e["plane_fit_rms_pct"], 100 * e["plane_fit_rms_mm"] / e["distance_mm"], rtol=1e-12)


@pytest.mark.parametrize("name", CASES)
def test_the_tool_differs_where_the_reference_readme_says(tmp_path, name):
    c = _case(name)
    m = _measure(tmp_path, name)  # both with the tool's whole-mm ground truth
    gt = c["ground_truth_mm"]
    # Z accuracy: the tool keeps the far end of its last bisection interval, up to 0.954 mm beyond the plane
    diff = m.dqt_tool["z_accuracy_pct"] - m.dqt["z_accuracy_pct"]
    assert -100 * FLOAT_MM / gt <= diff <= 100 * (BISECT_MM + FLOAT_MM) / gt, diff
    assert Z_SHIFT_PTS[0] <= diff <= Z_SHIFT_PTS[1], diff  # the README's "0.04-0.15 points"
    # subpixel: the tool's B fx depth_scale is B f / 1000 only for 1 mm units
    units_mm = c["intrinsics"]["depth_scale"] * 1000.0
    np.testing.assert_allclose(m.dqt_tool["subpixel_rms_px"] / m.dqt["subpixel_rms_px"], units_mm, rtol=TRIM_REL)


def test_the_tools_roi_rounding():
    # int(848 * (0.5f - 0.5f * 0.2f)) = int(339.2) and int(848 * 0.6f) = int(508.8), by hand
    assert tool_roi(848, 480, 0.2) == (339, 192, 508, 288)
    # 0.5f - 0.5f * 0.8f is 0.099999994f in single precision: the tool's 80 % ROI starts at 127, not 128
    assert tool_roi(1280, 720, 0.8) == (127, 71, 1152, 648)


def _sequence(folder: Path, frames: int, rng: np.random.Generator, dead: float, sigma: float = 1.0) -> Intrinsics:
    """A facing plane at 600 mm, 0.1 mm units, ``dead`` of the pixels never read, no colour."""
    intr = Intrinsics(width=160, height=120, fx=150.0, fy=150.0, ppx=79.5, ppy=59.5, depth_scale=0.0001)
    (folder / "frames").mkdir(parents=True)
    (folder / "intrinsics.json").write_text(json.dumps(intr.to_json()), encoding="utf-8")
    never = rng.random((120, 160)) < dead
    for k in range(frames):
        z = np.round((600.0 + rng.normal(0.0, sigma, (120, 160))) * 10.0).astype(np.uint16)
        z[never] = 0
        (folder / "frames" / f"{k:06d}").mkdir()
        write_png(folder / "frames" / f"{k:06d}" / "depth.png", z)
    return intr


def test_temporal_noise_of_a_sequence(tmp_path, rng):
    frames, dead, sigma = 45, 0.2, 1.0
    _sequence(tmp_path / "seq", frames, rng, dead, sigma)
    m = measure_plane(tmp_path / "seq")
    assert (m.kind, m.frames, m.frames_used) == ("sequence", frames, frames)
    pixels = (m.roi[2] - m.roi[0]) * (m.roi[3] - m.roi[1])

    def median_std(k: int, q: float) -> float:  # quantile q of the population std of k Gaussian readings, % of 600
        return 100 * sigma * math.sqrt(stats.chi2.ppf(q, k - 1) / k) / 600.0

    rel = SE_MARGIN * 1.2533 / math.sqrt(2 * TOOL_TEMPORAL_FRAMES * pixels * (1 - dead))  # a sample median's error
    # exact: every frame, the pixels that were read
    np.testing.assert_allclose(m.dqt["temporal_noise_pct"], median_std(frames, 0.5), rtol=rel)
    # the tool: its last 39 frames, the dead pixels counted as zero noise in its median
    np.testing.assert_allclose(m.dqt_tool["temporal_noise_pct"],
                               median_std(TOOL_TEMPORAL_FRAMES, (0.5 - dead) / (1 - dead)), rtol=2 * rel)
    # the headline is what one frame gives: each frame's plane-fit RMS is sigma, trimmed
    np.testing.assert_allclose(m.dqt["plane_fit_rms_mm"], sigma, rtol=0.06)
    assert m.per_frame["dqt"]["plane_fit_rms_mm"]["p5"] <= m.dqt["plane_fit_rms_mm"]
    data = m.to_json()
    assert set(data["metrics"]["dqt"]) == set(data["metrics"]["dqt_tool"]) == {*DQT_FIGURES, "temporal_noise_pct"}


def test_the_tool_shows_no_temporal_noise_before_40_frames(tmp_path, rng):
    _sequence(tmp_path / "seq", TOOL_TEMPORAL_FRAMES, rng, 0.0)
    m = measure_plane(tmp_path / "seq")
    assert m.dqt_tool["temporal_noise_pct"] is None and any("40 frames" in n for n in m.notes)
    assert m.dqt["temporal_noise_pct"] > 0


def test_json_is_plane_json(tmp_path, capsys):
    cap = _capture(tmp_path, "d415-848-tilt10")
    assert main(["plane", str(cap), "--ground-truth-mm", "600", "--baseline-mm", "55", "--json",
                 "--out", str(tmp_path / "out")]) == 0
    printed = json.loads(capsys.readouterr().out)
    written = json.loads((tmp_path / "out" / "plane.json").read_text(encoding="utf-8"))
    assert printed == written and printed["schema"] == "depthfix.plane/1"
    tool = _case("d415-848-tilt10")["dqt"]
    np.testing.assert_allclose(printed["metrics"]["dqt_tool"]["angle_deg"], tool["angle_deg"], rtol=TOOL_REL)
    assert main(["plane", str(cap), "--roi-percent", "20"]) == 0
    assert "ROI 339,192,508,288" in capsys.readouterr().out  # the table names the tool's 20 % ROI


@pytest.mark.parametrize(("argv", "says"), [
    (["--roi", "0,0,900,100"], "--roi '0,0,900,100' must be a non-empty rectangle inside the 848x480 image"),
    (["--roi", "100,100,100,200"], "non-empty rectangle"),
    (["--roi", "1,2,3"], "four pixels"),
    (["--roi-percent", "0"], "--roi-percent 0 must be"),
    (["--ground-truth-mm", "-600"], "--ground-truth-mm -600 must be"),
    (["--baseline-mm", "nan"], "--baseline-mm nan must be a finite number"),
    (["--roi", "0,0,10,10"], "holds no plane"),
    (["--roi", "1,1,5,5", "--roi-percent", "20"], "not allowed with argument"),
])
def test_bad_input_is_one_error_line(tmp_path, capsys, argv, says):
    cap = _capture(tmp_path, "d415-848-flat")
    raw = read_image_file(cap / "depth.png", depth=16)
    raw[:10, :10] = 0  # a corner without depth
    write_png(cap / "depth.png", raw)
    try:
        code = main(["plane", str(cap), *argv])
    except SystemExit as exc:  # argparse's own mistakes
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("error: ") and says in err and "Traceback" not in err, err


def test_a_capture_without_intrinsics_is_refused(tmp_path, capsys):
    cap = _capture(tmp_path, "d415-848-flat")
    (cap / "intrinsics.json").unlink()
    assert main(["plane", str(cap)]) == 2
    assert "has no intrinsics.json" in capsys.readouterr().err
    assert main(["plane", str(tmp_path / "nothing")]) == 2
    assert "not found" in capsys.readouterr().err


def test_a_realsense_recording(capsys):
    """The committed .bag: two planted planes, depth aligned to colour; the medians are their means."""
    import rs_recordings as rsr

    assert main(["plane", str(Path(__file__).parent / "data" / "rs-2.57.7-plane.bag"), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert (data["kind"], data["frames_used"]) == ("recording", 2)
    distances, angles = [], []
    for plane in rsr.PLANES:  # n . p = d |n| in the depth camera, m; p_colour = R p_depth + t
        n = np.asarray(plane[:3], dtype=float)
        nc = rsr.plane_rotation() @ n
        dc = plane[3] * np.linalg.norm(n) + nc @ np.asarray(rsr.PLANE_TRANSLATION_M)
        distances.append(1000.0 * dc / np.linalg.norm(nc))
        angles.append(math.degrees(math.acos(abs(nc[2]) / np.linalg.norm(nc))))
    # aligning the 10 deg plane to colour pixel by pixel at 64 x 48 px (one pixel: 1.7 mm of its depth) moves it
    # 1.4 mm; the facing one stays within 0.001 mm
    np.testing.assert_allclose(data["metrics"]["dqt"]["distance_mm"], np.mean(distances), atol=ALIGNED_MM / 2)
    np.testing.assert_allclose(data["metrics"]["dqt"]["angle_deg"], np.mean(angles), atol=ALIGNED_DEG / 2)
    assert any("aligned to colour" in n for n in data["notes"])


def test_refused_outputs_and_sizes(tmp_path, capsys):
    cap = _capture(tmp_path, "d415-848-flat")
    assert main(["plane", str(cap), "--out", str(cap / "out")]) == 2  # never into an input
    assert capsys.readouterr().err.startswith("error: ") and not (cap / "out").exists()
    k = _case("d415-848-flat")["intrinsics"]
    (cap / "intrinsics.json").write_text(json.dumps({**k, "width": 640, "ppx": 319.5}), encoding="utf-8")
    assert main(["plane", str(cap)]) == 2
    assert "depth is 848x480 but the intrinsics say 640x480" in capsys.readouterr().err
