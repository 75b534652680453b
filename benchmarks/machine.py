"""Describe the machine a benchmark ran on (printed at the top of every benchmark), and time a call."""

from __future__ import annotations

import atexit
import os
import platform
import shutil
import statistics
import tempfile
import time
from collections.abc import Callable, Mapping
from pathlib import Path

__all__ = ["alternated", "cached_bytecode", "describe_machine", "scratch", "timed", "tree_env"]


def describe_machine() -> str:
    """One line: CPU model, cores, memory, Python, OS and the load average (1, 5, 15 min)."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    mem = ""
    try:
        pages, size = os.sysconf("SC_PHYS_PAGES"), os.sysconf("SC_PAGE_SIZE")
        mem = f", {pages * size / 2**30:.0f} GiB"
    except (ValueError, OSError):
        pass
    load = ""
    try:
        load = "; load average {:.1f} {:.1f} {:.1f}".format(*os.getloadavg())  # wall times grow with it
    except (AttributeError, OSError):
        pass
    return (f"machine: {cpu}, {os.cpu_count()} cores{mem}; Python {platform.python_version()}; "
            f"{platform.system()} {platform.release()}{load}")


def cached_bytecode() -> str:
    """Let the Python processes a benchmark starts keep their bytecode, as an installed depthfix's do; say where.

    A child compiles every module it imports, in every run, where
    ``PYTHONDONTWRITEBYTECODE`` is set (some machines set it for every
    process) and the modules have no cache beside them or under
    ``PYTHONPYCACHEPREFIX``: a depthfix source tree, or a prefix folder that
    holds none. That is seconds more a process (about 2 s for one that
    imports Dask), which a user's installed depthfix does not pay. This
    points ``PYTHONPYCACHEPREFIX`` at one folder kept between benchmarks
    (``DEPTHFIX_BENCH_BYTECODE``, by default ``depthfix-bench-bytecode`` in
    the temporary folder) and lets the children write it, so that only the
    first start compiles. Call it before any child starts: children inherit
    this process's environment.

    Returns
    -------
    str
        One line for the benchmark's printout.
    """
    folder = Path(os.environ.get("DEPTHFIX_BENCH_BYTECODE") or Path(tempfile.gettempdir()) / "depthfix-bench-bytecode")
    os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
    os.environ["PYTHONPYCACHEPREFIX"] = str(folder)
    return f"bytecode: the processes started here cache it in {folder} (PYTHONPYCACHEPREFIX)"


def scratch(prefix: str, keep: str | os.PathLike[str] | None = None) -> Path:
    """A folder for a benchmark's bundles, captures and results: ``keep``, or a new one removed at exit.

    A benchmark writes hundreds of megabytes (``live.py`` about 500 MB, a
    900-frame sequence 1.4 GB). A temporary folder left behind by each run
    fills the disk over a day of runs, and then an install on the same disk
    fails. The new folder is removed when the interpreter exits, after an
    exception or a Ctrl-C too; only a killed process leaves it.

    Parameters
    ----------
    prefix : str
        Start of the new folder's name, such as ``"depthfix-live-"``.
    keep : str or os.PathLike or None
        A folder to use and keep (created if missing), as ``--keep DIR`` gives.

    Returns
    -------
    pathlib.Path
        The folder.
    """
    if keep:  # a path given (an empty --keep is none)
        Path(keep).mkdir(parents=True, exist_ok=True)
        return Path(keep)
    folder = Path(tempfile.mkdtemp(prefix=prefix))
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    return folder


def alternated(calls: Mapping[str, Callable[[], object]], runs: int) -> dict[str, tuple[float, float]]:
    """``{name: (median wall s, median CPU s)}`` of each call over ``runs`` rounds, the calls taking turns.

    Each call runs once first as a warm-up; then every round runs each call
    once, in order, so that a before/after comparison sees the same load.
    """
    for fn in calls.values():
        fn()
    times: dict[str, tuple[list[float], list[float]]] = {k: ([], []) for k in calls}
    for _ in range(runs):
        for name, fn in calls.items():
            w, c = time.perf_counter(), time.process_time()
            fn()
            times[name][0].append(time.perf_counter() - w)
            times[name][1].append(time.process_time() - c)
    return {k: (statistics.median(w), statistics.median(c)) for k, (w, c) in times.items()}


def timed(fn: Callable[[], object], runs: int) -> tuple[float, float]:
    """Median wall and CPU seconds of ``fn()`` over ``runs`` calls (after one warm-up)."""
    return alternated({"": fn}, runs)[""]


def tree_env(src: str | os.PathLike[str], env: Mapping[str, str] | None = None) -> dict[str, str]:
    """An environment whose Python processes import depthfix from the source tree ``src``.

    ``DEPTHFIX_SRC=src`` and ``benchmarks/srctree`` (its ``sitecustomize``) first on ``PYTHONPATH``,
    over ``env`` (default: this process's environment): works with any install of depthfix.
    """
    base = dict(os.environ if env is None else env)
    hook = str(Path(__file__).resolve().parent / "srctree")
    path = [hook, *filter(None, base.get("PYTHONPATH", "").split(os.pathsep))]
    return {**base, "DEPTHFIX_SRC": str(Path(src).resolve()), "PYTHONPATH": os.pathsep.join(path)}
