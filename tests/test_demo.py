"""depthfix demo: the README's figures through the demo itself, one table cell recomputed from errors.ply, resuming,
and folders it must not write into."""

from __future__ import annotations

import csv
import io
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from depthfix.campaign.demo import DemoOptions, demo_plan, run_demo
from depthfix.errors import DepthfixError
from depthfix.evaluator.errorsply import read_errors_ply

CYLINDERS = ("vertical-cylinders", "horizontal-cylinders")
CAMERAS = ("D415", "D435", "ZEDM")
# The README: "the D415's density on horizontal cylinders is 0.98 points/mm² against 1.71 on vertical ones"
# (measured 0.9768 and 1.714991; the README said 1.72 before this test read the figure to full precision).
README_DENSITY = {"horizontal": 0.98, "vertical": 1.71}
README_ROUNDING = 0.005  # the README gives two decimals
SHOWN = 4  # significant digits of the tables


def _table(markdown: str) -> dict[tuple[str, str], dict[str, str]]:
    """``{(fixture, metric): {column: cell text}}`` of the first Markdown table."""
    lines = [ln for ln in markdown.splitlines() if ln.startswith("|")]
    head = [c.strip() for c in lines[0].strip("|").split("|")]
    out = {}
    for ln in lines[2:]:
        cells = [c.strip() for c in ln.strip("|").split("|")]
        if len(cells) != len(head):
            break
        out[(cells[0], cells[1].split(" ")[0])] = dict(zip(head[2:], cells[2:], strict=True))
    return out


def _value(cell: str) -> float:
    return float(re.match(r"\**([-0-9.e]+)", cell).group(1))


def _rmse_from_errors_ply(folder: Path) -> float:
    e = read_errors_ply(folder / "errors.ply")["scalar_signed_error_mm"].astype(float)
    return float(np.sqrt(np.mean(e**2)))


