"""Sequence captures: written frame by frame, read back exactly, with their capture.json record."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from depthfix.atomic import atomic_directory
from depthfix.camera import Intrinsics
from depthfix.errors import DepthfixError
from depthfix.sequence import CAPTURE_SCHEMA, CaptureInfo, Dropped, Frame, SequenceWriter, frame_name, read_sequence

K = Intrinsics(width=64, height=48, fx=60.0, fy=60.0, ppx=31.5, ppy=23.5, depth_scale=0.00012345)
INFO = CaptureInfo(source={"kind": "test", "file": "x.bag"},
                   device={"name": "Intel RealSense D415", "serial": "123", "firmware": "5.16", "sdk": "2.59"},
                   streams=({"name": "depth", "width": 64, "height": 48, "fps": 30, "format": "z16"},),
                   options={"depth": {"visual_preset": "Default", "laser_power": 150.0}},
                   filters=({"name": "spatial", "options": {"alpha": 0.5}},), alignment={"method": "rs.align"})


def test_frames_come_back_exactly_and_the_record_says_how_they_were_taken(tmp_path, rng):
    colors = rng.integers(0, 255, (4, 48, 64, 3), dtype=np.uint8)
    depths = rng.integers(0, 65535, (4, 48, 64), dtype=np.uint16)
    with atomic_directory(tmp_path / "seq") as tmp:
        w = SequenceWriter(tmp, K, INFO, selection={"start": 1, "every": 2, "frames": 4})
        for i in range(4):
            w.add(Frame(colors[i], depths[i], timestamp_s=1.5 + i / 15, index=1 + 2 * i, metadata={"exposure": 33}))
        w.drop(Dropped(index=0, timestamp_s=0.0, reason="timestamp 0"))
        w.close()
    seq = read_sequence(tmp_path / "seq")
    assert len(seq) == 4 and seq.intrinsics == K
    for i, cap in enumerate(seq):
        np.testing.assert_array_equal(cap.color, colors[i])
        # an independent reader of the raw units: OpenCV on the file
        raw = cv2.imread(str(tmp_path / "seq" / "frames" / f"00000{i}" / "depth.png"), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(raw, depths[i])
        np.testing.assert_allclose(cap.depth_mm, np.where(depths[i] > 0, depths[i] * 0.12345, np.nan), rtol=1e-12)
        assert cap.timestamp_s == pytest.approx(1.5 + i / 15)
    rec = json.loads((tmp_path / "seq" / "capture.json").read_text())
    assert rec["schema"] == CAPTURE_SCHEMA and rec["depth_scale"] == 0.00012345
    assert rec["device"]["serial"] == "123" and rec["options"]["depth"]["laser_power"] == 150.0
    assert rec["filters"] == [{"name": "spatial", "options": {"alpha": 0.5}}]
    assert [f["index"] for f in rec["frames"]] == [1, 3, 5, 7] and rec["frames"][2]["exposure"] == 33
    assert rec["dropped"] == [{"index": 0, "timestamp_s": 0.0, "reason": "timestamp 0"}]
    assert rec["selection"] == {"start": 1, "every": 2, "frames": 4}
    assert seq.info.alignment == {"method": "rs.align"}


def test_an_empty_or_mis_sized_sequence_is_refused_and_nothing_is_left(tmp_path):
    with pytest.raises(DepthfixError, match="no frames were saved"), atomic_directory(tmp_path / "seq") as tmp:
        w = SequenceWriter(tmp, K, INFO)
        w.drop(Dropped(3, 0.1, "no depth within half a frame period"))
        w.close()
    assert not (tmp_path / "seq").exists() and list(tmp_path.iterdir()) == []
    with pytest.raises(DepthfixError, match="is 32x24 but the intrinsics say 64x48"):
        SequenceWriter(tmp_path / "x", K, INFO).add(Frame(np.zeros((24, 32), np.uint8), np.zeros((24, 32), np.uint16)))


def test_a_capture_json_of_another_schema_is_refused(tmp_path):
    with atomic_directory(tmp_path / "seq") as tmp:
        w = SequenceWriter(tmp, K, INFO)
        w.add(Frame(np.zeros((48, 64), np.uint8), np.ones((48, 64), np.uint16) * 5000))
        w.close()
    path = tmp_path / "seq" / "capture.json"
    path.write_text(json.dumps({"schema": "other/9"}))
    with pytest.raises(DepthfixError, match=r"is not a depthfix\.capture/1 record"):
        read_sequence(tmp_path / "seq")
    path.write_text("[1, 2")
    with pytest.raises(DepthfixError, match="cannot read capture record"):
        read_sequence(tmp_path / "seq")


def _sequence(tmp_path, n=3):
    with atomic_directory(tmp_path / "seq") as tmp:
        w = SequenceWriter(tmp, K, INFO)
        for i in range(n):
            w.add(Frame(np.zeros((48, 64), np.uint8), np.full((48, 64), 5000 + i, np.uint16), timestamp_s=10.0 + i,
                        index=7 + i))
        w.close()
    return tmp_path / "seq", json.loads((tmp_path / "seq" / "capture.json").read_text())


def _rewrite(seq, record):
    (seq / "capture.json").write_text(json.dumps(record))  # json writes NaN as the literal NaN, as a hand edit may


@pytest.mark.parametrize(("key", "value", "said"), [
    ("depth_scale", float("nan"), "depth_scale must be a positive finite number of metres per unit, not nan"),
    ("depth_scale", -0.001, "depth_scale must be a positive finite number of metres per unit, not -0.001"),
    ("depth_scale", "0.001", "depth_scale must be a positive finite number of metres per unit, not '0.001'"),
    ("frames", "lots", "frames must be a list, not str"),
    ("device", [], "device must be an object, not list"),
])
def test_a_malformed_capture_json_is_refused_naming_the_key(tmp_path, key, value, said):
    seq, rec = _sequence(tmp_path)
    _rewrite(seq, {**rec, key: value})
    with pytest.raises(DepthfixError, match=r"capture\.json is malformed") as err:
        read_sequence(seq)
    assert said in err.value.problems


def test_duplicate_names_a_million_frames_and_bad_stamps_are_refused(tmp_path):
    seq, rec = _sequence(tmp_path)
    frames = rec["frames"]
    _rewrite(seq, {**rec, "frames": [frames[0], frames[1], frames[1]]})
    with pytest.raises(DepthfixError, match="malformed") as err:
        read_sequence(seq)
    assert err.value.problems == ["frames names 000001 more than once"]
    _rewrite(seq, {**rec, "frames": [{"name": frame_name(i), "index": i, "timestamp_s": i / 30}
                                     for i in range(1_000_000)]})
    with pytest.raises(DepthfixError, match="malformed") as err:
        read_sequence(seq)
    assert err.value.problems == ["frames lists 1,000,000 frames; a sequence holds at most 100,000"]
    _rewrite(seq, {**rec, "frames": [{**frames[0], "timestamp_s": float("inf")}, {**frames[1], "name": "../x"},
                                     {**frames[2], "index": -3}]})
    with pytest.raises(DepthfixError, match="malformed") as err:
        read_sequence(seq)
    assert err.value.problems == ["frames[0].timestamp_s must be a finite number of seconds or null, not inf",
                                  "frames[1].name must be a frame folder name of digits (000000), not '../x'",
                                  "frames[2].index must be a whole number of 0 or more or null, not -3"]


def test_frames_missing_from_disk_or_from_the_record_are_noted_and_keep_their_own_timestamps(tmp_path):
    import shutil

    seq, rec = _sequence(tmp_path, n=4)
    shutil.rmtree(seq / "frames" / "000001")
    s = read_sequence(seq)
    assert s.names == ("000000", "000002", "000003")
    assert s.notes == ("capture.json lists 4 frames but 1 of them are not on disk (frames/000001): the 3 frames "
                       "found are evaluated",)
    # each frame keeps the timestamp recorded under its own name, not its neighbour's
    assert [s.timestamp_s(k) for k in range(3)] == [10.0, 12.0, 13.0]
    assert [float(c.depth_mm[0, 0]) for c in s] == pytest.approx([5000 * 0.12345, 5002 * 0.12345, 5003 * 0.12345])
    _rewrite(seq, {**rec, "frames": rec["frames"][:2]})
    s = read_sequence(seq)
    assert s.notes == ("capture.json lists 2 frames but 1 of them are not on disk (frames/000001): the 3 frames "
                       "found are evaluated",
                       "2 frame folders are not listed in capture.json (frames/000002, frames/000003): they have no "
                       "recorded timestamp")
    assert [s.timestamp_s(k) for k in range(3)] == [10.0, None, None]


def test_a_depth_scale_unlike_the_intrinsics_is_refused_unless_one_is_given(tmp_path):
    seq, rec = _sequence(tmp_path)
    _rewrite(seq, {**rec, "depth_scale": 0.001})
    with pytest.raises(DepthfixError, match=r"capture.json records depth_scale 0.001 m per unit but intrinsics.json "
                                            r"says 0.00012345; every depth would be scaled by one of them"):
        read_sequence(seq)
    s = read_sequence(seq, depth_scale=0.0001)
    assert s.intrinsics.depth_scale == 0.0001
    assert s.notes == ("capture.json records depth_scale 0.001 m per unit but intrinsics.json says 0.00012345; the "
                       "depth_scale given, 0.0001, is used",)
    assert float(s.frame(0).depth_mm[0, 0]) == pytest.approx(500.0)


def test_evaluate_refuses_a_malformed_record_in_one_error_line_and_carries_the_notes(tmp_path, capsys,
                                                                                      vertical_cylinders_bundle):
    import shutil

    from depthfix.cli import main
    from depthfix.evaluator import load

    seq, rec = _sequence(tmp_path, n=3)
    shutil.rmtree(seq / "frames" / "000002")
    assert load(seq, vertical_cylinders_bundle).notes == (
        "capture.json lists 3 frames but 1 of them are not on disk (frames/000002): the 2 frames found are evaluated",)
    for bad in ({**rec, "depth_scale": float("nan")}, {**rec, "frames": "lots"}):
        _rewrite(seq, bad)
        assert main(["evaluate", str(seq), "--fixture", str(vertical_cylinders_bundle),
                     "--out", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"error: {seq / 'capture.json'} is malformed (1 problem)")
        assert not (tmp_path / "out").exists()
