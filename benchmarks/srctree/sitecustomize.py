"""Import depthfix from another source tree: ``DEPTHFIX_SRC=DIR`` with this folder on ``PYTHONPATH``.

The benchmarks' before/after comparisons (``sequence.py --against``, ``startup.py --compare-src``,
``patterncheck.py`` under ``DEPTHFIX_SRC``) run a child process with this folder first on
``PYTHONPATH`` (:func:`machine.tree_env`); Python imports this module at start-up, and it puts a
finder first on ``sys.meta_path`` that maps ``depthfix`` and its subpackages to the folders
that tree's ``pyproject.toml`` names (``[tool.setuptools] package-dir``), whatever depthfix the
environment has installed (editable or not). Without ``DEPTHFIX_SRC`` it does nothing.
"""

from __future__ import annotations

import os
import sys
import tomllib
from importlib.machinery import ModuleSpec, PathFinder
from importlib.util import spec_from_file_location
from pathlib import Path


class _TreeFinder:
    """Finds ``depthfix`` and its mapped subpackages in one source tree."""

    def __init__(self, mapping: dict[str, str]) -> None:
        self.mapping = mapping

    def find_spec(self, fullname: str, path: object = None, target: object = None) -> ModuleSpec | None:
        if fullname in self.mapping:  # every mapped name is a package
            return _package_spec(fullname, Path(self.mapping[fullname]))
        parent = fullname.rpartition(".")[0]
        if parent in self.mapping:  # ahead of an installed editable finder, which maps them to its own tree
            return PathFinder.find_spec(fullname, [self.mapping[parent]])
        return None  # deeper modules: importlib searches their parent's __path__, in this tree


def _package_spec(fullname: str, where: Path) -> ModuleSpec | None:
    init = where / "__init__.py"
    if init.is_file():
        return spec_from_file_location(fullname, init, submodule_search_locations=[str(where)])
    # a namespace package (no __init__.py)
    spec = ModuleSpec(fullname, None, is_package=True)
    spec.submodule_search_locations = [str(where)]
    return spec


def _install(src: str) -> None:
    root = Path(src).resolve()
    with open(root / "pyproject.toml", "rb") as fh:
        dirs = tomllib.load(fh)["tool"]["setuptools"]["package-dir"]
    sys.meta_path.insert(0, _TreeFinder({name: str(root / rel) for name, rel in dirs.items()}))


if os.environ.get("DEPTHFIX_SRC"):
    _install(os.environ["DEPTHFIX_SRC"])
