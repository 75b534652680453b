"""The capture-folder contract: which files each layout consists of, and reading any of them."""

from __future__ import annotations

import json

import numpy as np
import pytest

from depthfix.camera import Intrinsics
from depthfix.capture import capture_files, capture_kind, hash_inputs, read_capture, write_capture
from depthfix.errors import DepthfixError
from depthfix.hashing import sha256_file
from depthfix.pose import Pose, Truth
from depthfix.sequence import CaptureInfo, Frame, SequenceWriter, read_sequence

K = Intrinsics(width=8, height=6, fx=500.0, fy=500.0, ppx=3.5, ppy=2.5, depth_scale=0.0001)


def _frame(folder, depth_mm=600.0, truth=None):
    folder.mkdir(parents=True)
    write_capture(folder, np.full((6, 8), 128, np.uint8), np.full((6, 8), depth_mm), K, truth)
    return folder


def _sequence(folder, n=3):
    folder.mkdir(parents=True)
    w = SequenceWriter(folder, K, CaptureInfo(source={"kind": "test"}))
    for i in range(n):
        w.add(Frame(np.full((6, 8), i, np.uint8), np.full((6, 8), 6000 + i, np.uint16), timestamp_s=i / 30, index=i))
    w.close()
    return folder


def _published(folder):
    folder.mkdir(parents=True)
    (folder / "1.png").write_bytes((_frame(folder / "src") / "color.png").read_bytes())
    (folder / "1.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
                                   b"property float z\nend_header\n0 0 0.6\n")
    (folder / "camera_matrix.json").write_text(json.dumps({"fx": 500, "fy": 500, "ppx": 3.5, "ppy": 2.5}))
    return folder


def test_each_layout_names_exactly_its_files(tmp_path):
    truth = Truth(Pose.identity(), {"seed": 3})
    frame = capture_files(_frame(tmp_path / "f", truth=truth))
    assert frame.kind == "frame" and sorted(frame.files) == ["color.png", "depth.png", "intrinsics.json", "truth.json"]
    seq = capture_files(_sequence(tmp_path / "s"))
    assert seq.kind == "sequence" and seq.frames == ("000000", "000001", "000002")
    assert sorted(seq.files) == ["capture.json", *[f"frames/00000{i}/{n}" for i in range(3)
                                                   for n in ("color.png", "depth.png")], "intrinsics.json"]
    one = capture_files(tmp_path / "s", frame=1)
    assert sorted(one.files) == ["capture.json", "frames/000001/color.png", "frames/000001/depth.png",
                                 "intrinsics.json"] and one.frame == "000001"
    pub = capture_files(_published(tmp_path / "p"))
    assert pub.kind == "published" and {k: v.name for k, v in pub.files.items()} == {
        "image": "1.png", "ply": "1.ply", "intrinsics": "camera_matrix.json"}
    assert [capture_kind(tmp_path / n) for n in ("f", "s", "p", "p/src")] == ["frame", "sequence", "published",
                                                                              "frame"]
    assert capture_kind(tmp_path) is None


def test_input_hashes_are_sha256_of_each_file(tmp_path):
    found = capture_files(_frame(tmp_path / "f"))
    rec = hash_inputs(found.files)
    assert rec["depth.png"]["sha256"] == sha256_file(tmp_path / "f" / "depth.png")
    assert rec["color.png"]["path"] == str((tmp_path / "f" / "color.png").resolve())


def test_hashing_given_up_leaves_the_files_not_yet_hashed_out(tmp_path):
    """A sequence's files are hashed in a thread of their own; once its evaluation is given up, so is the rest."""
    import hashlib
    import threading

    found = capture_files(_frame(tmp_path / "f"))
    stop = threading.Event()
    whole = hash_inputs(found.files, stop)
    assert sorted(whole) == sorted(found.files)
    assert whole["depth.png"]["sha256"] == hashlib.sha256((tmp_path / "f" / "depth.png").read_bytes()).hexdigest()
    stop.set()
    assert hash_inputs(found.files, stop) == {}


def test_read_capture_reads_any_layout(tmp_path):
    np.testing.assert_allclose(read_capture(_frame(tmp_path / "f", 612.3)).depth_mm, 612.3)
    _sequence(tmp_path / "s")
    cap = read_capture(tmp_path / "s", frame=2)
    np.testing.assert_allclose(cap.depth_mm, 600.2)
    assert cap.timestamp_s == pytest.approx(2 / 30)
    np.testing.assert_allclose(read_capture(tmp_path / "s").depth_mm, 600.0)  # frame 0 by default
    assert read_capture(_published(tmp_path / "p")).points_mm.tolist() == [[0.0, 0.0, pytest.approx(600.0)]]


@pytest.mark.parametrize(("make", "arg", "frame", "message"), [
    ("frame", "f/color.png", None, r"(?s)is a file of the capture .*hint: pass the capture folder"),
    ("frame", "f", 0, r"--frame 0: .* is a single-frame capture"),
    ("sequence", "s", 3, r"--frame 3 is outside the sequence .* which has 3 frames"),
    ("sequence", "s", -1, r"--frame -1 is outside"),
    ("sequence", "s/frames/000000/depth.png", None, r"is not a capture"),
    ("none", "missing", None, r"capture .*missing not found"),
])
def test_mistakes_name_the_folder_and_the_fix(tmp_path, make, arg, frame, message):
    if make == "frame":
        _frame(tmp_path / "f")
    elif make == "sequence":
        _sequence(tmp_path / "s")
    with pytest.raises(DepthfixError, match=message):
        capture_files(tmp_path / arg, frame=frame)


