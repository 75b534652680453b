"""Script definitions: whatever a script does wrong becomes one error naming it, never a traceback or a silent exit."""

from __future__ import annotations

import sys
import textwrap
from pathlib import Path

import pytest

from depthfix.cli import main
from depthfix.errors import DepthfixError
from depthfix.generator import build_fixture, load_definition

CYLINDER = '''
import cadquery as cq
from depthfix.generator import Feature

PARAMETERS = {"r_mm": 3.0}


def _cylinder(ctx):
    r = ctx.params["r_mm"]
    solid = cq.Solid.makeCylinder(r, 82.55, cq.Vector(0, -41.275, 6.35 + r), cq.Vector(0, 1, 0))
    return [Feature(label="cyl", kind="cylinder", shape=solid,
                    params={"center_mm": [0, 0, 6.35 + r], "axis": [0, 1, 0], "radius_mm": r, "length_mm": 82.55})]
'''


def _script(tmp_path, name: str, body: str):
    path = tmp_path / f"{name}.py"
    path.write_text(CYLINDER + textwrap.dedent(body), encoding="utf-8")
    return path


# (script body, what the one error line says)
BUILD_FAULTS = {
    "returns-none": ("def build(ctx):\n    return None\n", "build() returned NoneType, not a list of Feature"),
    "returns-a-feature": ("def build(ctx):\n    return _cylinder(ctx)[0]\n", "build() returned Feature, not a list"),
    "returns-numbers": ("def build(ctx):\n    return [1, 2]\n", "build() returned a list holding int"),
    "raises-value-error": ("def build(ctx):\n    raise ValueError('boom')\n", "build() failed: ValueError: boom"),
    "raises-key-error": ("def build(ctx):\n    return ctx.params['nope']\n", "build() failed: KeyError: 'nope'"),
    "takes-no-argument": ("def build():\n    return []\n", "build() failed: TypeError: build() takes 0 positional"),
    "negative-radius": ("def build(ctx):\n    ctx.params['r_mm'] = -1\n    return _cylinder(ctx)\n",
                        "build() failed: Standard_ConstructionError"),
    "exits-0": ("def build(ctx):\n    import sys\n    sys.exit(0)\n",
                "build() called sys.exit(0) instead of returning"),
    "exits-3": ("def build(ctx):\n    raise SystemExit(3)\n", "build() called sys.exit(3)"),
    "calls-exit": ("def build(ctx):\n    exit()\n", "build() called sys.exit(None)"),
}


@pytest.mark.parametrize("case", sorted(BUILD_FAULTS))
def test_a_fault_inside_build_is_one_error_naming_the_script(tmp_path, capsys, case):
    body, message = BUILD_FAULTS[case]
    path = _script(tmp_path, case.replace("-", "_"), body)
    with pytest.raises(DepthfixError) as info:
        build_fixture(path)
    assert f"{path.name}: {message}" in info.value.message
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {path.name}: {message}") and "Traceback" not in err


# (module attributes, what the error says)
MODULE_FAULTS = {
    "parameters-list": ("PARAMETERS = [1, 2]", "PARAMETERS must be a dict, not list"),
    "parameters-int": ("PARAMETERS = 5", "PARAMETERS must be a dict, not int"),
    "fixture-list": ("FIXTURE = [1]", "FIXTURE must be a dict, not list"),
    "bounds-string": ("BOUNDS = 'wide'", "BOUNDS must be a dict, not str"),
    "bounds-reversed": ("BOUNDS = {'r_mm': (5, 1)}", "BOUNDS['r_mm'] must be (low, high) with finite low <= high"),
    "bounds-unknown": ("BOUNDS = {'x_mm': (0, 1)}", "BOUNDS names 'x_mm', which is not in PARAMETERS"),
    "default-out-of-bounds": ("BOUNDS = {'r_mm': (0.5, 2)}",
                              "the default of r_mm = 3 must be between 0.5 and 2"),
    "default-huge": ("PARAMETERS = {'r_mm': 1e30}", "the default of r_mm = 1e+30 must be between -1000 and 1000"),
    "default-nan": ("PARAMETERS = {'r_mm': float('nan')}", "the default of r_mm = nan must be a finite number"),
    "description-dict": ("DESCRIPTION = {'a': 1}", "DESCRIPTION must be one line of text"),
    "parameter-name": ("PARAMETERS = {'r mm': 1.0}", "PARAMETERS key 'r mm' must be a name"),
}


@pytest.mark.parametrize("case", sorted(MODULE_FAULTS))
def test_module_attributes_of_the_wrong_kind_are_refused_on_load(tmp_path, capsys, case):
    attribute, message = MODULE_FAULTS[case]
    path = _script(tmp_path, case.replace("-", "_"), f"{attribute}\n\ndef build(ctx):\n    return _cylinder(ctx)\n")
    with pytest.raises(DepthfixError) as info:
        load_definition(path)
    assert message in info.value.message
    assert main(["check", str(path)]) == 2
    assert "Traceback" not in capsys.readouterr().err


@pytest.mark.parametrize(("body", "message"), [
    ("import sys\nsys.exit(0)\n", "called sys.exit(0) while loading"),
    ("raise SystemExit('bye')\n", "called sys.exit('bye') while loading"),
    ("import no_such_module_anywhere\n", "failed to load: ModuleNotFoundError"),
])
def test_a_script_that_exits_or_fails_while_loading_is_reported(tmp_path, capsys, body, message):
    path = tmp_path / "leaves.py"
    path.write_text(body, encoding="utf-8")
    assert main(["check", str(path)]) == 2
    out = capsys.readouterr()
    assert message in out.err and out.out == ""


def test_a_script_within_its_bounds_builds_and_set_is_held_to_them(tmp_path, capsys):
    path = _script(tmp_path, "bounded", "BOUNDS = {'r_mm': (1.0, 5.0)}\n\ndef build(ctx):\n    return _cylinder(ctx)\n")
    assert [f.params["radius_mm"] for f in build_fixture(path, ["r_mm=4"]).features] == [4.0]
    for value in ("6", "0.5", "inf"):
        assert main(["check", str(path), "--set", f"r={value}"]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"error: --set r={value}: must be"), err


def test_loading_a_script_writes_nothing_beside_it(tmp_path, monkeypatch):
    """A definition's folder is an input: Python's bytecode cache (``__pycache__``) is not written into it.

    Oracle: the folder's listing, before and after, with bytecode writing switched on as Python's default is.
    """
    monkeypatch.setattr(sys, "dont_write_bytecode", False)
    path = _script(tmp_path, "plain", "def build(ctx):\n    return _cylinder(ctx)\n")
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    d = load_definition(path)
    assert callable(d.build)
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before == [Path("plain.py")]
