"""RealSense through pyrealsense2: ``.db3`` recorded here by SDK 2.59, the committed 2.57.7 ``.bag`` files,
live capture against a ``software_device``, the CLI's refusals, and vertical-cylinders end to end.

Oracles: the closed-form scenes of ``tests/rs_recordings.py`` that librealsense wrote, plane geometry, the
rosbags reader (a second reader of the same files), and the evaluation of the simulated source frame.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import rs_recordings as rsr

rs = pytest.importorskip("pyrealsense2")

from depthfix.errors import DepthfixError  # noqa: E402
from depthfix.sequence import read_sequence  # noqa: E402
from depthfix.sources import realsense, rsbag, rslive  # noqa: E402

CLI = Path(sys.executable).with_name("depthfix")
DATA = Path(__file__).parent / "data"
FLOAT32_REL = 6e-8
QUANTUM = 0.5
RMSE_REL = 0.03  # the end-to-end margin
# rs.align fills each depth pixel's footprint and keeps the nearest: measured +2.8 % to +3.4 % rmse_mm on these
# cylinders with a 15 mm colour offset (stereo and gaussian noise), so the aligned case gets its own margin.
ALIGNED_RMSE_REL = 0.05


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    root = tmp_path_factory.mktemp("rs")
    return {"raw": rsr.write_raw(root / "raw.db3"), "plane": rsr.write_plane(root / "plane.db3"), "root": root}


def _frames(mod, path):
    with mod.open_recording(Path(path)) as src:
        return list(src.frames()), src.intrinsics, src.info, list(src.dropped)


def _frames_with(mod, path, alignment):
    with mod.open_recording(Path(path), alignment=alignment) as src:
        return list(src.frames()), src.intrinsics, src.info, list(src.dropped)


@pytest.mark.parametrize("name", ["db3", "bag"])
def test_raw_frames_intrinsics_and_depth_scale_through_pyrealsense2_and_rosbags(recordings, name):
    path = recordings["raw"] if name == "db3" else DATA / "rs-2.57.7-raw.bag"
    depths, colors = rsr.raw_frames(5)
    a, ka, ia, da = _frames(realsense, path)
    b, kb, ib, db = _frames(rsbag, path)
    assert [f.index for f in a] == [f.index for f in b] == [1, 2, 3, 4]
    for fa, fb in zip(a, b, strict=True):
        np.testing.assert_array_equal(fa.depth, depths[fa.index - 1])
        np.testing.assert_array_equal(fa.color, colors[fa.index - 1])
        np.testing.assert_array_equal(fb.depth, fa.depth)
        np.testing.assert_array_equal(fb.color, fa.color)
        assert fa.timestamp_s == pytest.approx(fb.timestamp_s, abs=1e-9)
    spec = rsr.RAW_SPEC
    np.testing.assert_allclose([ka.fx, ka.fy, ka.ppx, ka.ppy], np.float32([spec.fx, spec.fy, spec.ppx, spec.ppy]),
                               rtol=FLOAT32_REL)
    assert ka == kb
    assert sorted((d.index, d.reason) for d in da) == sorted((d.index, d.reason) for d in db)
    assert [d.reason.split(":")[0] for d in da] == ["timestamp 0", "timestamp 0"]
    for key in ("device", "streams", "options"):
        assert ia.to_json()[key] == ib.to_json()[key], key
    if name == "db3":  # the stereo baseline the DQT's subpixel RMS needs, with the depth stream's focal length
        assert ka.baseline_mm == kb.baseline_mm == rsr.RAW_BASELINE_MM
        assert ka.stereo_focal_px == kb.stereo_focal_px == ka.fx  # one camera here: depth and colour share fx
    else:
        assert ka.baseline_mm is kb.baseline_mm is None  # not recorded: no subpixel RMS, never a guessed one
    if name == "db3":
        # librealsense 2.59 writes depth units as text with 6 decimals: 0.00012345 is kept as 0.000123, flagged
        assert ka.depth_scale == 0.000123
        assert ia.source["depth_units"]["stored_as"].startswith("text with 6 decimals")
        assert ia.source["depth_units"]["max_error_m"] == 5e-7
    else:
        assert ka.depth_scale == pytest.approx(rsr.RAW_UNITS, rel=FLOAT32_REL)


@pytest.mark.parametrize("name", ["db3", "bag"])
def test_aligned_plane_is_exact_where_valid_and_both_readers_agree(recordings, name):
    path = recordings["plane"] if name == "db3" else DATA / "rs-2.57.7-plane.bag"
    a, ka, info, _ = _frames(realsense, path)
    b, kb, info_b, _ = _frames(rsbag, path)
    assert info.alignment["method"] == "rs.align" and info_b.alignment["method"] == "rs_align"
    assert ka == kb
    for fa, fb in zip(a, b, strict=True):
        # librealsense's rs.align and depthfix's rs_align fill the same pixels from the same samples; the values
        # differ by a unit where librealsense's extrinsic (composed in float32 from the .db3's 6-decimal text) is
        # not the file's full-precision one the rosbags reader uses (1 to 5 pixels of 3072 here)
        np.testing.assert_array_equal(fb.depth > 0, fa.depth > 0)
        assert np.abs(fb.depth.astype(int) - fa.depth).max() <= 1
        assert (fb.depth == fa.depth).mean() >= 0.998
    expect = [rsr.plane_in_color(p) / ka.depth_scale for p in rsr.PLANES]
    flat = a[0].depth.astype(float)
    ok = flat > 0
    assert ok.mean() > 0.9
    # constant depth-camera z: exact wherever valid (half a unit recorded, half in the result)
    np.testing.assert_allclose(flat[ok], expect[0][ok], atol=2 * QUANTUM)
    # tilted: rs.align fills each depth pixel's footprint and keeps the nearest, so a colour pixel takes the depth
    # of a pixel up to two away (measured: up to 2.1 px of depth change at the border, 0.75 px median, nearer)
    gx = np.abs(np.diff(expect[1], axis=1)).max()
    gy = np.abs(np.diff(expect[1], axis=0)).max()
    d = a[1].depth.astype(float)
    ok = d > 0
    assert ok.mean() > 0.9
    assert np.abs(d[ok] - expect[1][ok]).max() <= 2 * (gx + gy) + 2 * QUANTUM


def test_depthfix_alignment_through_pyrealsense2_is_the_rosbags_readers(recordings):
    a, ka, info, _ = _frames_with(realsense, recordings["plane"], "nearest")
    b, kb, info_b, _ = _frames_with(rsbag, recordings["plane"], "nearest")
    assert info.alignment["method"] == info_b.alignment["method"] == "nearest" and ka == kb
    for fa, fb in zip(a, b, strict=True):  # within a unit: librealsense's extrinsic is the rounded one (above)
        np.testing.assert_array_equal(fb.depth > 0, fa.depth > 0)
        assert np.abs(fb.depth.astype(int) - fa.depth).max() <= 1
    for f, plane in zip(a, rsr.PLANES, strict=True):  # exact on the tilted plane too, in 0.1 mm
        got = f.depth * ka.depth_scale
        ok = got > 0
        assert ok.mean() > 0.8
        np.testing.assert_allclose(got[ok], rsr.plane_in_color(plane)[ok], atol=1.5 * rsr.PLANE_UNITS)


def test_a_colour_lens_rs_align_ignores_is_aligned_by_depthfix(tmp_path):
    """An inverse_brown_conrady colour lens: librealsense would project it as a pinhole (tests/test_reproject.py),
    so both readers align with depthfix's rs_align through the lens, and give the same frames."""
    color = rsr.StreamSpec(64, 48, 62.0, 62.5, 32.2, 24.1, model="inverse_brown_conrady",
                           coeffs=(0.12, -0.05, 0.002, -0.001, 0.01))
    path = rsr.write_recording(tmp_path / "lens.db3", depths=rsr.plane_depths(),
                               colors=[np.full((48, 64, 3), 90, np.uint8)] * 2, depth_spec=rsr.PLANE_DEPTH,
                               color_spec=color, depth_units=rsr.PLANE_UNITS, rotation=rsr.plane_rotation(),
                               translation_m=rsr.PLANE_TRANSLATION_M)
    a, ka, info, _ = _frames(realsense, path)
    b, _, _, _ = _frames(rsbag, path)
    assert info.alignment["method"] == "rs_align" and "does not apply the lens models" in info.alignment["note"]
    for fa, fb in zip(a, b, strict=True):  # within a unit: librealsense's extrinsic is the rounded one (above)
        np.testing.assert_array_equal(fb.depth > 0, fa.depth > 0)
        assert np.abs(fb.depth.astype(int) - fa.depth).max() <= 1
    # the fronto-parallel plane of constant depth-camera z, through the lens: exact wherever valid
    xy = ka.normalized(np.column_stack([g.ravel() for g in np.meshgrid(np.arange(64.0), np.arange(48.0))]))
    r = rsr.plane_rotation()
    t = np.asarray(rsr.PLANE_TRANSLATION_M)
    n_c = r @ np.array([0.0, 0.0, 1.0])
    z_c = ((0.6 + n_c @ t) / (n_c[0] * xy[:, 0] + n_c[1] * xy[:, 1] + n_c[2])).reshape(48, 64) / ka.depth_scale
    ok = a[0].depth > 0
    assert ok.mean() > 0.9
    np.testing.assert_allclose(a[0].depth[ok], z_c[ok], atol=2 * QUANTUM)


