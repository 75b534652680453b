"""Variants: --rotate reproduces the published horizontal cylinders, --mirror, and --sweep."""

from __future__ import annotations

import re
from pathlib import Path

import igl
import numpy as np
import pytest

from depthfix.bundle import load_bundle
from depthfix.cli import main
from depthfix.errors import DepthfixError
from depthfix.generator import build_fixture, load_definition
from depthfix.generator.variants import build_all, build_variants, parse_sweep

# Each side is meshed within 0.01 mm of the exact surface, so two meshes of one shape agree within 0.02 mm.
MESH_MATCH_MM = 0.02
EXAMPLES = Path(__file__).resolve().parents[1] / "fixtures" / "examples"


def _symmetric_distance(va, fa, vb, fb):
    """Largest distance from a's vertices and face centroids to b, and the other way, mm."""
    worst = 0.0
    for (v1, f1), (v2, f2) in (((va, fa), (vb, fb)), ((vb, fb), (va, fa))):
        probes = np.concatenate((v1[np.unique(f1)], v1[f1].mean(axis=1)))
        d2, _, _ = igl.point_mesh_squared_distance(probes, v2, f2.astype(np.int64))
        worst = max(worst, float(np.sqrt(d2.max())))
    return worst


def test_rotate_90_of_vertical_reproduces_horizontal(built_fixture):
    h = built_fixture("horizontal-cylinders")
    r = build_fixture("vertical-cylinders", rotate_z_deg=90)
    assert r.name == "vertical-cylinders-rot90"
    assert r.variant == {"rotate_z_deg": 90, "mirror_x": False}
    d = _symmetric_distance(r.pattern.vertices, r.pattern.faces, h.pattern.vertices, h.pattern.faces)
    print(f"rotate-90 vs horizontal-cylinders: max symmetric distance {d:.3g} mm")
    assert d <= MESH_MATCH_MM
    for a, b in zip(r.features, h.features, strict=True):
        assert a.label == b.label
        np.testing.assert_allclose(a.params["center_mm"], b.params["center_mm"], atol=1e-9)
        np.testing.assert_allclose(a.params["axis"], b.params["axis"], atol=1e-9)
    # per label too: each cylinder's faces lie on the other's
    for f in r.features:
        ra, hb = r.pattern.labels == r.labels[f.label], h.pattern.labels == h.labels[f.label]
        d = _symmetric_distance(r.pattern.vertices, r.pattern.faces[ra], h.pattern.vertices, h.pattern.faces[hb])
        assert d <= MESH_MATCH_MM, f.label


# The published horizontal fixture, typed in from rootai-fixture-geometry.md and built directly along x,
# so that the rotated vertical pattern is compared with an independent construction and tessellation.
_DIRECT_HORIZONTAL = """
import cadquery as cq
from depthfix.generator import Feature

PARAMETERS = {}
AXIS_Y_MM = [-36.275, -25.765, -13.255, -0.745, 13.765, 30.275]

def build(ctx):
    length = ctx.fixture.window_width_mm
    out = []
    for r, y in zip([1.0, 2.0, 3.0, 4.0, 5.0, 6.0], AXIS_Y_MM):
        z = ctx.front_z_mm + r
        solid = cq.Solid.makeCylinder(r, length, cq.Vector(-length / 2, y, z), cq.Vector(1, 0, 0))
        out.append(Feature(label=f"cyl-r{r:g}", kind="cylinder", shape=solid,
                           params={"center_mm": [0.0, y, z], "axis": [1.0, 0.0, 0.0], "radius_mm": r,
                                   "length_mm": length}))
    return out
"""


def test_rotate_90_matches_an_independent_horizontal_construction(tmp_path):
    script = tmp_path / "direct_horizontal.py"
    script.write_text(_DIRECT_HORIZONTAL, encoding="utf-8")
    direct = build_fixture(script)
    r = build_fixture("vertical-cylinders", rotate_z_deg=90)
    d = _symmetric_distance(r.pattern.vertices, r.pattern.faces, direct.pattern.vertices, direct.pattern.faces)
    print(f"rotate-90 vs directly built horizontal cylinders: max symmetric distance {d:.4f} mm")
    assert d <= MESH_MATCH_MM
    for f in r.features:
        ra, db = r.pattern.labels == r.labels[f.label], direct.pattern.labels == direct.labels[f.label]
        assert _symmetric_distance(r.pattern.vertices, r.pattern.faces[ra], direct.pattern.vertices,
                                   direct.pattern.faces[db]) <= MESH_MATCH_MM, f.label


