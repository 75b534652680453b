import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time

import cv2
import igl
import numpy as np
import pytest

from depthfix import __version__
from depthfix.bundle import load_bundle
from depthfix.capture import read_capture
from depthfix.cli import main
from depthfix.errors import DepthfixError
from depthfix.limits import DEFAULT_LIMITS
from depthfix.sequence import read_sequence
from depthfix.simulator import PRESETS, render_capture, simulate
from depthfix.simulator.scene import build_scene

PNP_TRANSLATION_MM = 0.3  # the bounds at 610 mm
PNP_ROTATION_DEG = 0.3
PNP_RMS_PX = 0.3
EXACT_EXTRA_MM = 0.001  # "depth quantisation + 0.001 mm"
SEQUENCE_SIGMA_RTOL = 0.03  # per-frame residual std against the model's sigma
INDEPENDENT_R = 0.01  # |correlation| of two frames' residuals (about 5 standard errors over 230k pixels)
REFUSAL_RSS_MB = 600  # peak memory of a process that refuses a 20000 x 20000 camera (imports included)
# A mildly distorted lens (OpenCV order k1, k2, p1, p2, k3), as a calibrated colour camera reports.
LENS = [0.08, -0.15, 0.0008, -0.0005, 0.05]


def _detector() -> cv2.aruco.ArucoDetector:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    # OpenCV 5's default relative window (0.3 of a cell) is itself biased by up to 0.8 px on an
    # ideal, area-averaged 30 px marker; 0.8 of a cell keeps its own bias under 0.09 px.
    params.relativeCornerRefinmentWinSize = 0.8
    return cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_1000), params)


def _lens_camera(tmp_path):
    path = tmp_path / "d415-lens.json"
    path.write_text(json.dumps(PRESETS["D415"].to_json() | {"name": "D415-lens", "lens_model": "brown_conrady",
                                                            "lens_coeffs": LENS}), encoding="utf-8")
    return path


@pytest.mark.parametrize(("tilt_x_deg", "tilt_y_deg", "lens"), [(0.0, 0.0, False), (-12.0, 8.0, False),
                                                                (-12.0, 8.0, True)])
def test_markers_detected_and_pnp_matches_truth(vertical_cylinders_bundle, tmp_path, tilt_x_deg, tilt_y_deg, lens):
    """OpenCV's detector and solvePnP (with the lens's coefficients, when it has them) find the true pose."""
    bundle = load_bundle(vertical_cylinders_bundle)
    camera = _lens_camera(tmp_path) if lens else "D415"
    cap = render_capture(bundle, camera=camera, distance_mm=610.0, tilt_x_deg=tilt_x_deg, tilt_y_deg=tilt_y_deg,
                         noise="none", seed=3)
    corners, ids, _ = _detector().detectMarkers(cap.gray)
    assert ids is not None and sorted(ids.ravel().tolist()) == sorted(m.id for m in bundle.markers)
    obj = np.vstack([bundle.marker(int(i)).corners_mm for i in ids.ravel()])
    img = np.vstack([c.reshape(4, 2) for c in corners]).astype(np.float64)
    K = cap.intrinsics.matrix
    dist = np.array(LENS) if lens else None
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    assert ok
    R_pnp, _ = cv2.Rodrigues(rvec)
    R_true = cap.truth.pose.R_camera_from_fixture
    t_true = cap.truth.pose.t_camera_from_fixture_mm
    rot_deg = np.degrees(np.arccos(np.clip((np.trace(R_pnp.T @ R_true) - 1.0) / 2.0, -1.0, 1.0)))
    t_err_mm = np.linalg.norm(tvec.ravel() - t_true)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    rms_px = np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1)))
    print(f"\nPnP at 610 mm, tilt ({tilt_x_deg:g}, {tilt_y_deg:g}) deg: translation error {t_err_mm:.3f} mm, "
          f"rotation error {rot_deg:.4f} deg, reprojection RMS {rms_px:.3f} px")
    np.testing.assert_allclose(t_err_mm, 0.0, atol=PNP_TRANSLATION_MM)
    np.testing.assert_allclose(rot_deg, 0.0, atol=PNP_ROTATION_DEG)
    assert rms_px < PNP_RMS_PX


