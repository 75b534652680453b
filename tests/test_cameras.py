import json
import re
from pathlib import Path

import numpy as np
import pytest

from depthfix.errors import DepthfixError
from depthfix.simulator.cameras import (
    CAMERA_KINDS,
    PRESETS,
    CameraModel,
    StereoRig,
    camera_table,
    load_camera,
    paper_presets,
)

EXACT = 1e-12
README = Path(__file__).resolve().parents[1] / "README.md"
# The paper's cameras (Table I): output size, fx and baseline (issue 3's figures; issue 23: the ZED Mini at HD1080,
# its HD720 fx 700 scaled by 1080 / 720).
PAPER = {"D415": ((1280, 720), 930.0, 55.0, True), "D435": ((1280, 720), 640.0, 50.0, True),
         "ZEDM": ((1920, 1080), 1050.0, 63.0, False)}


@pytest.mark.parametrize("name", list(PRESETS))
def test_every_preset_is_valid_and_round_trips_through_json(tmp_path, name):
    cam = load_camera(name.lower())
    assert cam is PRESETS[name]
    assert cam.kind in CAMERA_KINDS and cam.notes
    intr = cam.intrinsics()
    np.testing.assert_allclose([intr.ppx, intr.ppy], [(cam.width - 1) / 2, (cam.height - 1) / 2], rtol=EXACT)
    path = tmp_path / "cam.json"
    path.write_text(json.dumps(cam.to_json()), encoding="utf-8")
    assert load_camera(path) == cam


def test_paper_presets_are_the_papers_cameras():
    assert paper_presets() == tuple(PAPER)
    for name, (size, fx, baseline_mm, active) in PAPER.items():
        cam = PRESETS[name]
        assert (cam.width, cam.height) == size
        np.testing.assert_allclose([cam.fx, cam.fy, cam.stereo.baseline_mm], [fx, fx, baseline_mm], rtol=EXACT)
        assert cam.active is active
        np.testing.assert_allclose(cam.right_mm - cam.left_mm, [baseline_mm, 0.0, 0.0], atol=EXACT)


def test_readme_camera_table_is_the_registry():
    text = README.read_text(encoding="utf-8")
    table = camera_table()
    assert table in text, "README.md's camera table must be camera_table()'s output:\n" + table
    assert len(re.findall(r"^\| `", table, flags=re.M)) == len(PRESETS)


def test_zed_mini_alias_and_depth_sigma_formula():
    cam = load_camera("zed-mini")
    assert cam.name == "ZEDM"
    z = np.array([300.0, 610.0, 1000.0])
    np.testing.assert_allclose(cam.depth_sigma_mm(z), z**2 * 0.15 / (1050.0 * 63.0), rtol=EXACT)


WINDOW_FIELDS = ("window_px", "lr_check_px", "weak_fraction", "weak_sigma_px", "feature_spacing_px")


@pytest.mark.parametrize("name", paper_presets())
def test_every_window_figure_of_a_paper_preset_is_named_in_its_notes(name):
    """Issue 23: every number a preset uses is sourced in its notes; the window model's figures are checked here."""
    cam = PRESETS[name]
    notes = cam.notes
    for f in WINDOW_FIELDS:
        value = getattr(cam.stereo, f)
        if f == "lr_check_px" and value == 0:
            assert "no left-right check" in notes
            continue
        assert f"{value:g}" in notes, (f, value)
    assert "calibrated against the paper" in notes


def test_unknown_preset_lists_known_ones():
    with pytest.raises(DepthfixError) as err:
        load_camera("D999")
    assert "D999" in str(err.value)
    for name in PRESETS:
        assert name in str(err.value)


def test_older_flat_camera_json_is_read(tmp_path):
    path = tmp_path / "mycam.json"
    custom = {"width": 640, "height": 480, "fx": 600, "fy": 600, "baseline_mm": 40, "ir_focal_px": 600,
              "active": False, "subpixel_sigma_px": 0.1, "min_depth_mm": 300, "max_depth_mm": 5000}
    path.write_text(json.dumps(custom), encoding="utf-8")
    cam = load_camera(path)
    assert cam.name == "mycam" and cam.kind == "passive-stereo" and cam.stereo.baseline_mm == 40
    assert cam.intrinsics().ppx == pytest.approx(319.5)


def test_camera_json_with_a_lens(tmp_path):
    data = PRESETS["D415"].to_json() | {"lens_model": "brown_conrady", "lens_coeffs": [0.1, -0.2, 0, 0, 0.05]}
    path = tmp_path / "lens.json"
    path.write_text(json.dumps(data), encoding="utf-8")
    intr = load_camera(path).intrinsics()
    assert intr.model == "brown_conrady" and intr.distorted


@pytest.mark.parametrize(("patch", "needle"), [
    ({"stereo": {"baseline_mm": -5, "ir_focal_px": 640, "subpixel_sigma_px": 0.08}}, "baseline_mm = -5"),
    ({"colour": 1}, "unknown fields"),
    ({"fx": 0.1}, "fx = 0.1"),
    ({"width": 1e400}, "width = inf"),
    ({"kind": "lidar"}, "kind = 'lidar'"),
    ({"lens_model": "kannala_brandt4", "lens_coeffs": [0.1]}, "takes 4 or 5 coeffs"),
    ({"min_depth_mm": float("nan")}, "min_depth_mm = nan"),
    ({"stereo": None}, "needs 'stereo'"),
])
def test_bad_camera_json_is_a_clear_error(tmp_path, patch, needle):
    data = PRESETS["D435"].to_json() | patch
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data).replace("Infinity", "1e400"), encoding="utf-8")
    with pytest.raises(DepthfixError) as err:
        load_camera(path)
    assert needle in str(err.value) and str(path) in str(err.value)


