"""Fixture definitions: parametric scripts, TOML specs and mesh files.

A definition comes in one of three formats, all loaded by
:func:`load_definition` into the same :class:`Definition`:

- a Python script (``.py``, below), the built-ins' own format;
- a data-only TOML spec of primitives (``.toml``, :mod:`~depthfix.generator.spec`);
- a mesh (``.stl``, ``.obj``, ``.3mf``, :mod:`~depthfix.generator.meshpattern`).

A script is a Python file that integrators write for their own
patterns; the built-ins in ``fixtures/`` are simply the first such files.
It holds:

``DESCRIPTION`` : str
    One line for ``depthfix list``.
``PARAMETERS`` : dict
    The pattern's own parameters and their defaults (units in the names,
    ``radii_mm``); each can be overridden with ``--set name=value``.
``FIXTURE`` : dict, optional
    Changes to the shared :class:`~depthfix.generator.params.FixtureParams`
    defaults for this fixture (e.g. ``{"marker_size_mm": 30}``).
``BOUNDS`` : dict, optional
    ``{parameter: (low, high)}``: the range of a pattern parameter (every
    item of a list parameter), e.g. ``{"radii_mm": (0.1, 100.0)}``. Without
    it a parameter's unit suffix decides: ``_mm`` within +-1000, ``_deg``
    within +-360, anything else within +-10000 (the ranges of TOML specs).
    Defaults and ``--set`` values are checked before ``build`` runs.
``build(ctx: PatternContext) -> list[Feature]``
    Returns the labelled solids of the test pattern, in the fixture frame.
    The generator adds the backplate and pattern plate, fuses the features
    to the plate, validates, meshes and writes the bundle. An exception
    raised inside it (or a ``sys.exit``) becomes one error naming the
    definition, never a traceback.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.machinery
import importlib.resources
import importlib.util
import math
import sys
from pathlib import Path
from typing import Any

from depthfix.errors import DepthfixError, ParameterError
from depthfix.generator.definitiontype import Definition, PatternContext
from depthfix.generator.params import FixtureParams, Range, check_pattern_value
from depthfix.limits import DEFAULT_LIMITS, Limits

__all__ = ["Definition", "PatternContext", "builtin_names", "load_definition"]


def _builtin_dir() -> Path:
    return Path(str(importlib.resources.files("depthfix.fixtures")))


def builtin_names() -> list[str]:
    """Names of the built-in definitions, sorted."""
    return sorted(p.stem.replace("_", "-") for p in _builtin_dir().glob("*.py") if not p.stem.startswith("_"))


def load_definition(name_or_path: str | Path, limits: Limits = DEFAULT_LIMITS) -> Definition:
    """Load a built-in definition by name, or a definition by path.

    A path ending in ``.py`` is a script, ``.toml`` a pattern spec, and
    ``.stl``, ``.obj`` or ``.3mf`` a mesh pattern.

    Parameters
    ----------
    name_or_path : str or Path
    limits : Limits
        Bounds the size of a spec or a mesh, checked before it is read.

    Raises
    ------
    DepthfixError
        For an unknown name (listing the known ones), a missing file, a
        script that fails to import (or exits), lacks ``build``, or whose
        ``DESCRIPTION``, ``PARAMETERS``, ``FIXTURE`` or ``BOUNDS`` is of the
        wrong kind or out of range, or a spec or mesh that does not validate.
    """
    text = str(name_or_path)
    path = Path(text)
    suffix = path.suffix.lower()
    if suffix == ".toml":
        from depthfix.generator.spec import spec_definition

        return spec_definition(path, limits)
    if suffix in (".stl", ".obj", ".3mf"):
        from depthfix.generator.meshpattern import mesh_definition

        if not path.is_file():
            raise DepthfixError(f"mesh file {path} not found")
        return mesh_definition(path, limits=limits)
    if path.suffix == ".py" or path.exists():
        if not path.is_file():
            raise DepthfixError(f"definition file {path} not found")
        module = _import_script(path)
    else:
        if text not in builtin_names():
            raise DepthfixError(f"unknown fixture {text!r}",
                                hint="known fixtures: " + ", ".join(builtin_names())
                            + "; or pass a .py, .toml, .stl, .obj or .3mf path")
        module = importlib.import_module(f"depthfix.fixtures.{text.replace('-', '_')}")
        path = Path(str(module.__file__))
    return _script_definition(module, path)


def _script_definition(module: Any, path: Path) -> Definition:
    """The :class:`Definition` of an imported script, its module attributes checked."""
    build = getattr(module, "build", None)
    if not callable(build):
        raise DepthfixError(f"{path.name} has no build(ctx) function",
                            hint="a definition defines build(ctx) returning a list of Feature")
    doc = (module.__doc__ or "").strip().splitlines()
    description = getattr(module, "DESCRIPTION", doc[0] if doc else path.stem)
    if not isinstance(description, str) or "\n" in description or len(description) > 200:
        raise DepthfixError(f"{path.name}: DESCRIPTION must be one line of text (up to 200 characters), "
                            f"not {type(description).__name__}")
    parameters = _table(module, "PARAMETERS", path)
    fixture_defaults = _table(module, "FIXTURE", path)
    bounds = _bounds(_table(module, "BOUNDS", path), parameters, path)
    clash = sorted(set(parameters) & set(FixtureParams.names()))
    if clash:
        raise DepthfixError(f"{path.name}: PARAMETERS {', '.join(clash)} shadow shared fixture parameters",
                            hint="rename them (e.g. with the pattern's name as a prefix), or set the shared "
                                 "value through FIXTURE")
    for name, value in parameters.items():
        if not isinstance(name, str) or not name.isidentifier():
            raise DepthfixError(f"{path.name}: PARAMETERS key {name!r} must be a name of letters, digits and _")
        try:
            parameters[name] = check_pattern_value(name, value, bounds.get(name))
        except ParameterError as exc:
            raise DepthfixError(f"{path.name}: the default of {exc.message}",
                                hint="defaults obey the same ranges as --set values (see BOUNDS)") from None
    return Definition(name=path.stem.replace("_", "-"), description=description, path=path,
                      parameters=parameters, fixture_defaults=fixture_defaults, build=build, bounds=bounds)


def _table(module: Any, attr: str, path: Path) -> dict[str, Any]:
    value = getattr(module, attr, {})
    if not isinstance(value, dict):
        raise DepthfixError(f"{path.name}: {attr} must be a dict, not {type(value).__name__}",
                            hint=f'e.g. {attr} = {{"radius_mm": 3.0}}' if attr != "BOUNDS"
                            else 'e.g. BOUNDS = {"radius_mm": (0.5, 20.0)}')
    return dict(value)


def _bounds(table: dict[str, Any], parameters: dict[str, Any], path: Path) -> dict[str, Range]:
    out = {}
    for name, pair in table.items():
        if name not in parameters:
            raise DepthfixError(f"{path.name}: BOUNDS names {name!r}, which is not in PARAMETERS")
        ok = (isinstance(pair, list | tuple) and len(pair) == 2
              and all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in pair)
              and pair[0] <= pair[1])
        if not ok:
            raise DepthfixError(f"{path.name}: BOUNDS[{name!r}] must be (low, high) with finite low <= high, "
                                f"got {pair!r}")
        out[name] = Range(float(pair[0]), float(pair[1]))
    return out


class _ScriptLoader(importlib.machinery.SourceFileLoader):
    """Python's source loader, less the bytecode cache: loading a script writes nothing beside it.

    (``SourceFileLoader`` writes ``__pycache__/NAME.cpython-*.pyc`` next to the file it loads, unless
    ``PYTHONDONTWRITEBYTECODE`` is set: into the user's folder of definitions, an input. A loader without
    ``set_data`` writes no bytecode: see :class:`importlib.abc.SourceLoader`.)
    """

    def set_data(self, path: str, data: bytes, *, _mode: int = 0o666) -> None:
        """Write nothing: the bytecode cache the loader would write beside the script."""
        return None


def _import_script(path: Path) -> Any:
    digest = hashlib.sha256(str(path.resolve()).encode()).hexdigest()[:12]
    mod_name = f"depthfix_definition_{path.stem}_{digest}"
    spec = importlib.util.spec_from_file_location(mod_name, path, loader=_ScriptLoader(mod_name, str(path)))
    if spec is None or spec.loader is None:
        raise DepthfixError(f"cannot load definition {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[mod_name] = module
    try:
        spec.loader.exec_module(module)
    except DepthfixError:
        sys.modules.pop(mod_name, None)
        raise
    except SystemExit as exc:
        sys.modules.pop(mod_name, None)
        raise DepthfixError(f"definition {path} called sys.exit({exc.code!r}) while loading",
                            hint="a definition defines build(ctx); it must not exit") from None
    except Exception as exc:  # the definition's own code: any error is the definition's
        sys.modules.pop(mod_name, None)
        raise DepthfixError(f"definition {path} failed to load: {type(exc).__name__}: {exc}") from None
    return module