@pytest.mark.parametrize("lens", [False, True])
def test_none_depth_lies_on_the_mesh(vertical_cylinders_bundle, tmp_path, lens):
    bundle = load_bundle(vertical_cylinders_bundle)
    camera = _lens_camera(tmp_path) if lens else "D415"
    simulate(bundle, tmp_path / "cap", camera=camera, noise="none", seed=1, tilt_x_deg=-10.0, tilt_y_deg=5.0)
    cap = read_capture(tmp_path / "cap")
    R = cap.truth.pose.R_camera_from_fixture
    t = cap.truth.pose.t_camera_from_fixture_mm
    xyz = cap.intrinsics.deproject(cap.depth_mm)
    valid = np.isfinite(xyz[..., 2])
    p_fix = (xyz[valid] - t) @ R
    scene = build_scene(bundle)  # the reference mesh plus the wall and table it stands among
    d2, _, _ = igl.point_mesh_squared_distance(p_fix, np.asarray(scene.mesh.vertices, np.float64),
                                               np.asarray(scene.mesh.faces, np.int64))
    # depth.png rounds z to depth_scale: the point moves along its ray by up to half a unit times range / z
    intr = cap.intrinsics
    assert intr.distorted is lens
    v, u = np.nonzero(valid)
    xy = cv2.undistortPoints(np.column_stack((u, v)).astype(float).reshape(-1, 1, 2), intr.matrix,
                             np.array(LENS) if lens else None).reshape(-1, 2)  # OpenCV's rays, not ours
    range_per_z = np.sqrt((xy**2).sum(axis=1) + 1.0)
    bound_mm = 0.5 * intr.depth_scale * 1000.0 * range_per_z + EXACT_EXTRA_MM
    on_fixture = (np.abs(p_fix[:, :2]) < 90).all(axis=1) & (p_fix[:, 2] > -1)
    print(f"\nnone: {valid.sum()} valid pixels ({on_fixture.sum()} on the fixture), largest distance to "
          f"the mesh {np.sqrt(d2.max()):.4f} mm, bound {bound_mm.max():.4f} mm")
    assert on_fixture.sum() > 20000
    assert np.all(np.sqrt(d2) <= bound_mm)


@pytest.mark.slow
def test_same_seed_gives_identical_files(vertical_cylinders_bundle, tmp_path):
    kwargs = dict(noise="stereo", n=2, seed=11)
    simulate(vertical_cylinders_bundle, tmp_path / "a", **kwargs)
    simulate(vertical_cylinders_bundle, tmp_path / "b", **kwargs)
    simulate(vertical_cylinders_bundle, tmp_path / "c", noise="stereo", seed=12)
    for sub in ("000", "001"):
        for name in ("color.png", "depth.png", "intrinsics.json", "truth.json"):
            assert (tmp_path / "a" / sub / name).read_bytes() == (tmp_path / "b" / sub / name).read_bytes()
    seeds = [json.loads((tmp_path / "a" / s / "truth.json").read_text())["seed"] for s in ("000", "001")]
    assert seeds == [11, 12]
    # capture 001 (seed 12) is the single capture of seed 12
    assert (tmp_path / "a" / "001" / "depth.png").read_bytes() == (tmp_path / "c" / "depth.png").read_bytes()
    assert (tmp_path / "a" / "000" / "depth.png").read_bytes() != (tmp_path / "a" / "001" / "depth.png").read_bytes()


def test_truth_json_records_pose_camera_noise_and_seed(vertical_cylinders_bundle, tmp_path):
    simulate(vertical_cylinders_bundle, tmp_path / "cap", camera="ZEDM", noise="gaussian:0.25", seed=9,
             depth_scale=0.001)
    truth = json.loads((tmp_path / "cap" / "truth.json").read_text())
    R = np.array(truth["R_camera_from_fixture"])
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    centre = -R.T @ np.array(truth["t_camera_from_fixture_mm"])
    np.testing.assert_allclose(centre, [0.0, 0.0, 6.35 + 610.0], atol=1e-9)
    assert truth["camera"]["name"] == "ZEDM" and truth["camera"]["kind"] == "passive-stereo"
    assert truth["noise"] == {"name": "gaussian", "sigma_mm": 0.25}
    assert truth["seed"] == 9
    cap = read_capture(tmp_path / "cap")
    assert cap.intrinsics.depth_scale == 0.001


