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
    rerun_cli = shutil.which("rerun", path=str(Path(sys.executable).parent)) or "rerun"  # rerun-sdk's CLI
    verify = subprocess.run([rerun_cli, "rrd", "verify", str(rrd)], capture_output=True, encoding="utf-8",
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


def test_rerun_save_refuses_an_existing_file_without_force(tmp_path, vertical_cylinders_bundle, capsys):
    rrd = tmp_path / "view.rrd"
    rrd.write_bytes(b"mine")
    assert main(["live", str(tmp_path), "--fixture", str(vertical_cylinders_bundle), "--rerun-save", str(rrd)]) == 2
    assert "already exists" in capsys.readouterr().err and rrd.read_bytes() == b"mine"
