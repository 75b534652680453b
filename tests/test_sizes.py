"""No function over 80 lines (issue 19); the ones left are listed, each with why, and the list only shrinks."""

from __future__ import annotations

import ast
from pathlib import Path

from sourcetree import folders

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = sorted(set(folders().values()))  # every installed folder, subpackages included
MAX_FUNCTION_LINES = 80  # from `def` to the last line, docstring included

# The functions still over the limit. An entry whose function has come under it fails the test below,
# so it must be removed: this list can only shrink.
ALLOWED = {
    # a numba kernel: one loop nest the compiler sees whole (splitting it costs a call per pixel)
    "sources/align/splat.py::splat_nearest",
}


def function_lengths(source: str) -> dict[str, int]:
    """``{qualified name: lines}`` of every function and method in ``source``, nested ones too."""
    found: dict[str, int] = {}

    def walk(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
                name = prefix + child.name
                found[name] = child.end_lineno - child.lineno + 1
                walk(child, name + ".")
            elif isinstance(child, ast.ClassDef):
                walk(child, prefix + child.name + ".")
            else:
                walk(child, prefix)

    walk(ast.parse(source), "")
    return found


def _long_functions() -> dict[str, int]:
    return {f"{path.relative_to(ROOT).as_posix()}::{name}": n
            for folder in FOLDERS for path in sorted((ROOT / folder).glob("*.py"))
            for name, n in function_lengths(path.read_text(encoding="utf-8")).items() if n > MAX_FUNCTION_LINES}


def test_no_function_is_over_80_lines_but_the_listed_ones():
    assert sorted(set(_long_functions()) - ALLOWED) == []


def test_every_listed_function_is_still_long():
    # one that was split comes off the list
    assert sorted(ALLOWED - set(_long_functions())) == []


def test_the_count_sees_methods_and_nested_functions():
    body = "".join(f"    x{i} = {i}\n" for i in range(80))
    method = body.replace("    ", "        ")
    source = f"class A:\n    def m(self):\n{method}\ndef f():\n    def g():\n        pass\n{body}"
    lengths = function_lengths(source)
    assert lengths["A.m"] == 81 and lengths["f"] == 83 and lengths["f.g"] == 2
