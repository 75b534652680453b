"""A distance campaign in the report: metrics against distance in mm, the fitted rmse = a + b z², spheres by size."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.stats import linregress

from depthfix.campaign.campaign_plots import size_panels
from depthfix.campaign.comparison import CompareOptions, compare
from depthfix.campaign.distances import distance_png, distance_series, has_distances, lines_for, noise_fit
from depthfix.campaign.report import campaign_report_html
from depthfix.campaign.results import Record

EXACT = 1e-9  # a least-squares fit of five points: agreement to round-off, relative
A_MM, B_PER_MM = 0.08, 1.2e-6  # planted: 0.08 mm floor, 0.52 mm of z² term at 600 mm


def _record(camera: str, fixture: str, sample: str, z: float | None, rmse: float, bias: float = 0.01,
            density: float = 1.0, features: list[dict] | None = None) -> Record:
    reg = {"rms_mm": 0.05} if z is None else {"rms_mm": 0.05, "distance_mm": z}
    data = {"schema": "depthfix.result/3", "fixture": fixture, "registration": reg,
            "metrics": {"totals": {"rmse_mm": rmse, "bias_mm": bias, "density_px_per_mm2": density},
                        "features": features or []}}
    return Record(Path(camera, fixture, sample), {"camera": camera, "fixture": fixture, "sample": sample}, "ok", data)


def test_the_fit_recovers_planted_coefficients_exactly():
    """Oracle: the closed form. rmse = a + b z² exactly at five distances gives a and b, and no scatter."""
    z = np.array([450.0, 520.0, 610.0, 700.0, 900.0])
    f = noise_fit(z, A_MM + B_PER_MM * z**2)
    np.testing.assert_allclose([f.a_mm, f.b_per_mm], [A_MM, B_PER_MM], rtol=EXACT)
    assert f.n == 5 and f.a_se_mm < EXACT and f.b_se_per_mm < EXACT * B_PER_MM


def test_the_fit_and_its_standard_errors_are_least_squares_on_z_squared(rng):
    """Oracle: scipy.stats.linregress and numpy.polyfit of rmse on z², on a noisy series."""
    z = np.array([400.0, 500.0, 610.0, 700.0, 800.0, 900.0])
    y = A_MM + B_PER_MM * z**2 + rng.normal(0.0, 0.02, len(z))
    f = noise_fit(z, y)
    ref = linregress(z**2, y)
    slope, intercept = np.polyfit(z**2, y, 1)
    np.testing.assert_allclose([f.b_per_mm, f.a_mm], [slope, intercept], rtol=EXACT)
    np.testing.assert_allclose([f.b_per_mm, f.a_mm, f.b_se_per_mm, f.a_se_mm],
                               [ref.slope, ref.intercept, ref.stderr, ref.intercept_stderr], rtol=EXACT)
    two = noise_fit(z[:2], y[:2])  # two captures fix the curve: no standard error to give
    assert two.a_se_mm is None and two.b_se_per_mm is None and "two captures" in two.note


def _campaign() -> list[Record]:
    """Two cameras, one fixture, five distances each; the folder names do not say the distance (or say it wrong)."""
    recs = []
    for cam, b in (("D415", B_PER_MM), ("D435", 2 * B_PER_MM)):
        for k, z in enumerate((800.0, 500.0, 610.0, 900.0, 700.0)):  # not in distance order
            recs.append(_record(cam, "vertical-cylinders", f"d{k}", z, A_MM + b * z * z, bias=z / 1e4,
                                density=1e6 / z**2))
    recs.append(_record("D415", "vertical-cylinders", "nopose", None, 9.9))  # no distance: not a point
    return recs


def test_the_plot_draws_each_camera_against_its_distances_in_mm():
    """Oracle: the planted distances and values. What distance_png draws is lines_for's, one line per camera."""
    series = distance_series(_campaign(), "camera", ("D415", "D435"))
    assert has_distances(series) and [(s.column, s.fixture) for s in series] == [
        ("D415", "vertical-cylinders"), ("D435", "vertical-cylinders")]
    z = [500.0, 610.0, 700.0, 800.0, 900.0]
    for metric, value in (("rmse_mm", lambda z, b: A_MM + b * z * z), ("bias_mm", lambda z, b: z / 1e4),
                          ("density_px_per_mm2", lambda z, b: 1e6 / z**2)):
        lines = lines_for(series, "vertical-cylinders", metric)
        assert list(lines) == ["D415", "D435"]
        for cam, b in (("D415", B_PER_MM), ("D435", 2 * B_PER_MM)):
            xs, ys = lines[cam]
            assert xs == z
            np.testing.assert_allclose(ys, [value(x, b) for x in z], rtol=EXACT)
    d415, d435 = series
    np.testing.assert_allclose([d415.fit.a_mm, d415.fit.b_per_mm, d435.fit.b_per_mm],
                               [A_MM, B_PER_MM, 2 * B_PER_MM], rtol=1e-6)
    png = cv2.imdecode(np.frombuffer(distance_png(series), np.uint8), cv2.IMREAD_COLOR)
    assert png is not None and png.shape[1] > 3 * png.shape[0] / 1.5  # three panels side by side


