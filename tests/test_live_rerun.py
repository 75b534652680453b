"""The Rerun view: a .rrd that rerun itself verifies, read back chunk by chunk against live.jsonl."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from live_recordings import render_frames, write_sequence

from depthfix import load_bundle
from depthfix.cli import main
from depthfix.sequence import read_sequence

rr = pytest.importorskip("rerun")
FLOAT32_REL = 1e-6  # points are logged as float32


@pytest.fixture(autouse=True)
def _no_analytics(monkeypatch):
    monkeypatch.setenv("CI", "1")  # the Rerun SDK sends no analytics when CI is set


def _columns(path: Path) -> dict[str, list[tuple[int | None, object]]]:
    """``{entity path: [(frame, value of the chunk's data column)]}`` read with rerun's own reader."""
    from rerun.chunk import RrdReader

    out: dict[str, list] = {}
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        names = batch.schema.names
        data = [n for n in names if ":" in n]
        frames = batch.column("frame").to_pylist() if "frame" in names else [None] * batch.num_rows
        for name in data:
            for f, v in zip(frames, batch.column(name).to_pylist(), strict=True):
                out.setdefault(f"{chunk.entity_path}#{name}", []).append((f, v))
    return out


def test_the_rrd_verifies_and_holds_live_jsonl_s_numbers(tmp_path, vertical_cylinders_bundle, capsys):
    bundle = load_bundle(vertical_cylinders_bundle)
    ids = [m.id for m in bundle.markers]
    seq = write_sequence(tmp_path / "seq", bundle, render_frames(bundle, 4, noise=["none", "gaussian:0.5"] * 2),
                         hidden={2: ids[:2]})
    rrd, out = tmp_path / "view.rrd", tmp_path / "out"
    assert main(["live", str(seq), "--fixture", str(vertical_cylinders_bundle), "--out", str(out),
                 "--rerun-save", str(rrd)]) == 0
    verify = subprocess.run([_rerun_cli(), "rrd", "verify", str(rrd)], capture_output=True, encoding="utf-8",
                            env={"CI": "1", "PATH": "/usr/bin:/bin"}, timeout=120)
    assert verify.returncode == 0, verify.stderr
    lines = [json.loads(x) for x in (out / "live.jsonl").read_text(encoding="utf-8").splitlines()]
    cols = _columns(rrd)
    rmse = sorted(cols["/metrics/total/rmse_mm#Scalars:scalars"])
    ok = [x for x in lines if x["status"] == "ok"]
    assert [f for f, _ in rmse] == [x["position"] for x in ok] == [0, 1, 3]  # frame 2 refused: no metric logged
    np.testing.assert_allclose([v[0] for _, v in rmse], [x["totals"]["rmse_mm"] for x in ok], atol=1e-9)
    label = ok[0]["features"][2]["label"]
    density = sorted(cols[f"/metrics/by_feature/density_px_per_mm2/{label}#Scalars:scalars"])
    np.testing.assert_allclose([v[0] for _, v in density], [x["features"][2]["density_px_per_mm2"] for x in ok],
                               atol=1e-9)
    fill = sorted(cols["/metrics/total/fill_rate#Scalars:scalars"])
    np.testing.assert_allclose([v[0] for _, v in fill], [x["fill_rate"] for x in ok], atol=1e-9)
    # the refusal is logged as text; the mesh once, static; a cloud per evaluated frame, one point per cropped point
    (log,) = [v for k, vs in cols.items() if k.startswith("/log#TextLog:text") for _, v in vs]
    assert "frame 2 refused: markers:" in str(log)
    mesh = cols["/fixture/reference#Mesh3D:vertex_positions"]
    assert len(mesh) == 1 and mesh[0][0] is None and len(mesh[0][1]) == len(bundle.reference.vertices)
    clouds = sorted(cols["/fixture/cloud#Points3D:positions"], key=lambda x: x[0])
    assert [f for f, _ in clouds] == [0, 1, 3]
    assert [len(p) for _, p in clouds] == [x["totals"]["points"] for x in ok]
    images = cols["/camera/image#EncodedImage:blob"]
    assert sorted(f for f, _ in images) == [0, 1, 2, 3]  # every frame's image, refused ones too
    assert set(cols) >= {"/camera/image/markers#LineStrips2D:strips", "/camera/image/fixture#LineStrips2D:strips",
                         "/camera/image/features#LineStrips2D:strips", "/fixture/camera#Pinhole:image_from_camera"}
    assert "wrote" in capsys.readouterr().out


def _rerun_cli() -> str:
    return shutil.which("rerun", path=str(Path(sys.executable).parent)) or "rerun"  # rerun-sdk's CLI


def _decode(blob) -> np.ndarray:
    import cv2

    return cv2.imdecode(np.frombuffer(bytes(np.asarray(blob, np.uint8)), np.uint8), cv2.IMREAD_UNCHANGED)


def test_the_rrd_holds_the_layout_the_depth_and_the_error_images(tmp_path, vertical_cylinders_bundle):
    """Issue 20's done-when: ``rerun rrd print`` shows a blueprint store naming every pane; the depth image is the
    recording's depth (decoded by OpenCV from the file's PNG blob); the error image colours the cropped points."""
    from depthfix.evaluator.errorsply import diverging_colors
    from depthfix.live.rerunlayout import label_box

    bundle = load_bundle(vertical_cylinders_bundle)
    seq = write_sequence(tmp_path / "seq", bundle, render_frames(bundle, 3))
    rrd, out = tmp_path / "view.rrd", tmp_path / "out"
    assert main(["live", str(seq), "--fixture", str(vertical_cylinders_bundle), "--out", str(out),
                 "--rerun-save", str(rrd)]) == 0
    env = {"CI": "1", "PATH": "/usr/bin:/bin"}
    printed = subprocess.run([_rerun_cli(), "rrd", "print", "-vvv", str(rrd)], capture_output=True, encoding="utf-8",
                             env=env, timeout=120, check=True).stdout
    assert "Blueprint," in printed  # a StoreId(Blueprint, ...): the layout travels with the file
    for title in ("RMSE by feature (mm)", "depth (mm)", "signed error (±2 mm, as errors.ply)",
                  "temporal σ (mm, from 3 frames)", "3D: reference, error-coloured cloud, camera",
                  "registration RMS (mm)", "fill rate", "total bias (mm)", "density (1/mm²)"):
        assert title in printed, title
    cols = _columns(rrd)
    lines = [json.loads(x) for x in (out / "live.jsonl").read_text(encoding="utf-8").splitlines()]
    recorded = read_sequence(seq)
    depth = sorted(cols["/camera/depth#EncodedDepthImage:blob"], key=lambda x: x[0])
    assert [f for f, _ in depth] == [0, 1, 2]
    for f, blob in depth:
        raw = _decode(blob[0])
        units = np.rint(np.nan_to_num(recorded.frame(f).depth_mm) / (recorded.intrinsics.depth_scale * 1000.0))
        assert raw.dtype == np.uint16
        np.testing.assert_array_equal(raw, units)  # the recording's raw depth, every pixel
    (meter,) = {v[0] for _, v in cols["/camera/depth#EncodedDepthImage:meter"]}
    assert meter == pytest.approx(1.0 / recorded.intrinsics.depth_scale)
    errors = sorted(cols["/camera/error#EncodedImage:blob"], key=lambda x: x[0])
    assert [f for f, _ in errors] == [0, 1, 2]
    img = cv2_rgb(_decode(errors[0][1][0]))
    flat = img.reshape(-1, 3).astype(int)
    background, no_depth = (70, 70, 70), (0, 0, 0)  # around the pattern; a pattern pixel without depth
    coloured = ~np.all(flat == background, axis=1) & ~np.all(flat == no_depth, axis=1)
    # one coloured pixel a cropped point (the depth is aligned to colour: a point reprojects onto its pixel)
    assert abs(coloured.sum() - lines[0]["totals"]["points"]) <= 0.01 * lines[0]["totals"]["points"]
    # a noise-free frame: the errors are hundredths of a mm, the diverging map's near-white middle
    centre = diverging_colors(np.zeros(1), 2.0)[0].astype(int)
    assert np.abs(img.reshape(-1, 3)[coloured].astype(int) - centre).max() <= 12
    # sigma from the third frame on, with its image
    assert [f for f, _ in cols["/camera/temporal_sigma#EncodedImage:blob"]] == [2]
    assert [f for f, _ in cols["/metrics/total/temporal_sigma_mm#Scalars:scalars"]] == [2]
    # one series a feature in the RMSE pane, each named by its feature's label
    labels = [f.label for f in bundle.features]
    for label in labels:
        (name,) = [v for _, v in cols[f"/metrics/by_feature/rmse_mm/{label}#SeriesLines:names"]]
        assert name == [label]
    # marker ids beside (outside) their markers; feature labels whose boxes do not overlap
    (ids,) = [v for f, v in cols["/camera/image/marker_ids#Points2D:positions"] if f == 0]
    (squares,) = [v for f, v in cols["/camera/image/markers#LineStrips2D:strips"] if f == 0]
    for p, sq in zip(ids, squares, strict=True):
        sq = np.asarray(sq)[:4]
        assert np.linalg.norm(np.asarray(p) - sq.mean(axis=0)) > np.abs(sq - sq.mean(axis=0)).max()
    (placed,) = [v for f, v in cols["/camera/image/feature_labels#Points2D:positions"] if f == 0]
    (texts,) = [v for f, v in cols["/camera/image/feature_labels#Points2D:labels"] if f == 0]
    assert sorted(texts) == sorted(labels)
    height = _label_height(cols)
    boxes = [label_box(x, y, t, height) for (x, y), t in zip(placed, texts, strict=True)]
    for i, a in enumerate(boxes):
        for b in boxes[i + 1:]:
            assert not (a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]), (a, b)


def cv2_rgb(img: np.ndarray) -> np.ndarray:
    return img[..., ::-1]  # OpenCV decodes BGR


def _label_height(cols) -> float:
    """The label height the sink used: three times the radius of its legend swatches (static)."""
    (radii,) = [v for _, v in cols["/camera/depth/legend#Points2D:radii"]]
    return 3 * radii[0]


def test_rerun_save_refuses_an_existing_file_without_force(tmp_path, vertical_cylinders_bundle, capsys):
    rrd = tmp_path / "view.rrd"
    rrd.write_bytes(b"mine")
    assert main(["live", str(tmp_path / "capture"), "--fixture", str(vertical_cylinders_bundle), "--rerun-save",
                 str(rrd)]) == 2
    assert "already exists" in capsys.readouterr().err and rrd.read_bytes() == b"mine"


def test_the_siemens_star_s_mtf_is_logged_per_frame(tmp_path, bundle_dir):
    from depthfix.simulator import simulate

    star = bundle_dir("siemens-star")
    seq, rrd, out = tmp_path / "seq", tmp_path / "view.rrd", tmp_path / "out"
    simulate(star, seq, sequence=True, n=2, blur_px=1.5)
    assert main(["live", str(seq), "--fixture", str(star), "--out", str(out), "--rerun-save", str(rrd)]) == 0
    lines = [json.loads(x) for x in (out / "live.jsonl").read_text(encoding="utf-8").splitlines()]
    cols = _columns(rrd)
    lateral = sorted(cols["/metrics/resolution/lateral_resolution_mm#Scalars:scalars"])
    np.testing.assert_allclose([v[0] for _, v in lateral], [x["resolution"]["lateral_resolution_mm"] for x in lines],
                               rtol=1e-12)
    curves = sorted(cols["/resolution/mtf#LineStrips2D:strips"], key=lambda x: x[0])
    assert [f for f, _ in curves] == [x["position"] for x in lines]
    for (_, strips), line in zip(curves, lines, strict=True):
        expected = [[m["radius_mm"], m["modulation"]] for m in line["resolution"]["mtf"]]
        np.testing.assert_allclose(np.asarray(strips[0], float), expected, rtol=FLOAT32_REL)
    printed = subprocess.run([_rerun_cli(), "rrd", "print", "-vvv", str(rrd)], capture_output=True,
                             encoding="utf-8", env={"CI": "1", "PATH": "/usr/bin:/bin"}, timeout=120,
                             check=True).stdout
    assert "M(r): modulation against radius (mm)" in printed  # the star's own pane in the layout


def test_view_writes_one_evaluation_in_the_same_layout(tmp_path, vertical_cylinders_bundle, capsys):
    """``depthfix view RESULT_DIR --save``: the layout, the depth and error images, and result.json's RMSE (the live
    evaluator's figure, within the 0.5 % it is tested to agree with a full evaluation)."""
    bundle = load_bundle(vertical_cylinders_bundle)
    (cap,) = render_frames(bundle, 1, noise="gaussian:0.5")
    from depthfix.atomic import atomic_directory
    from depthfix.capture import write_capture

    folder = tmp_path / "cap"
    with atomic_directory(folder, force=False, inputs=[]) as tmp:
        write_capture(tmp, cap.color, cap.depth_mm, cap.intrinsics, cap.truth)
    result = tmp_path / "eval"
    assert main(["evaluate", str(folder), "--fixture", str(vertical_cylinders_bundle), "--out", str(result)]) == 0
    rrd = tmp_path / "one.rrd"
    assert main(["view", str(result), "--save", str(rrd)]) == 0
    assert f"wrote {rrd}" in capsys.readouterr().out
    printed = subprocess.run([_rerun_cli(), "rrd", "print", "-vvv", str(rrd)], capture_output=True, encoding="utf-8",
                             env={"CI": "1", "PATH": "/usr/bin:/bin"}, timeout=120, check=True).stdout
    assert "Blueprint," in printed and "RMSE by feature (mm)" in printed
    cols = _columns(rrd)
    assert len(cols["/camera/depth#EncodedDepthImage:blob"]) == 1 and len(cols["/camera/error#EncodedImage:blob"]) == 1
    recorded = json.loads((result / "result.json").read_text(encoding="utf-8"))["metrics"]["totals"]["rmse_mm"]
    ((_, (rmse,)),) = cols["/metrics/total/rmse_mm#Scalars:scalars"]
    assert rmse == pytest.approx(recorded, rel=0.005)


def test_view_refuses_a_result_whose_capture_changed(tmp_path, vertical_cylinders_bundle, capsys):
    bundle = load_bundle(vertical_cylinders_bundle)
    seq = write_sequence(tmp_path / "seq", bundle, render_frames(bundle, 2))
    result = tmp_path / "eval"
    assert main(["evaluate", str(seq), "--fixture", str(vertical_cylinders_bundle), "--out", str(result)]) == 0
    depth = seq / "frames" / "000001" / "depth.png"
    depth.write_bytes(depth.read_bytes()[:-1] + b"\0")
    rrd = tmp_path / "v.rrd"
    assert main(["view", str(result), "--save", str(rrd)]) == 2
    err = capsys.readouterr().err
    assert f"error: {depth} changed since {result} was evaluated" in err and not rrd.exists()
    assert main(["view", str(tmp_path), "--save", str(rrd)]) == 2
    assert f"{tmp_path} holds no result.json" in capsys.readouterr().err
