"""Comparison tables on hand-made result sets: medians, best-marking, ties, missing and failed samples."""

from __future__ import annotations

import csv
import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from depthfix.campaign.comparison import CompareOptions, compare, parse_metrics
from depthfix.campaign.orientation import orientation_records
from depthfix.campaign.results import load_records
from depthfix.campaign.tables import to_csv, to_markdown
from depthfix.errors import DepthfixError

EXACT = 1e-12


def _result(root: Path, camera: str, fixture: str, sample: str, rmse: float, density: float, bias: float,
            features: list[dict] | None = None) -> None:
    folder = root / camera / fixture / sample
    folder.mkdir(parents=True)
    data = {
        "schema": "depthfix.result/1",
        "fixture": fixture,
        "campaign": {"groups": {"camera": camera, "fixture": fixture, "sample": sample},
                     "capture": f"{camera}/{fixture}/{sample}", "layout": ["camera", "fixture", "sample"]},
        "metrics": {"totals": {"rmse_mm": rmse, "density_px_per_mm2": density, "bias_mm": bias, "points": 100},
                    "features": features or [], "other": {}},
        "registration": {"rms_mm": 0.1},
    }
    (folder / "result.json").write_text(json.dumps(data), encoding="utf-8")


def _failure(root: Path, camera: str, fixture: str, sample: str, message: str) -> None:
    folder = root / camera / fixture / sample
    folder.mkdir(parents=True)
    data = {"schema": "depthfix.campaign-error/1", "fixture": fixture,
            "campaign": {"groups": {"camera": camera, "fixture": fixture, "sample": sample}},
            "error": {"kind": "depthfix", "message": message}}
    (folder / "error.json").write_text(json.dumps(data), encoding="utf-8")


def _cyl(label: str, r: float, rmse: float, density: float) -> dict:
    return {"label": label, "kind": "cylinder", "params": {"radius_mm": r, "axis": [0, 1, 0]},
            "rmse_mm": rmse, "density_px_per_mm2": density, "bias_mm": 0.0}


@pytest.fixture
def results(tmp_path: Path) -> Path:
    root = tmp_path / "results"
    # fixture "fx": A and B tie on rmse (0.4) and density (2.0); C has 001 failed
    for s, (rm, de, bi) in zip(("000", "001", "002"), ((0.5, 1.0, -0.1), (0.3, 2.0, -0.3), (0.4, 3.0, 0.2)),
                               strict=True):
        _result(root, "A", "fx", s, rm, de, bi, [_cyl("cyl-r2", 2, rm + 0.1, de), _cyl("cyl-r1", 1, rm, de)])
    for s, (rm, de, bi) in zip(("000", "001", "002"), ((0.4, 2.5, 0.05), (0.4, 2.0, 0.1), (0.9, 1.5, 0.3)),
                               strict=True):
        _result(root, "B", "fx", s, rm, de, bi, [_cyl("cyl-r2", 2, rm, de), _cyl("cyl-r1", 1, rm, de)])
    _result(root, "C", "fx", "000", 0.3, 2.6, -0.2, [_cyl("cyl-r2", 2, 0.3, 2.6), _cyl("cyl-r1", 1, 0.3, 2.6)])
    _failure(root, "C", "fx", "001", "registration failed: 2 markers seen")
    _result(root, "C", "fx", "002", 0.7, 2.2, 0.4, [_cyl("cyl-r2", 2, 0.7, 2.2), _cyl("cyl-r1", 1, 0.7, 2.2)])
    # fixture "fy": B failed entirely, C has only sample 000 (001 missing)
    _result(root, "A", "fy", "000", 1.0, 1.0, 0.0)
    _result(root, "A", "fy", "001", 1.2, 1.0, 0.0)
    _failure(root, "B", "fy", "000", "too few markers")
    _failure(root, "B", "fy", "001", "too few markers")
    _result(root, "C", "fy", "000", 2.0, 0.5, 0.0)
    return root


