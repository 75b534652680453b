"""Recordings that cannot be read say what was seen: the encoding, the empty topic, the damage, the calibration.

Each bag is a genuine one written at test time by rosbags (:mod:`ros_recordings`); each refusal is one
``error:`` line (a hint may follow on its own line), exit 2, no traceback and nothing written.
"""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
import ros_recordings as rr
from ros_recordings import Layout, write_bag

from depthfix.camera import Intrinsics

K = Intrinsics(width=64, height=48, fx=60.0, fy=60.0, ppx=31.5, ppy=23.5, depth_scale=0.001)
INFRA = Layout("/camera/camera/infra1/image_rect_raw", "/camera/camera/depth/image_rect_raw",
               "/camera/camera/depth/image_rect_raw", "camera_infra1_optical_frame", "camera_infra1_optical_frame",
               "camera_link", "mono8")
"""realsense-ros's infrared stream with depth in the same optical frame (the D4xx's depth is the left imager's)."""


def _frames(n: int = 3):
    colors = [np.full((48, 64, 3), 90 + 10 * i, np.uint8) for i in range(n)]
    depths = [np.full((48, 64), 600 + i, np.uint16) for i in range(n)]
    return colors, depths


def _cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "depthfix.cli", *map(str, args)], capture_output=True,
                          encoding="utf-8", timeout=120)


def _refused(p: subprocess.CompletedProcess, out=None) -> str:
    """The one ``error:`` line of a refusal (exit 2, no traceback, nothing written at ``out``)."""
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip() and not ln.startswith("import: ")]
    assert lines[0].startswith("error: ") and "Traceback" not in p.stderr, p.stderr
    assert [ln for ln in lines if not ln.startswith(("  - ", "  hint: "))] == lines[:1], p.stderr
    assert out is None or not out.exists()
    return lines[0]


@pytest.mark.parametrize(("storage", "encoding"), [("sqlite3", "16SC1"), ("ros1", "64FC1")])
def test_an_unknown_depth_encoding_is_named(tmp_path, storage, encoding):
    colors, depths = _frames()
    raw = [d.astype(np.int16 if encoding == "16SC1" else np.float64) for d in depths]
    bag = write_bag(tmp_path / ("b.bag" if storage == "ros1" else "b"), colors, raw, K, storage=storage,
                    depth_encoding=encoding)
    line = _refused(_cli("import", bag, "--out", tmp_path / "out"), tmp_path / "out")
    assert line == ("error: the bag has no depth image topic depthfix reads: "
                    f"/camera/camera/aligned_depth_to_color/image_raw has encoding '{encoding}'")
    listed = _cli("import", bag, "--list").stdout
    assert f"note: {line[len('error: '):]}" in listed


@pytest.mark.parametrize("storage", ["sqlite3", "ros1"])
def test_image_topics_with_no_messages_say_so(tmp_path, storage):
    bag = write_bag(tmp_path / ("b.bag" if storage == "ros1" else "b"), [], [], K, storage=storage)
    line = _refused(_cli("import", bag, "--out", tmp_path / "out"), tmp_path / "out")
    assert line == ("error: the bag has no colour image topic with messages: "
                    "/camera/camera/aligned_depth_to_color/image_raw, /camera/camera/color/image_raw hold 0 messages")


def _damage_messages_table(db3, pagetype: str) -> None:
    """Overwrite the first 12 bytes of the ``messages`` table's first page of ``pagetype`` (SQLite's dbstat names it).

    ``internal``: a b-tree page header; ``overflow``: the next-page pointer and the first bytes of a frame's data.
    """
    with sqlite3.connect(f"file:{db3}?mode=ro&immutable=1", uri=True) as con:
        pages = con.execute("select pageno from dbstat where name = 'messages' and pagetype = ? order by pageno",
                            (pagetype,)).fetchall()
    data = bytearray(db3.read_bytes())
    size = int.from_bytes(data[16:18], "big")
    at = (pages[0][0] - 1) * size
    data[at:at + 12] = b"\x55" * 12  # 0x55 is no page type and no page number in the file
    db3.write_bytes(bytes(data))


def _assert_corrupt(db3, paths, tmp_path) -> None:
    try:  # the oracle: SQLite itself
        with sqlite3.connect(f"file:{db3}?mode=ro&immutable=1", uri=True) as con:
            assert con.execute("pragma integrity_check").fetchall() != [("ok",)]
    except sqlite3.DatabaseError as exc:
        assert "malformed" in str(exc)
    before = sorted((p.name, p.read_bytes()) for p in db3.parent.iterdir())
    for path in paths:
        line = _refused(_cli("import", path, "--out", tmp_path / "out"), tmp_path / "out")
        assert line.startswith(f"error: recording {db3} is truncated or corrupt: SQLite's integrity check reports")
        assert "no frames were saved" not in line and len(line) < 500
        assert _refused(_cli("import", path, "--list")) == line
    assert sorted((p.name, p.read_bytes()) for p in db3.parent.iterdir()) == before  # no journal, no change


def test_a_damaged_ros2_db3_is_called_corrupt(tmp_path):
    colors, depths = _frames()
    folder = write_bag(tmp_path / "b", colors, depths, K)
    (db3,) = folder.glob("*.db3")
    _damage_messages_table(db3, "leaf")
    _assert_corrupt(db3, (folder, db3), tmp_path)


