"""The Python API as the README shows it: its example run from the README itself; every figure of the metric
registry reachable on the real result by its name; the flat records, checked against the fixture's own features
and against the definition of a sequence's headline (each figure's median over the frames)."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from depthfix.errors import DepthfixError
from depthfix.evaluator.catalog import METRICS

pytestmark = pytest.mark.slow  # one generate, a three-frame D415 sequence and its evaluation, shared by the file

README = Path(__file__).resolve().parents[1] / "README.md"
FRAMES = 3
JSON_REL = 1e-8  # result.json keeps 9 significant digits


def _python_api_example() -> str:
    text = README.read_text(encoding="utf-8")
    section = text.split("\n## Python API\n", 1)[1].split("\n## ", 1)[0]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


@pytest.fixture(scope="module")
def example(tmp_path_factory):
    """The README's example, run in an empty folder: ``(its namespace, its stdout, the folder)``; its stderr is
    kept in the namespace as ``stderr``."""
    folder = tmp_path_factory.mktemp("readme")
    code = compile(_python_api_example(), str(README), "exec")
    ns: dict = {"__name__": "__readme__"}
    out, err = io.StringIO(), io.StringIO()
    with contextlib.chdir(folder), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        exec(code, ns)
    ns["stderr"] = err.getvalue()
    return ns, out.getvalue(), folder


def _fixture_labels(folder: Path) -> list[str]:
    data = json.loads((folder / "out" / "vertical-cylinders" / "fixture.json").read_text(encoding="utf-8"))
    return [f["label"] for f in data["features"]]


def test_the_readme_example_prints_both_tables(example):
    ns, printed, folder = example
    result = ns["result"]
    labels = _fixture_labels(folder)
    lines = printed.splitlines()
    feature_rows = [ln.split() for ln in lines if len(ln.split()) == 4 and ln.split()[0] in labels]
    assert [r[0] for r in feature_rows] == labels  # one row per feature of the bundle, in its order
    for label, _kind, rmse, density in feature_rows:
        f = next(f for f in result.metrics["features"] if f["label"] == label)
        assert float(rmse) == pytest.approx(f["rmse_mm"], abs=0.0005)
        assert float(density) == pytest.approx(f["density_px_per_mm2"], abs=0.005)
    frame_rows = [ln.split() for ln in lines if re.fullmatch(r"\s*\d+\s+[\d.]+\s+[+-][\d.]+\s+[\d.]+", ln)]
    assert [int(r[0]) for r in frame_rows] == list(range(FRAMES))
    assert float(lines[0].split()[1]) == pytest.approx(result.totals["rmse_mm"], abs=0.0005)


def test_progress_true_off_a_terminal_writes_plain_lines(example):
    err = example[0]["stderr"]  # the example passes progress=True; its stderr is no terminal (as in a notebook)
    assert "\r" not in err and re.findall(rf"^evaluate: (\d)/{FRAMES} frames", err, re.M) == ["1", "2", "3"], err


def test_every_figure_of_the_registry_is_reachable_by_its_name(example):
    result = example[0]["result"]
    data, labels = result.data, [f["label"] for f in result.metrics["features"]]
    for m in METRICS:
        if m.capture_path is not None:
            value = result.figure(m.name)
            assert value == result[m.name]
            where, key = data, m.capture_path
        elif m.feature_path is not None:
            with pytest.raises(DepthfixError, match="give feature=LABEL"):
                result.figure(m.name)
            value = result.figure(m.name, feature=labels[0])
            where, key = next(f for f in data["metrics"]["features"] if f["label"] == labels[0]), m.feature_path
        else:  # sphere pairs: this fixture has none
            assert result.figure(m.name, pair=("a", "b")) is None
            continue
        assert value is None or (isinstance(value, float) and math.isfinite(value)), m.name
        if value is None:  # withheld (null where the registry says) or not a figure of this fixture at all
            for k in key[:-1]:
                where = where.get(k) if isinstance(where, dict) else None
            assert not isinstance(where, dict) or where.get(key[-1]) is None, m.name
    with pytest.raises(KeyError, match="metric table"):
        result["per_frame.rmse"]


def test_figures_against_their_definitions(example):
    result = example[0]["result"]
    frames = [f.metrics["totals"]["rmse_mm"] for f in result.sequence.frames]
    assert len(frames) == FRAMES
    # a sequence's headline is the median over its frames; the documented name reads it
    assert result["per_frame.rmse_mm"] == pytest.approx(float(np.median(frames)), rel=JSON_REL)
    assert result["rmse_mm"] == pytest.approx(float(np.median(frames)), rel=JSON_REL)
    # the temporal-median frame's RMSE, from its own signed distances
    assert result["systematic.rmse_mm"] == pytest.approx(float(np.sqrt(np.mean(result.signed_mm ** 2))),
                                                         rel=JSON_REL)
    assert result["temporal.frames"] == FRAMES
    assert result.figure("rmse_mm", feature="cyl-r3") == next(
        f["rmse_mm"] for f in result.metrics["features"] if f["label"] == "cyl-r3")


def test_records_are_flat_rows_pandas_and_csv_take_as_they_are(example):
    ns, _, folder = example
    result, labels = ns["result"], _fixture_labels(folder)
    rows = result.records()
    keys = list(rows[0])
    assert all(list(r) == keys for r in rows)
    assert all(v is None or isinstance(v, str | int | float) for r in rows for v in r.values())
    by = {lvl: [r for r in rows if r["level"] == lvl] for lvl in ("feature", "frame", "frame_feature")}
    assert len(rows) == len(labels) + FRAMES + FRAMES * len(labels)
    assert [r["label"] for r in by["feature"]] == labels
    assert [r["points"] for r in by["feature"]] == [f["points"] for f in result.metrics["features"]]
    assert all(isinstance(r["points"], int) for r in rows if r["status"] == "ok")  # counts stay integers
    assert [r["frame"] for r in by["frame"]] == list(range(FRAMES))
    # the headline of each feature is its median over the frames (docs/metrics.md): from the frame rows
    for label in labels:
        per_frame = [r["rmse_mm"] for r in by["frame_feature"] if r["label"] == label]
        headline = next(r["rmse_mm"] for r in by["feature"] if r["label"] == label)
        assert len(per_frame) == FRAMES and headline == pytest.approx(float(np.median(per_frame)), rel=JSON_REL)
    assert float(np.median([r["rmse_mm"] for r in by["frame"]])) == pytest.approx(result["rmse_mm"], rel=JSON_REL)
    # the standard library's CSV writer and reader take the rows unchanged
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=keys)
    writer.writeheader()
    writer.writerows(rows)
    back = list(csv.DictReader(io.StringIO(buf.getvalue())))
    assert len(back) == len(rows) and back[0]["label"] == labels[0]
    assert float(back[0]["rmse_mm"]) == rows[0]["rmse_mm"]
    assert result.records(["frame"]) == by["frame"]
    with pytest.raises(DepthfixError, match="unknown record level"):
        result.records(["frames"])


def test_pandas_reads_the_records_directly(example):
    pd = pytest.importorskip("pandas")  # not a dependency of depthfix: skipped where it is not installed
    rows = example[0]["result"].records()
    table = pd.DataFrame(rows)
    assert table.shape == (len(rows), len(rows[0]))
    pivot = table[table.level == "frame_feature"].pivot(index="frame", columns="label", values="rmse_mm")
    assert pivot.shape == (FRAMES, len(example[0]["result"].metrics["features"]))
