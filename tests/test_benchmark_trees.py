"""The benchmarks' before/after comparisons import depthfix from the tree they are given, whatever is installed."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

# benchmarks/ is not put on sys.path: its scripts' names (rerun.py, import.py) would shadow packages
_spec = importlib.util.spec_from_file_location("depthfix_benchmarks_machine",
                                               Path(__file__).resolve().parents[1] / "benchmarks" / "machine.py")
assert _spec is not None and _spec.loader is not None
_machine = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_machine)
tree_env = _machine.tree_env

_PYPROJECT = """[tool.setuptools]
package-dir = { "depthfix" = "depthfix", "depthfix.evaluator" = "evaluator", "depthfix.fixtures.examples" = "ex" }
"""


def test_a_child_given_a_tree_imports_every_level_of_depthfix_from_it(tmp_path: Path) -> None:
    (tmp_path / "pyproject.toml").write_text(_PYPROJECT, encoding="utf-8")
    for folder in ("depthfix", "evaluator", "evaluator/metrology"):
        (tmp_path / folder).mkdir(parents=True)
        (tmp_path / folder / "__init__.py").write_text("", encoding="utf-8")
    (tmp_path / "ex").mkdir()  # a namespace package: no __init__.py
    (tmp_path / "evaluator" / "markers.py").write_text("WHERE = 'the other tree'\n", encoding="utf-8")
    (tmp_path / "evaluator" / "metrology" / "deep.py").write_text("WHERE = 'deep'\n", encoding="utf-8")
    code = ("import depthfix, depthfix.evaluator.markers as m, depthfix.evaluator.metrology.deep as d, "
            "depthfix.fixtures.examples as e; print(depthfix.__file__, m.WHERE, d.WHERE, *e.__path__, sep='|')")
    out = subprocess.run([sys.executable, "-c", code], env=tree_env(tmp_path), capture_output=True, text=True,
                         check=True, cwd=tmp_path.parent).stdout.strip().split("|")
    assert out == [str(tmp_path / "depthfix" / "__init__.py"), "the other tree", "deep", str(tmp_path / "ex")]
    # without a tree the installed depthfix is imported: this repository's
    here = subprocess.run([sys.executable, "-c", "import depthfix.evaluator.markers as m; print(m.__file__)"],
                          capture_output=True, text=True, check=True, cwd=tmp_path.parent).stdout.strip()
    assert here == str(Path(__file__).resolve().parents[1] / "evaluator" / "markers.py")