def test_medians_best_ties_missing_failed(results: Path) -> None:
    c = compare(load_records(results), CompareOptions(metrics=("rmse_mm", "density_px_per_mm2", "bias_mm")))
    assert c.by == "camera" and c.columns == ("A", "B", "C")
    rm = c.row("fx", "rmse_mm").cells
    np.testing.assert_allclose([rm["A"].median, rm["B"].median, rm["C"].median], [0.4, 0.4, 0.5], atol=EXACT)
    assert [rm[k].best for k in "ABC"] == [True, True, False]  # tie: both marked
    assert rm["C"].samples == ("000", "002") and rm["C"].failed == ("001",) and rm["C"].missing == ()
    assert rm["C"].expected == 3 and rm["C"].values == (0.3, 0.7)
    de = c.row("fx", "density_px_per_mm2").cells
    np.testing.assert_allclose([de["A"].median, de["B"].median, de["C"].median], [2.0, 2.0, 2.4], atol=EXACT)
    assert [de[k].best for k in "ABC"] == [False, False, True]  # highest wins
    bi = c.row("fx", "bias_mm").cells
    np.testing.assert_allclose([bi["A"].median, bi["B"].median, bi["C"].median], [-0.1, 0.1, 0.1], atol=EXACT)
    assert [bi[k].best for k in "ABC"] == [True, True, True]  # |bias| ties at 0.1
    fy = c.row("fy", "rmse_mm").cells
    np.testing.assert_allclose(fy["A"].median, 1.1, atol=EXACT)  # even count: mean of the middle two
    assert fy["B"].median is None and fy["B"].failed == ("000", "001") and not fy["B"].best
    assert fy["C"].median == 2.0 and fy["C"].missing == ("001",) and fy["C"].expected == 2
    assert [fy[k].best for k in "ABC"] == [True, False, False]
    assert len(c.failures) == 3


def test_markdown_and_csv(results: Path) -> None:
    c = compare(load_records(results), CompareOptions())
    md = to_markdown(c)
    assert "| fx | rmse_mm ↓ | **0.4** | **0.4** | 0.5 (2/3, 1 failed) |" in md
    assert "| fx | density_px_per_mm2 ↑ | 2 | 2 | **2.4** (2/3, 1 failed) |" in md
    assert "| fy | rmse_mm ↓ | **1.1** | failed (2 failed) | 2 (1/2) |" in md
    assert "registration failed: 2 markers seen" in md
    rows = list(csv.DictReader(io.StringIO(to_csv(c), newline="")))  # Python's own CSV reader
    # tidy: one line per sample of each cell: fx 3 + 3 + 3, fy 2 + 2 + 2 samples, for each of 2 metrics
    assert len(rows) == 2 * (9 + 6)
    got = {(r["fixture"], r["metric"], r["camera"]): r for r in rows}  # the cell's figures repeat on its lines
    np.testing.assert_allclose(float(got["fx", "density_px_per_mm2", "C"]["median"]), 2.4, atol=EXACT)
    assert got["fx", "density_px_per_mm2", "C"]["best"] == "1" and got["fx", "rmse_mm", "C"]["best"] == "0"
    assert got["fx", "rmse_mm", "C"]["n_failed"] == "1" and got["fy", "rmse_mm", "C"]["n_missing"] == "1"
    assert got["fy", "rmse_mm", "B"]["median"] == ""
    # one value per cell: no list anywhere, the unit the registry's on every line
    assert all(";" not in v for r in rows for v in r.values())
    assert {(r["metric"], r["unit"]) for r in rows} == {("rmse_mm", "mm"), ("density_px_per_mm2", "1/mm²")}
    # each sample's own value, as planted in its result.json (C/fx/001 failed, C/fy/001 missing)
    cells = {(r["fixture"], r["metric"], r["camera"], r["sample"]): (r["status"], r["value"]) for r in rows}
    assert cells["fx", "rmse_mm", "A", "001"] == ("ok", "0.3")
    assert cells["fx", "density_px_per_mm2", "B", "002"] == ("ok", "1.5")
    assert cells["fx", "rmse_mm", "C", "001"] == ("failed", "")
    assert cells["fy", "rmse_mm", "C", "001"] == ("missing", "")
    assert cells["fy", "rmse_mm", "B", "000"] == ("failed", "")
    for key in {(r["fixture"], r["metric"], r["camera"]) for r in rows}:  # the median is that of the ok lines
        ok = [float(r["value"]) for r in rows
              if (r["fixture"], r["metric"], r["camera"]) == key and r["status"] == "ok"]
        assert int(got[key]["n_values"]) == len(ok)
        if ok:
            np.testing.assert_allclose(float(got[key]["median"]), np.median(ok), atol=EXACT)


