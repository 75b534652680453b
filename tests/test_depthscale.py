"""The campaign's depth scale: measured against true range over captures at several distances (issue 17)."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from depthfix.campaign.comparison import CompareOptions, compare
from depthfix.campaign.depthscale import depth_scale_fits
from depthfix.campaign.results import Record, load_records
from depthfix.campaign.tables import to_markdown
from depthfix.tolerances import DEFAULT_TOLERANCES

EXACT = 1e-9  # sums of a few products: agreement to round-off
SCALE_PCT = 0.15  # issue 17: a campaign at 400/600/800 mm reports +1.00 +- 0.15
COVERAGE_SE = 3.0  # and the truth lies within 3 of its standard errors


def _record(camera: str, sample: str, range_mm: float, bias_mm: float | None, se_mm: float,
            fixture: str = "vertical-cylinders") -> Record:
    absolute = {"range_mm": range_mm, "bias_mm": bias_mm, "bias_se_mm": se_mm}
    return Record(Path(camera, fixture, sample), {"camera": camera, "fixture": fixture, "sample": sample}, "ok",
                  {"metrics": {"absolute": absolute}})


def test_three_planted_distances_give_the_closed_form():
    """Oracle: OLS by hand on r = 400, 600, 800 mm, errors exactly 1 % plus 0.5 mm: the weights are -1/400, 0, 1/400."""
    se = [0.05, 0.12, 0.2]
    recs = [_record("D415", f"s{k}", r, 0.01 * r + 0.5, s) for k, (r, s) in enumerate(zip([400, 600, 800], se,
                                                                                            strict=True))]
    (fit,) = depth_scale_fits(recs, "camera")
    np.testing.assert_allclose([fit.scale_error_pct, fit.offset_mm], [1.0, 0.5], atol=EXACT)
    assert fit.residual_se_pct < EXACT and fit.distances == 3
    pose_se = 100 * math.sqrt((se[0] / 400) ** 2 + (se[2] / 400) ** 2)  # w = (r - 600) / 80000
    np.testing.assert_allclose([fit.pose_se_pct, fit.scale_error_se_pct], [pose_se, pose_se], rtol=EXACT)
    # the offset's weights c_i = 1/3 - 600 w_i = 1/3 + 1.5, 1/3, 1/3 - 1.5
    off_se = math.sqrt(sum((c * s) ** 2 for c, s in zip([1 / 3 + 1.5, 1 / 3, 1 / 3 - 1.5], se, strict=True)))
    np.testing.assert_allclose(fit.offset_se_mm, off_se, rtol=EXACT)


def test_the_scatter_counts_with_n_minus_2_degrees_of_freedom(rng):
    """Oracle: scipy.stats.linregress on five captures that scatter far more than their poses explain."""
    from scipy.stats import linregress

    r = np.array([350.0, 450.0, 550.0, 650.0, 750.0])
    m = 1.004 * r + rng.normal(0.0, 0.8, len(r))
    recs = [_record("D415", f"s{k}", float(t), float(y - t), 0.01) for k, (t, y) in enumerate(zip(r, m, strict=True))]
    (fit,) = depth_scale_fits(recs, "camera")
    ref = linregress(r, m)
    np.testing.assert_allclose([fit.scale_error_pct, fit.residual_se_pct, fit.scale_error_se_pct],
                               [100 * (ref.slope - 1), 100 * ref.stderr, 100 * ref.stderr], rtol=EXACT)
    np.testing.assert_allclose(fit.offset_se_mm, ref.intercept_stderr, rtol=EXACT)


def test_too_few_distances_or_too_large_an_error_withhold_the_scale():
    near = [_record("D415", f"s{k}", r, 0.01 * r, 0.05) for k, r in enumerate([600.0, 610.0, 800.0])]
    (fit,) = depth_scale_fits(near, "camera")  # 600 and 610 mm are one distance (within 5 %)
    assert fit.distances == 2 and fit.scale_error_pct is None and fit.scale_error_se_pct is None
    assert "3 or more distances" in fit.note
    wide = [_record("D415", f"s{k}", r, 0.01 * r, 2.0) for k, r in enumerate([500.0, 600.0, 700.0])]
    (fit,) = depth_scale_fits(wide, "camera")  # 2 mm per capture over 200 mm: 1 % of standard error
    assert fit.scale_error_pct is None and fit.scale_error_se_pct > DEFAULT_TOLERANCES.absolute_max_se_pct
    assert "withheld" in fit.note and "+1 %" in fit.note
    # a capture whose bias was withheld (null) is not a point; columns are fitted apart
    mixed = [*[_record("A", f"s{k}", r, 0.01 * r, 0.05) for k, r in enumerate([400.0, 600.0, 800.0])],
             _record("A", "s9", 500.0, None, 0.05), _record("B", "s0", 600.0, 1.0, 0.05)]
    a, b = depth_scale_fits(mixed, "camera")
    assert (a.column, len(a.samples), b.column, len(b.samples)) == ("A", 3, "B", 1)


def test_compare_writes_the_fit_and_its_plot(tmp_path):
    """Through the CLI: result.json files on disk, ``depthfix compare --out``; the PNG read back with OpenCV."""
    from depthfix.cli import main

    for k, r in enumerate([400.0, 600.0, 800.0]):
        folder = tmp_path / "results" / "D415" / "vertical-cylinders" / f"d{int(r)}"
        folder.mkdir(parents=True)
        data = {"schema": "depthfix.result/2", "fixture": "vertical-cylinders",
                "metrics": {"totals": {"rmse_mm": 0.1}, "features": [],
                            "absolute": {"range_mm": r, "bias_mm": 0.01 * r - 0.2 + 0.01 * k, "bias_se_mm": 0.1}}}
        (folder / "result.json").write_text(json.dumps(data), encoding="utf-8")
    assert main(["compare", str(tmp_path / "results"), "--out", str(tmp_path / "cmp")]) == 0
    text = (tmp_path / "cmp" / "compare.md").read_text(encoding="utf-8")
    assert "Depth scale over distance" in text and "| D415 | 3 | 3 | 400 to 800 | +1.005 ± 0.035 %" in text
    png = cv2.imdecode(np.frombuffer((tmp_path / "cmp" / "depth_scale.png").read_bytes(), np.uint8), cv2.IMREAD_COLOR)
    assert png is not None and png.shape[0] > 200 and png.shape[1] > 300
    assert 'id="depth-scale"' in (tmp_path / "cmp" / "compare.html").read_text(encoding="utf-8")
    assert main(["report", str(tmp_path / "results"), "--out", str(tmp_path / "report.html")]) == 0
    page = (tmp_path / "report.html").read_text(encoding="utf-8")
    assert "<h2>Depth scale over distance</h2>" in page and '<img alt="range error against range by camera"' in page


@pytest.mark.slow
def test_a_campaign_at_400_600_800_mm_reads_one_percent(vertical_cylinders_bundle, tmp_path):
    """Issue 17's acceptance: noise-free renders, depth exactly 1 % long, their absolute figures written and compared.

    (``tests/test_absolute.py`` runs the same figures through ``evaluate``.)
    """
    from depthfix.bundle import load_bundle
    from depthfix.evaluator.markers import detect_markers
    from depthfix.evaluator.metrology.absolute import absolute_from_detection
    from depthfix.simulator.pipeline import render_capture
    from depthfix.threadpools import one_blas_thread

    bundle = load_bundle(vertical_cylinders_bundle)
    for d in (400.0, 600.0, 800.0):
        cap = render_capture(bundle, noise="none", seed=1, distance_mm=d)
        long = replace(cap, depth_mm=cap.depth_mm * 1.01)
        with one_blas_thread():
            single = absolute_from_detection(long, detect_markers(long.color, bundle), bundle).to_json()
        print(f"{d:g} mm: single-frame scale {single['depth_scale_error_pct']} (se "
              f"{single['depth_scale_error_se_pct']:.3f} %), bias {single['bias_mm']:+.3f} +- "
              f"{single['bias_se_mm']:.3f} mm at {single['range_mm']:.1f} mm")
        folder = tmp_path / "D415" / "vertical-cylinders" / f"d{int(d)}"
        folder.mkdir(parents=True)
        data = {"schema": "depthfix.result/2", "fixture": "vertical-cylinders",
                "metrics": {"totals": {}, "features": [], "absolute": single}}
        (folder / "result.json").write_text(json.dumps(data), encoding="utf-8")
    c = compare(load_records(tmp_path), CompareOptions(metrics=("absolute.bias_mm",)))
    (fit,) = c.depth_scale
    print(to_markdown(c))
    assert fit.distances == 3 and fit.scale_error_pct is not None
    np.testing.assert_allclose(fit.scale_error_pct, 1.0, atol=SCALE_PCT)
    assert fit.scale_error_se_pct < SCALE_PCT and abs(fit.scale_error_pct - 1.0) < COVERAGE_SE * fit.scale_error_se_pct
