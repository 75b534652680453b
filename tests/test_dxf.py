"""The backplate DXF: layers, entity types, kerf, units, marker squares, determinism."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import ezdxf
import numpy as np
import pytest
from ezdxf import bbox

from depthfix.bundle import load_bundle
from depthfix.generator.dxf import write_backplate_dxf
from depthfix.generator.layout import BackplateLayout
from depthfix.generator.params import FixtureParams
from depthfix.tolerances import DEFAULT_TOLERANCES

AGREE_MM = DEFAULT_TOLERANCES.geometry_agreement_mm
KERF_MM = 0.2


def _write(tmp_path, params: FixtureParams, name: str = "backplate.dxf"):
    path = tmp_path / name
    write_backplate_dxf(BackplateLayout.from_params(params), path)
    return path, ezdxf.readfile(path)


def _etch_squares(doc) -> np.ndarray:
    """(4, 4, 2) mm: vertices of the ETCH polylines, in file order."""
    polys = [e for e in doc.modelspace() if e.dxf.layer == "ETCH"]
    assert all(e.dxftype() == "LWPOLYLINE" and e.closed for e in polys)
    return np.array([[(x, y) for x, y, *_ in e.get_points("xy")] for e in polys])


def test_header_units_version_and_layers(tmp_path):
    _, doc = _write(tmp_path, FixtureParams())
    assert doc.dxfversion >= "AC1024"  # R2010 or later
    assert doc.header["$INSUNITS"] == 4
    assert doc.header["$MEASUREMENT"] == 1
    assert doc.layers.get("CUT").dxf.color == 1
    assert doc.layers.get("ETCH").dxf.color == 5
    layers = {e.dxf.layer for e in doc.modelspace()}
    assert layers == {"CUT", "ETCH"}


def test_cut_entities_are_closed_polylines_and_circles(tmp_path):
    p = FixtureParams()
    _, doc = _write(tmp_path, p)
    cut = [e for e in doc.modelspace() if e.dxf.layer == "CUT"]
    kinds = sorted(e.dxftype() for e in cut)
    assert kinds == ["CIRCLE"] * 4 + ["LWPOLYLINE"] * 2
    for e in cut:
        if e.dxftype() == "LWPOLYLINE":
            assert e.closed
    circles = [e for e in cut if e.dxftype() == "CIRCLE"]
    centers = sorted((round(c.dxf.center.x, 6), round(c.dxf.center.y, 6)) for c in circles)
    np.testing.assert_allclose(centers, sorted(p.hole_centers_mm), atol=AGREE_MM)
    np.testing.assert_allclose([c.dxf.radius for c in circles], p.hole_diameter_mm / 2,
                               atol=AGREE_MM)

    outline = max((e for e in cut if e.dxftype() == "LWPOLYLINE"),
                  key=lambda e: bbox.extents([e]).size.x)
    ext = bbox.extents([outline])  # follows the bulge arcs
    np.testing.assert_allclose([ext.size.x, ext.size.y], [p.plate_width_mm, p.plate_height_mm],
                               atol=AGREE_MM)
    bulges = [b for *_, b in outline.get_points("xyb")]
    np.testing.assert_allclose(sorted(bulges)[-4:], math.tan(math.pi / 8), atol=1e-12)
    # Arc radius from the bulge: a quarter-circle chord of r * sqrt(2).
    pts = np.array([(x, y) for x, y, *_ in outline.get_points("xy")])
    chord = np.linalg.norm(pts[2] - pts[1])
    np.testing.assert_allclose(chord / math.sqrt(2), p.plate_corner_radius_mm, atol=AGREE_MM)


def test_etch_squares_match_fixture_json_corners(tmp_path):
    p = FixtureParams()
    _, doc = _write(tmp_path, p)
    expected = np.array(p.marker_corners_mm())[:, :, :2]  # what fixture.json holds
    got = _etch_squares(doc)
    np.testing.assert_allclose(got, expected, atol=AGREE_MM)
    # Marker 231: (-78.8, 41.28), (-58.8, 41.28), (-58.8, 21.28), (-78.8, 21.28).
    np.testing.assert_allclose(got[0], [[-78.8, 41.28], [-58.8, 41.28], [-58.8, 21.28],
                                        [-78.8, 21.28]], atol=AGREE_MM)


def test_kerf_moves_outline_out_and_holes_and_window_in(tmp_path):
    base = FixtureParams()
    _, d0 = _write(tmp_path, base, "k0.dxf")
    _, d1 = _write(tmp_path, base.replace({"kerf_mm": KERF_MM}), "k1.dxf")
    half = KERF_MM / 2

    def polylines(doc):
        polys = [e for e in doc.modelspace().query("LWPOLYLINE") if e.dxf.layer == "CUT"]
        return sorted((bbox.extents([e]) for e in polys), key=lambda b: -b.size.x)

    (out0, win0), (out1, win1) = polylines(d0), polylines(d1)
    np.testing.assert_allclose([out1.size.x - out0.size.x, out1.size.y - out0.size.y],
                               [2 * half, 2 * half], atol=1e-9)
    np.testing.assert_allclose([win0.size.x - win1.size.x, win0.size.y - win1.size.y],
                               [2 * half, 2 * half], atol=1e-9)
    r0 = [c.dxf.radius for c in d0.modelspace().query("CIRCLE")]
    r1 = [c.dxf.radius for c in d1.modelspace().query("CIRCLE")]
    np.testing.assert_allclose(np.subtract(r0, r1), half, atol=1e-9)
    # The etch is never offset.
    np.testing.assert_allclose(_etch_squares(d1), _etch_squares(d0), atol=1e-12)


def test_non_default_markers(tmp_path):
    p = FixtureParams(marker_size_mm=30.0, marker_dictionary="DICT_5X5_100",
                      marker_ids=(1, 2, 3, 4), marker_offset_x_mm=66.0, marker_offset_y_mm=30.0)
    _, doc = _write(tmp_path, p)
    got = _etch_squares(doc)
    np.testing.assert_allclose(got, np.array(p.marker_corners_mm())[:, :, :2], atol=AGREE_MM)
    np.testing.assert_allclose(np.linalg.norm(got[:, 1] - got[:, 0], axis=1), 30.0, atol=AGREE_MM)


@pytest.mark.parametrize("kerf_mm", [0.0, KERF_MM])
def test_deterministic_bytes(tmp_path, kerf_mm):
    p = FixtureParams(kerf_mm=kerf_mm)
    a, _ = _write(tmp_path, p, "a.dxf")
    b, _ = _write(tmp_path, p, "b.dxf")
    assert a.read_bytes() == b.read_bytes()
    text = a.read_text()
    assert "{00000000-0000-0000-0000-000000000000}" in text  # pinned GUIDs


HASH_SEEDS = (0, 4, 7)  # ezdxf iterates a set of type names: before the fix, seeds 4 and 7 wrote another order than 0


def test_the_bytes_do_not_depend_on_the_hash_seed(tmp_path):
    """The same layout in processes with different ``PYTHONHASHSEED`` gives the same file."""
    script = ("import sys\n"
              "from depthfix.generator.dxf import write_backplate_dxf\n"
              "from depthfix.generator.layout import BackplateLayout\n"
              "from depthfix.generator.params import FixtureParams\n"
              "for path in sys.argv[1:]:\n"
              "    write_backplate_dxf(BackplateLayout.from_params(FixtureParams()), path)\n")
    paths = [tmp_path / f"seed{seed}.dxf" for seed in HASH_SEEDS]
    for seed, path in zip(HASH_SEEDS, paths, strict=True):
        subprocess.run([sys.executable, "-c", script, str(path)], check=True,
                       env={**os.environ, "PYTHONHASHSEED": str(seed)})
    files = {path.read_bytes() for path in paths}
    assert len(files) == 1


def test_bundle_dxf_etch_matches_its_fixture_json(vertical_cylinders_bundle):
    b = load_bundle(vertical_cylinders_bundle)
    doc = ezdxf.readfile(b.path("backplate.dxf"))
    assert doc.header["$INSUNITS"] == 4
    got = _etch_squares(doc)
    expected = np.array([m.corners_mm for m in b.markers])
    np.testing.assert_allclose(got, expected[:, :, :2], atol=AGREE_MM)
    np.testing.assert_allclose(expected[:, :, 2], b.front_z_mm)


@pytest.mark.parametrize("kerf_mm", [0.0, KERF_MM])
def test_extents_are_the_kerf_compensated_outline(tmp_path, kerf_mm):
    p = FixtureParams(kerf_mm=kerf_mm)
    _, doc = _write(tmp_path, p)
    # closed form: the outline grows by half the kerf on every side; nothing else reaches further
    hx, hy = p.plate_width_mm / 2 + kerf_mm / 2, p.plate_height_mm / 2 + kerf_mm / 2
    np.testing.assert_allclose(doc.header["$EXTMIN"], (-hx, -hy, 0.0), atol=1e-9)
    np.testing.assert_allclose(doc.header["$EXTMAX"], (hx, hy, 0.0), atol=1e-9)


@pytest.mark.parametrize(("kerf_mm", "swallowed"), [(3.0, ["screw holes"]), (4.0, ["screw holes"]),
                                                    (50.0, ["screw holes", "window"])])
def test_a_kerf_that_swallows_a_cut_is_refused_before_writing(tmp_path, kerf_mm, swallowed):
    from depthfix.errors import DepthfixError

    path = tmp_path / "backplate.dxf"
    with pytest.raises(DepthfixError) as info:
        write_backplate_dxf(BackplateLayout.from_params(FixtureParams(kerf_mm=kerf_mm)), path)
    assert [p.split(" swallows the ")[1].split(" (")[0] for p in info.value.problems] == swallowed
    assert not path.exists()
    # just below half the hole diameter, every circle keeps a positive radius
    _, doc = _write(tmp_path, FixtureParams(kerf_mm=1.4))
    assert min(c.dxf.radius for c in doc.modelspace().query("CIRCLE")) == pytest.approx(1.5 - 0.7)
