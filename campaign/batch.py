"""Evaluate every capture of a campaign in parallel, resumably.

Each capture's result goes to ``OUT/<its path below the root>/``, written
whole or not at all (:func:`depthfix.atomic.atomic_directory`):
``result.json`` and ``errors.ply`` for a success, ``error.json`` for a failure.
Files a user put into a result folder are kept when it is written again; a
folder there that depthfix did not write is never replaced (that capture
fails, saying so). ``OUT`` itself must be new, empty or a results folder of an
earlier batch (see :mod:`depthfix.campaign.resume`).

Resuming: a capture is skipped when its folder holds a ``result.json`` whose
input hashes (every capture file and the bundle's ``fixture.json``, by
sha256) and parameters equal the current ones. A recorded failure of the same
inputs and parameters is skipped too (and counted as failed) unless
``retry_failed``; a failure that was not a :class:`DepthfixError` (a crash)
is always retried. After an interruption, temporary folders left behind are
removed and unfinished captures run again.

A sequence capture is evaluated whole: every frame, the temporal noise and
the temporal-median frame (:mod:`depthfix.evaluator.sequences`). As-built
files and reference scans (``EvaluateOptions.as_built``, ``reference``) are
read, checked and registered once before the batch starts (a bad one stops it
with one error), and apply per fixture (:mod:`depthfix.evaluator.references.loading`);
their hashes are among each capture's inputs.

Executors:

``local``
    Worker processes on this machine (``workers``, at least one), each
    evaluating one capture at a time (:mod:`depthfix.campaign.workers`): a
    capture that crashes its worker (a segfault in native code, the
    out-of-memory killer) is run once more on a new worker and then recorded
    as failed, alone; every other capture goes on. Workers die with the
    batch's process.
``dask``
    The same tasks on a Dask distributed cluster: ``scheduler`` is the address
    of a running scheduler (the captures, bundles and results folder must be
    visible to every worker at the same paths); without one a LocalCluster of
    ``workers`` processes is started.

Ctrl-C (or SIGTERM, SIGHUP) stops the batch at once: the workers are stopped,
what they were writing is removed, ``campaign.json`` lists every capture as
``ok``, ``failed``, ``skipped`` or ``pending``, and :class:`BatchInterrupted`
carries the summary of what was kept.
"""

from __future__ import annotations

import functools
import os
import signal
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from depthfix.atomic import atomic_write_json, check_output, unwritable
from depthfix.bundle import load_bundle
from depthfix.campaign.discovery import Campaign, discover
from depthfix.campaign.results import ERROR_FILE, INDEX_FILE, RESULT_FILE, printable
from depthfix.campaign.resume import (
    INDEX_SCHEMA,
    batch_lock,
    clean_temporaries,
    is_results_folder,
    result_state,
)
from depthfix.campaign.task import Outcome, Task, input_files, record_lost, run_task
from depthfix.capture import hash_inputs
from depthfix.errors import DepthfixError
from depthfix.evaluator import EvaluateOptions
from depthfix.interrupts import Interrupted, describe, termination_as_interrupt
from depthfix.progress import Bar, ProgressLike, progress_bar

__all__ = ["EXECUTORS", "BatchInterrupted", "BatchOptions", "BatchSummary", "evaluate_batch", "make_folder"]

EXECUTORS = ("local", "dask")


@dataclass(frozen=True)
class BatchOptions:
    """How to run a batch.

    Attributes
    ----------
    workers : int
        Worker processes; 0 means one per core (``os.cpu_count()``).
    executor : str
        ``"local"`` or ``"dask"``.
    scheduler : str or None
        Dask scheduler address (``tcp://host:8786``); ``None`` starts a
        LocalCluster.
    retry_failed : bool
        Re-run captures whose recorded failure is up to date.
    force : bool
        Re-evaluate every capture, up to date or not.
    progress : bool
        Show a progress bar on standard error.
    evaluate : EvaluateOptions
        The evaluator's parameters (recorded in, and compared with, each result).
    """

    workers: int = 0
    executor: str = "local"
    scheduler: str | None = None
    retry_failed: bool = False
    force: bool = False
    progress: bool = True
    evaluate: EvaluateOptions = field(default_factory=EvaluateOptions)

    def __post_init__(self) -> None:
        if self.executor not in EXECUTORS:
            raise DepthfixError(f"--executor {self.executor!r} is unknown", hint="use local or dask")
        if not (isinstance(self.workers, int) and not isinstance(self.workers, bool) and 0 <= self.workers <= 1024):
            raise DepthfixError(f"--workers {self.workers!r} must be a whole number from 0 (one per core) to 1024")
        if self.scheduler is not None and self.executor != "dask":
            raise DepthfixError("--scheduler needs --executor dask")

    @property
    def n_workers(self) -> int:
        """The worker count in effect."""
        return self.workers or os.cpu_count() or 1