def _software_camera():
    """A software D415: two resolutions, writable options, read-only depth units, identity extrinsic."""
    sd = rs.software_device()
    sd.register_info(rs.camera_info.name, "Intel RealSense D415")
    sd.register_info(rs.camera_info.serial_number, "555")
    ds, cs = sd.add_sensor("Stereo Module"), sd.add_sensor("RGB Camera")
    profiles = {}
    for uid, (w, h) in enumerate(((64, 48), (32, 24))):
        for sensor, kind, fmt in ((ds, rs.stream.depth, rs.format.z16), (cs, rs.stream.color, rs.format.rgb8)):
            spec = rsr.StreamSpec(w, h, w * 0.9, w * 0.9, w / 2, h / 2)
            vs = rsr._video_stream(rs, spec, kind.name, fmt.name, 2 * uid + (kind == rs.stream.color))
            profiles[(kind.name, w)] = sensor.add_video_stream(vs).as_video_stream_profile()
    ds.add_read_only_option(rs.option.depth_units, 0.001)
    ds.add_option(rs.option.laser_power, rs.option_range(0, 360, 150, 30), True)
    ds.add_option(rs.option.visual_preset, rs.option_range(0, 7, 1, 1), True)
    ext = rs.extrinsics()
    ext.rotation, ext.translation = [1, 0, 0, 0, 1, 0, 0, 0, 1], [0, 0, 0]
    for w in (64, 32):
        profiles[("depth", w)].register_extrinsics_to(profiles[("color", w)], ext)
    return sd, ds, cs, profiles


