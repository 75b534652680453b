"""The ``depthfix`` command: a thin layer over the library.

Each package contributes its subcommands through a ``commands`` module with a
``register(subparsers)`` function; heavy imports happen inside the command
functions, so ``depthfix --help`` stays fast. A command module that fails to
import is an error, never a command silently missing.

A :class:`~depthfix.errors.DepthfixError` is printed as ``error: ...`` with
exit code 2, never as a traceback. A :class:`~depthfix.errors.ParameterError`
names a library parameter (``distance_mm``); it is reworded with the flag of
the command that was run (``--distance``): the flag whose destination is the
parameter's name, with or without its unit suffix, or the one a command
declares with ``set_defaults(param_flags={...})``. A failure to write an
output (no permission, a read-only or full disk) is an error too.

Start-up and shut-down are part of what a user waits for (``benchmarks/startup.py``).
A command that computes on one BLAS thread anyway (:mod:`depthfix.threadpools`) declares
``set_defaults(one_blas_thread=True)``: OpenBLAS then starts with one thread
(``OPENBLAS_NUM_THREADS=1`` unless the user set it), not a pool it would never
use (0.05-0.08 s of CPU). A command whose process has nothing left to do once
it returns declares ``set_defaults(hard_exit=True)`` (``evaluate`` does): the
``depthfix`` process then ends without tearing the interpreter down (freeing
NumPy's, OpenCV's and libigl's objects one by one, about 0.03 s after an
evaluate), as mypy's ``hard_exit`` does: the exit functions run
(:mod:`atexit`: a temporary folder is still removed), standard output and error
are flushed, then :func:`os._exit` with the command's code. Only when every
other thread has ended (else the usual exit waits for them), and only for the
process's own command line: :func:`main` called with ``argv`` returns. (The
objects are not frozen, :func:`gc.freeze`, instead: libigl's objects that a
cycle still holds then outlive the exit, and nanobind prints a leak report on
stderr.)
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import errno
import importlib
import os
import sys
import threading
import warnings
from collections.abc import Sequence
from typing import Any, NoReturn

from depthfix import __version__
from depthfix.errors import DepthfixError, ParameterError
from depthfix.interrupts import describe, exit_on_signal, held_interrupts, termination_as_interrupt
from depthfix.lazyhelp import HelpFormatter
from depthfix.nativestderr import stderr_audible

__all__ = ["main"]

_COMMAND_MODULES = (
    "depthfix.generator.commands",
    "depthfix.simulator.commands",
    "depthfix.evaluator.commands",
    "depthfix.campaign.commands",
    "depthfix.sources.commands",
    "depthfix.live.commands",
)


class _Parser(argparse.ArgumentParser):
    """argparse, with a mistake on the command line reported like every other: one ``error:`` line, exit 2.

    Help texts may be :class:`~depthfix.lazyhelp.LazyText`, made only when printed.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        """Print ``error: MESSAGE`` and a hint naming the command's help, then exit 2."""
        self.exit(2, f"error: {message}\n  hint: {self.prog} --help lists the options\n")


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every package's subcommands."""
    parser = _Parser(
        prog="depthfix",
        description="Measure RGBD depth quality at close range against 3D-printed fixtures.",
    )
    parser.add_argument("--version", action="version", version=f"depthfix {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    for command in sub.choices.values():
        _add_quiet(command)
    return parser


def _add_quiet(command: argparse.ArgumentParser) -> None:
    """``--quiet`` on every command (unless the command declares its own, with an alias such as ``--no-progress``)."""
    if not any(a.dest == "quiet" for a in command._actions):
        command.add_argument("-q", "--quiet", action="store_true",
                             help="no progress on standard error (errors only)")


_UNIT_SUFFIXES = ("_mm", "_deg", "_px", "_s", "_m", "_pct")
_WRITE_ERRNOS = {errno.EACCES, errno.EPERM, errno.EROFS, errno.ENOSPC, errno.EDQUOT, errno.ENOTDIR, errno.EISDIR,
                 errno.EEXIST, errno.ENAMETOOLONG, errno.EFBIG, errno.ENOTEMPTY, errno.EXDEV}


def _flag_for(parser: argparse.ArgumentParser, args: argparse.Namespace, param: str) -> str | None:
    """The command-line flag that sets library parameter ``param`` in the command that ran."""
    explicit = getattr(args, "param_flags", None) or {}
    if param in explicit:
        return str(explicit[param])
    stems = {param} | {param.removesuffix(s) for s in _UNIT_SUFFIXES}
    sub = next((a for a in parser._actions if isinstance(a, argparse._SubParsersAction)), None)
    command = sub.choices.get(getattr(args, "command", None) or "") if sub is not None else None
    for action in (command._actions if command is not None else []):
        if action.dest in stems:
            return action.option_strings[-1] if action.option_strings else action.metavar or action.dest
    return None


def _error(text: str) -> int:
    """Print the ``error:`` line whole (a signal meanwhile is moot: the command has failed); return 2."""
    with contextlib.suppress(KeyboardInterrupt), held_interrupts(), stderr_audible():  # not into a decode's silence
        sys.stderr.write(f"error: {text}\n")
    return 2


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; return the process exit code.

    Without ``argv`` (the process's own command line) a signal that comes once
    the command has ended ends the process at once with that exit code, and a
    command that declares ``hard_exit`` ends the process when it returns (see
    the module docstring); given ``argv``, it always returns.
    """
    outcome: list[int] = []  # the exit code, from the moment it is known: what a signal then leaves standing
    if argv is None:
        exit_on_signal(outcome)
    hard: list[bool] = []
    code = _main(argv, hard, outcome)
    if argv is None and hard and all(t.daemon for t in threading.enumerate() if t is not threading.main_thread()):
        _hard_exit(code)
    return code


def _hard_exit(code: int) -> NoReturn:
    """End the process now: the exit functions, the standard streams flushed, no interpreter teardown."""
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):  # a reader that went away (head) is no error: the command is done
            stream.flush()
    os._exit(code)


def _main(argv: Sequence[str] | None, hard_exit: list[bool], outcome: list[int]) -> int:
    """Run the command; its exit code goes into ``outcome`` as soon as it is known, before the handlers change."""
    os.environ.setdefault("OPENCV_LOG_LEVEL", "SILENT")  # before OpenCV loads: one error: line, no warnings
    code: int | None = None
    try:
        with termination_as_interrupt():  # from the first moment: a signal during an import is held, then raised
            parser = build_parser()
            args = parser.parse_args(argv)
            if not getattr(args, "func", None):
                parser.print_help()
                code = 1
                outcome.append(code)
                return code
            if getattr(args, "quiet", False):
                warnings.simplefilter("ignore")  # standard error holds errors only
            if getattr(args, "one_blas_thread", False):
                os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before NumPy loads: no pool it would not use
            if getattr(args, "hard_exit", False):
                hard_exit.append(True)
            code = _run(parser, args)
            outcome.append(code)  # inside the block: a signal from here on leaves it standing
        return code
    except KeyboardInterrupt as exc:  # also one held until an import ended, or raised as the block closed
        if code is not None:  # the command had ended (its line printed) when the signal came: its outcome stands
            if not outcome:  # the signal came between the two: what a later one leaves standing too
                outcome.append(code)
            return code
        stop = describe(exc)
        outcome.append(stop.exit_code)  # a second signal while the line is written ends the process with it
        with stderr_audible():
            sys.stderr.write(f"{stop.reason}\n")
        return stop.exit_code


def _run(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    """Run the chosen command; its errors become one ``error:`` line and exit code 2."""
    try:
        return int(args.func(args) or 0)
    except ParameterError as exc:
        flag = _flag_for(parser, args, exc.param)
        return _error(str(exc.for_flag(flag) if flag else exc))
    except DepthfixError as exc:
        return _error(str(exc))
    except BrokenPipeError:  # output piped into a program that stopped reading (head)
        return 0
    except OSError as exc:
        if exc.errno not in _WRITE_ERRNOS:
            raise
        where = f" {exc.filename}" if exc.filename else ""
        return _error(f"cannot write{where}: {exc.strerror or exc}\n  hint: choose an --out folder you can write to, "
                      "on a disk with room")


if __name__ == "__main__":
    sys.exit(main())