def test_a_sequence_frame_that_lost_a_file_is_named(tmp_path):
    _sequence(tmp_path / "s")
    (tmp_path / "s" / "frames" / "000001" / "depth.png").unlink()
    with pytest.raises(DepthfixError, match=r"frame 000001 lacks depth\.png"):
        capture_files(tmp_path / "s")


_WRITERS = {"frame": _frame, "sequence": _sequence, "published": _published}


def test_every_registered_layout_sniffs_its_own_captures_only_and_reads_them(tmp_path):
    # planted: one capture of each layout written by the test; each layout's entry claims its own
    # folder alone, and its reader gives the planted pixels
    from depthfix.capture import LAYOUTS

    assert {entry.name for entry in LAYOUTS} == set(_WRITERS)
    folders = {name: write(tmp_path / name) for name, write in _WRITERS.items()}
    for entry in LAYOUTS:
        claimed = [n for n, f in folders.items() if entry.sniff(f, {p.name for p in f.iterdir() if p.is_file()})]
        assert claimed == [entry.name]
        cap = entry.reader(entry.files(folders[entry.name]), None)
        assert cap.intrinsics.width == 8 and cap.intrinsics.height == 6
        if entry.name == "published":
            np.testing.assert_allclose(cap.points_mm, [[0.0, 0.0, 600.0]])
        else:  # frame: 600 mm everywhere; sequence frame 0: 6000 units of 0.1 mm
            np.testing.assert_allclose(cap.depth_mm, 600.0)


def test_evaluate_finds_the_layout_once(tmp_path, monkeypatch, capture_dir, vertical_cylinders_bundle):
    # issue 19: one evaluation sniffed the capture folder seven times; now load() finds it once
    import depthfix.capture as capture
    from depthfix.evaluator import evaluate

    folder = capture_dir("vertical-cylinders")
    calls = []
    real = capture.capture_kind
    monkeypatch.setattr(capture, "capture_kind", lambda *a, **k: calls.append(a[0]) or real(*a, **k))
    result = evaluate(folder, vertical_cylinders_bundle)
    assert calls == [folder] and sorted(result.inputs) == ["color.png", "depth.png", "fixture.json",
                                                               "intrinsics.json", "truth.json"]


@pytest.mark.parametrize("units, scale", [
    ([0, 499, 500, 500, 501], 0.0001),  # median exactly 50 mm: the bound is kept
    ([499, 499, 500, 500], 0.0001),  # 49.95 mm: just out
    ([0, 0, 0, 499, 501, 502], 0.0001),  # 50.0 mm from two middle values, zeros ignored
    ([20000, 20000, 20001], 0.001),  # 20 000 mm, the upper bound: kept
    ([19999, 20001, 20001, 20001], 0.001),  # 20 001 mm: out
    ([6000] * 47 + [0], 0.0001),  # far inside: told by counts alone
    ([60000] * 3 + [1] * 2, 0.00001),  # 0.01 mm a unit: a median of 600 mm
])
def test_the_median_depth_rule_is_the_exact_median(tmp_path, units, scale):
    """Oracle: np.median of the non-zero units, scaled, against the documented 50 mm to 20 000 mm."""
    raw = np.zeros(48, np.uint16)
    raw[:len(units)] = units
    raw = raw.reshape(6, 8)
    k = Intrinsics(width=8, height=6, fx=500.0, fy=500.0, ppx=3.5, ppy=2.5, depth_scale=scale)
    folder = tmp_path / "cap"
    folder.mkdir()
    write_capture(folder, np.full((6, 8), 128, np.uint8), raw * (scale * 1000.0), k)
    median_mm = float(np.median(raw[raw > 0])) * scale * 1000.0
    if 50.0 <= median_mm <= 20_000.0:
        assert read_capture(folder).depth_mm.shape == (6, 8)
    else:
        with pytest.raises(DepthfixError, match=f"median depth at {median_mm:.1f} mm"):
            read_capture(folder)


def test_a_sequence_frame_read_raw_is_the_units_written(tmp_path):
    """Oracle: the planted units (6000 + k) and colour (k) of _sequence; frame() is those units times the scale."""
    seq = read_sequence(_sequence(tmp_path / "seq"))
    raw = seq.raw_frame(1)
    assert raw.depth.dtype == np.uint16 and (raw.depth == 6001).all() and (raw.color == 1).all()
    assert raw.timestamp_s == pytest.approx(1 / 30, abs=1e-9) and raw.truth is None
    np.testing.assert_array_equal(seq.frame(1).depth_mm, raw.depth * (K.depth_scale * 1000.0))
    with pytest.raises(DepthfixError, match="frame 3 is outside the sequence"):
        seq.raw_frame(3)
