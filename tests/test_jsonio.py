"""JSON objects read with one clear error for anything malformed."""

from __future__ import annotations

import json

import numpy as np
import pytest

from depthfix.errors import DepthfixError
from depthfix.jsonio import dumps, plain, read_object


@pytest.mark.parametrize(("text", "message"), [
    ("[1, 2]", "must be a JSON object, not a list"),
    ("{", "cannot read"),
    ("[" * 100_000 + "]" * 100_000, "cannot read"),
    ('{"width": ' + "9" * 5000 + "}", "cannot read"),  # beyond Python's int digit limit
    ("\xff\xfe", "cannot read"),
])
def test_malformed_files_are_one_error(tmp_path, text, message):
    path = tmp_path / "x.json"
    path.write_bytes(text.encode("latin-1"))
    with pytest.raises(DepthfixError, match=message):
        read_object(path, "intrinsics")


def test_missing_file_and_keys_are_named(tmp_path):
    with pytest.raises(DepthfixError, match=r"intrinsics .* not found"):
        read_object(tmp_path / "no.json", "intrinsics")
    (tmp_path / "a.json").write_text('{"fx": 1}')
    with pytest.raises(DepthfixError, match="lacks fy, ppx"):
        read_object(tmp_path / "a.json", "intrinsics", required=("fx", "fy", "ppx"))


def test_plain_values_and_canonical_text():
    obj = {"b": np.arange(3), "a": {"x": np.float64(-0.0), "y": np.inf}, "c": (np.bool_(True),)}
    assert plain(obj) == {"b": [0, 1, 2], "a": {"x": 0.0, "y": None}, "c": [True]}
    assert json.loads(dumps(obj)) == plain(obj)
    assert dumps({"b": 1, "a": 2}) == dumps({"a": 2, "b": 1})
    assert plain(1.23456789, digits=3) == 1.235


# json.loads outside depthfix/jsonio.py, each a parse of text depthfix itself wrote or a value that is
# no object (docs/conventions.md states these exceptions)
JSON_LOADS_ALLOWED = {
    "campaign/resume.py": 1,  # json.loads(json.dumps(...)): canonicalises a parameters dict for comparison
    "generator/build.py": 1,  # json.loads(dumps(meta)): the metadata as fixture.json will hold it
    "generator/params.py": 1,  # a JSON list given on the command line (--set ids=[1,2]), not an object
}


def test_every_json_object_is_read_through_jsonio():
    import ast

    from sourcetree import ROOT, modules

    found: dict[str, int] = {}
    for path in sorted(modules().values()):  # every installed module, subpackages included
        rel = path.relative_to(ROOT).as_posix()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                    and node.func.attr in ("load", "loads") and isinstance(node.func.value, ast.Name)
                    and node.func.value.id == "json" and rel != "depthfix/jsonio.py"):
                found[rel] = found.get(rel, 0) + 1
    assert found == JSON_LOADS_ALLOWED
