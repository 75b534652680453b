"""One capture's evaluation, as a worker runs it: the task, its outcome, and its result or error folder.

A :class:`Task` is what the batch sends a worker (picklable); :func:`run_task`
evaluates it (:func:`evaluate_task` by default) and writes the capture's
result folder, or its ``error.json`` when the evaluation fails, and returns an
:class:`Outcome`: it never raises for one capture. A worker process keeps the
bundles it loaded for its later tasks. :func:`record_lost` writes the
``error.json`` of a capture whose worker was lost (a crash in native code, a
killed worker), in the batch's process.
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from depthfix.atomic import atomic_directory, atomic_write_json
from depthfix.bundle import FIXTURE_FILE, Bundle, load_bundle
from depthfix.campaign.discovery import CaptureRef
from depthfix.campaign.results import CAMPAIGN_KEY, ERROR_FILE, ERROR_SCHEMA
from depthfix.capture import capture_files
from depthfix.errors import DepthfixError
from depthfix.evaluator import EvaluateOptions

__all__ = ["Outcome", "Task", "evaluate_task", "input_files", "record_lost", "run_task"]


@dataclass(frozen=True)
class Task:
    """One capture to evaluate (picklable; sent to the workers).

    Attributes
    ----------
    capture : CaptureRef
    out : Path
        Its result folder.
    options : EvaluateOptions
    inputs : dict
        ``{role: {path, sha256}}`` of its input files (and reference files),
        as hashed when queued.
    layout : tuple of str
        The campaign's layout fields.
    """

    capture: CaptureRef
    out: Path
    options: EvaluateOptions
    inputs: dict[str, dict[str, str]]
    layout: tuple[str, ...]

    @property
    def rel(self) -> str:
        """The capture's path below the campaign root."""
        return str(self.capture.rel)

    def campaign_json(self) -> dict[str, Any]:
        """The ``campaign`` key written into the result."""
        return {"groups": dict(self.capture.groups), "capture": self.rel, "layout": list(self.layout)}


@dataclass(frozen=True)
class Outcome:
    """What happened to one capture.

    Attributes
    ----------
    rel : str
        The capture's path below the campaign root.
    status : str
        ``"ok"`` (evaluated now), ``"skipped"`` (result up to date) or
        ``"failed"``.
    message : str
        The error, for a failure.
    seconds : float
        Wall time of the evaluation in its worker, s.
    earlier : bool
        The failure was recorded by an earlier run and the inputs are unchanged.
    """

    rel: str
    status: str
    message: str = ""
    seconds: float = 0.0
    earlier: bool = False



def input_files(capture: CaptureRef, references: Mapping[str, Path] | None = None) -> dict[str, Path]:
    """``{role: path}`` of a capture's input files, with the roles the evaluator records.

    Parameters
    ----------
    capture : CaptureRef
        A sequence contributes every frame's files (it is evaluated whole).
    references : mapping, optional
        ``{role: path}`` of the as-built file and scan that apply to its
        bundle (:func:`depthfix.evaluator.references.loading.reference_files`).

    Raises
    ------
    DepthfixError
        For a published-layout folder whose files cannot be found.
    """
    return {**capture_files(capture.path).files, FIXTURE_FILE: capture.bundle / FIXTURE_FILE, **(references or {})}


_BUNDLES: dict[Path, tuple[tuple[int, int], Bundle]] = {}


def _bundle(path: Path) -> Bundle:
    """A bundle loaded once per worker process (reloaded when its fixture.json changes)."""
    root = Path(path).resolve()
    st = (root / FIXTURE_FILE).stat()
    stamp = (st.st_mtime_ns, st.st_size)
    cached = _BUNDLES.get(root)
    if cached is None or cached[0] != stamp:
        cached = (stamp, load_bundle(root))
        _BUNDLES[root] = cached
    return cached[1]


def evaluate_task(task: Task) -> None:
    """Evaluate one capture and write its result folder (the default work of a worker).

    Raises
    ------
    DepthfixError
        Whatever the evaluation raises for this capture.
    """
    from depthfix.evaluator import evaluate, load, write_result

    result = evaluate(load(task.capture.path, _bundle(task.capture.bundle)), options=task.options)
    result.data[CAMPAIGN_KEY] = task.campaign_json()
    write_result(result, task.out, force=True)


def write_error(task: Task, kind: str, exc: BaseException | None, message: str) -> str:
    """Write the capture's ``error.json``; return ``""``, or why it could not be written."""
    err: dict[str, Any] = {"kind": kind, "type": type(exc).__name__ if exc is not None else "WorkerDied",
                           "message": message}
    if isinstance(exc, DepthfixError):
        err.update(message=exc.message, hint=exc.hint, problems=exc.problems)
    elif exc is not None:
        err["traceback"] = "".join(traceback.format_exception(exc))
    data = {"schema": ERROR_SCHEMA, "fixture": task.capture.groups["fixture"], CAMPAIGN_KEY: task.campaign_json(),
            "inputs": task.inputs, "parameters": task.options.to_json(), "error": err}
    inputs = [v["path"] for v in task.inputs.values() if isinstance(v, dict) and "path" in v]
    try:
        with atomic_directory(task.out, force=True, inputs=inputs) as tmp:
            atomic_write_json(tmp / ERROR_FILE, data)
    except DepthfixError as why:
        return f" (nothing written: {why.message})"
    except OSError as why:
        return f" (nothing written: {why})"
    return ""


def run_task(task: Task, evaluate: Callable[[Task], None] = evaluate_task) -> Outcome:
    """Evaluate one capture and write its result or its error (runs in a worker).

    Parameters
    ----------
    task : Task
    evaluate : callable
        Does the work: ``evaluate(task)`` writes the result folder or raises
        (default :func:`evaluate_task`; a module-level function, so that
        workers can import it).

    Returns
    -------
    Outcome
        ``ok`` or ``failed``; an exception never escapes.
    """
    t0 = time.perf_counter()
    try:
        evaluate(task)
        return Outcome(task.rel, "ok", seconds=time.perf_counter() - t0)
    except DepthfixError as exc:
        note = write_error(task, "depthfix", exc, exc.message)
        return Outcome(task.rel, "failed", exc.message.splitlines()[0] + note, seconds=time.perf_counter() - t0)
    except Exception as exc:  # a crash in one capture must not stop the batch; it is recorded in full
        note = write_error(task, "exception", exc, f"{type(exc).__name__}: {exc}")
        return Outcome(task.rel, "failed", f"{type(exc).__name__}: {exc}{note}", seconds=time.perf_counter() - t0)


def record_lost(task: Task, exc: BaseException | None, message: str) -> Outcome:
    """The outcome of a capture whose worker was lost, with its ``error.json`` written."""
    return Outcome(task.rel, "failed", message + write_error(task, "worker", exc, message))