def test_a_damaged_realsense_db3_is_called_corrupt_not_empty(tmp_path):
    pytest.importorskip("pyrealsense2")
    import rs_recordings as rsr

    (tmp_path / "rec").mkdir()
    db3 = rsr.write_raw(tmp_path / "rec" / "raw.db3", n=3, zero_timestamp=None)
    _damage_messages_table(db3, "overflow")  # before the check: 3 frames written, exit 0, from damaged data
    _assert_corrupt(db3, (db3,), tmp_path)


@pytest.mark.parametrize("text", ["rosbag2_bagfile_information:\n  version: [9\n  foo: }\n",
                                  "rosbag2_bagfile_information:\n\tversion: 9\n"])
def test_a_broken_metadata_yaml_is_one_error_line(tmp_path, text):
    colors, depths = _frames()
    folder = write_bag(tmp_path / "b", colors, depths, K)
    (folder / "metadata.yaml").write_text(text)
    for args in (("--out", tmp_path / "out"), ("--list",)):
        line = _refused(_cli("import", folder, *args), tmp_path / "out")
        assert line.startswith(f"error: cannot read the bag {folder}: Could not load YAML from ")
        assert " at line " in line and ", column " in line


@pytest.mark.parametrize(("field", "value", "problem"), [
    ("k", [60.0, 0, 500.0, 0, 60.0, 23.5, 0, 0, 1], "ppx = 500 must be between -0.5 and 63.5"),
    ("width", 0, "width = 0 must be between 1 and"),
])
def test_a_bad_camera_info_names_the_topic_not_an_intrinsics_file(tmp_path, field, value, problem):
    def mutate(topic, i, msg):
        if topic == "/camera/camera/color/camera_info":
            setattr(msg, field, np.asarray(value, float) if isinstance(value, list) else value)
        return msg

    colors, depths = _frames()
    bag = write_bag(tmp_path / "b", colors, depths, K, mutate=mutate)
    p = _cli("import", bag, "--out", tmp_path / "out")
    line = _refused(p, tmp_path / "out")
    assert line == "error: /camera/camera/color/camera_info holds an invalid calibration (K, D, width, height)"
    assert problem in p.stderr and "intrinsics file" not in p.stderr and "camera_info" in p.stderr.split("hint:")[1]


@pytest.mark.parametrize("storage", ["sqlite3", "ros1"])
def test_an_infrared_stream_is_listed_as_infrared_and_still_read(tmp_path, monkeypatch, storage):
    monkeypatch.setitem(rr.LAYOUTS, "infra", INFRA)
    colors, depths = _frames()
    bag = write_bag(tmp_path / ("b.bag" if storage == "ros1" else "b"), [c[..., 0] for c in colors], depths, K,
                    storage=storage, layout="infra")
    listed = _cli("import", bag, "--list").stdout
    row = next(ln for ln in listed.splitlines() if ln.startswith(INFRA.color + " "))
    assert row.split()[1:3] == ["infrared", "mono8"] and row.endswith("<- color")
    assert _cli("import", bag, "--out", tmp_path / "out").returncode == 0
    streams = json.loads((tmp_path / "out" / "capture.json").read_text())["streams"]
    assert [(s["name"], s["kind"]) for s in streams] == [(INFRA.color, "infrared"), (INFRA.depth_aligned, "depth")]
    # a colour topic of the same encoding stays colour
    plain = write_bag(tmp_path / ("c.bag" if storage == "ros1" else "c"), [c[..., 0] for c in colors], depths,
                      K, storage=storage, color_encoding="mono8")
    row = next(ln for ln in _cli("import", plain, "--list").stdout.splitlines()
               if ln.startswith("/camera/camera/color/image_raw "))
    assert row.split()[1:3] == ["color", "mono8"]


@pytest.mark.parametrize(("change", "problem"), [({"ppx": 500.0}, "ppx = 500 must be between"),
                                                 ({"fx": 0.0}, "fx = 0 must be between")])
def test_a_realsense_recording_with_a_bad_calibration_says_so(tmp_path, change, problem):
    """Read with rosbags alone (the reader without pyrealsense2) and with pyrealsense2: the camera's, not a file's."""
    pytest.importorskip("pyrealsense2")
    import rs_recordings as rsr

    from depthfix.errors import DepthfixError
    from depthfix.sources import rsbag

    depths, colors = rsr.raw_frames(2)
    spec = replace(rsr.RAW_SPEC, **change)
    (tmp_path / "rec").mkdir()
    path = rsr.write_recording(tmp_path / "rec" / "bad.db3", depths=depths, colors=colors, depth_spec=spec,
                               color_spec=spec, depth_units=rsr.RAW_UNITS, timestamps_ms=[1000.0, 1033.3])
    with pytest.raises(DepthfixError, match=r"the Depth_0 stream's recorded calibration is invalid") as err:
        rsbag.open_recording(path).close()
    assert any(problem in p for p in err.value.problems) and "intrinsics file" not in str(err.value)
    p = _cli("import", path, "--out", tmp_path / "out")  # pyrealsense2's reader
    assert _refused(p, tmp_path / "out") == "error: the Depth_0 stream's recorded calibration is invalid"
    assert problem in p.stderr and "intrinsics file" not in p.stderr