def test_feature_rows_sorted_by_size(results: Path) -> None:
    c = compare(load_records(results), CompareOptions(metrics=("rmse_mm",), features=True))
    fx = [r for r in c.feature_rows if r.fixture == "fx"]
    assert [r.feature for r in fx] == ["cyl-r1", "cyl-r2"]
    assert [r.size_value for r in fx] == [1.0, 2.0] and fx[0].size_name == "radius_mm"
    r2 = c.row("fx", "rmse_mm", feature="cyl-r2").cells
    np.testing.assert_allclose([r2["A"].median, r2["B"].median, r2["C"].median], [0.5, 0.4, 0.5], atol=EXACT)
    assert [r2[k].best for k in "ABC"] == [False, True, False]
    assert r2["C"].failed == ("001",)
    assert "cyl-r1 (r = 1 mm)" in to_markdown(c)


def test_ties_at_display_precision(tmp_path: Path) -> None:
    for cam, v in (("A", 0.40001), ("B", 0.4), ("C", 0.4006)):
        _result(tmp_path, cam, "fx", "000", v, 1.0, 0.0)
    c = compare(load_records(tmp_path), CompareOptions(metrics=("rmse_mm",), digits=4))
    assert [c.row("fx", "rmse_mm").cells[k].best for k in "ABC"] == [True, True, False]
    c6 = compare(load_records(tmp_path), CompareOptions(metrics=("rmse_mm",), digits=6))
    assert [c6.row("fx", "rmse_mm").cells[k].best for k in "ABC"] == [False, True, False]


def test_orientation_study(tmp_path: Path) -> None:
    h = [{"label": "cyl-r1", "kind": "cylinder", "params": {"radius_mm": 1, "axis": [-1, 0, 0]}}]
    v = [{"label": "cyl-r1", "kind": "cylinder", "params": {"radius_mm": 1, "axis": [0, 1, 0]}}]
    _result(tmp_path, "D415", "horizontal-cylinders", "000", 0.9, 0.7, 0.0, h)
    _result(tmp_path, "D415", "horizontal-cylinders", "001", 0.7, 0.6, 0.0, h)
    _result(tmp_path, "D415", "vertical-cylinders", "000", 0.4, 1.4, 0.0, v)
    _result(tmp_path, "D415", "spheres", "000", 0.4, 1.4, 0.0, [{"label": "s", "kind": "sphere", "params": {}}])
    recs = orientation_records(load_records(tmp_path))
    assert sorted(r.fixture for r in recs) == ["horizontal", "horizontal", "vertical"]
    c = compare(recs, CompareOptions())
    np.testing.assert_allclose(c.row("horizontal", "rmse_mm").cells["D415"].median, 0.8, atol=EXACT)
    assert orientation_records([r for r in load_records(tmp_path) if r.fixture != "vertical-cylinders"]) == []


def test_bad_input(tmp_path: Path, results: Path) -> None:
    with pytest.raises(DepthfixError, match="unknown metric 'rmse'"):
        parse_metrics("rmse,density_px_per_mm2")
    with pytest.raises(DepthfixError, match="no results found"):
        (tmp_path / "empty").mkdir()
        load_records(tmp_path / "empty")
    with pytest.raises(DepthfixError, match="not a group field"):
        compare(load_records(results), CompareOptions(by="distance"))
    bad = tmp_path / "bad" / "A" / "fx" / "000"
    bad.mkdir(parents=True)
    (bad / "result.json").write_text("{not json", encoding="utf-8")
    with pytest.raises(DepthfixError, match="cannot read"):
        load_records(tmp_path / "bad")


