"""The one exception type for user mistakes.

A :class:`DepthfixError` is what the CLI prints as ``error: ...`` (exit code 2)
instead of a traceback. Raise it for anything the user can fix: a bad
parameter, a missing file, an undetected marker. Its message names what is
wrong; its ``hint`` says how to fix it.
"""

from __future__ import annotations

__all__ = ["DepthfixError"]


class DepthfixError(Exception):
    """A problem with the user's input, with a hint on how to fix it.

    Parameters
    ----------
    message : str
        What is wrong, naming the offending parameter, file or marker.
    hint : str, optional
        How to fix it.
    problems : list of str, optional
        Several independent problems found at once (``depthfix check``).
    """

    def __init__(self, message: str, hint: str | None = None, problems: list[str] | None = None):
        super().__init__(message)
        self.message = message
        self.hint = hint
        self.problems = list(problems or [])

    def __str__(self) -> str:
        text = self.message
        if self.problems:
            text += "".join(f"\n  - {p}" for p in self.problems)
        if self.hint:
            text += f"\n  hint: {self.hint}"
        return text