def _feed(ds, cs, profiles, stop):
    k = 0
    while not stop.is_set():
        for sensor, kind, bpp, img in ((ds, "depth", 2, np.full((48, 64), 1000 + k, np.uint16)),
                                       (cs, "color", 3, np.full((48, 64, 3), k % 256, np.uint8))):
            f = rs.software_video_frame()
            f.pixels, f.bpp, f.stride = img, bpp, 64 * bpp
            f.timestamp, f.domain, f.frame_number = 1000.0 + k * 1000 / 30, rs.timestamp_domain.hardware_clock, k + 1
            f.profile = profiles[(kind, 64)]
            sensor.on_video_frame(f)
        k += 1
        time.sleep(0.02)


def test_live_capture_applies_settings_skips_warmup_and_records_what_it_saved(tmp_path):
    sd, ds, cs, profiles = _software_camera()
    stop = threading.Event()
    feeder = threading.Thread(target=_feed, args=(ds, cs, profiles, stop))
    feeder.start()
    settings = rslive.CameraSettings(resolution=(64, 48), fps=30, preset="high_accuracy",
                                     options={"laser_power": 180.0}, warmup_s=0.1)
    try:
        s = rslive.capture(tmp_path / "seq", settings, frames=4, record=tmp_path / "raw.db3", device=sd)
    finally:
        stop.set()
        feeder.join()
    assert s.frames == 4
    assert ds.get_option(rs.option.laser_power) == 180.0
    assert ds.get_option(rs.option.visual_preset) == float(rs.rs400_visual_preset.high_accuracy)
    seq = read_sequence(tmp_path / "seq")
    rec = seq.record
    assert rec["source"]["kind"] == "realsense-live" and rec["source"]["applied"]["laser_power"] == 180.0
    assert rec["options"]["Stereo Module"]["laser_power"] == 180.0
    assert rec["source"]["warmup_frames_skipped"] >= 3  # 0.1 s at 30 fps: frames at 0, 33, 67 and 100 ms
    assert rec["device"]["sdk"] == realsense.sdk_version()
    # the frames are the ones pushed: depth 1000 + k and colour k for frame number k + 1
    for i, entry in enumerate(rec["frames"]):
        k = entry["index"] - 1
        assert int(seq.frame(i).depth_mm[0, 0]) == 1000 + k
        assert int(seq.frame(i).color[0, 0, 0]) == k % 256
    # the recording was finalised and moved into place; it holds the saved frames and the settings
    assert not list(tmp_path.glob(".raw.partial-*"))
    replay, _, info, _ = _frames(rsbag, tmp_path / "raw.db3")
    saved = {e["index"] for e in rec["frames"]}
    assert saved <= {f.index for f in replay}
    assert info.options["Stereo Module"]["laser_power"] == 180.0


