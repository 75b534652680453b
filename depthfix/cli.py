"""The ``depthfix`` command: a thin layer over the library.

Each package contributes its subcommands through a ``commands`` module with a
``register(subparsers)`` function; heavy imports happen inside the command
functions, so ``depthfix --help`` stays fast. A :class:`DepthfixError` is
printed as ``error: ...`` with exit code 2, never as a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from depthfix import __version__
from depthfix.errors import DepthfixError

__all__ = ["main"]

_COMMAND_MODULES = (
    "depthfix.generator.commands",
    "depthfix.simulator.commands",
    "depthfix.evaluator.commands",
    "depthfix.campaign.commands",
)


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every package's subcommands."""
    parser = argparse.ArgumentParser(
        prog="depthfix",
        description="Measure RGBD depth quality at close range against 3D-printed fixtures.",
    )
    parser.add_argument("--version", action="version", version=f"depthfix {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
            continue
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; return the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 1
    try:
        return int(args.func(args) or 0)
    except DepthfixError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted; nothing was written", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
