"""Variants of a definition: turned, mirrored, and parameter sweeps.

Every variant is a real new fixture: the features themselves are turned,
mirrored or rebuilt with the new value, then fused, meshed, checked and
written like any other bundle, with its own reference mesh and metadata
(``variant`` in ``fixture.json``). Nothing is transformed at evaluation time.

A sweep ``NAME=START:STOP:STEP`` (``STOP`` included) or ``NAME=V1,V2,...``
sets one scalar parameter, shared (``marker_size_mm``) or the pattern's own
(``cable_radius_mm``), to each value in turn; each bundle is named
``<name>-<parameter><value>`` (``cable-bundle-cable_radius_mm1.5``). A list
parameter such as ``radii_mm`` cannot be swept: a sweep value is one number,
and which element it should replace would be a guess; write the definition
with a scalar parameter instead (see ``fixtures/examples/``). Every value is
built and checked in memory first; if any fails, the error lists each failing
value and nothing is written. Then each bundle is written atomically.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from depthfix.atomic import check_output
from depthfix.errors import DepthfixError, ParameterError
from depthfix.generator.build import BuiltFixture, build_fixture, write_bundle
from depthfix.generator.definition import Definition, load_definition
from depthfix.generator.features import check_variant
from depthfix.generator.params import FixtureParams, resolve_name
from depthfix.limits import DEFAULT_LIMITS, Limits
from depthfix.progress import Bar, ProgressLike, progress_bar

__all__ = ["Sweep", "build_all", "build_name", "build_variants", "check_out_root", "parse_sweep", "write_variants"]


@dataclass(frozen=True)
class Sweep:
    """One swept parameter.

    Attributes
    ----------
    name : str
        The parameter's full name (``radius_mm``).
    values : tuple of float or int
        In order.
    """

    name: str
    values: tuple[float | int, ...]

    def suffix(self, value: float | int) -> str:
        """Bundle-name suffix for one value, ``-radius_mm1.5``."""
        return f"-{self.name}{value:g}"


_SWEEP_HINT = "e.g. radius_mm=1:6:1 (start:stop:step, stop included) or radius_mm=1,2.5,4"


def _number(text: str, spec: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ParameterError("sweep", spec, f"has {text!r}, which is not a number", hint=_SWEEP_HINT) from None
    if not math.isfinite(v):
        raise ParameterError("sweep", spec, f"has {text!r}, which is not a finite number", hint=_SWEEP_HINT)
    return v


def parse_sweep(text: str, definition: Definition, limits: Limits = DEFAULT_LIMITS) -> Sweep:
    """Parse ``NAME=START:STOP:STEP`` or ``NAME=V1,V2,...`` against a definition's parameters.

    Each value is then checked against the parameter's range when its
    variant is built (:func:`build_variants`).

    Raises
    ------
    ParameterError
        Naming ``sweep``: for an unknown or non-scalar parameter, a malformed
        range, an empty range, or more than ``max_sweep_values`` values.
    """
    if not isinstance(text, str) or "=" not in text:
        raise ParameterError("sweep", text, "must look like name=start:stop:step", hint=_SWEEP_HINT)
    key, spec = (s.strip() for s in text.split("=", 1))
    shared = FixtureParams()
    known = {**{n: getattr(shared, n) for n in FixtureParams.names()}, **definition.parameters}
    name = resolve_name(key, known)
    if name is None:
        raise ParameterError("sweep", text, f"names an unknown parameter {key!r}",
                             hint="known parameters: " + ", ".join(sorted(known)))
    default = known[name]
    if isinstance(default, bool) or not isinstance(default, int | float):
        kind = "a list" if isinstance(default, list | tuple) else f"a {type(default).__name__}"
        raise ParameterError("sweep", text, f"sets {name}, but the parameter is {kind}; only a single number can "
                             f"be swept", hint="write the definition with a scalar parameter (see "
                             "fixtures/examples/cable_bundle.py), or change a list with --set")
    if ":" in spec:
        parts = spec.split(":")
        if len(parts) != 3:
            raise ParameterError("sweep", text, "is not a range: a range is start:stop:step", hint=_SWEEP_HINT)
        start, stop, step = (_number(p, text) for p in parts)
        if step == 0 or (stop - start) / step < 0:
            raise ParameterError("sweep", text, f"has a step {step:g} that never reaches {stop:g} from {start:g}")
        count = math.floor((stop - start) / step + 1e-9) + 1
        if count > limits.max_sweep_values:
            raise ParameterError("sweep", text, f"gives {count} values; at most {limits.max_sweep_values}")
        values = [round(start + i * step, 9) for i in range(count)]
    else:
        values = [_number(p.strip(), text) for p in spec.split(",") if p.strip()]
        if not values or len(values) > limits.max_sweep_values:
            raise ParameterError("sweep", text, f"must give 1 to {limits.max_sweep_values} values")
    if isinstance(default, int):
        if any(v != int(v) for v in values):
            raise ParameterError("sweep", text, f"sets {name}, which takes whole numbers")
        values = [int(v) for v in values]
    if len(set(values)) != len(values):
        raise ParameterError("sweep", text, "has values that repeat")
    return Sweep(name=name, values=tuple(values))


def build_variants(definition: Definition | str | Path, overrides: list[str] | None = None, *,
                   rotate_z_deg: float = 0.0, mirror_x: bool = False, sweep: str | None = None,
                   name: str | None = None, progress: ProgressLike = False) -> list[BuiltFixture]:
    """Build a definition's variant, or one variant per sweep value, in memory.

    Parameters
    ----------
    definition : Definition, name or path
    overrides : list of "name=value", optional
        Applied to every variant; the swept parameter must not be among them.
    rotate_z_deg, mirror_x
        See :func:`~depthfix.generator.build.build_fixture`.
    sweep : str, optional
        ``NAME=START:STOP:STEP`` or ``NAME=V1,V2,...``.
    name : str, optional
        Base bundle name.
    progress : bool or callable
        A sweep: report each value built (:mod:`depthfix.progress`).

    Raises
    ------
    ParameterError
        For a turn out of range or a malformed sweep (before anything is built).
    DepthfixError
        Listing every failing sweep value with its problems; nothing is kept.
    """
    rotate_z_deg, mirror_x = check_variant(rotate_z_deg, mirror_x)
    d = definition if isinstance(definition, Definition) else load_definition(definition)
    overrides = list(overrides or [])
    if sweep is None:
        return [build_fixture(d, overrides, rotate_z_deg=rotate_z_deg, mirror_x=mirror_x, name=name)]
    s = parse_sweep(sweep, d)
    for o in overrides:
        key = o.split("=", 1)[0].strip()
        if s.name in (key, f"{key}_mm"):
            raise ParameterError("sweep", sweep, f"sets {s.name}, which an override ({o}) sets too",
                                 hint="drop one of the two")
    base = build_name(d, rotate_z_deg, mirror_x) if name is None else name
    built, failures = [], []
    with progress_bar(progress, len(s.values), "generate", "variant") as bar:
        for v in s.values:
            try:
                built.append(build_fixture(d, [*overrides, f"{s.name}={v!r}"], rotate_z_deg=rotate_z_deg,
                                           mirror_x=mirror_x, name=base + s.suffix(v),
                                           variant={"sweep": {"parameter": s.name, "value": v}}))
            except DepthfixError as exc:
                failures.append(f"{s.name}={v:g}: {exc.message}" + "".join(f"; {p}" for p in exc.problems))
                bar.set_note(f"failed {len(failures)}")
            bar.update()
    if failures:
        raise DepthfixError(f"sweep {sweep}: {len(failures)} of {len(s.values)} values cannot be built; "
                            f"nothing was written", problems=failures,
                            hint="narrow the range to values that build")
    return built


def build_name(d: Definition, rotate_z_deg: float, mirror_x: bool) -> str:
    """The definition's bundle name with the turn and mirror suffixes (``-rot90``, ``-mirror``)."""
    out = d.name
    if rotate_z_deg:
        out += f"-rot{rotate_z_deg:g}"
    if mirror_x:
        out += "-mirror"
    return out