@pytest.mark.slow
def test_demo_reproduces_the_readme(bundle_dir, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "demo"
    for n in CYLINDERS:  # the session's bundles are up to date, so the demo reuses them
        shutil.copytree(bundle_dir(n), out / "fixtures" / n)
    (out / "demo.json").write_text("{}", encoding="utf-8")
    # seed 18: 3 cameras x 2 fixtures x 3 samples take seeds 18..35, so the study takes 36..41, the very captures
    # of the default demo's study (3 x 4 x 3 = 36 before it), whose figures the README quotes
    opts = DemoOptions(cameras=CAMERAS, fixtures=CYLINDERS, samples=3, seed=18, workers=2, progress=False)
    study = [c for c in demo_plan(out, opts).captures if c.study]
    assert [(c.camera, c.fixture, c.seed) for c in study] == [
        (c.camera, c.fixture, c.seed) for c in demo_plan("x", DemoOptions()).captures if c.study]
    lines: list[str] = []
    first = run_demo(out, opts, echo=lines.append)
    assert first.built == () and first.simulated == 18 + 6 and first.batch.count("ok") == 18
    # Table II: the README's densities, through the demo's own table (full precision in its CSV)
    t2 = {(r["fixture"], r["metric"]): r for r in csv.DictReader(io.StringIO((out / "table2.csv").read_text(
        encoding="utf-8")))}
    for orientation, density in README_DENSITY.items():
        cell = t2[(orientation, "density_px_per_mm2")]
        assert cell["camera"] == "D415" and cell["n_values"] == "3"
        np.testing.assert_allclose(float(cell["median"]), density, rtol=0, atol=README_ROUNDING, err_msg=orientation)
    # Table I: the D415 is best (and marked) on every fixture, in RMSE and in density
    t1 = _table(first.table1)
    assert len(t1) == 4 and "\n".join(lines).count("| vertical-cylinders | rmse_mm ↓ |") == 1
    for (fixture, metric), row in t1.items():
        assert row["D415"].startswith("**") and not any(row[c].startswith("**") for c in ("D435", "ZEDM")), row
        values = {c: _value(v) for c, v in row.items()}
        best = min(values.values()) if metric == "rmse_mm" else max(values.values())
        assert values["D415"] == best, (fixture, metric, values)
    # one cell recomputed independently: the median over samples of the RMSE of each errors.ply
    for camera in CAMERAS:
        rmse = [_rmse_from_errors_ply(out / "results" / camera / "vertical-cylinders" / f"{i:03d}") for i in range(3)]
        shown = _value(t1[("vertical-cylinders", "rmse_mm")][camera])
        median = float(np.median(rmse))
        np.testing.assert_allclose(shown, median, rtol=0, atol=0.5 * 10 ** (np.floor(np.log10(median)) - SHOWN + 1)
                                   + 1e-6 * median, err_msg=camera)  # to the shown digits (float32 in errors.ply)
    html = first.report.read_text(encoding="utf-8")
    assert "Horizontal versus vertical cylinders" in html and html.count("data:image/png;base64,") >= 4
    assert (out / "table1.md").read_text(encoding="utf-8") == first.table1
    def no_worker(workers: int) -> None:
        raise AssertionError("a re-run with nothing to do started a worker pool")

    monkeypatch.setattr("depthfix.campaign.demo._pool", no_worker)
    again = run_demo(out, opts, echo=lines.append)
    assert again.built == () and again.simulated == 0 and again.batch.count("skipped") == 18
    assert not again.report_drawn and again.report.read_text(encoding="utf-8") == html  # nothing changed
    assert again.table1 == first.table1 and again.table2 == first.table2


def test_demo_refuses_what_it_must_not_write_into(tmp_path: Path) -> None:
    (tmp_path / "mine.txt").write_text("keep", encoding="utf-8")
    for force in (False, True):  # --force rebuilds; it never takes over someone else's folder
        with pytest.raises(DepthfixError, match="was not made by depthfix demo"):
            run_demo(tmp_path, DemoOptions(progress=False), force=force)
    assert [p.name for p in tmp_path.iterdir()] == ["mine.txt"]
    with pytest.raises(DepthfixError, match="is a file, not a folder"):
        run_demo(tmp_path / "mine.txt", DemoOptions(progress=False))
    assert (tmp_path / "mine.txt").read_text(encoding="utf-8") == "keep"
    demo = tmp_path / "demo"
    (demo / "fixtures" / "spheres").mkdir(parents=True)
    (demo / "fixtures" / "spheres" / "notes.txt").write_text("mine", encoding="utf-8")
    (demo / "demo.json").write_text("{}", encoding="utf-8")
    capture = demo / "captures" / "D415" / "spheres" / "000"
    capture.mkdir(parents=True)
    (capture / "photo.jpg").write_bytes(b"mine")
    with pytest.raises(DepthfixError, match="2 of the folders the demo writes hold files depthfix did not write") as e:
        run_demo(demo, DemoOptions(cameras=("D415",), fixtures=("spheres",), samples=1, progress=False), force=True)
    assert e.value.problems == [str(demo / "fixtures" / "spheres"), str(capture)]
    assert (demo / "fixtures" / "spheres" / "notes.txt").read_text(encoding="utf-8") == "mine"
    assert json.loads((demo / "demo.json").read_text(encoding="utf-8")) == {}  # refused before anything was written


def test_demo_options_are_checked() -> None:
    from depthfix.errors import ParameterError

    with pytest.raises(DepthfixError, match="unknown built-in fixture 'nope'"):
        demo_plan("x", DemoOptions(fixtures=("nope",), progress=False))
    for kw, param in (({"samples": 0}, "samples"), ({"seed": -1}, "seed"), ({"distance_mm": float("nan")},
                                                                          "distance_mm"),
                      ({"distance_mm": 1e308}, "distance_mm"), ({"workers": 2.5}, "workers")):
        with pytest.raises(ParameterError) as e:
            DemoOptions(**kw)
        assert e.value.param == param
