"""``depthfix import`` on a depthfix sequence folder: selection, exact frames, refusals that write nothing; and
``--frames`` beyond a recording's index (a ROS 2 bag, a RealSense .db3) refused before any frame is decoded."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from depthfix.camera import Intrinsics
from depthfix.cli import main
from depthfix.errors import DepthfixError, ParameterError
from depthfix.sequence import CaptureInfo, Frame, SequenceWriter, read_sequence
from depthfix.sources import Selection, Source, import_recording, list_recording

CLI = Path(sys.executable).with_name("depthfix")
K = Intrinsics(width=16, height=12, fx=20.0, fy=20.0, ppx=7.5, ppy=5.5, depth_scale=0.001)


@pytest.fixture
def recording(tmp_path, rng):
    folder = tmp_path / "rec"
    folder.mkdir()
    w = SequenceWriter(folder, K, CaptureInfo(source={"kind": "test"}, device={"name": "cam", "serial": "9"}))
    depths = rng.integers(1, 65535, (10, 12, 16), dtype=np.uint16)
    for i in range(10):
        w.add(Frame(np.full((12, 16, 3), i, np.uint8), depths[i], timestamp_s=i / 30, index=100 + i))
    w.close()
    return folder, depths


def test_start_every_frames_keep_exactly_those_frames_bit_for_bit(recording, tmp_path):
    folder, depths = recording
    s = import_recording(folder, tmp_path / "out", Selection(frames=3, start=2, every=3))
    assert (s.frames, s.usable) == (3, 9)
    seq = read_sequence(tmp_path / "out")
    assert [f["index"] for f in seq.record["frames"]] == [2, 5, 8]
    for k, src in enumerate([2, 5, 8]):
        raw = cv2.imread(str(tmp_path / "out" / "frames" / f"00000{k}" / "depth.png"), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(raw, depths[src])
    rec = json.loads((tmp_path / "out" / "capture.json").read_text())
    assert rec["selection"] == {"frames": 3, "start": 2, "every": 3}
    assert rec["source"]["original"]["kind"] == "test" and rec["device"]["serial"] == "9"


def test_frames_beyond_the_recording_are_refused_and_nothing_is_written(recording, tmp_path):
    folder, _ = recording
    with pytest.raises(DepthfixError, match=r"--frames 5 is beyond the recording: it holds 10 frames \(10 colour and "
                                            r"10 depth images\), 3 of them from --start 1 every 3"):
        import_recording(folder, tmp_path / "out", Selection(frames=5, start=1, every=3))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec"]


@pytest.mark.parametrize(("kwargs", "param"), [({"frames": 0}, "frames"), ({"start": -1}, "start"),
                                               ({"every": 0}, "every")])
def test_selection_numbers_are_checked(kwargs, param):
    with pytest.raises(ParameterError) as info:
        Selection(**kwargs)
    assert info.value.param == param


def test_the_cli_lists_imports_and_refuses_with_one_error_line(recording, tmp_path):
    folder, _ = recording
    out = subprocess.run([str(CLI), "import", str(folder), "--list"], capture_output=True, encoding="utf-8", check=True)
    assert "depth: depth" in out.stdout and "16x12" in out.stdout
    proc = subprocess.run([str(CLI), "import", str(folder), "--out", str(tmp_path / "o"), "--every", "0"],
                          capture_output=True, encoding="utf-8")
    assert proc.returncode == 2 and proc.stderr == "error: --every 0 must be at least 1\n"
    proc = subprocess.run([str(CLI), "import", str(tmp_path / "nothing.bag"), "--out", str(tmp_path / "o")],
                          capture_output=True, encoding="utf-8")
    assert proc.returncode == 2 and proc.stderr.startswith("error: recording ") and "not found" in proc.stderr
    proc = subprocess.run([str(CLI), "import", str(folder), "--out", str(folder / "inside")], capture_output=True,
                          encoding="utf-8")
    assert proc.returncode == 2 and "lies inside the input folder" in proc.stderr
    assert not (tmp_path / "o").exists() and not (folder / "inside").exists()


def test_a_listing_names_the_chosen_streams(recording):
    listing = list_recording(recording[0])
    assert listing.chosen == {"color": "color", "depth": "depth"}
    assert [s.count for s in listing.streams] == [10, 10]


def _recording_of_five(kind, tmp_path, rng):
    """Five colour and five depth images: a ROS 2 bag (rosbags) or a RealSense .db3 (librealsense's recorder)."""
    if kind == "realsense-db3":
        pytest.importorskip("pyrealsense2")
        import rs_recordings as rsr

        return rsr.write_raw(tmp_path / "raw.db3")  # its fifth frame has timestamp 0: 4 usable
    from ros_recordings import write_bag

    colors = [rng.integers(0, 256, (12, 16, 3), dtype=np.uint8) for _ in range(5)]
    depths = [rng.integers(300, 3000, (12, 16), dtype=np.uint16) for _ in range(5)]
    return write_bag(tmp_path / "rec", colors, depths, K, storage="sqlite3")


@pytest.mark.parametrize("kind", ["ros2-sqlite3", "realsense-db3"])
@pytest.mark.parametrize(("flags", "reachable"), [(["--frames", "80"], 5),
                                                  (["--frames", "3", "--start", "2", "--every", "2"], 2)])
def test_frames_beyond_the_index_are_refused_before_any_frame_is_decoded(kind, flags, reachable, tmp_path, rng,
                                                                         monkeypatch, capsys):
    rec = _recording_of_five(kind, tmp_path, rng)
    decoded = []
    frames = Source.frames

    def spy(self):
        decoded.append(self.kind)
        yield from frames(self)

    monkeypatch.setattr(Source, "frames", spy)
    assert main(["import", str(rec), "--out", str(tmp_path / "seq"), *flags]) == 2
    errors = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error: ")]
    start, every = (flags[3], flags[5]) if len(flags) > 2 else ("0", "1")
    assert errors == [f"error: --frames {flags[1]} is beyond the recording: it holds 5 frames (5 colour and 5 depth "
                      f"images), {reachable} of them from --start {start} every {every}"]
    assert decoded == [] and not (tmp_path / "seq").exists()
    # within the index, the frames are decoded (the spy sees them) and what was usable decides
    assert main(["import", str(rec), "--out", str(tmp_path / "seq"), "--frames", "4"]) == 0
    assert decoded == [kind] and len(read_sequence(tmp_path / "seq")) == 4
    if kind == "realsense-db3":  # 5 in the index, 4 usable: refused after decoding, naming the usable count
        assert main(["import", str(rec), "--out", str(tmp_path / "five"), "--frames", "5"]) == 2
        assert "error: --frames 5 is beyond the recording: it has 4 usable frames, 4 of them from --start 0 every 1" \
            in capsys.readouterr().err
        assert not (tmp_path / "five").exists()
