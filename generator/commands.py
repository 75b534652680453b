"""``depthfix list`` and ``depthfix generate``."""

from __future__ import annotations

import argparse
from typing import Any

__all__ = ["register"]


def register(sub: Any) -> None:
    """Add the generator's subcommands to the ``depthfix`` parser."""
    p = sub.add_parser("list", help="list the fixture definitions that can be built",
                       description="List the built-in fixture definitions, one line each.")
    p.set_defaults(func=_list)

    g = sub.add_parser("generate", help="build a fixture bundle (cut, print and sticker files, reference mesh)",
                       description="Build a fixture definition into a complete bundle folder out/<name>/.")
    g.add_argument("definitions", nargs="+", metavar="NAME|PATH",
                   help="built-in name (see `depthfix list`), a definition .py, or 'all'")
    g.add_argument("--out", default="out", help="parent folder of the bundle (default: out)")
    g.add_argument("--set", dest="overrides", action="append", default=[], metavar="NAME=VALUE",
                   help="change a parameter, e.g. --set marker_size=30 (repeatable)")
    g.add_argument("--force", action="store_true", help="replace an existing bundle")
    g.set_defaults(func=_generate)


def _list(args: argparse.Namespace) -> int:
    from depthfix.generator import builtin_names, load_definition

    names = builtin_names()
    width = max(map(len, names))
    for n in names:
        print(f"{n:<{width}}  {load_definition(n).description}")
    return 0


def _generate(args: argparse.Namespace) -> int:
    import time

    from depthfix.generator import build_bundle, builtin_names

    names = builtin_names() if args.definitions == ["all"] else args.definitions
    for name in names:
        t0 = time.perf_counter()
        path = build_bundle(name, args.out, args.overrides, force=args.force)
        print(f"{path}  ({time.perf_counter() - t0:.1f} s)")
    return 0