def test_existing_output_needs_force(vertical_cylinders_bundle, tmp_path):
    out = tmp_path / "cap"
    simulate(vertical_cylinders_bundle, out, seed=1)
    before = (out / "depth.png").read_bytes()
    with pytest.raises(DepthfixError, match="already exists"):
        simulate(vertical_cylinders_bundle, out, seed=2, noise="gaussian:1")
    assert (out / "depth.png").read_bytes() == before
    simulate(vertical_cylinders_bundle, out, seed=2, noise="gaussian:1", force=True)
    assert (out / "depth.png").read_bytes() != before


@pytest.mark.parametrize(("kwargs", "needles"), [
    (dict(distance_mm=5.0), ["inside the fixture"]),
    (dict(shift_mm=(500.0, 0.0)), ["field of view", "left"]),
    (dict(shift_mm=(0.0, -250.0)), ["field of view", "top"]),
    (dict(distance_mm=100.0), ["field of view", "left", "right"]),
    (dict(camera="D999"), ["D999", "D415", "D435", "ZEDM"]),
    (dict(tilt_x_deg=15.0), ["hidden", "table"]),
    (dict(noise="stereo", distance_mm=350.0), ["depth range"]),
    (dict(n=0), ["n = 0 must be between 1 and"]),
    (dict(depth_scale=0.0), ["depth_scale = 0"]),
    (dict(seed=-5), ["seed = -5"]),
    (dict(noise="gaussian:nan"), ["sigma_mm = nan"]),
    (dict(distance_mm=1e308), ["distance_mm = 1e+308"]),
    (dict(noise="tof"), ["needs a tof camera"]),
    (dict(camera="K4A", noise="stereo"), ["needs a stereo camera"]),
])
def test_bad_options_are_clear_errors_and_write_nothing(vertical_cylinders_bundle, tmp_path, kwargs, needles):
    out = tmp_path / "cap"
    with pytest.raises(DepthfixError) as err:
        simulate(vertical_cylinders_bundle, out, **kwargs)
    for needle in needles:
        assert needle in str(err.value)
    assert list(tmp_path.iterdir()) == []


def test_malformed_bundle_is_a_clear_error(vertical_cylinders_bundle, tmp_path):
    broken = tmp_path / "broken"
    shutil.copytree(vertical_cylinders_bundle, broken)
    (broken / "fixture.json").write_text("{not json")
    with pytest.raises(DepthfixError, match="cannot read"):
        simulate(broken, tmp_path / "cap")
    (broken / "fixture.json").unlink()
    with pytest.raises(DepthfixError, match="not a bundle"):
        simulate(broken, tmp_path / "cap")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["broken"]


