"""Azure Kinect .mkv (depthfix.sources.kinect) on recordings written by libk4arecord at test time."""

from __future__ import annotations

import subprocess
import sys

import cv2
import numpy as np
import pytest
from kinect_recordings import BGRA32, K4A, MJPG, calibration_json
from ros_recordings import tilt
from scipy.spatial.transform import Rotation

from depthfix.camera import Intrinsics
from depthfix.errors import DepthfixError
from depthfix.pose import Pose

pytest.importorskip("av")
LIBS = K4A.load()
pytestmark = pytest.mark.skipif(LIBS is None, reason="pyk4a-bundle (libk4arecord) is not installed: make venv-test")

KD = Intrinsics(320, 288, 252.3, 252.4, 163.1, 167.9, depth_scale=0.001)
KC = Intrinsics(1280, 720, 608.2, 607.9, 636.4, 366.1, depth_scale=0.001)
POSE = Pose(Rotation.from_euler("xyz", [6.0, 0.2, -0.1], degrees=True).as_matrix(), np.array([-32.0, -2.0, 4.0]))
# k1 k2 p1 p2 k3 k4 k5 k6, of the size a device's factory calibration holds
DEPTH_COEFFS = (0.436, 0.068, -9.0e-5, 6.4e-5, 0.0044, 0.773, 0.148, 0.020)
COLOR_COEFFS = (0.669, -2.747, 8.3e-4, -8.6e-5, 1.53, 0.545, -2.578, 1.464)
FLOAT32_REL = 1e-6


def _raw(**kw) -> bytes:
    return calibration_json(KD, KC, POSE, depth_coeffs=DEPTH_COEFFS, color_coeffs=COLOR_COEFFS, **kw)


def _k(base: Intrinsics, coeffs) -> Intrinsics:
    return Intrinsics(base.width, base.height, base.fx, base.fy, base.ppx, base.ppy, depth_scale=0.001,
                      model="rational_polynomial", coeffs=coeffs)


def _plane_depth(n, d_mm):
    k = _k(KD, DEPTH_COEFFS)
    u, v = np.meshgrid(np.arange(k.width, dtype=float), np.arange(k.height, dtype=float))
    xy = k.normalized(np.column_stack((u.ravel(), v.ravel())))
    z = d_mm / (n[0] * xy[:, 0] + n[1] * xy[:, 1] + n[2])
    return np.rint(z).reshape(k.height, k.width).astype(np.uint16)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    rng = np.random.default_rng(7)
    folder = tmp_path_factory.mktemp("kinect")
    colors = [rng.integers(0, 256, (720, 1280, 3), dtype=np.uint8) for _ in range(3)]
    depths = [_plane_depth(tilt(10 * i, 20), 700.0) for i in range(3)]
    out = {}
    for name, fmt in (("mjpg", MJPG), ("bgra", BGRA32)):
        path = folder / f"{name}.mkv"
        payloads = LIBS.write_mkv(path, colors, depths, _raw(), color_format=fmt,
                                  tags={"K4A_DEVICE_SERIAL_NUMBER": "000123456789"})
        out[name] = (path, payloads)
    return colors, depths, out


def test_frames_come_back(recording):
    from depthfix.sources import list_recording, open_recording

    colors, depths, files = recording
    for name, (path, payloads) in files.items():
        with open_recording(path) as src:
            frames = list(src.frames())
            raw = [d for _, d in src.depth_images()]
            assert src.calibration.depth.depth_scale == 0.001  # the recording's millimetres, kept for its depth track
            assert src.intrinsics.depth_scale == 0.0001  # aligned depth: 0.1 mm, so no second rounding to 1 mm
            assert src.info.device["serial"] == "000123456789"
            assert src.info.streams[1]["format"] == "NFOV_2X2BINNED"
        assert len(frames) == 3 and not src.dropped
        for f, c, d, raw_d, payload in zip(frames, colors, depths, raw, payloads, strict=True):
            np.testing.assert_array_equal(raw_d, d)
            if name == "bgra":
                np.testing.assert_array_equal(f.color, c)
            else:  # the JPEG as written, decoded by OpenCV
                np.testing.assert_array_equal(f.color, cv2.imdecode(np.frombuffer(payload, np.uint8), 1)[..., ::-1])
        assert [f.timestamp_s for f in frames] == pytest.approx([0.2, 0.233333, 0.266666], abs=1e-6)
    listing = list_recording(files["mjpg"][0])
    assert listing.chosen == {"color": "COLOR", "depth": "DEPTH"} and "MJPG_720P" in listing.to_text()


def test_calibration_matches_the_sdk(recording):
    from depthfix.sources.kinect import kinect_calibration

    raw = _raw()
    sdk = LIBS.calibration(raw)
    cal = kinect_calibration(raw, "NFOV_2X2BINNED", "MJPG_720P")
    for k, cam in ((cal.depth, sdk.depth), (cal.color, sdk.color)):
        v = list(cam.intrinsics.v)
        np.testing.assert_allclose([k.ppx, k.ppy, k.fx, k.fy], v[:4], rtol=FLOAT32_REL)
        k1, k2, p1, p2, k3, k4, k5, k6 = k.coeffs
        np.testing.assert_allclose([k1, k2, k3, k4, k5, k6, p2, p1], v[4:10] + v[12:14], rtol=FLOAT32_REL, atol=1e-9)
        assert (k.width, k.height) == (cam.resolution_width, cam.resolution_height)
    e = sdk.extrinsics[0][1]
    np.testing.assert_allclose(cal.color_from_depth.R_camera_from_fixture, np.reshape(list(e.rotation), (3, 3)),
                               atol=1e-7)
    np.testing.assert_allclose(cal.color_from_depth.t_camera_from_fixture_mm, list(e.translation), rtol=1e-6)
    # The SDK's own mapping of depth pixels into the colour image, against ours.
    rng = np.random.default_rng(3)
    uv = np.column_stack((rng.uniform(20, 300, 40), rng.uniform(20, 268, 40)))
    z = rng.uniform(400, 1500, 40)
    xy = cal.depth.normalized(uv)
    q = np.column_stack((xy * z[:, None], z)) @ cal.color_from_depth.R_camera_from_fixture.T \
        + cal.color_from_depth.t_camera_from_fixture_mm
    ours = cal.color.project_normalized(q[:, :2] / q[:, 2:3])
    checked = 0
    for i in range(40):
        ref = LIBS.depth_pixel_in_color(sdk, tuple(uv[i]), float(z[i]))
        if ref is None:
            continue
        checked += 1
        np.testing.assert_allclose(q[i], ref[0], atol=2e-3)  # mm; the SDK computes in float32
        np.testing.assert_allclose(ours[i], ref[1], atol=2e-3)  # px
    assert checked > 30


