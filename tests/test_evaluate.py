import hashlib
import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from depthfix import load_bundle
from depthfix.capture import read_capture
from depthfix.cli import main
from depthfix.errors import DepthfixError, ParameterError
from depthfix.evaluator import EvaluateOptions, Inputs, evaluate, load, signed_distances, write_result
from depthfix.evaluator.errorsply import read_errors_ply
from depthfix.evaluator.options import MAX_CROP_TOLERANCE_MM

# The README's figures ("Known answers on simulated D415 captures at 610 mm"), and the margin each is stated to
README_RMSE_MM = 0.023  # noise-free rmse_mm, given to 3 decimals
README_DIGITS_MM = 0.0005  # half the last digit the README shows
README_POSE_MM, README_POSE_DEG = 0.0002, 0.0003  # "the pose within 0.0002 mm and 0.0003 deg of the truth"
README_COMPLETENESS = 1.000  # given to 3 decimals
README_COMPLETENESS_DIGITS = 0.0005
README_GAUSSIAN_REL = 0.015  # "within 1.5 % of the RMSE under the true pose"
README_DENSITY_REL = 0.008  # "within 0.8 % of (f/z)^2 cos theta"
README_PAPER_POSE_MM, README_PAPER_RMSE_MM = 0.46, 0.19  # the published corner method, to 2 decimals
README_PAPER_DIGITS_MM = 0.005
GAUSSIAN_SIGMA_REL = 0.35  # the RMSE of sigma-mm noise along the ray, against sigma (the ray is not the normal)


