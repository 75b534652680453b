"""depthfix demo, reduced (one camera, the two cylinder fixtures, one sample): end to end, then resumed."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from depthfix.campaign.demo import DemoOptions, run_demo
from depthfix.errors import DepthfixError


@pytest.mark.slow
def test_reduced_demo(bundle_dir, tmp_path: Path) -> None:
    out = tmp_path / "demo"
    names = ("vertical-cylinders", "horizontal-cylinders")
    for n in names:  # the session's bundles are up to date, so the demo reuses them
        shutil.copytree(bundle_dir(n), out / "fixtures" / n)
    (out / "demo.json").write_text("{}", encoding="utf-8")
    opts = DemoOptions(cameras=("D415",), fixtures=names, samples=1, workers=2, progress=False)
    lines: list[str] = []
    first = run_demo(out, opts, echo=lines.append)
    # two stereo captures for Table I, two sgbm captures for the Table II study
    assert first.built == () and first.simulated == 4 and first.batch.count("ok") == 2
    loaded = [json.loads(p.read_text(encoding="utf-8")) for p in (out / "results").glob("*/*/*/result.json")]
    results = {d["fixture"]: d["metrics"]["totals"] for d in loaded}
    assert sorted(results) == sorted(names)
    row = f"| vertical-cylinders | rmse_mm ↓ | {results['vertical-cylinders']['rmse_mm']:.4g} |"
    assert row in first.table1 and row in "\n".join(lines)
    np.testing.assert_array_less([r["rmse_mm"] for r in results.values()], 2.0)  # D415 at 610 mm: sub-2 mm
    study = {}
    for p in (out / "study" / "results").glob("*/*/*/result.json"):
        d = json.loads(p.read_text(encoding="utf-8"))
        study[d["fixture"]] = d["metrics"]["totals"]
    truth = json.loads((out / "study" / "captures" / "D415" / "horizontal-cylinders" / "000" / "truth.json")
                       .read_text(encoding="utf-8"))
    assert truth["noise"]["name"] == "sgbm"
    h, v = study["horizontal-cylinders"], study["vertical-cylinders"]
    assert f"| horizontal | rmse_mm ↓ | {h['rmse_mm']:.4g} |" in first.table2
    assert f"| vertical | rmse_mm ↓ | {v['rmse_mm']:.4g} |" in first.table2
    # real stereo matching sees fewer good points on horizontal structure (the paper's Table II)
    assert h["density_px_per_mm2"] < 0.8 * v["density_px_per_mm2"]
    html = first.report.read_text(encoding="utf-8")
    assert "Horizontal versus vertical cylinders" in html and html.count("data:image/png;base64,") >= 4
    assert (out / "table1.md").read_text(encoding="utf-8") == first.table1
    again = run_demo(out, opts, echo=lines.append)
    assert again.built == () and again.simulated == 0 and again.batch.count("skipped") == 2
    assert again.table1 == first.table1


def test_demo_refuses_foreign_folder(tmp_path: Path) -> None:
    (tmp_path / "mine.txt").write_text("keep", encoding="utf-8")
    with pytest.raises(DepthfixError, match="was not made by depthfix demo"):
        run_demo(tmp_path, DemoOptions(progress=False))
    with pytest.raises(DepthfixError, match="unknown built-in fixture 'nope'"):
        run_demo(tmp_path / "new", DemoOptions(fixtures=("nope",), progress=False))
    with pytest.raises(DepthfixError, match="--samples 0"):
        DemoOptions(samples=0)
