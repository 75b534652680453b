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
# The README's Table II beside the paper: the default demo's D415 cylinders, `window` noise (depthfix (paper))
README_TABLE2 = {("horizontal-cylinders", "rmse_mm"): (3.07, 3.43), ("horizontal-cylinders", "density_px_per_mm2"):
                 (0.534, 0.67), ("vertical-cylinders", "rmse_mm"): (1.54, 1.77),
                 ("vertical-cylinders", "density_px_per_mm2"): (0.945, 1.44)}
MIN_RMSE_RATIO = 1.5  # issue 23: horizontal / vertical RMSE (paper 1.94)
DENSITY_RATIO = (1.6, 2.6)  # issue 23: vertical / horizontal density (paper 2.15)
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


def _shown(value: float, digits: int) -> float:
    """Half a unit in the last of ``digits`` significant digits of ``value``: the rounding of a shown figure."""
    return 0.5 * 10 ** (np.floor(np.log10(abs(value))) - digits + 1)


@pytest.mark.slow
def test_demo_reproduces_the_readme(bundle_dir, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "demo"
    for n in CYLINDERS:  # the session's bundles are up to date, so the demo reuses them
        shutil.copytree(bundle_dir(n), out / "fixtures" / n)
    (out / "demo.json").write_text("{}", encoding="utf-8")
    # the D415 on both cylinder fixtures, seed 0: seeds 0..5, the very captures of the default demo's D415 cylinders
    # (its first six), whose figures the README quotes
    opts = DemoOptions(cameras=("D415",), fixtures=CYLINDERS, samples=3, seed=0, workers=2, progress=False)
    mine = [(c.camera, c.fixture, c.seed) for c in demo_plan(out, opts).captures]
    assert mine == [(c.camera, c.fixture, c.seed) for c in demo_plan("x", DemoOptions()).captures][:6]
    assert not demo_plan(out, opts).study  # Table II comes from the main campaign by default
    lines: list[str] = []
    first = run_demo(out, opts, echo=lines.append)
    assert first.built == () and first.simulated == 6 and first.batch.count("ok") == 6
    t2 = {(r["fixture"], r["metric"]): r for r in csv.DictReader(io.StringIO((out / "table2.csv").read_text(
        encoding="utf-8")))}
    median = {}
    for (fixture, metric), (readme, paper) in README_TABLE2.items():
        cell = t2[(fixture.split("-")[0], metric)]
        assert cell["camera"] == "D415" and cell["n_values"] == "3"
        median[fixture, metric] = float(cell["median"])
        np.testing.assert_allclose(median[fixture, metric], readme, rtol=0, atol=_shown(readme, 3),
                                   err_msg=(fixture, metric))
        # the printed table shows the paper's figure beside the demo's
        assert f"| {fixture} |" in first.table2 and f"({paper:g})" in first.table2
    rmse_ratio = median["horizontal-cylinders", "rmse_mm"] / median["vertical-cylinders", "rmse_mm"]
    density_ratio = (median["vertical-cylinders", "density_px_per_mm2"]
                     / median["horizontal-cylinders", "density_px_per_mm2"])
    assert rmse_ratio >= MIN_RMSE_RATIO and DENSITY_RATIO[0] <= density_ratio <= DENSITY_RATIO[1]
    assert "Beside the paper's Table I" in first.table1 and "| vertical-cylinders | rmse_mm | 1.54 (1.77) |" in \
        first.table1
    # one cell recomputed independently: the median over samples of the RMSE of each errors.ply
    rmse = [_rmse_from_errors_ply(out / "results" / "D415" / "horizontal-cylinders" / f"{i:03d}") for i in range(3)]
    shown = _value(_table(first.table1)[("horizontal-cylinders", "rmse_mm")]["D415"])
    np.testing.assert_allclose(shown, float(np.median(rmse)), rtol=0, atol=_shown(shown, SHOWN) + 1e-6 * shown)
    html = first.report.read_text(encoding="utf-8")
    assert "Horizontal versus vertical cylinders" in html and html.count("data:image/png;base64,") >= 4
    assert (out / "table1.md").read_text(encoding="utf-8") == first.table1

    def no_worker(workers: int) -> None:
        raise AssertionError("a re-run with nothing to do started a worker pool")

    monkeypatch.setattr("depthfix.campaign.demo._pool", no_worker)
    again = run_demo(out, opts, echo=lines.append)
    assert again.built == () and again.simulated == 0 and again.batch.count("skipped") == 6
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
