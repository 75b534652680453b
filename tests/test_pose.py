"""Pose algebra against closed forms, and truth.json read strictly."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from depthfix.errors import DepthfixError
from depthfix.pose import Pose, Truth, read_truth

ATOL = 1e-12


def _rot_z(deg):
    a = math.radians(deg)
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1.0]])


def test_mapping_inverse_centre_and_error_against_closed_forms(rng):
    pose = Pose(_rot_z(30.0), np.array([10.0, -5.0, 600.0]))
    p = rng.normal(size=(20, 3)) * 50
    np.testing.assert_allclose(pose.to_fixture(pose.to_camera(p)), p, atol=1e-9)
    np.testing.assert_allclose(pose.inverse().to_camera(pose.to_camera(p)), p, atol=1e-9)
    np.testing.assert_allclose(pose.to_camera(pose.camera_center_mm[None]), 0, atol=1e-9)
    other = Pose(_rot_z(32.5), np.array([13.0, -1.0, 600.0]))
    dt, dr = pose.error_to(other)
    assert dt == pytest.approx(5.0, abs=ATOL) and dr == pytest.approx(2.5, abs=1e-9)


def test_truth_json_round_trips_and_keeps_its_record(tmp_path):
    truth = Truth(Pose(_rot_z(10), np.array([1.0, 2.0, 3.0])), {"seed": 7, "noise": {"name": "none"}})
    (tmp_path / "truth.json").write_text(json.dumps(truth.to_json()))
    back = read_truth(tmp_path / "truth.json")
    np.testing.assert_allclose(back.pose.R_camera_from_fixture, _rot_z(10), atol=ATOL)
    assert back.seed == 7 and back.record["noise"] == {"name": "none"}


@pytest.mark.parametrize(("data", "message"), [
    ({"R_camera_from_fixture": [[1, 0], [0, 1]], "t_camera_from_fixture_mm": [0, 0, 0]}, "must be 3x3"),
    ({"R_camera_from_fixture": np.eye(3).tolist(), "t_camera_from_fixture_mm": ["a", 0, 0]}, "must be numbers"),
    ({"R_camera_from_fixture": (2 * np.eye(3)).tolist(), "t_camera_from_fixture_mm": [0, 0, 0]}, "not a rotation"),
    ({"R_camera_from_fixture": np.diag([1, 1, -1.0]).tolist(), "t_camera_from_fixture_mm": [0, 0, 0]},
     "not a rotation"),
    ({"R_camera_from_fixture": np.eye(3).tolist(), "t_camera_from_fixture_mm": [0, 0, float("nan")]}, "NaN"),
    ({"t_camera_from_fixture_mm": [0, 0, 0]}, "lacks R_camera_from_fixture"),
    ([1, 2, 3], "must be a JSON object"),
])
def test_a_malformed_truth_json_is_one_clear_error(tmp_path, data, message):
    (tmp_path / "truth.json").write_text(json.dumps(data))
    with pytest.raises(DepthfixError, match=message):
        read_truth(tmp_path / "truth.json")