@dataclass(frozen=True)
class BatchSummary:
    """The end of a batch.

    Attributes
    ----------
    results : Path
        The results folder.
    outcomes : tuple of Outcome
        One per capture that was finished, in path order.
    seconds : float
        Wall time, s.
    workers : int
    executor : str
    ignored : tuple of (str, str)
        Folders under the root that hold no capture it could use, and why
        (see :attr:`depthfix.campaign.discovery.Campaign.ignored`).
    pending : tuple of str
        Captures not evaluated because the batch was interrupted.
    interrupted : bool
    """

    results: Path
    outcomes: tuple[Outcome, ...]
    seconds: float
    workers: int
    executor: str
    ignored: tuple[tuple[str, str], ...] = ()
    pending: tuple[str, ...] = ()
    interrupted: bool = False

    def count(self, status: str) -> int:
        """Captures with ``status``."""
        return sum(o.status == status for o in self.outcomes)

    @property
    def failed(self) -> tuple[Outcome, ...]:
        """The failed captures."""
        return tuple(o for o in self.outcomes if o.status == "failed")

    def text(self) -> str:
        """Ignored folders and failures, one per line, then the counts (printable on any terminal)."""
        lines = [f"ignored {rel}: {why}" for rel, why in self.ignored]
        lines += [f"failed {o.rel}: {o.message}" + (" (recorded earlier; --retry-failed re-runs it)"
                                                    if o.earlier else "") for o in self.failed]
        workers = f"{self.executor}, {self.workers} worker" + ("s" if self.workers != 1 else "")
        if self.interrupted:
            new = [o for o in self.outcomes if o.status != "skipped" and not o.earlier]
            ok = sum(o.status == "ok" for o in new)
            old = len(self.outcomes) - len(new)
            lines.append(f"interrupted after {self.seconds:.1f} s ({workers}): kept {len(new)} result"
                         f"{'s' if len(new) != 1 else ''} written by this run ({ok} ok, {len(new) - ok} failed)"
                         + (f" and {old} from earlier runs" if old else "")
                         + f" in {self.results}; {len(self.pending)} capture{'s' if len(self.pending) != 1 else ''}"
                         f" not evaluated (\"pending\" in {INDEX_FILE}); run the same command again to continue")
        else:
            earlier = sum(o.earlier for o in self.failed)
            lines.append(f"{self.count('ok')} ok, {self.count('skipped')} skipped, {self.count('failed')} failed"
                         + (f" ({earlier} recorded earlier)" if earlier else "")
                         + f" in {self.seconds:.1f} s ({workers}); results in {self.results}")
        return printable("\n".join(lines))


class BatchInterrupted(Interrupted):
    """A batch stopped by Ctrl-C, SIGTERM or SIGHUP; :attr:`summary` says what was kept.

    Parameters
    ----------
    summary : BatchSummary
        With ``interrupted`` set and the captures not evaluated in ``pending``.
    signum : int
        The signal that stopped it (the CLI prints ``interrupted``, ``terminated`` or ``hung up``).
    """

    def __init__(self, summary: BatchSummary, signum: int = signal.SIGINT) -> None:
        super().__init__(signum)
        self.summary = summary


def _reference_inputs(camp: Campaign, options: EvaluateOptions) -> dict[Path, dict[str, Path]]:
    """``{bundle folder: {role: path}}`` of the reference files, each read, checked and registered once, here.

    Raises
    ------
    DepthfixError
        An entry for a fixture the campaign lacks, two for one fixture, a bad
        as-built file or a scan that does not register.
    """
    if not (options.as_built or options.reference):
        return {}
    from depthfix.evaluator.references.loading import check_reference_options, load_references, reference_files

    bundles = {p: load_bundle(p) for p in dict.fromkeys(c.bundle for c in camp.captures)}
    check_reference_options(options, [b.name for b in bundles.values()])
    out = {}
    for path, b in bundles.items():
        load_references(b, options)
        out[path] = reference_files(options, b.name)
    return out