@pytest.mark.parametrize("name", [b"caf\xe9", b"run 50%#\xff?"])
def test_live_capture_records_into_a_folder_whose_name_is_not_utf8(name, tmp_path):
    """pyrealsense2's recorder takes UTF-8 paths only: it writes through a link, and the file lands in place."""
    import os

    folder = Path(os.fsdecode(os.fsencode(tmp_path) + b"/" + name))
    folder.mkdir()
    sd, ds, cs, profiles = _software_camera()
    stop = threading.Event()
    feeder = threading.Thread(target=_feed, args=(ds, cs, profiles, stop))
    feeder.start()
    try:
        s = rslive.capture(tmp_path / "seq", rslive.CameraSettings(resolution=(64, 48), fps=30, warmup_s=0.0),
                           frames=3, record=folder / "raw.db3", device=sd)
    finally:
        stop.set()
        feeder.join()
    assert s.frames == 3 and sorted(p.name for p in folder.iterdir()) == ["raw.db3"]
    replay, _, _, _ = _frames(rsbag, folder / "raw.db3")  # read back by the rosbags reader, through SQLite
    assert len(replay) >= 2 and all(int(f.depth[0, 0]) == 1000 + f.index - 1 for f in replay)  # the pushed frames


def test_live_settings_are_checked_against_the_camera_before_anything_changes():
    sd, ds, _, _ = _software_camera()
    before = ds.get_option(rs.option.laser_power)
    cases = [({"options": {"no_such_option": 1.0}}, "no such option"),
             ({"options": {"laser_power": 500.0}}, "outside the camera's range 0 to 360"),
             ({"options": {"depth_units": 0.0001}}, "read-only"),
             ({"preset": "sparkly"}, "no such visual preset"),
             ({"options": {"laser_power": 180.0, "nope": 1.0}}, "no such option")]
    for kwargs, message in cases:
        with pytest.raises(DepthfixError, match=message):
            rslive.apply_settings(sd, rslive.CameraSettings(**kwargs))
    assert ds.get_option(rs.option.laser_power) == before  # nothing was applied
    with pytest.raises(DepthfixError, match="offers no 100x100"):
        rslive.choose_profiles(sd, rslive.CameraSettings(resolution=(100, 100)))
    d, c = rslive.choose_profiles(sd, rslive.CameraSettings(resolution=(32, 24)))
    assert (d.width(), c.width()) == (32, 32)


def _cli(*args):
    return subprocess.run([str(CLI), *map(str, args)], capture_output=True, encoding="utf-8", timeout=120)


