import json

import numpy as np
import pytest

from depthfix.errors import DepthfixError
from depthfix.simulator.cameras import PRESETS, CameraModel, load_camera

EXACT = 1e-12


@pytest.mark.parametrize(("name", "fx", "baseline_mm", "active"),
                         [("D415", 930.0, 55.0, True), ("D435", 640.0, 50.0, True), ("ZEDM", 700.0, 63.0, False)])
def test_presets_match_the_paper_cameras(name, fx, baseline_mm, active):
    cam = load_camera(name.lower())
    assert cam is PRESETS[name]
    intr = cam.intrinsics()
    assert (intr.width, intr.height) == (1280, 720)
    np.testing.assert_allclose([intr.fx, intr.fy, cam.baseline_mm], [fx, fx, baseline_mm], rtol=EXACT)
    np.testing.assert_allclose([intr.ppx, intr.ppy], [639.5, 359.5], rtol=EXACT)
    assert cam.active is active
    np.testing.assert_allclose(cam.right_mm - cam.left_mm, [baseline_mm, 0.0, 0.0], atol=EXACT)


def test_zed_mini_alias_and_depth_sigma_formula():
    cam = load_camera("zed-mini")
    assert cam.name == "ZEDM"
    z = np.array([300.0, 610.0, 1000.0])
    np.testing.assert_allclose(cam.depth_sigma_mm(z), z**2 * 0.15 / (700.0 * 63.0), rtol=EXACT)


def test_unknown_preset_lists_known_ones():
    with pytest.raises(DepthfixError) as err:
        load_camera("D999")
    assert "D999" in str(err.value)
    for name in PRESETS:
        assert name in str(err.value)


def test_camera_json_round_trip(tmp_path):
    path = tmp_path / "mycam.json"
    path.write_text(json.dumps(PRESETS["D415"].to_json()))
    assert load_camera(path) == PRESETS["D415"]
    custom = {"width": 640, "height": 480, "fx": 600, "fy": 600, "baseline_mm": 40, "ir_focal_px": 600,
              "active": False, "subpixel_sigma_px": 0.1}
    path.write_text(json.dumps(custom))
    cam = load_camera(path)
    assert cam.name == "mycam" and cam.intrinsics().ppx == pytest.approx(319.5)


@pytest.mark.parametrize(("patch", "needle"), [({"baseline_mm": -5}, "baseline_mm"), ({"colour": 1}, "unknown fields"),
                                               ({"fx": 0.1}, "invalid")])
def test_bad_camera_json_is_a_clear_error(tmp_path, patch, needle):
    data = PRESETS["D435"].to_json() | patch
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(DepthfixError, match=needle):
        load_camera(path)


def test_missing_camera_file_is_a_clear_error(tmp_path):
    with pytest.raises(DepthfixError, match="not found"):
        load_camera(tmp_path / "nope.json")


def test_camera_model_validates_fields():
    with pytest.raises(DepthfixError, match="min_depth_mm"):
        CameraModel(name="x", width=100, height=100, fx=100, fy=100, baseline_mm=50, ir_focal_px=100,
                    active=True, subpixel_sigma_px=0.1, min_depth_mm=900, max_depth_mm=800)