def build_all(definitions: list[Definition | str | Path], overrides: list[str] | None = None, *,
              rotate_z_deg: float = 0.0, mirror_x: bool = False, sweep: str | None = None,
              progress: ProgressLike = False) -> list[BuiltFixture]:
    """Build every definition's variants in memory, all before any is written.

    Parameters
    ----------
    definitions : list of Definition, name or path
    overrides, rotate_z_deg, mirror_x, sweep
        As for :func:`build_variants`, applied to each definition.
    progress : bool or callable
        Report each definition built (one definition: each value of its sweep) (:mod:`depthfix.progress`).

    Raises
    ------
    ParameterError
        For a turn out of range (before anything is built).
    DepthfixError
        Listing each definition that cannot be built with its problems, or
        two definitions that give the same bundle name; nothing is kept.
    """
    rotate_z_deg, mirror_x = check_variant(rotate_z_deg, mirror_x)
    failures: list[str] = []
    if len(definitions) == 1:
        built = build_variants(definitions[0], overrides, rotate_z_deg=rotate_z_deg, mirror_x=mirror_x,
                               sweep=sweep, progress=progress)
    else:
        with progress_bar(progress, len(definitions), "generate", "definition") as bar:
            built, failures = _build_each(definitions, overrides, rotate_z_deg, mirror_x, sweep, bar)
    if failures:
        raise DepthfixError(f"{len(failures)} of {len(definitions)} definitions cannot be built; nothing was "
                            f"written", problems=failures, hint="fix them, or generate the others on their own")
    _check_unique(built)
    return built


