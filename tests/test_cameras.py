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