def _refused(result, *words):
    assert result.returncode == 2, result.stderr
    errors = [line for line in result.stderr.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1 and "Traceback" not in result.stderr, result.stderr
    for w in words:
        assert w in result.stderr, (w, result.stderr)


def test_bad_recordings_get_one_error_line_and_nothing_is_written(recordings, tmp_path):
    root = recordings["root"]
    raw = Path(recordings["raw"]).read_bytes()
    (tmp_path / "cut.db3").write_bytes(raw[: len(raw) // 3])
    bag = (DATA / "rs-2.57.7-raw.bag").read_bytes()
    (tmp_path / "cut.bag").write_bytes(bag[: len(bag) // 2])
    (tmp_path / "junk.db3").write_bytes(b"SQLite format 3\x00" + b"/device_0/" + bytes(4000))
    depths, colors = rsr.raw_frames(3)
    spec = rsr.RAW_SPEC
    rsr.write_recording(root / "nocolor.db3", depths=depths, colors=None, depth_spec=spec)
    rsr.write_recording(root / "y16.db3", depths=depths, colors=[d.copy() for d in depths], depth_spec=spec,
                        color_spec=spec, color_format="y16")
    small = rsr.StreamSpec(32, 24, 30.0, 30.0, 15.5, 11.5)
    rsr.write_recording(root / "noext.db3", depths=depths, colors=[c[:24, :32] for c in colors], depth_spec=spec,
                        color_spec=small, extrinsic=False)
    cases = [("cut.db3", tmp_path, ["truncated or corrupt"]), ("cut.bag", tmp_path, ["truncated or corrupt"]),
             ("junk.db3", tmp_path, ["truncated or corrupt"]),
             ("nocolor.db3", root, ["no colour stream", "Depth_0 (z16 64x48 30 fps)", "hint"]),
             ("y16.db3", root, ["colour in format y16", "rgb8"]),
             ("noext.db3", root, ["cannot be aligned", "64x48", "32x24"])]
    for name, folder, words in cases:
        out = tmp_path / f"out-{name}"
        _refused(_cli("import", folder / name, "--out", out), *words)
        assert not out.exists() and not list(tmp_path.glob(f".out-{name}*"))
    out = tmp_path / "too-many"
    _refused(_cli("import", recordings["raw"], "--out", out, "--frames", "9"), "beyond the recording", "holds 5 frames")
    assert not out.exists()


def test_list_prints_the_streams_and_the_choice(recordings):
    r = _cli("import", recordings["raw"], "--list")
    assert r.returncode == 0, r.stderr
    assert "source: realsense-db3" in r.stdout
    assert "Depth_0 (Stereo Module)" in r.stdout and "<- depth" in r.stdout and "<- color" in r.stdout
    assert "0.000123" in r.stdout and "6 decimals" in r.stdout


def test_capture_without_a_camera_says_so():
    _refused(_cli("capture", "--camera", "realsense", "--out", "never"), rslive.NO_CAMERA)
    _refused(_cli("capture", "--camera", "kinect", "--out", "never"), "RealSense")
    _refused(_cli("capture", "--camera", "realsense", "--out", "never", "--option", "laser_power"), "NAME=VALUE")
    assert not Path("never").exists()


def _rmse(capture, bundle, *frame):
    r = _cli("evaluate", capture, "--fixture", bundle, "--json", *frame)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)["metrics"]["totals"]["rmse_mm"]


@pytest.mark.slow
@pytest.mark.parametrize("shift_mm", [0.0, 15.0])
def test_vertical_cylinders_end_to_end_through_a_db3(vertical_cylinders_bundle, tmp_path, shift_mm):
    """Simulated D415 frames written by librealsense, imported and evaluated: rmse_mm within 3 % of the source's.

    The depth camera renders the scene (stereo noise); the colour camera sits ``shift_mm`` beside it (0: one
    camera, depth passes through; 15: a D415's colour offset, depth aligned by rs.align).
    """
    from depthfix.capture import write_capture
    from depthfix.simulator import render_capture

    b = vertical_cylinders_bundle
    dep = render_capture(b, camera="D415", distance_mm=610, noise="stereo", seed=2, depth_scale=0.0001)
    col = render_capture(b, camera="D415", distance_mm=610, noise="none", seed=1, depth_scale=0.0001,
                         shift_mm=(-shift_mm, 0.0)) if shift_mm else dep
    (tmp_path / "source").mkdir()
    write_capture(tmp_path / "source", dep.color, dep.depth_mm, dep.intrinsics, truth=dep.truth)
    pc, pd = col.truth.pose, dep.truth.pose
    r = pc.R_camera_from_fixture @ pd.R_camera_from_fixture.T
    t = (pc.t_camera_from_fixture_mm - r @ pd.t_camera_from_fixture_mm) / 1000.0
    k = dep.intrinsics
    spec = rsr.StreamSpec(k.width, k.height, k.fx, k.fy, k.ppx, k.ppy)
    units = np.where(np.isfinite(dep.depth_mm), np.rint(dep.depth_mm / 0.1), 0).astype(np.uint16)
    rsr.write_recording(tmp_path / "cyl.db3", depths=[units], colors=[col.color], depth_spec=spec, color_spec=spec,
                        depth_units=0.0001, rotation=r, translation_m=t)
    r_import = _cli("import", tmp_path / "cyl.db3", "--out", tmp_path / "seq")
    assert r_import.returncode == 0, r_import.stderr
    got = _rmse(tmp_path / "seq", b, "--frame", "0")
    want = _rmse(tmp_path / "source", b)
    assert got == pytest.approx(want, rel=ALIGNED_RMSE_REL if shift_mm else RMSE_REL)
    if not shift_mm:
        assert got == want  # one camera: the frames pass through bit for bit


# A clock that runs backwards mid-recording (a camera reset, a replayed clock), frame timestamps in ms: every frame
# is kept (import) and evaluated (live), none is taken for warm-up.
BACKWARDS_MS = {"reset": [5000.0, 5033.3, 5066.7, 1000.0, 1033.3, 1066.7],
                "step back": [1000.0, 1033.3, 1066.7, 966.7, 1000.0, 1033.3]}  # to before the first frame


@pytest.fixture(scope="module")
def half_d415_frame(tmp_path_factory, vertical_cylinders_bundle):
    """One frame of the vertical cylinders from a half-resolution D415 at 350 mm (markers about 26 px wide)."""
    from conftest import HALF_D415

    from depthfix.simulator import render_capture

    camera = tmp_path_factory.mktemp("half-d415") / "camera.json"
    camera.write_text(json.dumps(HALF_D415), encoding="utf-8")
    return render_capture(vertical_cylinders_bundle, camera=camera, distance_mm=350, noise="gaussian:0.5", seed=4,
                          depth_scale=0.0001)


@pytest.mark.parametrize("clock", list(BACKWARDS_MS))
def test_a_clock_running_backwards_loses_no_frame(clock, half_d415_frame, vertical_cylinders_bundle, tmp_path):
    cap, stamps = half_d415_frame, BACKWARDS_MS[clock]
    k = cap.intrinsics
    spec = rsr.StreamSpec(k.width, k.height, k.fx, k.fy, k.ppx, k.ppy)
    units = np.where(np.isfinite(cap.depth_mm), np.rint(cap.depth_mm / 0.1), 0).astype(np.uint16)
    rec = rsr.write_recording(tmp_path / "back.db3", depths=[units] * 6, colors=[cap.color] * 6, depth_spec=spec,
                              color_spec=spec, depth_units=0.0001, timestamps_ms=stamps)
    from depthfix.cli import main

    assert main(["import", str(rec), "--out", str(tmp_path / "seq")]) == 0
    record = json.loads((tmp_path / "seq" / "capture.json").read_text(encoding="utf-8"))
    assert [f["index"] for f in record["frames"]] == [1, 2, 3, 4, 5, 6] and record["dropped"] == []
    assert [f["timestamp_s"] for f in record["frames"]] == pytest.approx([t / 1000 for t in stamps], abs=1e-9)
    assert record["source"]["warmup_frames_skipped"] == 0
    replay, _, _, dropped = _frames(rsbag, rec)  # the rosbags reader of the same file, the second opinion
    assert [f.index for f in replay] == [1, 2, 3, 4, 5, 6] and dropped == []
    assert main(["live", str(rec), "--fixture", str(vertical_cylinders_bundle), "--out", str(tmp_path / "live")]) == 0
    lines = [json.loads(line) for line in (tmp_path / "live" / "live.jsonl").read_text(encoding="utf-8").splitlines()]
    assert [(e["index"], e["status"]) for e in lines] == [(i, "ok") for i in range(1, 7)], lines
    summary = json.loads((tmp_path / "live" / "summary.json").read_text(encoding="utf-8"))
    assert summary["evaluated"] == 6 and summary["dropped"] == 0
