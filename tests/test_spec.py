"""TOML pattern specs: schema errors point to the line, hostile input only fails validation."""

from __future__ import annotations

import math
import textwrap

import numpy as np
import pytest

from depthfix.errors import DepthfixError
from depthfix.generator import build_fixture, load_definition
from depthfix.generator.primitives import rotation_matrix
from depthfix.generator.spec import load_spec
from depthfix.generator.tomllines import key_lines

CYL = """
[[feature]]
kind = "cylinder"
label = "c"
position = [0.0, 0.0, 9.35]
axis = [0.0, 1.0, 0.0]
radius_mm = 3.0
length_mm = 82.55
"""


def _write(tmp_path, text, name="p.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text), encoding="utf-8")
    return path


def _problems(path):
    with pytest.raises(DepthfixError) as info:
        load_definition(path)
    return info.value


def test_key_lines_follow_tables_and_skip_multiline_values():
    text = 'a = 1\n[fixture]\nmarker_size_mm = 3\n[[feature]]\nlabel = "x"\nposition = [\n 1,\n 2]\nkind = "s"\n' \
           '[[feature]]\nlabel = "y"\n'
    lines = key_lines(text)
    assert lines[("a",)] == 1
    assert lines[("fixture", "marker_size_mm")] == 3
    assert lines[("feature", 0, "position")] == 6
    assert lines[("feature", 0, "kind")] == 9
    assert lines[("feature", 1, "label")] == 11


@pytest.mark.parametrize(("edit", "line", "message"), [
    ('radius_mm = 3.0', 'radius_mm = "big"', "6: feature[0].radius_mm: expected a number, got string 'big'"),
    ('radius_mm = 3.0', 'radius_mm = -3.0', "6: feature[0].radius_mm: -3 is out of range: must be > 0"),
    ('radius_mm = 3.0', 'radius_mm = 3.0\ncolour = "red"', "7: feature[0].colour: unknown key 'colour'"),
    ('kind = "cylinder"', 'kind = "pyramid"', "2: feature[0].kind: kind must be one of cylinder, sphere"),
    ('axis = [0.0, 1.0, 0.0]', 'axis = [0.0, 0.0, 0.0]', "5: feature[0].axis: a direction must not be"),
    ('position = [0.0, 0.0, 9.35]', 'position = [0.0, 9.35]', "4: feature[0].position: expected a list of 3"),
    ('length_mm = 82.55', 'length_mm = 1e300', "7: feature[0].length_mm: 1e+300 is out of range"),
    ('length_mm = 82.55', 'length_mm = nan', "7: feature[0].length_mm: nan is not a finite number"),
    ('length_mm = 82.55', 'length_mm = inf', "7: feature[0].length_mm: inf is not a finite number"),
    ('length_mm = 82.55', 'length_mm = true', "7: feature[0].length_mm: expected a number, got boolean"),
    ('label = "c"', 'label = "two words"', "3: feature[0].label: a label is required"),
])
def test_schema_errors_name_the_key_and_its_line(tmp_path, edit, line, message):
    path = _write(tmp_path, CYL.strip().replace(edit, line) + "\n")
    err = _problems(path)
    assert any(p.startswith("p.toml:") and message in p for p in err.problems), err.problems


def test_every_schema_problem_is_listed_at_once(tmp_path):
    path = _write(tmp_path, """\
        descripton = "typo"
        [fixture]
        marker_size_mm = "twenty"
        colour = 3
        [[feature]]
        kind = "sphere"
        label = "s"
        position = [0, 0, 20]
        radius_mm = "r"
        """)
    err = _problems(path)
    text = "\n".join(err.problems)
    assert "p.toml:1: descripton: unknown key 'descripton'" in text
    assert "p.toml:3: fixture.marker_size_mm: expected a finite number" in text
    assert "p.toml:4: fixture.colour: unknown key 'colour'" in text
    assert "p.toml:9: feature[0].radius_mm: expected a number, got string 'r'" in text
    assert "known: none declared" in text
    assert len(err.problems) == 4


def test_toml_syntax_errors_give_the_line(tmp_path):
    err = _problems(_write(tmp_path, 'description = "x"\n[[feature]\n'))
    assert "not valid TOML" in err.message and "line 2" in err.message


def test_hostile_files_only_fail_validation(tmp_path):
    # deep nesting
    err = _problems(_write(tmp_path, "a = " + "[" * 5000 + "]" * 5000 + "\n", "deep.toml"))
    assert "nested too deeply" in err.message or "unknown key 'a'" in str(err)
    # a million features: refused by size before parsing
    big = tmp_path / "big.toml"
    big.write_text('[[feature]]\nkind = "sphere"\n' * 100_000, encoding="utf-8")
    err = _problems(big)
    assert "a pattern spec may have at most 1000000" in err.message
    # many small features: refused by count before any geometry
    many = _write(tmp_path, "[[feature]]\n" * 300, "many.toml")
    err = _problems(many)
    assert "300 features; a pattern may have at most 256" in err.message
    # paths can only name a mesh next to the spec
    for bad in ("../leaf.stl", "/etc/passwd.stl", "sub\\\\x.stl"):
        err = _problems(_write(tmp_path, f'[mesh]\nfile = "{bad}"\n', "m.toml"))
        assert "must be a plain file name next to the spec" in str(err), bad
    err = _problems(_write(tmp_path, '[mesh]\nfile = "x.py"\n', "m.toml"))
    assert "must be an .stl, .obj, .3mf file" in str(err)
    # not text
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\xff\xfe\x00")
    assert "not UTF-8" in _problems(binary).message


def test_parameter_references_resolve_and_follow_set(tmp_path):
    path = _write(tmp_path, """\
        [parameters]
        r_mm = 3.0
        [[feature]]
        kind = "sphere"
        label = "ball"
        position = [0.0, 0.0, { param = "r_mm", scale = 1.0, offset = 6.35 }]
        radius_mm = "r_mm"
        [[feature]]
        kind = "cylinder"
        label = "rod"
        position = [0.0, 0.0, 8.35]
        axis = [0.0, 1.0, 0.0]
        radius_mm = 2.0
        length_mm = 82.55
        """)
    d = load_definition(path)
    assert d.parameters == {"r_mm": 3.0} and d.format == "toml"
    b = build_fixture(d, ["r_mm=5"])
    ball = next(f for f in b.features if f.label == "ball")
    np.testing.assert_allclose(ball.params["center_mm"], [0, 0, 11.35], atol=1e-12)
    assert ball.params["radius_mm"] == 5.0
    with pytest.raises(DepthfixError) as info:
        build_fixture(d, ["r_mm=-1"])
    assert "p.toml:7: feature[0].radius_mm: resolves to -1 is out of range" in str(info.value)


def test_primitives_match_their_declared_geometry(tmp_path):
    path = _write(tmp_path, """\
        [[feature]]
        kind = "box"
        label = "b"
        position = [0.0, 0.0, 8.0]
        size_mm = [82.55, 4.0, 2.0]
        rotate_deg = [0.0, 0.0, 0.0]
        [[feature]]
        kind = "plate"
        label = "p"
        position = [10.0, 20.0, 9.0]
        size_mm = [20.0, 10.0]
        thickness_mm = 2.0
        rotate_deg = [0.0, 30.0, 0.0]
        [[feature]]
        kind = "cone"
        label = "k"
        position = [-20.0, 0.0, 9.0]
        axis = [0.0, 0.0, 2.0]
        radius1_mm = 5.0
        radius2_mm = 0.0
        height_mm = 8.0
        [[feature]]
        kind = "torus"
        label = "t"
        position = [20.0, 0.0, 10.0]
        rotate_deg = [90.0, 0.0, 0.0]
        major_radius_mm = 6.0
        minor_radius_mm = 1.5
        """)
    d = load_definition(path)
    from depthfix.generator.definition import PatternContext
    from depthfix.generator.params import FixtureParams

    feats = {f.label: f for f in d.build(PatternContext(FixtureParams(), d.parameters))}
    plate = feats["p"].params
    np.testing.assert_allclose(plate["normal"], [math.sin(math.radians(30)), 0, math.cos(math.radians(30))])
    assert plate["angle_deg"] == pytest.approx(30.0)
    np.testing.assert_allclose(plate["center_mm"], np.array([10, 20, 9]) + 2 * np.asarray(plate["normal"]))
    np.testing.assert_allclose(feats["k"].params["axis"], [0, 0, 1])
    np.testing.assert_allclose(feats["t"].params["axis"], rotation_matrix([90, 0, 0]) @ [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(feats["t"].params["axis"], [0, -1, 0], atol=1e-12)
    from depthfix.generator.validate import shape_bounds_mm

    lo, hi = shape_bounds_mm(feats["k"].shape)
    np.testing.assert_allclose([lo[2], hi[2]], [9.0, 17.0], atol=1e-6)
    lo, hi = shape_bounds_mm(feats["b"].shape)
    np.testing.assert_allclose(lo, [-41.275, -2, 7], atol=1e-6)
    np.testing.assert_allclose(hi, [41.275, 2, 9], atol=1e-6)


def test_cone_and_torus_sanity_checks_point_to_the_feature(tmp_path):
    path = _write(tmp_path, """\
        [[feature]]
        kind = "torus"
        label = "t"
        position = [0.0, 0.0, 10.0]
        major_radius_mm = 2.0
        minor_radius_mm = 3.0
        """)
    with pytest.raises(DepthfixError) as info:
        build_fixture(path)
    assert "p.toml:1: feature[0]: a torus needs minor_radius_mm (3) < major_radius_mm (2)" in str(info.value)


def test_fixture_table_changes_the_shared_parameters(tmp_path):
    path = _write(tmp_path, '[fixture]\nmarker_size = 18\nsupports = false\nmarker_ids = [1, 2, 3, 4]\n' + CYL)
    spec = load_spec(path)
    assert spec.fixture == {"marker_size_mm": 18.0, "supports": False, "marker_ids": (1, 2, 3, 4)}
    p = load_definition(path).base_params()
    assert p.marker_size_mm == 18.0 and p.marker_ids == (1, 2, 3, 4) and p.supports is False


@pytest.mark.parametrize(("text", "line"), [
    ("[parameters]\nr_mm = " + "9" * 4400 + "\n" + CYL, 2),
    (CYL.replace("radius_mm = 3.0", "radius_mm = " + "1" * 5000), 7),
    (CYL + "\n[fixture]\nmarker_size_mm = -" + "7" * 4301 + "\n", 11),
])
def test_an_integer_too_long_for_python_is_one_error_with_its_line(tmp_path, text, line):
    path = tmp_path / "long.toml"
    path.write_text(text, encoding="utf-8")
    err = _problems(path)
    assert err.message == f"long.toml:{line}: a number has more than 4300 digits"