def test_aligned_plane_is_exact(recording):
    files = recording[2]
    from depthfix.sources import open_recording

    with open_recording(files["bgra"][0]) as src:
        frames = list(src.frames())
        kc = src.intrinsics
        pose = src.calibration.color_from_depth
    u, v = np.meshgrid(np.arange(1280, dtype=float), np.arange(720, dtype=float))
    xy = kc.normalized(np.column_stack((u.ravel(), v.ravel())))
    for i, f in enumerate(frames):
        n = tilt(10 * i, 20)
        n_c = pose.R_camera_from_fixture @ n
        d_c = 700.0 + n_c @ pose.t_camera_from_fixture_mm
        truth = (d_c / (n_c[0] * xy[:, 0] + n_c[1] * xy[:, 1] + n_c[2])).reshape(720, 1280)
        valid = f.depth > 0
        assert valid.mean() > 0.4  # the depth camera sees part of the colour image
        # 1 mm units in, 0.1 mm out: the sample's rounding and ours, and the slope from rounded neighbours,
        # one-sided at the edges of the view, extrapolated over half a depth pixel (4 colour pixels per sample)
        err = f.depth[valid] * 0.1 - truth[valid]
        assert np.abs(err).max() <= 1.5
        assert np.sqrt(np.mean(err ** 2)) <= 0.35


def test_refusals(tmp_path, recording):
    from depthfix.sources import open_recording
    from depthfix.sources.kinect import kinect_calibration

    with pytest.raises(DepthfixError, match="Rational6KT model with tangential terms"):
        kinect_calibration(_raw(model="CALIBRATION_LensDistortionModelRational6KT"), "NFOV_2X2BINNED", "MJPG_720P")
    with pytest.raises(DepthfixError, match="Theta"):
        kinect_calibration(_raw(model="CALIBRATION_LensDistortionModelTheta"), "NFOV_2X2BINNED", "MJPG_720P")
    colors, depths, files = recording
    bare = tmp_path / "nocal.mkv"
    LIBS.write_mkv(bare, colors[:1], depths[:1], None)
    with pytest.raises(DepthfixError, match=r"no calibration\.json attachment"):
        open_recording(bare)
    with pytest.raises(DepthfixError, match="--topics applies to ROS bags"):
        open_recording(files["mjpg"][0], topics=("a", "b"))


def test_bad_files_through_the_cli(tmp_path, recording):
    _, _, files = recording
    path = files["mjpg"][0]
    cut = tmp_path / "cut.mkv"
    cut.write_bytes(path.read_bytes()[:4096])
    junk = tmp_path / "junk.mkv"
    junk.write_bytes(b"\x1a\x45\xdf\xa3" + bytes(2000))
    for bad in (cut, junk):
        p = subprocess.run([sys.executable, "-m", "depthfix.cli", "import", str(bad), "--out", str(tmp_path / "o")],
                           capture_output=True, encoding="utf-8", timeout=120)
        lines = [ln for ln in p.stderr.splitlines() if ln.strip() and not ln.startswith("import: ")]
        assert p.returncode == 2 and lines[0].startswith("error: ") and "Traceback" not in p.stderr, p.stderr
        assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_end_to_end_rmse(tmp_path, vertical_cylinders_bundle):
    """k4arecorder's usual modes (720p colour, NFOV unbinned depth) on simulated frames, aligned by depthfix."""
    from e2e_sim import (
        RMSE_REL,
        camera_like,
        color_from_depth,
        evaluate_capture,
        import_and_evaluate,
        raw_depth,
        render,
    )
    from kinect_recordings import NFOV_UNBINNED

    bundle = vertical_cylinders_bundle
    color_cam = camera_like("D415", fx=608.0, fy=608.0)
    depth_cam = camera_like("D415", width=640, height=576, fx=504.0, fy=504.0)
    color = render(bundle, color_cam, noise="none", seed=5, depth_scale=0.001)
    depth = render(bundle, depth_cam, noise="gaussian:1", seed=4, depth_scale=0.001, shift_mm=(-32.0, 0.0))
    source = evaluate_capture(depth, tmp_path / "depth-source", bundle)
    raw = calibration_json(depth.intrinsics, color.intrinsics, color_from_depth(color, depth),
                           depth_mode=NFOV_UNBINNED, metric_radius=0.0)
    mkv = tmp_path / "sim.mkv"
    LIBS.write_mkv(mkv, [color.color], [raw_depth(depth)], raw, color_format=MJPG, depth_mode=NFOV_UNBINNED)
    np.testing.assert_allclose(import_and_evaluate(mkv, tmp_path / "seq", bundle), source, rtol=RMSE_REL)