def test_cli_compare(results: Path, tmp_path: Path) -> None:
    out = tmp_path / "tables"
    p = subprocess.run([sys.executable, "-m", "depthfix.cli", "compare", str(results), "--out", str(out)],
                       capture_output=True, encoding="utf-8", check=False)
    assert p.returncode == 0, p.stderr
    assert "| fx | rmse_mm ↓ | **0.4** | **0.4** | 0.5 (2/3, 1 failed) |" in p.stdout
    assert (out / "compare.md").read_text(encoding="utf-8").startswith("Comparison by camera")
    assert 'data-median="2.4' in (out / "compare.html").read_text(encoding="utf-8")
    p = subprocess.run([sys.executable, "-m", "depthfix.cli", "compare", str(results), "--metrics", "nope"],
                       capture_output=True, encoding="utf-8", check=False)
    assert p.returncode == 2 and "error: unknown metric 'nope'" in p.stderr and "Traceback" not in p.stderr


FORMULAS = ("=1+1", "+cmd|' /C calc'!A0", "-2+3", "@SUM(A1)", "\tx=1", "\rx=1")


def test_csv_cells_cannot_become_formulas(tmp_path: Path) -> None:
    for i, name in enumerate(FORMULAS):  # camera (column) names and a fixture name, as folders would give them
        _result(tmp_path, name, "=HYPERLINK(\"x\")", "-001", 0.5 + i / 10, 1.0, -0.25)
    c = compare(load_records(tmp_path), CompareOptions(metrics=("rmse_mm", "bias_mm")))
    rows = list(csv.DictReader(io.StringIO(to_csv(c), newline="")))  # a third-party reader of the file
    assert len(rows) == 2 * len(FORMULAS)
    for row in rows:
        for key in ("fixture", "camera", "sample"):
            assert row[key].startswith("'") and not row[key].startswith("'''"), (key, row[key])
        assert row["fixture"] == "'=HYPERLINK(\"x\")" and row["sample"] == "'-001"
    assert {r["camera"] for r in rows} == {"'" + n for n in FORMULAS}
    bias = [r for r in rows if r["metric"] == "bias_mm"]
    np.testing.assert_allclose([float(r["median"]) for r in bias], -0.25, atol=EXACT)  # numbers stay numbers
    assert all(r["value"] == "-0.25" for r in bias)
    md = to_markdown(compare(load_records(_pipe_results(tmp_path / "pipes")), CompareOptions()))
    assert "| a\\|b | rmse_mm ↓ | 0.4 |" in md.splitlines()  # a "|" in a name stays inside its cell


def _pipe_results(root: Path) -> Path:
    _result(root, "A", "a|b", "000", 0.4, 1.0, 0.0)
    return root


def test_compare_out_never_replaces_someone_elses_folder_or_a_result(results: Path, tmp_path: Path) -> None:
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("keep", encoding="utf-8")
    result = results / "A" / "fx" / "000" / "result.json"
    before = result.read_bytes()
    for out, message in ((mine, "holds files depthfix did not write"),
                         (results / "A" / "fx" / "000", "is or holds the input")):
        p = subprocess.run([sys.executable, "-m", "depthfix.cli", "compare", str(results), "--out", str(out),
                            "--force"], capture_output=True, encoding="utf-8", check=False)
        assert p.returncode == 2 and message in p.stderr and "Traceback" not in p.stderr, p.stderr
    assert (mine / "thesis.tex").read_text(encoding="utf-8") == "keep" and result.read_bytes() == before


def _named(root: Path, folder: str, rmse: float, device: dict | None, preset: str | None) -> None:
    """A schema /3 result naming its camera (or a /1 result, without ``device``)."""
    _result(root, folder, "fx", "000", rmse, 1.0, 0.0)
    path = root / folder / "fx" / "000" / "result.json"
    data = json.loads(path.read_text(encoding="utf-8"))
    data["campaign"]["groups"] = {"fixture": "fx", "sample": folder}  # no camera field: the results name it
    if device is not None:
        data.update(schema="depthfix.result/3", device=device, settings={"preset": preset, "resolution": "1280x720"})
    path.write_text(json.dumps(data), encoding="utf-8")


