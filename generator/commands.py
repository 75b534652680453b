"""``depthfix list``, ``generate``, ``new`` and ``check``.

``generate`` and ``check`` build geometry with OCCT, which does not return to
Python until an operation ends, so Python's Ctrl-C handler would wait for it.
While they run, Ctrl-C therefore has the operating system's default effect:
the process stops at once (exit status 130). ``check`` writes nothing, and a
``generate`` stopped midway leaves only a temporary folder, which the next run
removes (:func:`depthfix.atomic.atomic_directory`).
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import threading
from collections.abc import Iterator
from typing import Any

__all__ = ["register"]


def _add_set(p: argparse.ArgumentParser) -> None:
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="NAME=VALUE",
                   help="change a parameter, e.g. --set marker_size=30 (repeatable)")


def _add_variant(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rotate", dest="rotate_z_deg", type=float, default=0.0, metavar="DEG",
                   help="turn the pattern about z (counter-clockwise seen by the camera): a new reference mesh "
                        "and bundle <name>-rot<DEG>")
    p.add_argument("--mirror", dest="mirror_x", action="store_true",
                   help="mirror the pattern in x (bundle <name>-mirror)")


def register(sub: Any) -> None:
    """Add the generator's subcommands to the ``depthfix`` parser."""
    p = sub.add_parser("list", help="list the fixture definitions that can be built",
                       description="List the built-in fixture definitions, one line each.")
    p.set_defaults(func=_list)

    g = sub.add_parser("generate", help="build a fixture bundle (cut, print and sticker files, reference mesh)",
                       description="Build a fixture definition into a complete bundle folder out/<name>/.")
    g.add_argument("definitions", nargs="+", metavar="NAME|PATH",
                   help="built-in name (see `depthfix list`), a definition .py or .toml, a mesh .stl/.obj/.3mf, "
                        "or 'all'")
    g.add_argument("--out", default="out", help="parent folder of the bundle (default: out)")
    _add_set(g)
    _add_variant(g)
    g.add_argument("--sweep", metavar="NAME=START:STOP:STEP",
                   help="one bundle per value of a scalar parameter (STOP included; or NAME=V1,V2,...), "
                        "named <name>-<NAME><value>; all values are checked before any is written")
    g.add_argument("--force", action="store_true", help="replace an existing bundle")
    g.set_defaults(func=_generate)

    n = sub.add_parser("new", help="start a fixture definition from a template, with comments",
                       description="Write NAME.py or NAME.toml from a template (blank, a built-in or an example), "
                                   "ready to edit.")
    n.add_argument("name", metavar="NAME", help="definition name (file NAME.py / NAME.toml, '-' as '_')")
    n.add_argument("--from", dest="template", default="blank", metavar="TEMPLATE",
                   help="blank (default), a built-in, or an example (cable-bundle, fruit)")
    n.add_argument("--format", dest="fmt", choices=("py", "toml"), default="py",
                   help="a cadquery script (py, default) or a data-only spec (toml)")
    n.add_argument("--dir", default=".", help="folder to write into (default: the current one)")
    n.add_argument("--force", action="store_true", help="replace an existing file")
    n.set_defaults(func=_new)

    c = sub.add_parser("check", help="validate a definition without writing anything",
                       description="Build a definition in memory and run every printability and measurability "
                                   "check; list every problem at once (exit 2) or print a short summary.")
    c.add_argument("definition", metavar="NAME|PATH")
    _add_set(c)
    _add_variant(c)
    c.set_defaults(func=_check)


def _list(args: argparse.Namespace) -> int:
    from depthfix.generator import builtin_names, load_definition

    names = builtin_names()
    width = max(map(len, names))
    for n in names:
        print(f"{n:<{width}}  {load_definition(n).description}")
    return 0


@contextlib.contextmanager
def _geometry(args: argparse.Namespace) -> Iterator[None]:
    """Run the library for ``generate`` / ``check``: Ctrl-C stops at once, ``--set`` errors name what was typed."""
    from depthfix.errors import DepthfixError, ParameterError

    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, signal.SIG_DFL) if main else None
    try:
        yield
    except ParameterError as exc:
        typed = _typed_override(args.overrides, exc.param)
        if typed is None:
            raise
        key = typed.split("=", 1)[0].strip()
        hint = exc.hint and exc.hint.replace(f"for example {exc.param}=", f"for example --set {key}=")
        raise DepthfixError(f"--set {typed}: {exc.requirement}", hint=hint) from None
    finally:
        if main:
            signal.signal(signal.SIGINT, previous)


def _typed_override(overrides: list[str], param: str) -> str | None:
    """The last ``--set NAME=VALUE`` (as typed) that sets library parameter ``param``, if any."""
    for pair in reversed(overrides):
        key = pair.split("=", 1)[0].strip()
        if param in (key, f"{key}_mm"):
            return pair.strip()
    return None


def _generate(args: argparse.Namespace) -> int:
    import time

    with _geometry(args):  # before the imports too: OCCT's initialisation does not return to Python either
        from depthfix.generator import builtin_names
        from depthfix.generator.variants import build_all, check_out_root, write_variants

        names = builtin_names() if args.definitions == ["all"] else args.definitions
        t0 = time.perf_counter()
        check_out_root(args.out)
        built = build_all(names, args.overrides, rotate_z_deg=args.rotate_z_deg, mirror_x=args.mirror_x,
                          sweep=args.sweep, progress=not args.quiet)
        for path in write_variants(built, args.out, force=args.force):
            print(f"{path}  ({time.perf_counter() - t0:.1f} s)")
    return 0


def _new(args: argparse.Namespace) -> int:
    from depthfix.generator.scaffold import new_definition

    path = new_definition(args.name, args.template, args.fmt, args.dir, force=args.force)
    print(f"{path}  (from {args.template}; edit it, then: depthfix check {path})")
    return 0


def _check(args: argparse.Namespace) -> int:
    with _geometry(args):
        from depthfix.generator.build import build_fixture, check_summary

        b = build_fixture(args.definition, args.overrides, rotate_z_deg=args.rotate_z_deg, mirror_x=args.mirror_x)
        s = check_summary(b)
    lo, hi = s["roi_min_mm"], s["roi_max_mm"]
    print(f"ok: {s['name']}: {s['features']} features ({', '.join(s['labels'])})")
    print(f"  bounding box x {lo[0]:g} to {hi[0]:g}, y {lo[1]:g} to {hi[1]:g}, z {lo[2]:g} to {hi[2]:g} mm")
    print(f"  print height {s['print_height_mm']:g} mm; overhang beyond {s['max_overhang_deg']:g} deg "
          f"{s['overhang_area_mm2']:g} mm² ({'supports allowed' if s['supports'] else 'no supports'})")
    print(f"  reference mesh {s['reference_faces']} triangles; nothing was written")
    return 0
