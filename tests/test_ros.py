"""ROS 1 / ROS 2 bags (depthfix.sources.ros) on genuine bags written by rosbags at test time."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest
from ros_recordings import LAYOUTS, compressed_depth_png, plane_depth, tilt, write_bag

from depthfix.camera import Intrinsics
from depthfix.pose import Pose
from depthfix.sequence import read_sequence
from depthfix.sources import import_recording, list_recording, open_recording
from depthfix.sources.align.rosalign import pair_stamps

KC = Intrinsics(64, 48, 60.123456789, 61.0, 31.7, 23.2, depth_scale=0.001)
KD = Intrinsics(56, 40, 50.5, 50.25, 27.5, 19.5, depth_scale=0.001)
CFD = Pose(np.eye(3), np.array([15.0, 0.2, -0.3]))
FLOAT32_REL = 1e-7  # intrinsics are float64 in CameraInfo: they must come back to float32 precision at least
N = 4


def _name(storage: str) -> str:
    return "rec.bag" if storage == "ros1" else "rec"


def _frames(rng, n=N, size=(48, 64)):
    colors = [rng.integers(0, 256, (*size, 3), dtype=np.uint8) for _ in range(n)]
    depths = [rng.integers(300, 3000, size, dtype=np.uint16) for _ in range(n)]
    depths[0][0, :5] = 0  # no-data pixels stay no data
    return colors, depths


@pytest.mark.parametrize("storage", ["sqlite3", "mcap", "ros1"])
@pytest.mark.parametrize("layout", ["realsense", "orbbec"])
def test_raw_frames_come_back_exactly(tmp_path, rng, storage, layout):
    colors, depths = _frames(rng)
    bag = write_bag(tmp_path / _name(storage), colors, depths, KC, storage=storage, layout=layout)
    with open_recording(bag) as src:
        frames = list(src.frames())
        k = src.intrinsics
        assert src.info.source["topics"] == {"color": LAYOUTS[layout].color, "depth": LAYOUTS[layout].depth_aligned}
        assert src.info.alignment["method"] == "none"
    assert len(frames) == N
    for f, c, d in zip(frames, colors, depths, strict=True):
        np.testing.assert_array_equal(f.color, c)
        np.testing.assert_array_equal(f.depth, d)
    for name in ("fx", "fy", "ppx", "ppy"):
        np.testing.assert_allclose(getattr(k, name), getattr(KC, name), rtol=FLOAT32_REL)
    assert k.depth_scale == 0.001
    assert [f.timestamp_s for f in frames] == pytest.approx([1_700_000_000 + i / 30 for i in range(N)], abs=1e-6)


def test_zed_float_depth_and_bgra(tmp_path, rng):
    colors, _ = _frames(rng)
    metres = [rng.uniform(0.3, 2.0, (48, 64)).astype(np.float32) for _ in range(N)]
    metres[0][0, 0] = np.nan  # ZED marks no data with NaN
    metres[0][0, 1] = 9.0  # beyond what 0.1 mm units hold in 16 bits
    bag = write_bag(tmp_path / "zed", colors, metres, KC, storage="mcap", layout="zed", depth_encoding="32FC1")
    with open_recording(bag) as src:
        frames = list(src.frames())
        assert src.intrinsics.depth_scale == 0.0001
        assert src.info.source["encodings"] == {"color": "bgra8", "depth": "32FC1"}
    np.testing.assert_array_equal(frames[1].color, colors[1])
    exact = np.rint(np.nan_to_num(metres[0]).astype(np.float64) / 1e-4)
    expect = np.where(np.isfinite(metres[0]) & (metres[0] < 6.5535), exact, 0)
    np.testing.assert_array_equal(frames[0].depth, expect.astype(np.uint16))


@pytest.mark.parametrize("storage", ["sqlite3", "ros1"])
def test_compressed_topics(tmp_path, rng, storage):
    colors, depths = _frames(rng, 3)
    bag = write_bag(tmp_path / _name(storage), colors, depths, KC, storage=storage, compressed=True)
    with open_recording(bag) as src:
        frames = list(src.frames())
        assert src.info.source["topics"]["depth"].endswith("/compressedDepth")
    # The JPEGs as stored in the bag, read back by rosbags itself and decoded by OpenCV: the oracle.
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as r:
        conns = [c for c in r.connections if c.topic.endswith("/compressed")]
        jpegs = [bytes(r.deserialize(raw, c.msgtype).data) for c, _, raw in r.messages(connections=conns)]
    for f, jpg, d in zip(frames, jpegs, depths, strict=True):
        bgr = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(f.color, bgr[..., ::-1])
        np.testing.assert_array_equal(f.depth, d)  # compressedDepth png is lossless for 16UC1


def test_compressed_float_depth_inverse_quantisation():
    from depthfix.sources.rosmessages import decode_depth_bytes

    z = np.linspace(0.3, 2.0, 64 * 48, dtype=np.float32).reshape(48, 64)
    data = compressed_depth_png(z, "32FC1")
    out, scale, beyond = decode_depth_bytes(data, "32FC1; compressedDepth png")
    # One inverse-depth step at z is z^2 / A (A = 100 * 101 for the default quantisation of 100).
    step_m = z.astype(float) ** 2 / (100.0 * 101.0)
    assert scale == 1e-4 and beyond == 0
    assert np.all(np.abs(out * 1e-4 - z) <= step_m + 0.5e-4 + 1e-7)


def _plane_bag(tmp_path, storage, compressed, normal, layout="realsense", pose=CFD):
    zd = plane_depth(KD, normal, 600.0)
    depths = [np.rint(zd).astype(np.uint16)] * 3
    colors = [np.full((48, 64, 3), 128, np.uint8)] * 3
    bag = write_bag(tmp_path / _name(storage), colors, depths, KC, depth_k=KD, color_from_depth=pose,
                    storage=storage, compressed=compressed, layout=layout)
    n_c = pose.R_camera_from_fixture @ normal
    return bag, plane_depth(KC, n_c, 600.0 + n_c @ pose.t_camera_from_fixture_mm)


@pytest.mark.parametrize(("storage", "compressed"), [("mcap", False), ("sqlite3", True), ("ros1", False)])
@pytest.mark.parametrize("angles", [(0, 0), (15, 25)])
def test_unaligned_depth_is_aligned_through_tf(tmp_path, storage, compressed, angles):
    from scipy.spatial.transform import Rotation

    pose = Pose(Rotation.from_euler("xyz", [0.5, -1.0, 0.3], degrees=True).as_matrix(), CFD.t_camera_from_fixture_mm)
    bag, truth = _plane_bag(tmp_path, storage, compressed, tilt(*angles), pose=pose)
    with open_recording(bag) as src:
        frames = list(src.frames())
        rec = src.info.alignment
        unit_mm = src.intrinsics.depth_scale * 1000.0
    assert unit_mm == 0.1  # aligned depth keeps 0.1 mm, so the alignment's correction is not rounded to 1 mm again
    assert rec["tf_path"][0] == "camera_depth_optical_frame" and rec["tf_path"][-1] == "camera_color_optical_frame"
    np.testing.assert_allclose(rec["R_color_from_depth"], pose.R_camera_from_fixture, atol=1e-9)
    np.testing.assert_allclose(rec["t_color_from_depth_mm"], pose.t_camera_from_fixture_mm, atol=1e-9)
    got = frames[0].depth * unit_mm
    valid = got > 0
    assert valid.mean() > 0.8
    # 1 mm depth units in, 0.1 mm out: the input's and the output's rounding, and the neighbours' in the slope.
    quantisation_mm = 0.55 + (0.25 if angles != (0, 0) else 0.0)
    assert np.abs(got[valid] - truth[valid]).max() <= quantisation_mm


def test_pairing_by_stamp_records_what_was_dropped(tmp_path, rng):
    colors, depths = _frames(rng, 5)
    offsets = [0, 2_000_000, 20_000_000, -1_000_000, 0]  # frame 2's depth is 20 ms late: beyond 16.7 ms
    bag = write_bag(tmp_path / "rec", colors, depths, KC, depth_offsets_ns=offsets)
    with open_recording(bag) as src:
        frames = list(src.frames())
        dropped = list(src.dropped)
    assert [f.index for f in frames] == [0, 1, 3, 4]
    np.testing.assert_array_equal(frames[2].depth, depths[3])
    assert frames[1].metadata["depth_stamp_ns"] - frames[1].metadata["color_stamp_ns"] == 2_000_000
    reasons = {(d.index, d.reason.split(" (")[0]) for d in dropped}
    assert (2, "no depth frame within half a frame period") in reasons
    assert any(d.index is None and "depth message 2" in d.reason for d in dropped)


def test_pair_stamps_one_depth_per_colour():
    pairs, dropped = pair_stamps([100, 133, 166], [134])
    assert pairs == [(1, 0)]
    assert {d[0] for d in dropped} == {0, 2}


def test_parameters_and_listing(tmp_path, rng):
    colors, depths = _frames(rng, 3)
    params = {"depth_module.visual_preset": 3, "align_depth.enable": True, "depth_module.exposure": 8500.0,
              "depth_module.depth_units": 0.0001}  # a D405's default: realsense-ros publishes 16UC1 in these units
    bag = write_bag(tmp_path / "rec", colors, depths, KC, parameters=params)
    with open_recording(bag) as src:
        assert src.info.options["ros_parameters"]["/camera/camera"] == params
        assert src.intrinsics.depth_scale == 0.0001
    listing = list_recording(bag)
    assert listing.kind == "ros2-sqlite3"
    assert listing.chosen["depth"] == "/camera/camera/aligned_depth_to_color/image_raw"
    assert listing.chosen["color_info"] == "/camera/camera/color/camera_info"
    text = listing.to_text()
    assert "/parameter_events" in text and "16UC1" in text


def test_import_writes_a_sequence(tmp_path, rng):
    colors, depths = _frames(rng)
    bag = write_bag(tmp_path / "rec.mcap_bag", colors, depths, KC, storage="mcap", layout="orbbec")
    s = import_recording(bag, tmp_path / "seq")
    assert s.frames == N and s.kind == "ros2-mcap"
    seq = read_sequence(tmp_path / "seq")
    np.testing.assert_allclose(seq.frame(2).depth_mm, np.where(depths[2] > 0, depths[2], np.nan))
    rec = json.loads((tmp_path / "seq" / "capture.json").read_text(encoding="utf-8"))
    assert rec["source"]["frame_ids"] == {"color": "camera_color_optical_frame", "depth": "camera_color_optical_frame"}


def test_bare_mcap_and_db3_files(tmp_path, rng):
    colors, depths = _frames(rng, 3)
    for storage, ext in (("mcap", "mcap"), ("sqlite3", "db3")):
        folder = write_bag(tmp_path / storage, colors, depths, KC, storage=storage)
        (file,) = folder.glob(f"*.{ext}")
        with open_recording(file) as src:
            assert [f.index for f in src.frames()] == [0, 1, 2]


# -- bad input, through the command line -------------------------------------------------------------

def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "depthfix.cli", *args], capture_output=True, encoding="utf-8",
                          timeout=120)


def _one_error(p: subprocess.CompletedProcess) -> str:
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip() and not ln.startswith("import: ")]
    assert lines[0].startswith("error: ") and "Traceback" not in p.stderr
    return p.stderr


def test_bad_inputs(tmp_path, rng):
    colors, depths = _frames(rng, 3)
    good = write_bag(tmp_path / "good.bag", colors, depths, KC, storage="ros1")
    truncated = tmp_path / "truncated.bag"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    err = _one_error(_cli("import", str(truncated), "--out", str(tmp_path / "o1")))
    assert "truncated or corrupt" in err
    for storage, ext in (("mcap", "mcap"), ("sqlite3", "db3")):  # an interrupted recording, as a bare file
        (file,) = write_bag(tmp_path / storage, colors, depths, KC, storage=storage).glob(f"*.{ext}")
        cut = tmp_path / f"cut.{ext}"
        cut.write_bytes(file.read_bytes()[: file.stat().st_size * 2 // 3])
        err = _one_error(_cli("import", str(cut), "--out", str(tmp_path / "o1")))
        assert "truncated or corrupt" in err and ("mcap recover" in err if ext == "mcap" else "reindex" in err)
    nodepth = write_bag(tmp_path / "nodepth", colors, depths, KC, skip=("depth",))
    err = _one_error(_cli("import", str(nodepth), "--out", str(tmp_path / "o2")))
    assert "no depth image topic" in err and "/camera/camera/color/image_raw" in err
    mono16 = write_bag(tmp_path / "enc", colors, [d.astype(np.float64) for d in depths], KC,
                       depth_encoding="64FC1")
    err = _one_error(_cli("import", str(mono16), "--out", str(tmp_path / "o3"),
                          "--topics", "/camera/camera/color/image_raw,/camera/camera/aligned_depth_to_color/image_raw"))
    assert "64FC1" in err
    notf = write_bag(tmp_path / "notf", colors, [d[:40, :56] for d in depths], KC, depth_k=KD,
                     color_from_depth=CFD, tf=False)
    err = _one_error(_cli("import", str(notf), "--out", str(tmp_path / "o4")))
    assert "colour 64x48, depth 56x40" in err and "/tf_static" in err
    err = _one_error(_cli("import", str(good), "--out", str(tmp_path / "o5"), "--frames", "9"))
    assert "--frames 9" in err and "use --frames 3" in err
    assert not any((tmp_path / f"o{i}").exists() for i in range(1, 6))
    p = _cli("import", str(good), "--list")
    assert p.returncode == 0 and "<- depth" in p.stdout


# -- end to end: simulated frames written into each bag layout, imported and evaluated ----------------------

@pytest.fixture(scope="module")
def simulated(vertical_cylinders_bundle):
    from e2e_sim import camera_like, color_from_depth, render

    aligned = render(vertical_cylinders_bundle, "D415", noise="gaussian:1", seed=3, depth_scale=0.001)
    color = render(vertical_cylinders_bundle, "D415", noise="none", seed=5, depth_scale=0.001)
    depth_cam = camera_like("D415", fx=960.0, fy=960.0)  # depth imager 15 mm to the side, another focal length
    depth = render(vertical_cylinders_bundle, depth_cam, noise="gaussian:1", seed=4, depth_scale=0.001,
                   shift_mm=(15.0, 0.0))
    return aligned, color, depth, color_from_depth(color, depth)


@pytest.mark.slow
def test_end_to_end_rmse(tmp_path, simulated, vertical_cylinders_bundle):
    from e2e_sim import RMSE_REL, evaluate_capture, import_and_evaluate, raw_depth

    bundle = vertical_cylinders_bundle
    aligned, color, depth, pose = simulated
    source = evaluate_capture(aligned, tmp_path / "source", bundle)
    cases = {
        "mcap": dict(storage="mcap"),
        "ros1": dict(storage="ros1"),
        "sqlite3-compressed": dict(storage="sqlite3", compressed=True),
    }
    for name, kw in cases.items():
        bag = write_bag(tmp_path / (name + (".bag" if kw["storage"] == "ros1" else "")), [aligned.color],
                        [raw_depth(aligned)], aligned.intrinsics, **kw)
        got = import_and_evaluate(bag, tmp_path / f"seq-{name}", bundle)
        np.testing.assert_allclose(got, source, rtol=RMSE_REL, err_msg=name)
        if not kw.get("compressed"):
            assert got == source  # the same pixels: the same numbers
    raw = raw_depth(aligned)  # the source frame's millimetres, as 32FC1 metres (ZED): the same depths
    metres = np.where(raw > 0, raw / 1000.0, np.nan).astype(np.float32)
    zed = write_bag(tmp_path / "zed", [aligned.color], [metres], aligned.intrinsics, storage="mcap", layout="zed",
                    depth_encoding="32FC1")
    np.testing.assert_allclose(import_and_evaluate(zed, tmp_path / "seq-zed", bundle), source, rtol=RMSE_REL)
    # Unaligned: the source frame is the depth camera's own capture; its depth is aligned through /tf_static.
    own = evaluate_capture(depth, tmp_path / "depth-source", bundle)
    bag = write_bag(tmp_path / "unaligned", [color.color], [raw_depth(depth)], color.intrinsics,
                    depth_k=depth.intrinsics, color_from_depth=pose, storage="sqlite3")
    np.testing.assert_allclose(import_and_evaluate(bag, tmp_path / "seq-unaligned", bundle), own, rtol=RMSE_REL)


def test_the_alignment_method_is_chosen_with_align(tmp_path):
    """``import --align``: the rule that fills colour pixels is the one asked for, recorded in capture.json."""
    bag, truth = _plane_bag(tmp_path, "mcap", False, tilt(15, 25))
    # the rs_align rule writes each sample over its footprint: off by up to the depth change across one and a
    # half pixels of the slope; the nearest rule is exact on a plane but for both images' depth rounding
    step_mm = max(np.abs(np.diff(truth, axis=0)).max(), np.abs(np.diff(truth, axis=1)).max())
    bounds = {"nearest": 0.55 + 0.25, "rs_align": 1.5 * step_mm + 0.55}
    for method, bound in bounds.items():
        out = tmp_path / method
        p = _cli("import", str(bag), "--out", str(out), "--align", method)
        assert p.returncode == 0, p.stderr
        assert json.loads((out / "capture.json").read_text(encoding="utf-8"))["alignment"]["method"] == method
        got = read_sequence(out).frame(0).depth_mm
        valid = got > 0
        assert valid.mean() > 0.8 and np.abs(got[valid] - truth[valid]).max() <= bound
    err = _one_error(_cli("import", str(bag), "--out", str(tmp_path / "o1"), "--align", "rs.align"))
    assert "rs.align" in err and "nearest" in err
    err = _one_error(_cli("import", str(tmp_path / "nearest"), "--out", str(tmp_path / "o2"), "--align", "nearest"))
    assert "already aligned" in err and "--align" in err
    assert not (tmp_path / "o1").exists() and not (tmp_path / "o2").exists()