def test_missing_camera_file_is_a_clear_error(tmp_path):
    with pytest.raises(DepthfixError, match="not found"):
        load_camera(tmp_path / "nope.json")


def test_camera_model_validates_fields():
    with pytest.raises(DepthfixError, match="min_depth_mm"):
        CameraModel(name="x", kind="active-stereo", width=100, height=100, fx=100, fy=100, min_depth_mm=900,
                    max_depth_mm=800, stereo=StereoRig(baseline_mm=50, ir_focal_px=100, subpixel_sigma_px=0.1))


# Issue 23: the paper's Tables I and II (610 mm, 3 samples, median; "Cylinders" is the vertical fixture), mm and
# points per mm², against which the paper presets' `window` figures were calibrated.
PAPER_RMSE_MM = {"D415": {"vertical-cylinders": 1.77, "spheres": 2.69, "angled-plates": 2.23},
                 "D435": {"vertical-cylinders": 2.00, "spheres": 4.15, "angled-plates": 2.86},
                 "ZEDM": {"vertical-cylinders": 3.19, "spheres": 5.32, "angled-plates": 3.24}}
PAPER_HORIZONTAL_RMSE_MM = 3.43
ABSOLUTE_REL = 0.35  # the margin on each cell (the paper's own registration adds < 1 %: README)
MIN_RMSE_RATIO = 1.5  # horizontal / vertical RMSE, the bound (paper 1.94)
DENSITY_RATIO = (1.6, 2.6)  # vertical / horizontal density, the bounds (paper 2.15)
# Cells the README says the presets do not reach, and how far they stay (the README's figures, with one sample's
# spread: about 5 % between seeds)
MISSES_REL = {("ZEDM", "vertical-cylinders"): 0.45}


@pytest.fixture(scope="module")
def paper_cells(bundle_dir):
    """``{(camera, fixture): (rmse_mm, density)}`` of one `window` capture per cell, evaluated in process."""
    from depthfix.bundle import load_bundle
    from depthfix.evaluator.options import EvaluateOptions
    from depthfix.evaluator.pipeline import evaluate
    from depthfix.simulator import render_capture

    cells = {}
    for fixture in ("vertical-cylinders", "horizontal-cylinders", "angled-plates", "spheres"):
        bundle = load_bundle(bundle_dir(fixture))
        for camera in PAPER_RMSE_MM:
            if fixture == "horizontal-cylinders" and camera != "D415":
                continue
            cap = render_capture(bundle, camera=camera, noise="window", seed=3)
            r = evaluate(cap, bundle, EvaluateOptions(), files={})  # the right bundle, which the check accepts
            cells[camera, fixture] = (r.totals["rmse_mm"], r.totals["density_px_per_mm2"])
    return cells


@pytest.mark.slow
def test_window_presets_keep_the_papers_rankings(paper_cells):
    rmse = {k: v[0] for k, v in paper_cells.items()}
    density = {k: v[1] for k, v in paper_cells.items()}
    print("\n" + "\n".join(f"{c:5s} {f:21s} rmse {rmse[c, f]:.3f} mm density {density[c, f]:.3f}"
                           for c, f in sorted(paper_cells)))
    for fixture in ("vertical-cylinders", "angled-plates", "spheres"):
        cams = {c: rmse[c, fixture] for c in PAPER_RMSE_MM}
        assert min(cams, key=cams.get) == "D415" and max(cams, key=cams.get) == "ZEDM", (fixture, cams)
        dens = {c: density[c, fixture] for c in PAPER_RMSE_MM}
        assert max(dens, key=dens.get) == "ZEDM", (fixture, dens)
    # spheres the hardest fixture: the D415's (the D435's and ZED Mini's 60° plate is as hard: README)
    assert rmse["D415", "spheres"] > max(rmse["D415", "vertical-cylinders"], rmse["D415", "angled-plates"])
    for camera in ("D435", "ZEDM"):
        assert rmse[camera, "spheres"] > rmse[camera, "vertical-cylinders"]


@pytest.mark.slow
def test_window_presets_reproduce_the_papers_ratios_and_cells(paper_cells):
    v, h = paper_cells["D415", "vertical-cylinders"], paper_cells["D415", "horizontal-cylinders"]
    assert h[0] / v[0] >= MIN_RMSE_RATIO, (h, v)
    assert DENSITY_RATIO[0] <= v[1] / h[1] <= DENSITY_RATIO[1], (h, v)
    assert abs(h[0] / PAPER_HORIZONTAL_RMSE_MM - 1) <= ABSOLUTE_REL, h
    for camera, cells in PAPER_RMSE_MM.items():
        for fixture, paper in cells.items():
            rel = abs(paper_cells[camera, fixture][0] / paper - 1)
            assert rel <= MISSES_REL.get((camera, fixture), ABSOLUTE_REL), (camera, fixture, rel)