def _run_local(tasks: Sequence[Task], workers: int, done: Callable[[Outcome], None],
               work: Callable[[Task], Outcome]) -> None:
    from depthfix.campaign.workers import run_isolated

    by_rel = {t.rel: t for t in tasks}

    def lost(rel: str, why: str) -> None:
        done(record_lost(by_rel[rel], None, why.splitlines()[0]))

    run_isolated([(t.rel, t) for t in tasks], work, lambda rel, outcome: done(outcome), lost, workers=workers)


def make_folder(folder: Path, what: str) -> None:
    """Create ``folder`` (and its parents), or say in one error why it cannot be.

    Raises
    ------
    DepthfixError
        Naming the folder and the system's reason (no permission, a read-only
        or full disk, a file where a folder should be).
    """
    check_output(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise unwritable(f"{what} {folder}", exc, folder) from None


def _check_out(out: Path, root: Path, fixtures: Path) -> None:
    check_output(out, (root, fixtures))  # never ROOT, the fixtures, above them or inside them; writable
    if out.exists() and not out.is_dir():
        raise DepthfixError(f"--out {out} is a file, not a folder", hint="name a folder for the results")
    if not is_results_folder(out):
        raise DepthfixError(f"--out {out} holds files that are not the results of depthfix evaluate-batch",
                            hint="choose a new or empty folder, or the --out of an earlier evaluate-batch")


def _plan(camp: Campaign, out: Path, opt: BatchOptions,
          references: Mapping[Path, Mapping[str, Path]]) -> tuple[list[Task], dict[str, Outcome]]:
    """The tasks to run and the outcomes already known (up to date, or failed earlier)."""
    todo: list[Task] = []
    known: dict[str, Outcome] = {}
    params = opt.evaluate.to_json()
    for ref in camp.captures:
        task = Task(capture=ref, out=out / ref.rel, options=opt.evaluate,
                    inputs=hash_inputs(input_files(ref, references.get(ref.bundle))), layout=camp.fields)
        state, message = ("stale", "") if opt.force else result_state(task.out, task.inputs, params, ref.groups)
        if state == "fresh":
            known[task.rel] = Outcome(task.rel, "skipped")
        elif state == "failed" and not opt.retry_failed:
            known[task.rel] = Outcome(task.rel, "failed", message, earlier=True)
        else:
            todo.append(task)
    return todo, known


def _written_since(task: Task, opt: BatchOptions, since_ns: int) -> Outcome | None:
    """The outcome a result folder records, if this run wrote it (after ``since_ns``); else ``None``."""
    state, message = result_state(task.out, task.inputs, opt.evaluate.to_json(), task.capture.groups)
    name = {"fresh": RESULT_FILE, "failed": ERROR_FILE}.get(state)
    try:
        if name is None or (task.out / name).stat().st_mtime_ns < since_ns:
            return None
    except OSError:
        return None
    return Outcome(task.rel, "ok") if state == "fresh" else Outcome(task.rel, "failed", message)


def evaluate_batch(root: str | Path, fixtures: str | Path, out: str | Path, options: BatchOptions | None = None,
                   *, campaign: Campaign | None = None, on_outcome: Callable[[Outcome], None] | None = None,
                   evaluate: Callable[[Task], None] | None = None) -> BatchSummary:
    """Evaluate every capture under ``root`` into ``out``, skipping those up to date.

    Parameters
    ----------
    root : path
        The campaign root (see :mod:`depthfix.campaign.discovery`).
    fixtures : path
        The folder of bundles.
    out : path
        The results folder: new, empty, or one an earlier batch wrote.
    options : BatchOptions, optional
    campaign : Campaign, optional
        Already discovered captures (default: :func:`discover` ``root``).
    on_outcome : callable, optional
        Called in this process with each :class:`~depthfix.campaign.task.Outcome`
        as it arrives.
    evaluate : callable, optional
        What a worker does per capture (default
        :func:`~depthfix.campaign.task.evaluate_task`); a module-level
        function, imported by name in the workers.

    Returns
    -------
    BatchSummary

    Raises
    ------
    DepthfixError
        For no captures, a layout mismatch, a missing bundle, an ``out`` that
        is a file or someone else's folder, a results folder in use by
        another batch, or a bad or unreachable scheduler.
    BatchInterrupted
        On Ctrl-C, SIGTERM or SIGHUP, after stopping the workers; its
        ``summary`` says what was kept.
    """
    opt = options or BatchOptions()
    out, t0 = Path(out), time.perf_counter()
    _preflight(out, Path(root), Path(fixtures), opt)
    camp = campaign or discover(root, fixtures, exclude=out)
    references = _reference_inputs(camp, opt.evaluate)  # bad reference files stop the batch before it writes
    make_folder(out, "the results folder")
    work = run_task if evaluate is None else functools.partial(run_task, evaluate=evaluate)
    started_ns = time.time_ns()
    with batch_lock(out):
        clean_temporaries(out)
        todo, outcomes = _plan(camp, out, opt, references)
        _write_index(out, camp, fixtures, outcomes, "running")
        for o in outcomes.values() if on_outcome else ():
            on_outcome(o)
        workers = max(1, min(opt.n_workers, len(todo))) if todo else 1
        bar = _progress(len(todo), opt.progress, len(camp.captures) - len(todo))

        def done(o: Outcome) -> None:
            outcomes[o.rel] = o
            failed = sum(x.status == "failed" and not x.earlier for x in outcomes.values())
            bar.set_note(f"failed {failed}" if failed else "")
            bar.update(1)
            if on_outcome:
                on_outcome(o)

        try:
            signum = _execute(todo, opt, workers, done, work)
        finally:
            bar.close()
        clean_temporaries(out)  # left by workers stopped mid-write
        if signum is not None:  # results a stopped worker finished before this process heard of them
            outcomes.update({t.rel: o for t in todo if t.rel not in outcomes
                             and (o := _written_since(t, opt, started_ns)) is not None})
        summary = _summary(out, camp, todo, outcomes, opt.executor, opt.n_workers if opt.executor == "dask"
                           else workers, time.perf_counter() - t0, signum is not None)
        _write_index(out, camp, fixtures, outcomes, "finished" if signum is None else "interrupted")
    if signum is not None:
        raise BatchInterrupted(summary, signum) from None
    return summary


def _summary(out: Path, camp: Campaign, todo: Sequence[Task], outcomes: Mapping[str, Outcome], executor: str,
             workers: int, seconds: float, interrupted: bool) -> BatchSummary:
    return BatchSummary(
        results=out, outcomes=tuple(outcomes[str(c.rel)] for c in camp.captures if str(c.rel) in outcomes),
        seconds=seconds, workers=workers, executor=executor, ignored=tuple((str(p), why) for p, why in camp.ignored),
        pending=tuple(t.rel for t in todo if t.rel not in outcomes), interrupted=interrupted)


def _preflight(out: Path, root: Path, fixtures: Path, opt: BatchOptions) -> None:
    """Refuse a bad ``out`` or an unreachable scheduler, before anything is written."""
    _check_out(out, root, fixtures)
    if opt.executor == "dask" and opt.scheduler:
        from depthfix.campaign.cluster import check_scheduler, connect_scheduler

        check_scheduler(opt.scheduler)
        connect_scheduler(opt.scheduler).close()  # reachable, before anything is written


def _execute(todo: Sequence[Task], opt: BatchOptions, workers: int, done: Callable[[Outcome], None],
             work: Callable[[Task], Outcome]) -> int | None:
    """Run the tasks on the executor; ``None``, or the number of the signal that stopped them."""
    try:
        with termination_as_interrupt():
            if todo and opt.executor == "dask":
                from depthfix.campaign.cluster import run_dask

                run_dask(todo, opt.n_workers, opt.scheduler, done, work, record_lost)
            elif todo:
                _run_local(todo, workers, done, work)
    except KeyboardInterrupt as exc:
        return describe(exc).signum
    return None


def _progress(total: int, progress: ProgressLike, skipped: int) -> Bar:
    return progress_bar(progress if total else False, total, "evaluate" + (f" ({skipped} up to date)" if skipped
                                                                           else ""), "capture")


def _write_index(out: Path, camp: Campaign, fixtures: str | Path, outcomes: Mapping[str, Outcome], state: str) -> None:
    """``campaign.json``: every capture with its status (``pending`` until it is finished)."""
    captures = [{"capture": str(c.rel), "groups": dict(c.groups),
                 "status": outcomes[str(c.rel)].status if str(c.rel) in outcomes else "pending"}
                for c in camp.captures]
    atomic_write_json(out / INDEX_FILE, {
        "schema": INDEX_SCHEMA,
        "state": state,
        "root": str(Path(camp.root).resolve()),
        "fixtures": str(Path(fixtures).resolve()),
        "layout": list(camp.fields),
        "captures": captures,
        "ignored": [{"path": str(p), "reason": why} for p, why in camp.ignored],
        "counts": {s: sum(c["status"] == s for c in captures) for s in ("ok", "skipped", "failed", "pending")},
    })

