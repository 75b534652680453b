"""The metric registry: complete, consistent with what the modules write, and the table docs/metrics.md shows."""

from __future__ import annotations

import csv
import io
import re
from pathlib import Path

import numpy as np
import pytest

from depthfix.errors import DepthfixError
from depthfix.evaluator import catalog
from depthfix.jsonio import dumps

ROOT = Path(__file__).resolve().parents[1]
UNIT_OF_SUFFIX = {"_mm": "mm", "_pct": "%", "_deg": "deg", "_px": "px", "_mm2": "mm²", "_fraction": "fraction"}


_README_MARKERS = re.compile(r"<!-- metric-table:start -->\n(.*?)<!-- metric-table:end -->", re.S)
_README = (ROOT / "README.md").read_text(encoding="utf-8")


def test_readme_holds_the_generated_metric_table():
    m = _README_MARKERS.search(_README)
    assert m, "README.md lacks the <!-- metric-table:start --> ... <!-- metric-table:end --> markers"
    assert m.group(1) == catalog.markdown_table(), "regenerate: python -c 'from depthfix.evaluator.catalog " \
                                                   "import markdown_table; print(markdown_table())'"


def test_every_number_a_result_holds_today_is_registered(capture_dir, vertical_cylinders_bundle):
    from depthfix.evaluator import evaluate, load

    inp = load(capture_dir("vertical-cylinders"), vertical_cylinders_bundle)
    data = evaluate(inp.capture, inp.bundle).data
    totals = data["metrics"]["totals"]
    for key, value in totals.items():
        assert key in catalog.directions(), f"metrics.totals.{key} is not registered"
        assert catalog.value_of(data, key) == pytest.approx(value)
    feature = data["metrics"]["features"][2]
    for key, value in feature.items():
        if isinstance(value, int | float) and key != "face_label":
            assert catalog.value_of(data, key, feature=feature["label"]) == pytest.approx(value), key
    assert catalog.value_of(data, "registration_rms_mm") == data["registration"]["rms_mm"]
    assert catalog.value_of(data, "pose_error_mm") == data["truth"]["pose_error_mm"]


def test_names_units_and_directions_are_consistent():
    names = [m.name for m in catalog.METRICS]
    assert len(names) == len(set(names))
    for m in catalog.METRICS:
        assert m.direction in catalog.DIRECTIONS and m.group in catalog.GROUPS
        assert m.formula and m.description and m.levels
        key = m.name.split(".")[-1]
        suffix = next((s for s in sorted(UNIT_OF_SUFFIX, key=len, reverse=True) if key.endswith(s)), None)
        if suffix and key != "density_px_per_mm2":
            assert m.unit == UNIT_OF_SUFFIX[suffix], m.name
        if m.capture_path and m.name.count("."):
            assert m.capture_path[-1] == key or m.group in ("dqt", "resolved", "spacing") or (
                m.group == "per_frame" and m.capture_path[-2:] == (key, "median"))
    assert catalog.metric("density_px_per_mm2").unit == "1/mm²"


