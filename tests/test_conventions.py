"""The codebase's own conventions (docs/conventions.md), checked."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest
from sourcetree import folders, modules, unlisted_packages

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ["depthfix", "generator", "simulator", "evaluator", "campaign", "sources", "live"]
MAX_LINES = 500  # the brief: no module over 500 lines; a module past this wants splitting by role
MODULES = sorted(p for name, p in modules().items() if not name.startswith("depthfix.fixtures"))


@pytest.mark.parametrize("path", MODULES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_module_declares_all_and_stays_small(path):
    tree = ast.parse(path.read_text(encoding="utf-8"))
    targets = [t for node in tree.body if isinstance(node, ast.Assign | ast.AnnAssign)
               for t in (node.targets if isinstance(node, ast.Assign) else [node.target])]
    names = {n.id for t in targets for n in ([t] if isinstance(t, ast.Name) else getattr(t, "elts", []))
             if isinstance(n, ast.Name)}
    assert "__all__" in names, f"{path} has no __all__"
    assert ast.get_docstring(tree), f"{path} has no module docstring"
    assert len(path.read_text(encoding="utf-8").splitlines()) <= MAX_LINES


@pytest.mark.parametrize("pkg", sorted({p.parent.relative_to(ROOT).as_posix() for p in MODULES}))
def test_every_package_ships_py_typed(pkg):
    assert (ROOT / pkg / "py.typed").is_file()


def test_every_subpackage_is_installed():
    # a folder with an __init__.py that pyproject.toml's packages does not list would be missing from a wheel
    assert unlisted_packages() == []


def test_no_catch_all_modules():
    assert not [p for p in MODULES if p.stem in ("util", "utils", "helpers", "misc", "common")]


def test_no_module_imports_another_modules_private_names():
    sources = sorted({*MODULES, *(ROOT / "tests").glob("*.py"), *(ROOT / "benchmarks").glob("*.py")})
    found = []
    for path in sources:
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("depthfix"):
                found += [f"{path.relative_to(ROOT)}: from {node.module} import {a.name}" for a in node.names
                          if a.name.startswith("_") and a.name != "__version__"]
    assert found == []


def test_the_lazy_packages_are_the_ones_checked_here():
    # every top-level folder installed as depthfix.<folder> is held to these conventions
    import tomllib

    mapping = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["setuptools"]["package-dir"]
    folders = {v for k, v in mapping.items() if k.count(".") <= 1 and v not in ("fixtures", "fixtures/examples")}
    assert folders == set(PACKAGES)


# docs/conventions.md's layers, lowest first: a module imports only from its own layer or below.
LAYERS = {"depthfix": 0, "generator": 1, "fixtures": 1, "simulator": 2, "evaluator": 3, "sources": 4, "live": 5,
          "campaign": 6}


def _imported(tree: ast.AST) -> list[tuple[int, str]]:
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
        elif isinstance(node, ast.Import):
            found.extend((node.lineno, a.name) for a in node.names)
    return found


def _upward(pkg: str, source: str) -> list[str]:
    """The imports in ``source`` (a module of ``pkg``) of a layer above ``pkg``'s."""
    found = []
    for line, name in _imported(ast.parse(source)):
        parts = name.split(".")
        if parts[0] == "depthfix":
            target = parts[1] if len(parts) > 1 and parts[1] in LAYERS else "depthfix"
            if LAYERS[target] > LAYERS[pkg]:
                found.append(f"{line}: {name}")
    return found


def test_no_module_imports_from_a_higher_layer():
    upward = [f"{path.relative_to(ROOT)}:{hit}" for pkg in LAYERS for path in sorted((ROOT / pkg).rglob("*.py"))
              for hit in _upward(pkg, path.read_text(encoding="utf-8"))]
    assert upward == []


def test_the_readme_layout_is_the_layers_checked_here():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text[text.index("## The layout"):text.index("## Units and conventions")]
    rows = re.findall(r"^\| (\d) \| ([^|]+) \|", section, re.M)
    drawn = {pkg.strip("` "): int(layer) for layer, cell in rows for pkg in cell.split(",")}
    assert drawn == LAYERS
    # the drawing names each subpackage under its package
    block = section[section.index("```"):section.rindex("```")]
    subpackages, parent = set(), None
    for line in block.splitlines()[1:]:
        if m := re.match(r"^\d  (\w+)/", line):
            parent = m.group(1)
        elif m := re.match(r"^ {5}(\w+)/", line):
            subpackages.add(f"{parent}/{m.group(1)}")
    installed = {f for f in folders().values() if "/" in f and not f.startswith("fixtures")}
    assert subpackages == installed


def test_the_layer_check_sees_imports_inside_functions():
    source = "import depthfix.pose\ndef f():\n    from depthfix.campaign.figures import project\n"
    assert _upward("live", source) == ["3: depthfix.campaign.figures"]
    assert _upward("campaign", source) == []
