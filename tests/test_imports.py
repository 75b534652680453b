"""No import cycles anywhere, counting the imports inside functions (issue 19).

The module graph is built from the source alone: every ``import`` and ``from ... import`` at any
depth (top level and inside functions), relative imports resolved, a name imported from a lazy
package resolved through its ``__init__.pyi`` stub to the module that defines it, and the string
literal of every ``importlib.import_module("...")``. A cycle in that graph is a set of modules that
cannot be understood, tested or moved apart, whether or not Python happens to import them in an
order that works today.

Imports under ``if TYPE_CHECKING:`` are left out: they are never executed, and a module that only
annotates a parameter with another's type (the noise engines with the model they are given) uses
nothing of it at run time.
"""

from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx
from sourcetree import folders, modules

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = folders()  # import name -> folder, as pyproject.toml installs them


def _modules() -> dict[str, Path]:
    """Every module's import name and its file (a package's is its ``__init__.py``)."""
    return modules()


def _stub_exports(package: str) -> dict[str, str]:
    """The names a lazy package exports, each to the module its ``__init__.pyi`` takes it from."""
    stub = ROOT / FOLDERS[package] / "__init__.pyi"
    if not stub.is_file():
        return {}
    exports = {}
    for node in ast.walk(ast.parse(stub.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.level == 1 and node.module:
            exports.update({a.asname or a.name: f"{package}.{node.module}" for a in node.names})
    return exports


def _executed(tree: ast.AST) -> list[ast.AST]:
    """Every node of ``tree`` outside the bodies of ``if TYPE_CHECKING:`` blocks."""
    found, stack = [], [tree]
    while stack:
        node = stack.pop()
        found.append(node)
        if isinstance(node, ast.If) and ast.unparse(node.test) in ("TYPE_CHECKING", "typing.TYPE_CHECKING"):
            stack.extend(node.orelse)
            continue
        stack.extend(ast.iter_child_nodes(node))
    return found


def _targets(module: str, is_package: bool, tree: ast.AST, known: set[str]) -> set[str]:
    """The modules of ``known`` that the module ``module`` (its AST ``tree``) imports, at any depth."""
    base = module if is_package else module.rpartition(".")[0]
    found: set[str] = set()

    def add(name: str, imported: list[str]) -> None:
        for alias in imported:
            if f"{name}.{alias}" in known:  # a submodule: from depthfix.evaluator import catalog
                found.add(f"{name}.{alias}")
            elif name in FOLDERS and alias in _stub_exports(name):  # a lazily attached name
                found.add(_stub_exports(name)[alias])
            elif name in known:
                found.add(name)

    for node in _executed(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name in known)
        elif isinstance(node, ast.ImportFrom):
            name = node.module or ""
            if node.level:
                parent = base.split(".")
                parent = parent[: len(parent) - (node.level - 1)]
                name = ".".join(parent + ([node.module] if node.module else []))
            add(name, [a.name for a in node.names])
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
              and node.func.attr == "import_module" and node.args
              and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            if node.args[0].value in known:
                found.add(node.args[0].value)
    found.discard(module)
    return found


def module_graph() -> nx.DiGraph:
    """The directed graph of depthfix's modules, an edge from each importer to what it imports."""
    modules = _modules()
    graph = nx.DiGraph()
    graph.add_nodes_from(modules)
    for name, path in modules.items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for target in _targets(name, path.stem == "__init__", tree, set(modules)):
            graph.add_edge(name, target)
    return graph


def test_the_module_graph_has_no_cycles():
    graph = module_graph()
    cycles = [", ".join(c) for c in sorted(sorted(c) for c in nx.strongly_connected_components(graph)
                                                        if len(c) > 1)]
    assert cycles == [], "import cycles (each a strongly connected set of modules):\n" + "\n".join(cycles)


def test_the_graph_follows_every_kind_of_import():
    # planted: each form of import the graph must see, in a module of a real package
    known = {"depthfix.pose", "depthfix.evaluator.catalog", "depthfix.evaluator.registration",
             "depthfix.sources.rsbag", "depthfix.evaluator.pipeline", "depthfix.evaluator", "depthfix.jsonio"}
    source = ("def f():\n    from depthfix.pose import Pose\n"
              "def g():\n    from . import catalog\n"
              "def h():\n    from depthfix.evaluator import register\n"
              "def k():\n    importlib.import_module('depthfix.sources.rsbag')\n"
              "if TYPE_CHECKING:\n    import depthfix.jsonio\n")  # annotations only: no edge
    got = _targets("depthfix.evaluator.pipeline", False, ast.parse(source), known)
    assert got == {"depthfix.pose", "depthfix.evaluator.catalog", "depthfix.evaluator.registration",
                   "depthfix.sources.rsbag"}


def test_the_graph_holds_known_edges_of_the_real_tree():
    # edges read by eye from the source: a lazily exported name resolves to its defining module
    graph = module_graph()
    assert graph.has_edge("depthfix.evaluator.pipeline", "depthfix.capture")
    assert graph.has_edge("depthfix.cli", "depthfix.interrupts")