def test_the_campaign_report_shows_the_fit_only_over_three_distances():
    page = campaign_report_html("results", records=_campaign())
    assert '<h2 id="distance">Against distance</h2>' in page and 'id="noise-model"' in page
    row = page.split('data-column="D435" data-fixture="vertical-cylinders">')[1].split("</tr>")[0]
    a, b = (float(v) for v in row.split('data-value="')[1:3] for v in [v.split('"')[0]])
    np.testing.assert_allclose([a, b], [A_MM, 2 * B_PER_MM], rtol=1e-6)
    near = [_record("D415", "fx", f"s{k}", z, 0.3) for k, z in enumerate((600.0, 610.0, 800.0))]  # two distances
    assert not has_distances(distance_series(near, "camera"))
    assert 'id="noise-model"' not in campaign_report_html("results", records=near)


def _sphere(label: str, d: float, rmse: float) -> dict:
    return {"label": label, "kind": "sphere", "params": {"radius_mm": d / 2}, "rmse_mm": rmse,
            "density_px_per_mm2": 1.0}


def _rod(label: str, r: float) -> dict:
    return {"label": label, "kind": "cylinder", "params": {"radius_mm": r}, "rmse_mm": 0.5, "density_px_per_mm2": 0.4}


@pytest.mark.parametrize("rods", [2, 0])
def test_spheres_are_in_the_size_plot_beside_their_rods(rods: int):
    """The spheres fixture has two rods (cylinders) too; its spheres are still drawn, against their diameter."""
    diameters = (6.0, 10.0, 14.0, 20.0, 28.0, 38.0)
    feats = [_sphere(f"sphere-d{d:g}", d, 0.4 + d / 100) for d in diameters] + [
        _rod(f"rod-{k}", 2.0) for k in range(rods)]
    recs = [_record("D415", "spheres", "000", 610.0, 0.5, features=feats)]
    c = compare(recs, CompareOptions(metrics=("rmse_mm",), features=True))
    panels = size_panels(c, "rmse_mm")
    assert [(p[0], p[1]) for p in panels] == [("spheres", "diameter_mm")]  # two rods of one radius: no line
    xs, ys = panels[0][2]["D415"]
    assert xs == list(diameters)
    np.testing.assert_allclose(ys, [0.4 + d / 100 for d in diameters], rtol=EXACT)


def test_by_distance_the_lines_are_still_one_per_camera():
    """``report --by distance``: each column is one distance, so the plot draws a line per camera instead."""
    from depthfix.campaign.campaign_plots import distance_lines

    recs = [Record(r.folder, {**r.groups, "distance": r.sample}, r.status, r.data) for r in _campaign()]
    c = compare(recs, CompareOptions(by="distance"))
    by, series = distance_lines(recs, c)
    assert by == "camera" and [s.column for s in series] == ["D415", "D435"]
    assert lines_for(series, "vertical-cylinders", "rmse_mm")["D415"][0] == [500.0, 610.0, 700.0, 800.0, 900.0]
    assert "one line per camera" in campaign_report_html("results", records=recs)