def _build_each(definitions: list[Definition | str | Path], overrides: list[str] | None, rotate_z_deg: float,
                mirror_x: bool, sweep: str | None, bar: Bar) -> tuple[list[BuiltFixture], list[str]]:
    """Build each definition, collecting failures: ``(built, one line per definition that failed)``."""
    built: list[BuiltFixture] = []
    failures: list[str] = []
    for d in definitions:
        try:
            built += build_variants(d, overrides, rotate_z_deg=rotate_z_deg, mirror_x=mirror_x, sweep=sweep)
        except ParameterError:
            raise  # an option's value, the same for every definition: once is enough
        except DepthfixError as exc:
            failures.append(f"{d}: {exc.message}" + "".join(f"; {p}" for p in exc.problems))
            bar.set_note(f"failed {len(failures)}")
        bar.update()
    return built, failures


def _check_unique(built: list[BuiltFixture]) -> None:
    seen: dict[str, str] = {}
    for b in built:
        source = str(b.definition.path)
        if b.name in seen:
            why = "the definition is given twice" if seen[b.name] == source else \
                f"from {Path(seen[b.name]).name} and {b.definition.path.name}"
            raise DepthfixError(f"two bundles would be named {b.name!r} ({why}); nothing was written",
                                hint="give each definition once, or build one of them with its own --out")
        seen[b.name] = source


def check_out_root(out_root: str | Path) -> Path:
    """``out_root`` as a Path, refused when it exists but is not a folder (bundles are written inside it)."""
    out_root = Path(out_root)
    if out_root.exists() and not out_root.is_dir():
        raise DepthfixError(f"{out_root} is a file; the output must be a folder (the bundles are written inside it)",
                            hint="choose a folder for --out")
    check_output(out_root, into=True)  # a file above it, no room, read-only...: before any geometry is built
    return out_root


def write_variants(built: list[BuiltFixture], out_root: str | Path, *, force: bool = False) -> list[Path]:
    """Write each built variant atomically, after checking that none would replace a bundle without ``force``.

    Raises
    ------
    DepthfixError
        Before anything is written: two variants with one name, or (without
        ``force``) bundles that already exist.
    """
    out_root = check_out_root(out_root)
    _check_unique(built)
    if not force:
        taken = [b.name for b in built if (out_root / b.name).exists()]
        if taken:
            raise DepthfixError(f"{len(taken)} bundle(s) already exist in {out_root}: {', '.join(taken)}",
                                hint="pass --force to replace them, or choose another --out")
    return [write_bundle(b, out_root, force=force) for b in built]

