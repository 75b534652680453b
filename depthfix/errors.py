"""The exception types for user mistakes.

A :class:`DepthfixError` is what the CLI prints as ``error: ...`` (exit code 2)
instead of a traceback. Raise it for anything the user can fix: a bad
parameter, a missing file, an undetected marker. Its message names what is
wrong; its ``hint`` says how to fix it.

A :class:`ParameterError` is a bad value of a named library parameter. Its
message uses the library's name (``distance_mm = -5 must be positive``); the
command line shows the flag the user typed instead (``--distance -5 must be
positive``), through :meth:`ParameterError.for_flag`.

>>> str(ParameterError("distance_mm", -5.0, "must be positive"))
'distance_mm = -5 must be positive'
>>> str(ParameterError("distance_mm", -5.0, "must be positive").for_flag("--distance"))
'--distance -5 must be positive'
"""

from __future__ import annotations

import re
from typing import Any

__all__ = ["DepthfixError", "ParameterError", "one_line"]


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


def _show(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, str):
        return repr(value)
    return str(value)


class ParameterError(DepthfixError, ValueError):
    """A library parameter with a value it cannot take.

    Parameters
    ----------
    param : str
        The parameter's library name, with its unit suffix (``distance_mm``).
    value : object
        The value given.
    requirement : str
        What the value must be (``"must be positive"``).
    hint : str, optional
        How to fix it.
    """

    def __init__(self, param: str, value: Any, requirement: str, hint: str | None = None):
        self.param = param
        self.value = value
        self.requirement = requirement
        self.flag: str | None = None
        super().__init__(f"{param} = {_show(value)} {requirement}", hint=hint)

    def for_flag(self, flag: str) -> ParameterError:
        """The same error, worded with the command-line flag the user typed."""
        err = ParameterError(self.param, self.value, self.requirement, self.hint)
        err.flag = flag
        err.message = f"{flag} {_show(self.value)} {self.requirement}"
        err.args = (err.message,)
        return err


def one_line(exc: BaseException) -> str:
    r"""A third-party error in one line: its first line, with the last line and column a parser named (YAML's).

    >>> one_line(ValueError("while parsing a list\n  line 2, column 1:\n  a: [9\nexpected , or ]\n  line 3, column 6:"))
    'while parsing a list at line 3, column 6: expected , or ]'
    """
    text = str(exc).strip() or type(exc).__name__
    lines = text.splitlines()
    if len(lines) == 1:
        return text
    where = re.findall(r"line (\d+), column (\d+)", text)
    problem = next((ln.strip() for ln in reversed(lines) if ln.strip() and not ln.startswith(" ")
                    and "^" not in ln and "line" not in ln), "")
    at = f" at line {where[-1][0]}, column {where[-1][1]}" if where else ""
    return f"{lines[0].rstrip(':')}{at}{f': {problem}' if problem and problem != lines[0] else ''}"