def _tree_hash(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _true_pose_rmse(result, capture, bundle):
    truth = capture.truth.pose
    pts = truth.to_fixture(result.pose.to_camera(result.points_mm))
    d = signed_distances(pts, bundle.reference, bundle.face_labels)
    return float(np.sqrt(np.mean(d.signed_mm**2)))


@pytest.mark.slow
def test_noise_free_known_answers(capture_dir, vertical_cylinders_bundle):
    inp = load(capture_dir("vertical-cylinders"), vertical_cylinders_bundle)
    r = evaluate(inp)
    t = r.totals
    dt, dr = r.pose_error
    print(f"noise-free: rmse {t['rmse_mm']:.5f} mm, pose {dt:.6f} mm / {dr:.6f} deg, completeness "
          f"{t['completeness']:.5f}")
    np.testing.assert_allclose(t["rmse_mm"], README_RMSE_MM, atol=README_DIGITS_MM)
    assert dt <= README_POSE_MM and dr <= README_POSE_DEG
    np.testing.assert_allclose(t["completeness"], README_COMPLETENESS, atol=README_COMPLETENESS_DIGITS)
    assert r.data["truth"]["pose_error_mm"] == round(dt, 6) and r.data["truth"]["pose_error_deg"] == round(dr, 8)
    assert r.data["registration"]["markers_used"] == [231, 123, 114, 141]
    # the typed result and its JSON agree, rounded only in the JSON
    typed = r.measurements.totals
    assert t["rmse_mm"] == round(typed.errors.rmse_mm, 9) and t["points"] == typed.errors.points == len(r.points_mm)
    # per-feature metrics sum to the totals
    feats, other = r.metrics["features"], r.metrics["other"]
    assert sum(f["points"] for f in feats) + other["points"] == t["points"] == t["points_in_roi"]
    assert sum(f["within_tolerance"] for f in feats) + other["within_tolerance"] == t["within_tolerance"]
    assert sum(f["expected_pixels"] for f in feats) == t["expected_pixels"]
    np.testing.assert_allclose(sum(f["facing_area_mm2"] for f in feats), t["facing_area_mm2"], rtol=1e-9)
    sq = sum(f["rmse_mm"] ** 2 * f["points"] for f in feats) + (other["rmse_mm"] or 0) ** 2 * other["points"]
    np.testing.assert_allclose(np.sqrt(sq / t["points"]), t["rmse_mm"], rtol=1e-6)
    np.testing.assert_allclose(t["density_px_per_mm2"], t["within_tolerance"] / t["facing_area_mm2"], rtol=1e-9)
    assert [f["label"] for f in feats] == [f.label for f in inp.bundle.features]
    assert feats[0]["params"]["radius_mm"] == 1.0


@pytest.mark.slow
def test_paper_corners_show_their_floor(capture_dir, vertical_cylinders_bundle):
    inp = load(capture_dir("vertical-cylinders"), vertical_cylinders_bundle)
    default = evaluate(inp)
    paper = evaluate(inp, options=EvaluateOptions(corners="paper"))
    d_err, p_err = default.pose_error[0], paper.pose_error[0]
    print(f"pose error: default {d_err:.5f} mm, paper {p_err:.4f} mm; "
          f"rmse default {default.totals['rmse_mm']:.4f}, paper {paper.totals['rmse_mm']:.4f}")
    np.testing.assert_allclose(p_err, README_PAPER_POSE_MM, atol=README_PAPER_DIGITS_MM)
    np.testing.assert_allclose(paper.totals["rmse_mm"], README_PAPER_RMSE_MM, atol=README_PAPER_DIGITS_MM)
    assert d_err <= README_POSE_MM


@pytest.mark.slow
@pytest.mark.parametrize("sigma", [0.5, 1.0, 2.0])
def test_gaussian_rmse_matches_true_pose(sigma, capture_dir, vertical_cylinders_bundle):
    inp = load(capture_dir("vertical-cylinders", f"gaussian:{sigma:g}"), vertical_cylinders_bundle)
    r = evaluate(inp)
    rmse_true = _true_pose_rmse(r, inp.capture, inp.bundle)
    print(f"sigma {sigma}: rmse {r.totals['rmse_mm']:.4f} vs true pose {rmse_true:.4f} "
          f"({100 * abs(r.totals['rmse_mm'] / rmse_true - 1):.2f} %)")
    np.testing.assert_allclose(r.totals["rmse_mm"], rmse_true, rtol=README_GAUSSIAN_REL)
    np.testing.assert_allclose(r.totals["rmse_mm"], sigma, rtol=GAUSSIAN_SIGMA_REL)
    assert not r.pattern_check.mismatch  # noise the backplate shows too is no mismatch


@pytest.mark.slow
def test_flat_plate_density_and_completeness(capture_dir, angled_plates_bundle):
    inp = load(capture_dir("angled-plates"), angled_plates_bundle)
    r = evaluate(inp)
    b, k = inp.bundle, inp.capture.intrinsics
    flat_spec = next(f for f in b.features if f.params["angle_deg"] == 0.0)
    flat = r.measurements.feature(flat_spec.label)
    centre_cam = r.pose.to_camera(np.asarray(flat_spec.params["center_mm"])[None])[0]
    normal_cam = r.pose.R_camera_from_fixture @ np.asarray(flat_spec.params["normal"])
    predicted = k.fx * k.fy / centre_cam[2] ** 2 * abs(normal_cam[2])
    print(f"flat plate density {flat.density_px_per_mm2:.4f} vs predicted {predicted:.4f} "
          f"({100 * abs(flat.density_px_per_mm2 / predicted - 1):.2f} %)")
    np.testing.assert_allclose(flat.density_px_per_mm2, predicted, rtol=README_DENSITY_REL)
    np.testing.assert_allclose(r.totals["completeness"], README_COMPLETENESS, atol=README_COMPLETENESS_DIGITS)


@pytest.mark.slow
def test_write_result_and_cli(capture_dir, vertical_cylinders_bundle, tmp_path, capsys):
    cap = capture_dir("vertical-cylinders")
    before = _tree_hash(cap), _tree_hash(vertical_cylinders_bundle)
    r = evaluate(load(cap, vertical_cylinders_bundle))
    out = write_result(r, tmp_path / "eval")
    data = json.loads((out / "result.json").read_text())
    assert data["schema"] == "depthfix.result/3"
    assert data["inputs"]["depth.png"]["sha256"] == hashlib.sha256((cap / "depth.png").read_bytes()).hexdigest()
    assert data["inputs"]["fixture.json"]["sha256"] == hashlib.sha256(
        (vertical_cylinders_bundle / "fixture.json").read_bytes()).hexdigest()
    assert data["parameters"]["tolerance_mm"] == 2.0 and data["parameters"]["crop_tolerance_mm"] == 3.0
    assert data["parameters"]["allow_mismatch"] is False and data["pattern_check"]["mismatch"] is False
    assert data["units"] == {"length": "mm", "errors.ply": "mm, fixture frame"}
    ply = read_errors_ply(out / "errors.ply")
    assert len(ply) == data["metrics"]["totals"]["points"]
    np.testing.assert_allclose(ply["quality"], r.signed_mm, atol=1e-6)
    np.testing.assert_allclose(np.column_stack([ply["x"], ply["y"], ply["z"]]), r.points_mm, atol=1e-4)
    # the CLI writes the same numbers and refuses to overwrite without --force
    rc = main(["evaluate", str(cap), "--fixture", str(vertical_cylinders_bundle), "--out",
               str(tmp_path / "cli"), "--json"])
    assert rc == 0
    printed = json.loads(capsys.readouterr().out)
    cli = json.loads((tmp_path / "cli" / "result.json").read_text())
    assert printed == cli
    assert cli["metrics"] == data["metrics"] and cli["registration"] == data["registration"]
    assert main(["evaluate", str(cap), "--fixture", str(vertical_cylinders_bundle), "--out",
                 str(tmp_path / "cli")]) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(["evaluate", str(cap), "--fixture", str(vertical_cylinders_bundle), "--register", "pnp"]) == 0
    table = capsys.readouterr().out
    assert "cyl-r6" in table and "total" in table and "register pnp" in table
    assert (_tree_hash(cap), _tree_hash(vertical_cylinders_bundle)) == before


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


BAD_CASES = ["missing-depth", "unreadable-color", "size-mismatch", "absurd-intrinsics", "missing-fx",
             "depth-scale", "all-zero", "other-fixture", "no-markers", "empty-crop", "bundle-hash",
             "bundle-outside"]


@pytest.mark.slow
@pytest.mark.parametrize("case", BAD_CASES)
def test_bad_input_is_a_clear_error_and_writes_nothing(case, capture_dir, vertical_cylinders_bundle,
                                                       angled_plates_bundle, tmp_path, capsys):
    cap = _copy(capture_dir("vertical-cylinders"), tmp_path / "cap")
    bundle = _copy(vertical_cylinders_bundle, tmp_path / "bundle")
    args = ["evaluate", str(cap), "--fixture", str(bundle), "--out", str(tmp_path / "out")]
    expect = {
        "missing-depth": "lacks depth.png", "unreadable-color": "cannot read image",
        "size-mismatch": "color.png is 640x360 but depth.png is 1280x720",
        "absurd-intrinsics": "fx = 5e+06 must be between 1 and 1e+06", "missing-fx": "lacks fx",
        "depth-scale": "puts the median depth at 7.7 mm", "all-zero": "all zero",
        "other-fixture": "another fixture's markers", "no-markers": "saw no ArUco markers",
        "empty-crop": "crop to the pattern is empty", "bundle-hash": "does not match fixture.json",
        "bundle-outside": "names a file outside its bundle",
    }[case]
    intr = json.loads((cap / "intrinsics.json").read_text())
    if case == "missing-depth":
        (cap / "depth.png").unlink()
    elif case == "unreadable-color":
        (cap / "color.png").write_bytes(b"not a png")
    elif case == "size-mismatch":
        img = cv2.imread(str(cap / "color.png"))
        cv2.imwrite(str(cap / "color.png"), cv2.resize(img, (640, 360)))
    elif case in ("absurd-intrinsics", "missing-fx"):
        if case == "missing-fx":
            del intr["fx"]
        else:
            intr["fx"] = 5e6
        (cap / "intrinsics.json").write_text(json.dumps(intr))
    elif case == "depth-scale":
        args += ["--depth-scale", "0.000001"]
    elif case == "all-zero":
        cv2.imwrite(str(cap / "depth.png"), np.zeros((720, 1280), np.uint16))
    elif case == "other-fixture":
        img = cv2.imread(str(cap / "color.png"))
        from depthfix.aruco import dictionary
        b = load_bundle(bundle)
        for m in b.markers:  # paint every marker over with one of another dictionary id set
            q = cv2.aruco.ArucoDetector(dictionary(b.dictionary)).detectMarkers(img)[0]
            for c in q:
                x0, y0 = c.reshape(4, 2).min(axis=0).astype(int)
                x1, y1 = c.reshape(4, 2).max(axis=0).astype(int)
                img[y0:y1, x0:x1] = cv2.cvtColor(cv2.aruco.generateImageMarker(
                    dictionary(b.dictionary), 500 + m.id % 100, max(x1 - x0, y1 - y0))[:y1 - y0, :x1 - x0],
                    cv2.COLOR_GRAY2BGR)
            break
        cv2.imwrite(str(cap / "color.png"), img)
    elif case == "no-markers":
        cv2.imwrite(str(cap / "color.png"), np.full((720, 1280, 3), 128, np.uint8))
    elif case == "empty-crop":
        depth = cv2.imread(str(cap / "depth.png"), cv2.IMREAD_UNCHANGED)
        h, w = depth.shape
        depth[h // 2 - 100:h // 2 + 100, w // 2 - 100:w // 2 + 100] = 0  # a hole where the pattern is
        cv2.imwrite(str(cap / "depth.png"), depth)
    elif case == "bundle-hash":
        with open(bundle / "reference.ply", "ab") as fh:
            fh.write(b"\0")
    elif case == "bundle-outside":
        meta = json.loads((bundle / "fixture.json").read_text())
        meta["files"]["../evil.ply"] = "0" * 64
        (bundle / "fixture.json").write_text(json.dumps(meta))
    before = _tree_hash(cap), _tree_hash(bundle)
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and expect in err, err
    assert "Traceback" not in err
    assert not (tmp_path / "out").exists()
    assert not any(p.name.startswith(".out") for p in tmp_path.iterdir())
    assert (_tree_hash(cap), _tree_hash(bundle)) == before
    if case == "depth-scale":
        with pytest.raises(DepthfixError, match="implausible"):
            load(cap, bundle, depth_scale=0.000001)


JOINT_REG_RMS_MM = 1.0  # one plane through all four stickers: well inside the 2 mm refusal limit


@pytest.mark.slow
def test_joint_plane_registers_where_noisy_stereo_defeats_per_marker_planes(tmp_path, vertical_cylinders_bundle):
    # D435 (fx 640) at 610 mm with real stereo matching: the stickers are ~21 px wide and their depth is
    # noisy and correlated over the matching block, so a plane per sticker tilts by millimetres.
    from depthfix.simulator import simulate

    cap = tmp_path / "d435-sgbm"
    simulate(vertical_cylinders_bundle, cap, camera="D435", noise="sgbm", seed=3)
    inp = load(cap, vertical_cylinders_bundle)
    with pytest.raises(DepthfixError) as info:
        evaluate(inp)
    assert "--corners joint" in str(info.value) and "noisy" in str(info.value)
    joint = evaluate(inp, options=EvaluateOptions(corners="joint"))
    print(f"joint: registration rms {joint.registration.rms_mm:.3f} mm, pose error "
          f"{joint.pose_error[0]:.3f} mm / {joint.pose_error[1]:.3f} deg")
    assert joint.registration.rms_mm < JOINT_REG_RMS_MM


@pytest.mark.slow
def test_joint_plane_is_exact_without_noise(capture_dir, vertical_cylinders_bundle):
    joint = evaluate(capture_dir("vertical-cylinders"), vertical_cylinders_bundle, EvaluateOptions(corners="joint"))
    assert joint.pose_error[0] <= README_POSE_MM and joint.pose_error[1] <= README_POSE_DEG
    np.testing.assert_allclose(joint.totals["rmse_mm"], README_RMSE_MM, atol=README_DIGITS_MM)


@pytest.mark.parametrize("where", ["capture", "inside-capture", "holds-capture", "inside-bundle"])
def test_out_at_or_inside_an_input_is_refused_before_any_work(where, capture_dir, vertical_cylinders_bundle,
                                                              monkeypatch, capsys):
    import depthfix.evaluator.pipeline as pipeline

    def never(*args, **kwargs):
        raise AssertionError("evaluate ran although --out was refused")

    monkeypatch.setattr(pipeline, "evaluate", never)
    cap = capture_dir("vertical-cylinders")
    out = {"capture": cap, "inside-capture": cap / "result", "holds-capture": cap.parent,
           "inside-bundle": vertical_cylinders_bundle / "result"}[where]
    before = _tree_hash(cap), _tree_hash(vertical_cylinders_bundle)
    code = main(["evaluate", str(cap), "--fixture", str(vertical_cylinders_bundle), "--out", str(out), "--force"])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("error: the output ") and "input" in err, err
    assert (_tree_hash(cap), _tree_hash(vertical_cylinders_bundle)) == before
    assert not (cap / "result").exists() and not (vertical_cylinders_bundle / "result").exists()


def test_write_result_refuses_an_out_inside_the_capture(capture_dir, vertical_cylinders_bundle):
    r = evaluate(capture_dir("vertical-cylinders"), vertical_cylinders_bundle)
    for out in (capture_dir("vertical-cylinders") / "result", vertical_cylinders_bundle / "sub" / "result"):
        with pytest.raises(DepthfixError, match="input"):
            write_result(r, out)
        assert not out.exists()


def _sequence(capture: Path, folder: Path, n: int) -> Path:
    """A sequence of ``n`` copies of a capture's frame (depth shifted 0.1 mm per frame)."""
    from depthfix.images import read_image_file
    from depthfix.sequence import CaptureInfo, Frame, SequenceWriter

    cap = read_capture(capture)
    raw = read_image_file(capture / "depth.png", depth=16)
    folder.mkdir()
    w = SequenceWriter(folder, cap.intrinsics, CaptureInfo(source={"kind": "test"}))
    for i in range(n):
        w.add(Frame(cap.color, raw, timestamp_s=i / 30, truth=cap.truth))
    w.close()
    return folder


def test_inputs_are_recorded_however_evaluate_is_called(capture_dir, vertical_cylinders_bundle, tmp_path):
    cap = capture_dir("vertical-cylinders")
    expected = {name: hashlib.sha256((cap / name).read_bytes()).hexdigest()
                for name in ("color.png", "depth.png", "intrinsics.json", "truth.json")}
    expected["fixture.json"] = hashlib.sha256((vertical_cylinders_bundle / "fixture.json").read_bytes()).hexdigest()
    calls = {
        "paths": lambda: evaluate(cap, vertical_cylinders_bundle),
        "inputs": lambda: evaluate(load(cap, vertical_cylinders_bundle)),
        "objects": lambda: evaluate(read_capture(cap), load_bundle(vertical_cylinders_bundle)),
    }
    rmse = set()
    for how, call in calls.items():
        r = call()
        assert {k: v["sha256"] for k, v in r.data["inputs"].items()} == expected, how
        assert r.data["inputs"]["color.png"]["path"] == str((cap / "color.png").resolve())
        rmse.add(r.totals["rmse_mm"])
    assert len(rmse) == 1
    # a sequence's frame given as an object is found again, with the sequence's own files
    seq = _sequence(cap, tmp_path / "seq", 2)
    from depthfix.sequence import read_sequence

    r = evaluate(read_sequence(seq).frame(1), vertical_cylinders_bundle)
    assert sorted(r.data["inputs"]) == ["capture.json", "fixture.json", "frames/000001/color.png",
                                        "frames/000001/depth.png", "frames/000001/truth.json", "intrinsics.json"]
    # a capture made in memory says its files are not recorded
    mem = read_capture(cap)
    from dataclasses import replace

    r = evaluate(replace(mem, source=None), vertical_cylinders_bundle)
    assert sorted(r.data["inputs"]) == ["fixture.json"]
    assert any("given in memory" in n for n in r.data["notes"])


def test_a_sequence_path_is_evaluated_whole_and_frame_k_alone(capture_dir, vertical_cylinders_bundle, tmp_path):
    cap = capture_dir("vertical-cylinders")
    seq = _sequence(cap, tmp_path / "seq", 3)  # three copies of one frame: the median frame is that frame
    single = evaluate(cap, vertical_cylinders_bundle)
    for r in (evaluate(seq, vertical_cylinders_bundle), evaluate(load(seq, vertical_cylinders_bundle))):
        assert r.data["notes"][0].startswith("sequence of 3 frames: 3 evaluated") and r.notes[0] == r.data["notes"][0]
        assert {f"frames/00000{k}/depth.png" for k in range(3)} <= set(r.data["inputs"])
        np.testing.assert_allclose(r.totals["rmse_mm"], single.totals["rmse_mm"], rtol=1e-12)
        assert r.data["metrics"]["temporal"]["noise_median_mm"] == 0.0
        assert r.data["metrics"]["per_frame"]["totals"]["rmse_mm"]["median"] == single.totals["rmse_mm"]
        np.testing.assert_allclose(r.data["metrics"]["systematic"]["totals"]["rmse_mm"], single.totals["rmse_mm"],
                                   rtol=1e-12)  # the median of three copies of a frame is that frame
        assert [f["label"] for f in r.data["metrics"]["per_frame"]["features"]] == [
            f["label"] for f in single.metrics["features"]]
    picked = evaluate(load(seq, vertical_cylinders_bundle, frame=2))
    assert "sequence" not in picked.data and not any("sequence" in n for n in picked.data["notes"])
    assert "frames/000002/color.png" in picked.data["inputs"] and "frames/000000/color.png" not in picked.data["inputs"]
    # the command adds nothing of its own: its result.json is the library's
    assert main(["evaluate", str(seq), "--fixture", str(vertical_cylinders_bundle), "--out",
                 str(tmp_path / "cli")]) == 0
    assert json.loads((tmp_path / "cli" / "result.json").read_text())["notes"] == r.data["notes"]


def test_evaluate_refuses_arguments_it_cannot_take(capture_dir, vertical_cylinders_bundle):
    inp = load(capture_dir("vertical-cylinders"), vertical_cylinders_bundle)
    cases = [(lambda: evaluate(inp, vertical_cylinders_bundle), "bundle"),
             (lambda: evaluate(capture_dir("vertical-cylinders")), "bundle"),
             (lambda: evaluate(capture_dir("vertical-cylinders"), vertical_cylinders_bundle, files={}), "files"),
             (lambda: evaluate(42, vertical_cylinders_bundle), "capture")]
    for call, param in cases:
        with pytest.raises(ParameterError) as exc:
            call()
        assert exc.value.param == param
    assert isinstance(inp, Inputs)


@pytest.mark.parametrize(("kwargs", "param", "text"), [
    ({"tolerance_mm": 0}, "tolerance_mm", "tolerance_mm = 0 must be positive"),
    ({"tolerance_mm": float("nan")}, "tolerance_mm", "must be a finite number"),
    ({"crop_tolerance_mm": 1e308}, "crop_tolerance_mm", f"must be between 0 and {MAX_CROP_TOLERANCE_MM:g}"),
    ({"crop_tolerance_mm": float("inf")}, "crop_tolerance_mm", "must be a finite number"),
    ({"crop_tolerance_mm": -1.0}, "crop_tolerance_mm", "must be between 0 and"),
    ({"crop_tolerance_mm": MAX_CROP_TOLERANCE_MM + 0.5}, "crop_tolerance_mm", "must be between 0 and"),
    ({"seed": -5}, "seed", "seed = -5 must be at least 0"),
    ({"seed": 1.5}, "seed", "must be a whole number"),
    ({"corners": "subpixel"}, "corners", "must be one of default, joint, paper"),
    ({"register": "icp"}, "register", "must be one of umeyama, pnp"),
    ({"allow_mismatch": "yes"}, "allow_mismatch", "must be True or False"),
])
def test_options_name_the_library_parameter(kwargs, param, text):
    with pytest.raises(ParameterError) as exc:
        EvaluateOptions(**kwargs)
    assert exc.value.param == param and text in str(exc.value)


@pytest.mark.slow
def test_the_largest_crop_tolerance_stays_inside_the_window(capture_dir, vertical_cylinders_bundle):
    b = load_bundle(vertical_cylinders_bundle)
    r = evaluate(capture_dir("vertical-cylinders"), b, EvaluateOptions(crop_tolerance_mm=MAX_CROP_TOLERANCE_MM))
    lo, hi = b.window_mm
    assert np.all(r.points_mm[:, :2] >= lo) and np.all(r.points_mm[:, :2] <= hi)
    # the wall stands 150 mm behind the backplate: not one point of it
    assert r.points_mm[:, 2].min() >= b.roi_mm[0][2] - MAX_CROP_TOLERANCE_MM
    np.testing.assert_allclose(r.totals["rmse_mm"], README_RMSE_MM, atol=0.01)




def test_evaluate_gates_on_the_headline_with_exit_codes(capture_dir, vertical_cylinders_bundle, tmp_path, capsys):
    """Issue 17: ``--max-rmse`` / ``--min-density`` print the verdict; exit 0 on a pass, 1 on a fail, 2 for bad input.

    The limits are set from the capture's own headline, evaluated without them (the oracle), either side of it.
    """
    cap = capture_dir("vertical-cylinders", "gaussian:0.5")
    totals = evaluate(cap, vertical_cylinders_bundle).totals
    rmse, density = totals["rmse_mm"], totals["density_px_per_mm2"]
    fixture = ["--fixture", str(vertical_cylinders_bundle)]
    assert main(["evaluate", str(cap), *fixture, "--max-rmse", f"{rmse * 1.01}", "--min-density",
                 f"{density * 0.99}"]) == 0
    assert "\nverdict: pass: rmse_mm" in capsys.readouterr().out
    out = tmp_path / "judged"
    assert main(["evaluate", str(cap), *fixture, "--max-rmse", f"{rmse * 0.99}", "--out", str(out)]) == 1
    assert f"verdict: fail: rmse_mm {rmse:.4g} mm > {rmse * 0.99:g} mm" in capsys.readouterr().out
    verdict = json.loads((out / "result.json").read_text(encoding="utf-8"))["verdict"]
    assert verdict["passed"] is False and verdict["checks"][0]["value"] == rmse
    assert main(["evaluate", str(cap), *fixture, "--min-density", f"{density * 1.01}", "--json"]) == 1
    assert json.loads(capsys.readouterr().out)["verdict"]["checks"][0]["metric"] == "density_px_per_mm2"
    for bad, flag in (("-1", "--max-rmse"), ("inf", "--min-density"), ("nan", "--max-rmse")):
        assert main(["evaluate", str(cap), *fixture, flag, bad]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"error: {flag} ") and "Traceback" not in err


def test_a_result_names_the_camera_that_made_it(capture_dir, vertical_cylinders_bundle, tmp_path):
    """Issue 17: device and settings from capture.json, or from a simulated frame's truth.json (its preset)."""
    cap = capture_dir("vertical-cylinders")
    single = evaluate(cap, vertical_cylinders_bundle).data
    truth = json.loads((cap / "truth.json").read_text(encoding="utf-8"))
    assert single["device"]["name"] == f"simulated {truth['camera']['name']}" and single["device"]["serial"] is None
    assert single["settings"]["preset"] == truth["camera"]["name"]
    assert single["settings"]["resolution"] == f"{truth['camera']['width']}x{truth['camera']['height']}"
    assert single["settings"]["fps"] == truth["camera"]["fps"]
    from depthfix.images import read_image_file
    from depthfix.sequence import CaptureInfo, Frame, SequenceWriter

    k = read_capture(cap).intrinsics
    raw = read_image_file(cap / "depth.png", depth=16)
    color = read_capture(cap).color
    info = CaptureInfo(source={"kind": "realsense-bag", "file": "x.bag"},
                       device={"name": "Intel RealSense D415", "serial": "821312060313", "firmware": "5.16.0.1",
                               "sdk": "2.59.0"},
                       streams=({"name": "color", "width": k.width, "height": k.height, "fps": 30, "format": "rgb8"},
                                {"name": "depth", "width": 848, "height": 480, "fps": 15, "format": "z16"}),
                       options={"Stereo Module": {"visual_preset": 3.0, "laser_power": 150.0}},
                       filters=({"name": "spatial", "options": {"alpha": 0.5}},), alignment={"method": "rs2.align"})
    seq = tmp_path / "seq"
    seq.mkdir()
    w = SequenceWriter(seq, k, info)
    w.add(Frame(color, raw, timestamp_s=0.0))
    w.close()
    for data in (evaluate(seq, vertical_cylinders_bundle).data, evaluate(load(seq, vertical_cylinders_bundle,
                                                                               frame=0)).data):
        assert data["device"] == {"name": "Intel RealSense D415", "serial": "821312060313", "firmware": "5.16.0.1",
                                  "sdk": "2.59.0"}
        st = data["settings"]
        assert (st["resolution"], st["fps"], st["preset"]) == ("848x480", 15, "3")  # the depth stream's
        assert st["filters"] == [{"name": "spatial", "options": {"alpha": 0.5}}]
        assert st["alignment"] == {"method": "rs2.align"} and st["options"]["Stereo Module"]["laser_power"] == 150.0


def test_an_evaluation_computes_on_one_blas_and_one_opencv_thread_and_restores_both(capture_dir,
                                                                                    vertical_cylinders_bundle,
                                                                                    monkeypatch):
    """Inside evaluate (seen from its marker search) BLAS and OpenCV run one thread each; after it, as before."""
    from threadpoolctl import threadpool_info

    import depthfix.evaluator.engine as engine

    seen = []
    search = engine.detect_markers

    def spy(*args, **kwargs):
        seen.append((cv2.getNumThreads(), sorted({i["num_threads"] for i in threadpool_info()
                                                  if i["user_api"] == "blas"})))
        return search(*args, **kwargs)

    monkeypatch.setattr(engine, "detect_markers", spy)
    cv2.setNumThreads(2)
    try:
        evaluate(capture_dir("vertical-cylinders", "gaussian:0.5"), vertical_cylinders_bundle)
        assert seen and seen[0] == (1, [1])
        assert cv2.getNumThreads() == 2
    finally:
        cv2.setNumThreads(-1)  # OpenCV's default again