def test_compare_by_the_device_and_preset_each_result_names(tmp_path: Path) -> None:
    """Issue 17: ``--by device`` and ``--by preset`` group by result.json's camera, and the CSV names both."""
    d415 = {"name": "Intel RealSense D415", "serial": "8213", "firmware": "5.16", "sdk": "2.59"}
    _named(tmp_path, "run1", 0.40, d415, "3")
    _named(tmp_path, "run2", 0.60, d415, "1")
    _named(tmp_path, "run3", 0.90, {"name": "Azure Kinect", "serial": None, "firmware": None, "sdk": None},
           "NFOV_UNBINNED")
    _named(tmp_path, "old", 0.70, None, None)  # schema /1: no device, still read
    recs = load_records(tmp_path)
    by_device = compare(recs, CompareOptions(by="device"))
    assert by_device.columns == ("Azure Kinect", "Intel RealSense D415 8213", "unknown")
    cells = by_device.row("fx", "rmse_mm", None).cells
    np.testing.assert_allclose(cells["Intel RealSense D415 8213"].median, 0.5, rtol=EXACT)  # median of 0.4, 0.6
    assert cells["Azure Kinect"].median == 0.9 and cells["unknown"].median == 0.7
    by_preset = compare(recs, CompareOptions(by="preset"))
    assert by_preset.columns == ("1", "3", "NFOV_UNBINNED", "unknown")
    assert by_preset.row("fx", "rmse_mm", None).cells["3"].values == (0.4,)
    rows = list(csv.DictReader(io.StringIO(to_csv(by_device))))
    got = {(r["sample"], r["metric"]): r for r in rows if r["status"] == "ok"}  # one line per sample
    assert [got[(s, "rmse_mm")]["preset"] for s in ("run1", "run2", "run3")] == ["3", "1", "NFOV_UNBINNED"]
    assert got[("run1", "rmse_mm")]["device"] == "Intel RealSense D415 8213"
    assert got[("run3", "rmse_mm")]["device"] == "Azure Kinect"
    assert got[("old", "rmse_mm")]["device"] == "" and got[("old", "rmse_mm")]["value"] == "0.7"  # the /1 result
    p = subprocess.run([sys.executable, "-m", "depthfix.cli", "compare", str(tmp_path), "--by", "device"],
                       capture_output=True, encoding="utf-8", check=False)
    assert p.returncode == 0, p.stderr
    assert "| fx | rmse_mm ↓ | 0.9 (1/4) | **0.5** (2/4) | 0.7 (1/4) |" in p.stdout


def test_an_older_sequence_result_compares_by_its_per_frame_headline(tmp_path: Path) -> None:
    """Issue 17: a schema /2 sequence result (headline: the temporal-median frame's) is read with its per-frame
    medians as the headline, so it compares with /3 results alike; its own figures stay as metrics.systematic."""
    _result(tmp_path, "old", "fx", "000", 0.17, 1.49, -0.02, features=[_cyl("c", 3.0, 0.18, 1.5)])
    path = tmp_path / "old" / "fx" / "000" / "result.json"
    data = json.loads(path.read_text(encoding="utf-8"))
    data["schema"] = "depthfix.result/2"
    data["sequence"] = {"frames": 10, "evaluated": 10}
    data["metrics"]["per_frame"] = {"frames": 10, "totals": {
        "rmse_mm": {"median": 0.432, "p5": 0.427, "p95": 0.438, "frames": 10},
        "density_px_per_mm2": {"median": 1.488, "p5": 1.48, "p95": 1.49, "frames": 10}},
        "features": {"c": {"rmse_mm": {"median": 0.44, "p5": 0.43, "p95": 0.45, "frames": 10}}}}
    path.write_text(json.dumps(data), encoding="utf-8")
    _result(tmp_path, "new", "fx", "000", 0.431, 1.487, 0.01)  # better than the old one per frame, not than 0.17
    (rec_new, rec_old) = sorted(load_records(tmp_path), key=lambda r: r.groups["camera"])
    assert rec_old.totals["rmse_mm"] == 0.432 and rec_old.totals["density_px_per_mm2"] == 1.488
    assert rec_old.totals["bias_mm"] is None  # no per-frame figure: withheld, never the median frame's
    assert rec_old.data["metrics"]["systematic"]["totals"]["rmse_mm"] == 0.17
    assert rec_old.features[0]["label"] == "c" and rec_old.features[0]["rmse_mm"] == 0.44
    c = compare([rec_new, rec_old], CompareOptions(by="camera"))
    assert c.row("fx", "rmse_mm").cells["old"].median == 0.432 and c.row("fx", "rmse_mm").cells["new"].best