def _wired(rng):
    """A result shaped as the wiring will write it, from the new modules' own objects."""
    from depthfix.camera import Intrinsics
    from depthfix.evaluator.metrology.dqt import dqt_plane_metrics
    from depthfix.evaluator.metrology.featurefits import FeatureFits, Resolved, Spacing, fit_feature
    from depthfix.evaluator.metrology.temporal import temporal_noise
    from depthfix.evaluator.references.asbuilt import FeatureReference

    t = temporal_noise(600 + rng.normal(size=(5, 8, 8)))
    intr = Intrinsics(width=64, height=48, fx=60.0, fy=60.0, ppx=31.5, ppy=23.5)
    vv, uu = np.mgrid[0:40, 0:60]
    plane = dqt_plane_metrics(np.column_stack((uu.ravel(), vv.ravel())), 600 + rng.normal(size=2400), intr,
                              ground_truth_mm=600.0, baseline_mm=50.0)
    u = rng.normal(size=(400, 3))
    u[:, 2] = np.abs(u[:, 2])
    sphere = fit_feature(5 * u / np.linalg.norm(u, axis=1, keepdims=True),
                         FeatureReference("s", "sphere", 10.0, np.zeros(3), sources={}))
    t_ = np.linspace(-1.2, 1.2, 30)
    s_ = np.linspace(-10, 10, 20)
    tt, ss = np.meshgrid(t_, s_)
    cyl = fit_feature(np.column_stack((np.sin(tt).ravel(), ss.ravel(), np.cos(tt).ravel())),
                      FeatureReference("c", "cylinder", 2.0, np.zeros(3), axis=np.array([0, 1.0, 0]), sources={}))
    xy = rng.uniform(-5, 5, (300, 2))
    plate = fit_feature(np.column_stack((xy, np.zeros(300))),
                        FeatureReference("p", "plate", None, np.zeros(3), normal=np.array([0, 0, 1.0]), angle_deg=0.0,
                                         sources={}))
    ff = FeatureFits(fits={"s": sphere, "c": cyl, "p": plate},
                     spacing=(Spacing(("s", "t"), 10.0, 10.5, 0.5, "nominal"),),
                     resolved={"sphere": Resolved("sphere", 10.0, "s", 0.2, ("s",), ()),
                               "cylinder": Resolved("cylinder", 2.0, "c", 0.2, ("c",), ())})
    fj = ff.to_json()
    from depthfix.evaluator.metrology.absolute import AbsoluteAccuracy
    from depthfix.pose import Pose

    a = AbsoluteAccuracy(Pose.identity(), 0.1, 10, 9, 5, 4, 6.1, 1.0, 1.0, 0.01, 0.0, 16.0, np.zeros(9), np.ones(9),
                         bias_se_mm=0.1, z_accuracy_se_pct=0.02, range_mm=610.0, offset_se_mm=0.3)
    features = [{"label": k, "fit": v} for k, v in fj["fits"].items()]
    features[2]["dqt"] = plane.to_json()
    return {"metrics": {"temporal": t.to_json(), "absolute": a.to_json(), "dqt": {"backplate": plane.to_json()},
                        "features": features, "spacing": fj["spacing"],
                        "spacing_max_abs_error_mm": fj["spacing_max_abs_error_mm"], "resolved": fj["resolved"]}}


def test_the_registry_paths_are_where_the_new_modules_write(rng):
    data = _wired(rng)
    for m in catalog.metrics(group="temporal") + catalog.metrics(group="absolute") + catalog.metrics(group="dqt"):
        assert catalog.value_of(data, m.name) is not None, m.name
    assert catalog.value_of(data, "dqt.plane_fit_rms_mm", feature="p") is not None
    for name, label in (("fit.size_error_mm", "s"), ("fit.form_error_mm", "s"), ("fit.center_error_mm", "s"),
                        ("fit.size_error_mm", "c"), ("fit.axis_angle_error_deg", "c"), ("fit.angle_error_deg", "p"),
                        ("fit.flatness_mm", "p"), ("fit.plane_fit_rms_mm", "p"), ("fit.excluded_points", "s")):
        assert catalog.value_of(data, name, feature=label) is not None, (name, label)
    assert catalog.value_of(data, "spacing.error_mm", pair=("t", "s")) == 0.5
    assert catalog.value_of(data, "spacing.max_abs_error_mm") == 0.5
    assert catalog.value_of(data, "resolved.sphere_diameter_mm") == 10.0
    assert catalog.value_of(data, "resolved.cylinder_diameter_mm") == 2.0
    assert catalog.value_of(data, "rmse_mm") is None  # absent, not zero
    assert catalog.value_of(data, "fit.size_error_mm", feature="nope") is None


