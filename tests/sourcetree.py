"""The repository's installed source tree, for the tests that read it: folders, import names, modules.

One home for what ``pyproject.toml``'s ``package-dir`` installs, so that the conventions, import-cycle,
function-size and doctest checks all walk the same modules, subpackages included.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def folders() -> dict[str, str]:
    """``{import name: folder}`` of every package ``pyproject.toml`` installs, subpackages included."""
    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["setuptools"]
    mapping: dict[str, str] = dict(setuptools["package-dir"])
    found = {}
    for package in setuptools["packages"]:
        parent = max((k for k in mapping if package == k or package.startswith(k + ".")), key=len)
        found[package] = "/".join([mapping[parent], *package[len(parent):].split(".")[1:]])
    return found


def modules() -> dict[str, Path]:
    """``{import name: file}`` of every module installed (a package's is its ``__init__.py``)."""
    found = {}
    for package, folder in folders().items():
        for path in sorted((ROOT / folder).glob("*.py")):
            found[package if path.stem == "__init__" else f"{package}.{path.stem}"] = path
    return found


def unlisted_packages() -> list[str]:
    """Folders under an installed package that hold an ``__init__.py`` but are not installed."""
    listed = {ROOT / f for f in folders().values()}
    return sorted(str(p.parent.relative_to(ROOT)) for f in listed for p in f.rglob("__init__.py")
                  if p.parent not in listed and "__pycache__" not in p.parts)
