"""Help text computed when it is printed, so that building the ``depthfix`` parser imports no registry.

Some help texts list what a registry holds (the noise models, the camera
presets, the recording formats), and those registries live in modules that
import NumPy. A :class:`LazyText` stands in for such a text: the parser keeps
it, and :class:`HelpFormatter` turns it into a string only when the help of
that command is printed. ``depthfix --help`` and every command that runs
therefore never import the registries for their help.

>>> calls = []
>>> text = LazyText(lambda: calls.append(1) or "preset D415 or a .json file")
>>> calls
[]
>>> str(text), str(text), calls
('preset D415 or a .json file', 'preset D415 or a .json file', [1])
>>> import argparse
>>> p = argparse.ArgumentParser(prog="x", formatter_class=HelpFormatter, description=LazyText(lambda: "Formats: a."))
>>> _ = p.add_argument("--camera", help=LazyText(lambda: "one of D415, D435 (default: %(default)s)"), default="D415")
>>> "one of D415, D435 (default: D415)" in p.format_help() and "Formats: a." in p.format_help()
True
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import Any

__all__ = ["HelpFormatter", "LazyText"]


class LazyText:
    """A help text made by ``make()`` the first time it is needed."""

    def __init__(self, make: Callable[[], str]) -> None:
        self._make = make
        self._text: str | None = None

    def __str__(self) -> str:
        if self._text is None:
            self._text = str(self._make())
        return self._text

    def __bool__(self) -> bool:
        return bool(str(self))

    def __contains__(self, part: str) -> bool:
        return part in str(self)

    def __mod__(self, params: Any) -> str:
        return str(self) % params

    def strip(self) -> str:
        """The text without surrounding white space (argparse asks)."""
        return str(self).strip()


class HelpFormatter(argparse.HelpFormatter):
    """argparse's formatter, turning a :class:`LazyText` into its string where help is printed."""

    def _get_help_string(self, action: argparse.Action) -> str:
        return str(action.help) if action.help is not None else ""

    def _format_text(self, text: str) -> str:
        return super()._format_text(str(text))