def test_docs_metrics_md_holds_the_generated_table():
    text = (ROOT / "docs" / "metrics.md").read_text(encoding="utf-8")
    m = re.search(r"<!-- metric-table:start -->\n(.*?)<!-- metric-table:end -->", text, re.S)
    assert m, "docs/metrics.md lacks the generated table markers"
    assert m.group(1) == catalog.markdown_table(), "regenerate: python -c 'from depthfix.evaluator.catalog " \
                                                   "import markdown_table; print(markdown_table())'"
    prose = text.replace(m.group(0), "")
    for metric in catalog.METRICS:  # and each metric is explained in the prose, by its key or its full name
        keys = {metric.name, metric.name.split(".")[-1], *(metric.capture_path or ())[-1:]}
        assert any(f"`{k}`" in prose for k in keys), metric.name


def test_tables_render_every_metric():
    md = catalog.markdown_table().splitlines()
    assert len(md) == 2 + len(catalog.METRICS)
    assert md[2].startswith("| `rmse_mm` | mm | ↓ | shape | paper |")
    rows = list(csv.DictReader(io.StringIO(catalog.csv_table())))
    assert [r["name"] for r in rows] == [m.name for m in catalog.METRICS]
    assert rows[0]["levels"] == "capture feature"
    desc = catalog.describe(["rmse_mm", "fit.size_error_mm"])
    assert '"direction": "absmin"' in dumps(desc)
    assert catalog.arrow("absmin") == "→0"


def test_unknown_names_are_refused_with_the_known_ones():
    with pytest.raises(DepthfixError, match="unknown metric 'rmse'") as err:
        catalog.metric("rmse")
    assert "rmse_mm" in err.value.hint
    with pytest.raises(DepthfixError, match="unknown metric group"):
        catalog.metrics(group="colour")
    with pytest.raises(ValueError, match="direction"):
        catalog.Metric("x_mm", "mm", "lowest", "shape", "f", "d", capture_path=("x",))


def _summary_data(totals):
    reg = {"method": "umeyama", "markers_used": [1, 2], "markers_missing": [], "stray_ids": [], "rms_mm": 0.1,
           "reprojection_rms_px": 0.2, "distance_mm": 600.0, "viewing_angle_deg": 5.0}
    return {"fixture": "planted", "parameters": {"corners": "paper", "tolerance_mm": 1.0}, "registration": reg,
            "metrics": {"totals": totals, "features": [], "other": {"points": 0}}}


def test_the_cli_table_and_the_report_take_their_columns_from_the_catalog(monkeypatch):
    # planted: a new totals metric flagged for both tables appears in both, with its planted value;
    # unflagged ones do not
    from depthfix.campaign import report
    from depthfix.campaign.report import ReportOptions
    from depthfix.evaluator.commands import format_summary

    extra = catalog.Metric("planted_mm", "mm", "min", "shape", "x", "a planted metric",
                           capture_path=("metrics", "totals", "planted_mm"), feature_path=("planted_mm",),
                           cli_column="plant", cli_format="6.2f", report_column=True)
    monkeypatch.setattr(catalog, "METRICS", (*catalog.METRICS, extra))
    monkeypatch.setitem(catalog._BY_NAME, extra.name, extra)  # the registry's index, as defining it there does
    totals = {m.name: 1.25 for m in catalog.METRICS if m.feature_path}
    totals["points"] = 7
    lines = format_summary(_summary_data(totals)).splitlines()
    head = next(ln for ln in lines if ln.startswith("feature"))
    assert head.split()[2:] == [m.cli_column for m in catalog.cli_columns()]
    assert head.split()[-1] == "plant" and "p50" not in head
    total = next(ln for ln in lines if ln.startswith("total"))
    assert total.split()[1:] == ["7" if m.name == "points" else ("1.25" if m.name == "planted_mm" else "1.250")
                                 for m in catalog.cli_columns()]
    table = report._metrics_table(totals, ReportOptions())
    rows = re.findall(r"<tr><th>([a-z0-9_]+)</th><td", table)
    assert rows == [m.name for m in catalog.report_columns()] and rows[-1] == "planted_mm"
    assert "within_tolerance" not in rows
