"""A recording whose geometry cannot be right is refused: a TF loop, two parents, a 10 m baseline, empty depth.

The bags are genuine ones written by rosbags at test time (:mod:`ros_recordings`), with depth in its own
optical frame so that ``/tf_static`` decides the alignment, or with depth that holds no data.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from ros_recordings import LAYOUTS, _optical_edges, write_bag

from depthfix.camera import Intrinsics
from depthfix.pose import Pose

KC = Intrinsics(64, 48, 60.0, 61.0, 31.7, 23.2, depth_scale=0.001)
KD = Intrinsics(56, 40, 50.5, 50.25, 27.5, 19.5, depth_scale=0.001)
CFD = Pose(np.eye(3), np.array([15.0, 0.2, -0.3]))
LAY = LAYOUTS["realsense"]
N = 3


def _cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "depthfix.cli", *map(str, args)], capture_output=True,
                          encoding="utf-8", timeout=120)


def _refused(p: subprocess.CompletedProcess, out) -> str:
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip() and not ln.startswith("import: ")]
    assert lines[0].startswith("error: ") and "Traceback" not in p.stderr, p.stderr
    assert all(ln.startswith(("  - ", "  hint: ")) for ln in lines[1:]), p.stderr
    assert not out.exists()
    return lines[0]


def _unaligned(tmp_path, edges):
    colors = [np.full((48, 64, 3), 120, np.uint8) for _ in range(N)]
    depths = [np.full((40, 56), 600, np.uint16) for _ in range(N)]
    return write_bag(tmp_path / "bag", colors, depths, KC, depth_k=KD, color_from_depth=CFD, tf_edges=edges)


def test_the_tf_the_other_tests_use_is_accepted(tmp_path):
    """The control: the same bag with the driver's own tree imports, depth 15 mm to the side."""
    bag = _unaligned(tmp_path, _optical_edges(LAY, CFD))
    assert _cli("import", bag, "--out", tmp_path / "out").returncode == 0
    rec = json.loads((tmp_path / "out" / "capture.json").read_text())
    assert rec["alignment"]["tf_path"][0] == LAY.depth_frame and rec["alignment"]["tf_path"][-1] == LAY.color_frame


@pytest.mark.parametrize(("extra", "said"), [
    (lambda: [(LAY.depth_frame, LAY.base_frame, Pose.identity())],
     "error: /tf_static holds a loop through frame 'camera_link'"),
    (lambda: [(LAY.color_frame, LAY.color_frame, Pose.identity())],
     "error: /tf_static holds a transform from frame 'camera_color_optical_frame' to itself (a loop)"),
    (lambda: [("camera_link_2", "camera_depth_frame", Pose.identity())],
     "error: /tf_static gives frame 'camera_depth_frame' two parents, 'camera_link' and 'camera_link_2'"),
])
def test_a_tf_tree_with_a_loop_or_two_parents_is_refused(tmp_path, extra, said):
    bag = _unaligned(tmp_path, [*_optical_edges(LAY, CFD), *extra()])
    assert _refused(_cli("import", bag, "--out", tmp_path / "out"), tmp_path / "out") == said


@pytest.mark.parametrize(("shift_mm", "said"), [(1e12, "moves 1e+09 m"), (10_500.0, "moves 10.52 m")])
def test_a_camera_transform_beyond_10_m_is_refused(tmp_path, shift_mm, said):
    """The depth link sits the colour link's 15 mm plus the shift from the base: 10.515 m for a 10.5 m shift."""
    bag = _unaligned(tmp_path, _optical_edges(LAY, Pose(np.eye(3), np.array([shift_mm, 0.0, 0.0]))))
    line = _refused(_cli("import", bag, "--out", tmp_path / "out"), tmp_path / "out")
    assert line.startswith("error: /tf_static: the transform between ") and said in line
    assert line.endswith("more than 10 m")


@pytest.mark.parametrize(("encoding", "empty"), [("32FC1", np.nan), ("16UC1", 0)])
def test_a_recording_with_no_valid_depth_frame_is_refused(tmp_path, encoding, empty):
    colors = [np.full((48, 64, 3), 120, np.uint8) for _ in range(N)]
    dtype = np.float32 if encoding == "32FC1" else np.uint16
    depths = [np.full((48, 64), empty, dtype) for _ in range(N)]
    bag = write_bag(tmp_path / "bag", colors, depths, KC, depth_encoding=encoding)
    line = _refused(_cli("import", bag, "--out", tmp_path / "out"), tmp_path / "out")
    assert line == ("error: no frames were saved: all 3 frames the source delivered were dropped (its depth aligned "
                    "to colour is empty (no pixel has depth))")


def test_a_frame_with_empty_depth_is_dropped_with_the_reason(tmp_path):
    colors = [np.full((48, 64, 3), 120, np.uint8) for _ in range(N)]
    depths = [np.full((48, 64), 0.61, np.float32) for _ in range(N)]
    depths[1][:] = np.nan
    bag = write_bag(tmp_path / "bag", colors, depths, KC, depth_encoding="32FC1")
    assert _cli("import", bag, "--out", tmp_path / "out").returncode == 0
    rec = json.loads((tmp_path / "out" / "capture.json").read_text())
    assert [f["index"] for f in rec["frames"]] == [0, 2]
    assert [(d["index"], d["reason"]) for d in rec["dropped"]] == [
        (1, "its depth aligned to colour is empty (no pixel has depth)")]
