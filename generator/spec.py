"""Data-only pattern specs: a TOML file of primitives, or of a mesh and its placement.

A spec runs no code. It is parsed by :mod:`tomllib`, checked against the
schema below by an explicit validator (each problem at its line,
:mod:`~depthfix.generator.tomllines`), and turned into the same labelled
:class:`~depthfix.generator.features.Feature` list that a script's ``build``
returns, so it goes through the same fusion, checks, meshing and bundle. A
hostile file can only fail validation: its size, the number of features,
every number's type and range, and every key are checked, and nothing in it
names code, modules or paths outside its own folder.

Schema (lengths in mm, angles in degrees, all in the fixture frame)::

    description = "one line"          # optional
    [parameters]                      # optional: scalars or lists, each can be --set or --sweep
    radius_mm = 4.0
    [fixture]                         # optional: shared FixtureParams overrides
    marker_size_mm = 30
    [mesh]                            # optional: a mesh pattern (see meshpattern)
    file = "leaf.stl"                 # next to this file
    scale = 1.0
    rotate_deg = [0, 0, 0]
    translate_mm = [0, 0, 0]
    labels = ["blade", "stem"]        # per connected component, in order
    [[feature]]                       # zero or more primitives
    kind = "cylinder"                 # cylinder sphere box plate cone torus
    label = "cable-1"
    position = [0, 0, 10.35]
    ...

Primitive keys (``position`` is the point named):

``cylinder``: ``position`` (middle of the axis), ``radius_mm``, ``length_mm``, ``axis`` or ``rotate_deg``.
``sphere``: ``position`` (centre), ``radius_mm``.
``box``: ``position`` (centre), ``size_mm`` (3), ``rotate_deg``.
``plate``: ``position`` (centre of its back face, the pivot), ``size_mm`` (2), ``thickness_mm``,
``angle_deg`` (turn about +y) or ``rotate_deg``.
``cone``: ``position`` (centre of the base), ``radius1_mm`` (base), ``radius2_mm`` (top, may be 0),
``height_mm``, ``axis`` or ``rotate_deg``.
``torus``: ``position`` (centre), ``major_radius_mm``, ``minor_radius_mm``, ``axis`` or ``rotate_deg``.

``axis`` defaults to +z (toward the camera); ``rotate_deg = [rx, ry, rz]`` turns the
primitive from its own frame about the fixture's x, then y, then z axes. Any number may
instead name a ``[parameters]`` entry (``radius_mm = "radius_mm"``) or be a linear form of
one (``z = { param = "radius_mm", scale = 1, offset = 6.35 }``).
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any

from depthfix.errors import DepthfixError
from depthfix.generator.definitiontype import Definition
from depthfix.generator.features import Feature
from depthfix.generator.params import FixtureParams
from depthfix.generator.primitives import make_primitive
from depthfix.generator.tomllines import dotted, key_line, key_lines, long_number_line
from depthfix.limits import DEFAULT_LIMITS, Limits

__all__ = ["MESH_SUFFIXES", "PRIMITIVES", "PatternSpec", "load_spec", "spec_definition"]

MESH_SUFFIXES = (".stl", ".obj", ".3mf")

# Value ranges, mm / degrees / plain: a coordinate or length beyond a metre is a typo or an attack.
_MAX_COORD_MM = 1000.0
_MAX_ANGLE_DEG = 360.0
_MAX_PARAM = 1.0e4
_MAX_LIST = 64
_MAX_TEXT = 200
_LABEL = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]{0,63}$")

# Per kind: key -> value type. "len" > 0, "len0" >= 0, "coord", "angle"; "vec3", "vec2len", "vec3len",
# "dir" (3, non-zero), "angles3". Keys in _REQUIRED must be given.
PRIMITIVES: dict[str, dict[str, str]] = {
    "cylinder": {"position": "vec3", "radius_mm": "len", "length_mm": "len", "axis": "dir", "rotate_deg": "angles3"},
    "sphere": {"position": "vec3", "radius_mm": "len"},
    "box": {"position": "vec3", "size_mm": "vec3len", "rotate_deg": "angles3"},
    "plate": {"position": "vec3", "size_mm": "vec2len", "thickness_mm": "len", "angle_deg": "angle",
              "rotate_deg": "angles3"},
    "cone": {"position": "vec3", "radius1_mm": "len", "radius2_mm": "len0", "height_mm": "len", "axis": "dir",
             "rotate_deg": "angles3"},
    "torus": {"position": "vec3", "major_radius_mm": "len", "minor_radius_mm": "len", "axis": "dir",
              "rotate_deg": "angles3"},
}
_OPTIONAL = {"axis", "rotate_deg", "angle_deg"}
_EXCLUSIVE = (("axis", "rotate_deg"), ("angle_deg", "rotate_deg"))
_TOP_KEYS = {"description", "parameters", "fixture", "mesh", "feature"}
_MESH_KEYS = {"file": "text", "scale": "len", "rotate_deg": "angles3", "translate_mm": "vec3", "labels": "labels"}


@dataclass(frozen=True)
class PatternSpec:
    """A validated TOML spec.

    Attributes
    ----------
    path : Path
        The TOML file.
    description : str
    parameters : dict
        ``[parameters]``: name -> float or list of float.
    fixture : dict
        ``[fixture]``: typed shared-parameter overrides.
    features : list of dict
        Each ``[[feature]]`` table as written (numbers may be parameter references).
    mesh : dict or None
        The ``[mesh]`` table with defaults filled in, or None.
    lines : dict
        Key path -> line number, for messages.
    """

    path: Path
    description: str
    parameters: dict[str, Any]
    fixture: dict[str, Any]
    features: list[dict[str, Any]]
    mesh: dict[str, Any] | None
    lines: dict[tuple[Any, ...], int]

    def where(self, *path: Any) -> str:
        """``file:line: dotted.path`` for a key path (the nearest enclosing key's line)."""
        return f"{self.path.name}:{key_line(self.lines, path)}: {dotted(path)}"

    def _resolved(self, i: int, table: dict[str, Any], params: dict[str, Any]) -> tuple[dict[str, Any], list[str]]:
        problems: list[str] = []
        values: dict[str, Any] = {}
        for key, vtype in PRIMITIVES[table["kind"]].items():
            if key in table:
                where = self.where("feature", i, key)
                values[key] = _resolve(table[key], vtype, params, lambda m, w=where: problems.append(f"{w}: {m}"))
        return values, problems

    def build_features(self, params: dict[str, Any]) -> list[Feature]:
        """The spec's primitives as features, with ``params`` resolving parameter references.

        Raises
        ------
        DepthfixError
            Listing every value that is out of range once references are resolved.
        """
        problems: list[str] = []
        out = []
        for i, table in enumerate(self.features):
            values, bad = self._resolved(i, table, params)
            problems += bad
            if bad:
                continue
            try:
                out.append(make_primitive(table["kind"], table["label"], values))
            except DepthfixError as exc:
                problems.append(f"{self.where('feature', i)}: {exc.message}")
        if problems:
            raise DepthfixError(f"{self.path.name}: {len(problems)} value(s) out of range", problems=problems,
                                hint="fix the values or the --set parameters they refer to")
        return out


# --------------------------------------------------------------------------- validation
def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _number_problem(v: Any, vtype: str, params: dict[str, Any] | None) -> str | None:
    """What is wrong with one scalar (a number or a parameter reference), or None."""
    if isinstance(v, str) or isinstance(v, dict):
        if params is None:
            return "parameter references are not allowed here"
        name = v if isinstance(v, str) else v.get("param")
        if isinstance(v, dict):
            extra = sorted(set(v) - {"param", "scale", "offset"})
            if extra:
                return f"unknown key {extra[0]!r} in a parameter reference (known: param, scale, offset)"
            for k in ("scale", "offset"):
                if k in v and (not _is_number(v[k]) or not math.isfinite(v[k]) or abs(v[k]) > _MAX_COORD_MM):
                    return f"{k} must be a finite number within +-{_MAX_COORD_MM:g}"
        if not isinstance(name, str) or name not in params:
            known = ", ".join(sorted(params)) or "none declared"
            return (f"expected a number, got {_show(v)}; a string must name a [parameters] entry "
                    f"(known: {known})")
        if not _is_number(params[name]):
            return f"parameter {name!r} is a list; a scalar is needed here"
        return None
    if not _is_number(v):
        return f"expected a number, got {_show(v)}"
    return _range_problem(float(v), vtype)


def _range_problem(v: float, vtype: str) -> str | None:
    if not math.isfinite(v):
        return f"{v} is not a finite number"
    if vtype == "len" and not 0 < v <= _MAX_COORD_MM:
        return f"{v:g} is out of range: must be > 0 and <= {_MAX_COORD_MM:g} mm"
    if vtype == "len0" and not 0 <= v <= _MAX_COORD_MM:
        return f"{v:g} is out of range: must be >= 0 and <= {_MAX_COORD_MM:g} mm"
    if vtype == "coord" and abs(v) > _MAX_COORD_MM:
        return f"{v:g} is out of range: must be within +-{_MAX_COORD_MM:g} mm"
    if vtype == "angle" and abs(v) > _MAX_ANGLE_DEG:
        return f"{v:g} is out of range: must be within +-{_MAX_ANGLE_DEG:g} degrees"
    return None


_VECTORS = {"vec3": (3, "coord"), "vec3len": (3, "len"), "vec2len": (2, "len"), "dir": (3, "coord"),
            "angles3": (3, "angle")}


def _value_problems(v: Any, vtype: str, params: dict[str, Any] | None) -> list[str]:
    if vtype in _VECTORS:
        n, elem = _VECTORS[vtype]
        if not isinstance(v, list) or len(v) != n:
            return [f"expected a list of {n} numbers, got {_show(v)}"]
        out = [f"item {j}: {p}" for j, x in enumerate(v) if (p := _number_problem(x, elem, params))]
        if not out and vtype == "dir" and all(_is_number(x) for x in v) and not any(v):
            out.append("a direction must not be [0, 0, 0]")
        return out
    p = _number_problem(v, vtype, params)
    return [p] if p else []


def _show(v: Any) -> str:
    kind = {str: "string", bool: "boolean", dict: "table", list: "array"}.get(type(v), type(v).__name__)
    text = repr(v)
    return f"{kind} {text[:40] + '...' if len(text) > 40 else text}"


def _check_parameters(table: Any, where: Callable[..., str]) -> tuple[dict[str, Any], list[str]]:
    if not isinstance(table, dict):
        return {}, [f"{where('parameters')}: expected a table, got {_show(table)}"]
    out, problems = {}, []
    for name, v in table.items():
        if not re.match(r"^[A-Za-z_][A-Za-z0-9_]{0,63}$", name):
            problems.append(f"{where('parameters', name)}: {name!r} is not a valid parameter name")
        elif isinstance(v, list):
            bad = [p for x in v if (p := _number_problem(x, "param", None))]
            if not v or len(v) > _MAX_LIST or bad:
                problems.append(f"{where('parameters', name)}: expected 1 to {_MAX_LIST} numbers"
                                + (f" ({bad[0]})" if bad else ""))
            elif any(abs(x) > _MAX_PARAM for x in v):
                problems.append(f"{where('parameters', name)}: values must be within +-{_MAX_PARAM:g}")
            else:
                out[name] = [float(x) for x in v]
        elif _is_number(v) and math.isfinite(v) and abs(v) <= _MAX_PARAM:
            out[name] = float(v)
        else:
            problems.append(f"{where('parameters', name)}: expected a finite number within +-{_MAX_PARAM:g} "
                            f"or a list of them, got {_show(v)}")
    return out, problems


def _check_fixture(table: Any, where: Callable[..., str]) -> tuple[dict[str, Any], list[str]]:
    if not isinstance(table, dict):
        return {}, [f"{where('fixture')}: expected a table, got {_show(table)}"]
    defaults = FixtureParams()
    names = FixtureParams.names()
    out, problems = {}, []
    for key, v in table.items():
        name = key if key in names else (f"{key}_mm" if f"{key}_mm" in names else None)
        if name is None:
            problems.append(f"{where('fixture', key)}: unknown key {key!r}; known: {', '.join(names)}")
            continue
        d = getattr(defaults, name)
        if isinstance(d, bool):
            ok = isinstance(v, bool)
        elif isinstance(d, float):
            ok = _is_number(v) and math.isfinite(v) and abs(v) <= _MAX_COORD_MM
            v = float(v) if ok else v
        elif isinstance(d, tuple):
            ok = (isinstance(v, list) and 0 < len(v) <= _MAX_LIST
                  and all(isinstance(x, int) and not isinstance(x, bool) and 0 <= x < 1 << 20 for x in v))
            v = tuple(v) if ok else v
        else:
            ok = isinstance(v, str) and len(v) <= _MAX_TEXT
        if not ok:
            expected = {bool: "true or false", float: f"a finite number within +-{_MAX_COORD_MM:g}",
                        tuple: "a list of non-negative integers", str: "a string"}[type(d)]
            problems.append(f"{where('fixture', key)}: expected {expected}, got {_show(v)}")
        else:
            out[name] = v
    return out, problems


def _check_mesh(table: Any, where: Callable[..., str], folder: Path) -> tuple[dict[str, Any] | None, list[str]]:
    if not isinstance(table, dict):
        return None, [f"{where('mesh')}: expected a table, got {_show(table)}"]
    problems = [f"{where('mesh', k)}: unknown key {k!r}; known: {', '.join(_MESH_KEYS)}"
                for k in table if k not in _MESH_KEYS]
    out: dict[str, Any] = {"scale": 1.0, "rotate_deg": [0.0, 0.0, 0.0], "translate_mm": [0.0, 0.0, 0.0],
                           "labels": []}
    file = table.get("file")
    if not isinstance(file, str):
        problems.append(f"{where('mesh', 'file')}: a mesh file name is required, got "
                        f"{_show(file) if file is not None else 'nothing'}")
    else:
        rel = PurePosixPath(file)
        if rel.is_absolute() or ".." in rel.parts or "\\" in file or not rel.parts:
            problems.append(f"{where('mesh', 'file')}: {file!r} must be a plain file name next to the spec")
        elif rel.suffix.lower() not in MESH_SUFFIXES:
            problems.append(f"{where('mesh', 'file')}: {file!r} must be an {', '.join(MESH_SUFFIXES)} file")
        elif not (folder / rel).is_file():
            problems.append(f"{where('mesh', 'file')}: {file!r} not found next to the spec")
        else:
            out["file"] = folder.joinpath(*rel.parts)
    for key in ("scale", "rotate_deg", "translate_mm"):
        if key in table:
            bad = _value_problems(table[key], _MESH_KEYS[key], None)
            problems += [f"{where('mesh', key)}: {p}" for p in bad]
            if not bad:
                v = table[key]
                out[key] = float(v) if _is_number(v) else [float(x) for x in v]
    if "labels" in table:
        labels = table["labels"]
        if (not isinstance(labels, list) or len(labels) > DEFAULT_LIMITS.max_pattern_features
                or not all(isinstance(x, str) and _LABEL.match(x) for x in labels)):
            problems.append(f"{where('mesh', 'labels')}: expected a list of labels (words of letters, digits, "
                            f"_ . + -), got {_show(labels)}")
        else:
            out["labels"] = list(labels)
    return out, problems


def _check_feature(i: int, table: Any, where: Callable[..., str], params: dict[str, Any]) -> list[str]:
    if not isinstance(table, dict):
        return [f"{where('feature', i)}: expected a table, got {_show(table)}"]
    problems = []
    kind = table.get("kind")
    if kind not in PRIMITIVES:
        problems.append(f"{where('feature', i, 'kind')}: kind must be one of {', '.join(PRIMITIVES)}, got "
                        f"{_show(kind) if kind is not None else 'nothing'}")
    label = table.get("label")
    if not isinstance(label, str) or not _LABEL.match(label):
        problems.append(f"{where('feature', i, 'label')}: a label is required: one word of letters, digits and "
                        f"_ . + - (up to 64), got {_show(label) if label is not None else 'nothing'}")
    if kind not in PRIMITIVES:
        return problems
    schema = PRIMITIVES[kind]
    for key in table:
        if key not in schema and key not in ("kind", "label"):
            problems.append(f"{where('feature', i, key)}: unknown key {key!r} for a {kind}; known: "
                            f"kind, label, {', '.join(schema)}")
    for key, vtype in schema.items():
        if key not in table:
            if key not in _OPTIONAL:
                problems.append(f"{where('feature', i)}: a {kind} needs {key}")
            continue
        problems += [f"{where('feature', i, key)}: {p}" for p in _value_problems(table[key], vtype, params)]
    for a, b in _EXCLUSIVE:
        if a in table and b in table:
            problems.append(f"{where('feature', i, b)}: give {a} or {b}, not both")
    return problems


def load_spec(path: str | Path, limits: Limits = DEFAULT_LIMITS) -> PatternSpec:
    """Read and validate a TOML pattern spec.

    Parameters
    ----------
    path : path
        The ``.toml`` file.
    limits : Limits
        ``max_definition_bytes`` and ``max_pattern_features`` bound the input.

    Raises
    ------
    DepthfixError
        For a file too large, a TOML syntax error (with its line), or every
        schema problem at once, each as ``file:line: key.path: what``.
    """
    path = Path(path)
    if not path.is_file():
        raise DepthfixError(f"pattern spec {path} not found")
    size = path.stat().st_size
    if size > limits.max_definition_bytes:
        raise DepthfixError(f"{path.name} is {size} bytes; a pattern spec may have at most "
                            f"{limits.max_definition_bytes}", hint="a spec lists primitives; use a mesh for detail")
    try:
        text = path.read_bytes().decode("utf-8")
        doc = tomllib.loads(text)
    except UnicodeDecodeError:
        raise DepthfixError(f"{path.name} is not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise DepthfixError(f"{path.name}: not valid TOML: {exc}", hint="see https://toml.io") from None
    except ValueError:  # tomllib's int(): Python refuses integers of more than 4300 digits
        raise DepthfixError(f"{path.name}:{long_number_line(text)}: a number has more than 4300 digits",
                            hint="lengths are mm within +-1000; write them as ordinary numbers") from None
    except RecursionError:
        raise DepthfixError(f"{path.name}: nested too deeply", hint="a pattern spec needs two levels") from None
    lines = key_lines(text)

    def where(*p: Any) -> str:
        return f"{path.name}:{key_line(lines, p)}: {dotted(p)}"

    problems = [f"{where(k)}: unknown key {k!r}; known: {', '.join(sorted(_TOP_KEYS))}"
                for k in doc if k not in _TOP_KEYS]
    description = doc.get("description", f"pattern spec {path.name}")
    if not isinstance(description, str) or len(description) > _MAX_TEXT or "\n" in description:
        problems.append(f"{where('description')}: expected one line of text (up to {_MAX_TEXT} characters), "
                        f"got {_show(description)}")
        description = path.name
    params, more = _check_parameters(doc.get("parameters", {}), where)
    problems += more
    fixture, more = _check_fixture(doc.get("fixture", {}), where)
    problems += more
    mesh = None
    if "mesh" in doc:
        mesh, more = _check_mesh(doc["mesh"], where, path.parent)
        problems += more
        clash = sorted(set(params) & set(_MESH_KEYS))
        problems += [f"{where('parameters', c)}: {c!r} is a [mesh] setting; rename the parameter" for c in clash]
    features = doc.get("feature", [])
    if not isinstance(features, list):
        problems.append(f"{where('feature')}: expected [[feature]] tables, got {_show(features)}")
        features = []
    if len(features) > limits.max_pattern_features:
        raise DepthfixError(f"{where('feature')}: {len(features)} features; a pattern may have at most "
                            f"{limits.max_pattern_features}", problems=problems)
    for i, table in enumerate(features):
        problems += _check_feature(i, table, where, params)
    if not features and mesh is None and not problems:
        problems.append(f"{path.name}:1: the spec has no [[feature]] tables and no [mesh]")
    if problems:
        raise DepthfixError(f"{path.name} does not match the pattern schema ({len(problems)} problem"
                            f"{'s' if len(problems) > 1 else ''})", problems=problems,
                            hint="see docs/authoring.md for the keys of each primitive")
    return PatternSpec(path=path, description=description, parameters=params, fixture=fixture,
                       features=features, mesh=mesh, lines=lines)


# --------------------------------------------------------------------------- geometry
def _resolve(v: Any, vtype: str, params: dict[str, Any], report: Callable[[str], None]) -> Any:
    """A spec value with references replaced by (possibly --set) parameter values, range-checked."""
    if vtype in _VECTORS:
        return [_resolve(x, _VECTORS[vtype][1], params, lambda m, j=j: report(f"item {j}: {m}"))
                for j, x in enumerate(v)]
    if isinstance(v, str):
        x = params[v]
    elif isinstance(v, dict):
        x = params[v["param"]] * v.get("scale", 1.0) + v.get("offset", 0.0)
    else:
        return float(v)
    if not _is_number(x):
        report(f"parameter {v!r} must be a single number, got {x!r}")
        return 0.0
    problem = _range_problem(float(x), vtype)
    if problem:
        report(f"resolves to {problem}")
    return float(x)


def spec_definition(path: str | Path, limits: Limits = DEFAULT_LIMITS) -> Any:
    """A :class:`~depthfix.generator.definition.Definition` for a TOML spec.

    Its parameters are the spec's ``[parameters]`` (and, with a ``[mesh]``
    table, ``scale``, ``rotate_deg``, ``translate_mm`` and ``labels``); its
    ``FIXTURE`` defaults are the ``[fixture]`` table.
    """
    spec = load_spec(path, limits)
    if spec.mesh is not None:
        from depthfix.generator.meshpattern import mesh_definition

        return mesh_definition(spec.mesh["file"], spec.mesh, description=spec.description, spec_path=spec.path,
                               extra_build=spec.build_features if spec.features else None,
                               extra_parameters=spec.parameters, fixture_defaults=spec.fixture, limits=limits)

    def build(ctx: Any) -> list[Feature]:
        return spec.build_features(ctx.params)

    return Definition(name=spec.path.stem.replace("_", "-"), description=spec.description, path=spec.path,
                      parameters=dict(spec.parameters), fixture_defaults=dict(spec.fixture), build=build,
                      format="toml")