def test_mirror_flips_the_plates_and_their_angles(built_fixture):
    a = built_fixture("angled-plates")
    m = build_fixture("angled-plates", mirror_x=True)
    assert m.name == "angled-plates-mirror"
    for f, g in zip(a.features, m.features, strict=True):
        assert g.params["angle_deg"] == -f.params["angle_deg"]
        np.testing.assert_allclose(g.params["normal"], np.asarray(f.params["normal"]) * [-1, 1, 1], atol=1e-12)
    mirrored = a.pattern.vertices * [-1, 1, 1]
    d = _symmetric_distance(mirrored, a.pattern.faces[:, ::-1], m.pattern.vertices, m.pattern.faces)
    assert d <= MESH_MATCH_MM


def test_sweep_ranges_and_lists():
    d = load_definition(EXAMPLES / "cable_bundle.py")
    assert parse_sweep("cable_radius_mm=1:3:0.5", d).values == (1.0, 1.5, 2.0, 2.5, 3.0)
    assert parse_sweep("cable_radius=3:1:-1", d).values == (3.0, 2.0, 1.0)
    assert parse_sweep("marker_size=18,20", d).name == "marker_size_mm"
    assert parse_sweep("cable_radius_mm=1:6:1", d).suffix(2.0) == "-cable_radius_mm2"


@pytest.mark.parametrize(("sweep", "message"), [
    ("cable_x_mm=1:3:1", "the parameter is a list; only a single number can be swept"),
    ("colour=1:2:1", "unknown parameter 'colour'"),
    ("cable_radius_mm=1:3:0", "never reaches"),
    ("cable_radius_mm=1:3", "a range is start:stop:step"),
    ("cable_radius_mm=1:1000:0.001", "at most 100"),
    ("cable_radius_mm=a:2:1", "'a', which is not a number"),
    ("supports=0:1:1", "the parameter is a bool"),
])
def test_bad_sweeps_say_why(sweep, message):
    with pytest.raises(DepthfixError, match=message):
        parse_sweep(sweep, load_definition(EXAMPLES / "cable_bundle.py"))


def test_list_parameters_of_the_builtins_cannot_be_swept():
    with pytest.raises(DepthfixError) as info:
        parse_sweep("radii_mm=1:6:1", load_definition("vertical-cylinders"))
    assert "only a single number can be swept" in str(info.value)
    assert "cable_bundle.py" in info.value.hint


def test_a_failing_sweep_value_is_named_and_nothing_is_written(tmp_path, capsys):
    code = main(["generate", str(EXAMPLES / "cable_bundle.py"), "--out", str(tmp_path),
                 "--set", "sink_mm=0.1", "--sweep", "cable_radius_mm=0.3,2"])
    err = capsys.readouterr().err
    assert code == 2
    assert "1 of 2 values cannot be built; nothing was written" in err
    assert "cable_radius_mm=0.3:" in err and "thinner than the printable minimum" in err
    assert list(tmp_path.iterdir()) == []
    # the progress before it, off a terminal: a line per value of the sweep, counting the failure
    assert re.findall(r"^generate: (\d)/2 variants .*; failed 1$", err, re.M) == ["1", "2"], err


def test_sweep_builds_one_real_variant_per_value():
    built = build_variants(EXAMPLES / "cable_bundle.py", sweep="cable_radius_mm=1.5,2.5", rotate_z_deg=90)
    assert [b.name for b in built] == ["cable-bundle-rot90-cable_radius_mm1.5", "cable-bundle-rot90-cable_radius_mm2.5"]
    for b, r in zip(built, (1.5, 2.5), strict=True):
        assert b.variant["sweep"] == {"parameter": "cable_radius_mm", "value": r}
        cables = [f for f in b.features if f.label.startswith("cable-")]
        assert {f.params["radius_mm"] for f in cables} == {r}
        np.testing.assert_allclose(cables[0].params["axis"], [-1, 0, 0], atol=1e-12)  # turned: y -> -x
        # the mesh is rebuilt: the cable's vertices are at the new radius from its (turned) axis
        f = cables[0]
        v = b.pattern.vertices[np.unique(b.pattern.faces[b.pattern.labels == b.labels[f.label]])]
        radial = np.linalg.norm((v - f.params["center_mm"])[:, 1:], axis=1)
        assert radial.max() == pytest.approx(r, abs=0.01)