def test_cli_simulate(vertical_cylinders_bundle, tmp_path, capsys):
    out = tmp_path / "runs"
    assert main(["simulate", str(vertical_cylinders_bundle), "--out", str(out), "--n", "2", "--seed", "3",
                 "--noise", "gaussian:0.5", "--shift", "5,-3", "--tilt-y", "4"]) == 0
    assert sorted(p.name for p in out.iterdir()) == [".depthfix.json", "000", "001"]
    truth = json.loads((out / "001" / "truth.json").read_text())
    assert truth["seed"] == 4 and truth["placement"]["shift_mm"] == [5.0, -3.0]
    err = capsys.readouterr().err  # progress off a terminal: a plain line per capture (each a half of the total)
    assert "\r" not in err and re.findall(r"^simulate: (\d)/2 captures", err, re.M) == ["1", "2"], err
    assert main(["simulate", str(vertical_cylinders_bundle), "--out", str(out)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(["simulate", str(vertical_cylinders_bundle), "--out", str(tmp_path / "x"), "--camera", "K9Z"]) == 2
    assert "known presets: " + ", ".join(PRESETS) in capsys.readouterr().err


def test_a_sequence_reports_each_frame_rendered(vertical_cylinders_bundle, tmp_path):
    from conftest import HALF_D415

    camera = tmp_path / "half-d415.json"
    camera.write_text(json.dumps(HALF_D415), encoding="utf-8")
    steps = []
    simulate(vertical_cylinders_bundle, tmp_path / "seq", camera=str(camera), distance_mm=350, n=3, sequence=True,
             progress=steps.append)
    assert [(s.desc, s.done, s.total, s.unit) for s in steps] == [("simulate", k, 3, "frame") for k in (1, 2, 3)]
    assert len(read_sequence(tmp_path / "seq")) == 3


def test_simulating_over_the_bundle_is_refused_even_with_force(vertical_cylinders_bundle):
    from depthfix.errors import DepthfixError
    from depthfix.hashing import sha256_file
    from depthfix.simulator import simulate

    before = sha256_file(vertical_cylinders_bundle / "fixture.json")
    with pytest.raises(DepthfixError, match="holds the input"):
        simulate(vertical_cylinders_bundle, vertical_cylinders_bundle, force=True)
    assert sha256_file(vertical_cylinders_bundle / "fixture.json") == before


@pytest.mark.parametrize(("argv", "needle"), [
    (["--distance", "nan"], "--distance nan must be a finite number"),
    (["--distance", "1e308"], "--distance 1e+308 must be"),
    (["--distance", "-1"], "--distance -1 must be"),
    (["--tilt-x", "inf"], "--tilt-x inf must be a finite number"),
    (["--tilt-y", "85"], "--tilt-y 85 must be"),
    (["--shift", "1e308,0"], "--shift 1e+308 must be"),
    (["--shift", "nan,0"], "--shift nan must be a finite number"),
    (["--n", "0"], "--n/--sequence 0 must be"),
    (["--sequence", "0"], "--n/--sequence 0 must be"),
    (["--seed", "-5"], "--seed -5 must be between 0 and"),
    (["--depth-scale", "nan"], "--depth-scale nan must be a finite number"),
    (["--depth-scale", "1"], "--depth-scale 1 must be"),
    (["--noise", "gaussian:nan"], "--noise 'gaussian:nan' has sigma_mm = nan must be a finite number"),
    (["--noise", "gaussian:1e308"], "--noise 'gaussian:1e308' has sigma_mm = 1e+308"),
    (["--noise", "stereo:grazing_start_deg=inf"], "grazing_start_deg = inf"),
])
def test_every_simulate_number_is_checked_with_its_flag(vertical_cylinders_bundle, tmp_path, capsys, argv, needle):
    out = tmp_path / "cap"
    assert main(["simulate", str(vertical_cylinders_bundle), "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and needle in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_sequence_capture_of_independent_gaussian_frames(vertical_cylinders_bundle, tmp_path, capsys):
    sigma_mm, frames, seed = 1.0, 10, 5
    out = tmp_path / "seq"
    camera = tmp_path / "d415-half.json"  # the D415 at half resolution: the statistics need no more pixels
    d415 = PRESETS["D415"].to_json()
    camera.write_text(json.dumps(d415 | {"name": "D415-half", "width": 640, "height": 360, "fx": 465.0, "fy": 465.0,
                                         "stereo": d415["stereo"] | {"ir_focal_px": 502.5}}), encoding="utf-8")
    assert main(["simulate", str(vertical_cylinders_bundle), "--out", str(out), "--sequence", str(frames),
                 "--camera", str(camera), "--noise", f"gaussian:{sigma_mm:g}", "--seed", str(seed)]) == 0
    assert f"a sequence of {frames} frame(s)" in capsys.readouterr().out
    seq = read_sequence(out)
    assert len(seq) == frames
    record = seq.record
    assert record["source"]["kind"] == "simulator"
    assert record["source"]["camera"]["name"] == "D415-half" and record["source"]["camera"]["width"] == 640
    assert record["source"]["noise"] == {"name": "gaussian", "sigma_mm": sigma_mm}
    assert record["source"]["placement"]["distance_mm"] == 610.0
    assert record["source"]["seeds"] == list(range(seed, seed + frames))
    assert record["device"]["name"] == "simulated D415-half" and record["depth_scale"] == 0.0001
    assert record["device"]["sdk"] == f"depthfix.simulator {__version__}" and record["device"]["serial"] is None
    np.testing.assert_allclose([f["timestamp_s"] for f in record["frames"]], np.arange(frames) / 30.0)
    exact = render_capture(vertical_cylinders_bundle, camera=camera, noise="none", seed=0)
    intr = exact.intrinsics
    v, u = np.mgrid[0:intr.height, 0:intr.width]
    ray_len = np.sqrt(((u - intr.ppx) / intr.fx) ** 2 + ((v - intr.ppy) / intr.fy) ** 2 + 1.0)
    valid = np.isfinite(exact.depth_mm)
    residuals = []
    for k, cap in enumerate(seq):
        assert cap.truth.seed == seed + k
        dt, dr = cap.truth.pose.error_to(exact.truth.pose)
        assert dt == 0.0 and dr == 0.0  # the same pose in every frame
        residuals.append(((cap.depth_mm - exact.depth_mm) * ray_len)[valid])
    res = np.array(residuals)
    print(f"\nsequence: per-frame residual std {res.std(axis=1).min():.4f} to {res.std(axis=1).max():.4f} mm")
    np.testing.assert_allclose(res.std(axis=1), sigma_mm, rtol=SEQUENCE_SIGMA_RTOL)
    r = np.corrcoef(res)[np.triu_indices(frames, 1)]
    assert np.abs(r).max() < INDEPENDENT_R


def _temporaries(parent, name):
    return [p for p in parent.iterdir() if p.name.startswith(f".{name}.") and p.name.endswith(".tmp")]


def _start_simulate(bundle, out, *extra):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([sys.executable, "-m", "depthfix.cli", "simulate", str(bundle), "--out", str(out),
                             "--n", "8", *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, encoding="utf-8",
                            env=env)


def _wait_for_a_written_capture(proc, parent, name, timeout_s=120.0):
    """Wait until the temporary output holds a finished capture folder (the process is mid-write)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and proc.poll() is None:
        for tmp in _temporaries(parent, name):
            if (tmp / "000" / "truth.json").is_file():
                return tmp
        time.sleep(0.05)
    raise AssertionError(f"simulate wrote no capture within {timeout_s} s (exit {proc.poll()})")


@pytest.mark.slow
def test_sigkill_mid_write_leaves_no_temporary_after_the_next_run(vertical_cylinders_bundle, tmp_path):
    out = tmp_path / "cap"
    proc = _start_simulate(vertical_cylinders_bundle, out)
    tmp = _wait_for_a_written_capture(proc, tmp_path, "cap")
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=30)
    assert tmp.is_dir() and not out.exists()  # what the kill leaves behind
    simulate(vertical_cylinders_bundle, out, n=1, seed=3)
    assert _temporaries(tmp_path, "cap") == []
    assert read_capture(out).truth.seed == 3


@pytest.mark.slow
def test_ctrl_c_stops_simulate_cleanly(vertical_cylinders_bundle, tmp_path):
    out = tmp_path / "cap"
    proc = _start_simulate(vertical_cylinders_bundle, out)
    _wait_for_a_written_capture(proc, tmp_path, "cap")
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130 and "interrupted" in err and "Traceback" not in err
    assert not out.exists() and _temporaries(tmp_path, "cap") == []


def test_oversized_camera_is_refused_before_allocating(vertical_cylinders_bundle, tmp_path):
    path = tmp_path / "huge.json"
    path.write_text(json.dumps(PRESETS["D415"].to_json() | {"name": "huge", "width": 20000, "height": 20000,
                                                            "ppx": None, "ppy": None}), encoding="utf-8")
    code = ("import sys\n"
            "from depthfix.cli import main\n"
            f"rc = main(['simulate', {str(vertical_cylinders_bundle)!r}, '--out', {str(tmp_path / 'cap')!r}, "
            f"'--camera', {str(path)!r}])\n"
            "hwm = [line for line in open('/proc/self/status') if line.startswith('VmHWM')][0]\n"
            "print(int(hwm.split()[1]) // 1024)\n"  # peak RSS of this process (reset by exec, unlike ru_maxrss)
            "sys.exit(rc)")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, encoding="utf-8", timeout=120)
    assert run.returncode == 2
    assert f"at most {DEFAULT_LIMITS.max_camera_pixels:,}" in run.stderr and "400,000,000 pixels" in run.stderr
    peak_mb = int(run.stdout.split()[-1])
    print(f"\npeak RSS of the refusing process: {peak_mb} MB")
    assert peak_mb < REFUSAL_RSS_MB
    assert not (tmp_path / "cap").exists()