@pytest.mark.slow
def test_generate_sweep_and_rotate_write_atomic_bundles(tmp_path, capsys):
    assert main(["generate", "vertical-cylinders", "--rotate", "90", "--out", str(tmp_path)]) == 0
    b = load_bundle(tmp_path / "vertical-cylinders-rot90")
    assert b.meta["variant"] == {"rotate_z_deg": 90.0, "mirror_x": False}
    np.testing.assert_allclose(b.features[0].params["center_mm"], [0, -36.275, 7.35], atol=1e-9)
    assert main(["generate", str(EXAMPLES / "cable_bundle.py"), "--out", str(tmp_path),
                 "--sweep", "cable_radius_mm=1.5:2.5:1"]) == 0
    for r in (1.5, 2.5):
        cb = load_bundle(tmp_path / f"cable-bundle-cable_radius_mm{r:g}")
        cable = next(f for f in cb.features if f.label == "cable-1")
        assert cable.params["radius_mm"] == r
        np.testing.assert_allclose(cable.params["center_mm"], [-24, 0, 6.35 + r], atol=1e-9)
        assert cb.meta["parameters"]["cable_radius_mm"] == r
        assert cb.meta["variant"]["sweep"] == {"parameter": "cable_radius_mm", "value": r}
    # existing bundles are not replaced without --force, and nothing else is written
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main(["generate", str(EXAMPLES / "cable_bundle.py"), "--out", str(tmp_path),
                 "--sweep", "cable_radius_mm=1.5,3"]) == 2
    assert "already exist" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == before


@pytest.mark.parametrize(("names", "message"), [
    (["vertical-cylinders", "vertical-cylinders"], "two bundles would be named 'vertical-cylinders'"),
    (["vertical-cylinders", "no-such"], "1 of 2 definitions cannot be built; nothing was written"),
    (["spheres", "vertical-cylinders"], "1 of 2 definitions cannot be built; nothing was written\n"
                                        "  - spheres: unknown parameter 'radii_mm'"),
])
def test_generate_checks_every_definition_before_writing_any(tmp_path, capsys, names, message):
    extra = ["--set", "radii_mm=1,2,3,4,5,6"] if "spheres" in names else []
    assert main(["generate", *names, "--out", str(tmp_path / "out"), *extra, "--quiet"]) == 2  # no progress lines
    err = capsys.readouterr().err
    assert err.startswith(f"error: {message}"), err
    assert not (tmp_path / "out").exists() or list((tmp_path / "out").iterdir()) == []


def test_generate_reports_each_definition_and_its_failures():
    steps = []
    with pytest.raises(DepthfixError, match="2 of 2 definitions cannot be built"):
        build_all(["no-such", "nor-this"], progress=steps.append)
    assert [(s.desc, s.done, s.total, s.note) for s in steps] == [("generate", 1, 2, "failed 1"),
                                                                 ("generate", 2, 2, "failed 2")]


@pytest.mark.parametrize("make", ["file", "under-a-file"])
def test_generate_into_a_file_is_refused_before_building(tmp_path, capsys, make):
    a_file = tmp_path / "taken"
    a_file.write_text("mine", encoding="utf-8")
    out = a_file if make == "file" else a_file / "bundles"
    assert main(["generate", "vertical-cylinders", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    start = f"error: {out} is a file" if make == "file" else f"error: cannot write {out}: {a_file} is not a folder"
    assert err.startswith(start) and "Traceback" not in err, err
    assert a_file.read_text(encoding="utf-8") == "mine"


@pytest.mark.parametrize(("sweep", "message"), [
    ("marker_size=nan,20", "--sweep 'marker_size=nan,20' has 'nan', which is not a finite number"),
    ("marker_size=1e308,20", "marker_size_mm=1e+308: marker_size_mm = 1e+308 must be between 1 and 1000"),
    ("kerf_mm=0,4", "kerf_mm=4: the fixture cannot be built (1 problem); kerf_mm = 4 swallows the screw holes"),
])
def test_sweep_values_are_held_to_the_parameter_ranges(tmp_path, capsys, sweep, message):
    assert main(["generate", "vertical-cylinders", "--out", str(tmp_path), "--sweep", sweep]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err, err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("turn", [float("nan"), float("inf"), 361.0])
def test_a_turn_out_of_range_is_refused_by_the_library_too(turn):
    from depthfix.errors import ParameterError
    from depthfix.generator import transform_feature

    for call in (lambda: build_fixture("vertical-cylinders", rotate_z_deg=turn),
                 lambda: build_variants("vertical-cylinders", rotate_z_deg=turn, sweep="marker_size=18,20"),
                 lambda: transform_feature(build_fixture.__globals__["Feature"]("x", "sphere", {}, None), turn)):
        with pytest.raises(ParameterError) as info:
            call()
        assert info.value.param == "rotate_z_deg"
