"""The worker core and the campaign's transport over it, with real processes: native crashes, kill -9 mid-item,
retries, Ctrl-C, and death with the parent (by the kernel, and by the lifeline alone)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from depthfix.campaign.workers import run_isolated
from depthfix.errors import DepthfixError, ParameterError
from depthfix.workerprocess import WorkerPool, WorkerSpec, describe_exit

WAIT_S = 60.0  # bound of the polling loops, not a timed assertion


def crashy(arg: tuple[str, str]) -> str:
    """A task that crashes its worker the way native code does, by name."""
    how, value = arg
    if how == "abort":
        os.abort()  # SIGABRT, as a failed assertion in C++ does
    if how == "segv":
        os.kill(os.getpid(), signal.SIGSEGV)
    if how == "exit":
        os._exit(3)
    if how == "raise":
        raise ValueError(f"bad value {value}")
    if how == "once":  # dies the first time only: a one-off kill from outside
        marker = Path(value)
        if not marker.exists():
            marker.write_text("died once", encoding="utf-8")
            os.kill(os.getpid(), signal.SIGKILL)
        return "survived"
    return value.upper()


def _run(items, workers):
    got, lost = {}, {}
    run_isolated(items, crashy, got.__setitem__, lost.__setitem__, workers=workers)
    return got, lost


@pytest.mark.parametrize(("how", "workers", "cause"), [
    ("abort", 1, "was killed by SIGABRT"),
    ("segv", 2, "was killed by SIGSEGV"),
    ("exit", 2, "exited with code 3"),
])
def test_a_crash_is_charged_to_its_task_alone(how, workers, cause):
    items = [(f"good{i}", ("ok", f"v{i}")) for i in range(5)]
    items.insert(2, ("bad", (how, "")))
    got, lost = _run(items, workers)
    assert got == {f"good{i}": f"V{i}" for i in range(5)}
    assert list(lost) == ["bad"]
    assert lost["bad"] == f"its worker process {cause} while evaluating it, twice (a crash in native code, or killed " \
                          "from outside)"


def test_a_one_off_kill_is_survived_and_an_exception_is_not_retried(tmp_path):
    marker = tmp_path / "died"
    got, lost = _run([("killed", ("once", str(marker))), ("raises", ("raise", "7")), ("fine", ("ok", "x"))], 2)
    assert got == {"killed": "survived", "fine": "X"} and marker.read_text(encoding="utf-8") == "died once"
    assert list(lost) == ["raises"] and lost["raises"].startswith("ValueError: bad value 7\n")


def test_describe_exit():
    assert describe_exit(-signal.SIGKILL) == "was killed by SIGKILL"
    assert describe_exit(0) == "exited with code 0" and describe_exit(None) == "vanished"


PARENT = """
import os, sys, time  # no __main__ guard: workers never re-run the caller's script
from depthfix.campaign.workers import run_isolated
print(os.getpid(), flush=True)
run_isolated([("a", 600), ("b", 600)], time.sleep, print, print, workers=2)
"""


def _children(pid: int) -> list[int]:
    return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text(encoding="utf-8").split()]


def alive(pid: int) -> bool:
    """Whether a process runs (a zombie, dead but not yet reaped, does not)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text(encoding="utf-8").rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_workers_die_with_their_parent(sig):
    proc = subprocess.Popen([sys.executable, "-c", PARENT], stdout=subprocess.PIPE, encoding="utf-8")
    assert proc.stdout is not None
    int(proc.stdout.readline())
    deadline = time.monotonic() + WAIT_S
    kids: list[int] = []
    while len(kids) < 2:  # two workers, and no other process (no multiprocessing resource tracker)
        assert time.monotonic() < deadline, kids
        kids = _children(proc.pid)
        time.sleep(0.05)
    cmdlines = [Path(f"/proc/{k}/cmdline").read_bytes() for k in kids]
    assert len(kids) == 2 and all(b"depthfix.workerprocess import serve" in c for c in cmdlines)
    os.kill(proc.pid, sig)  # the parent only, not its process group
    proc.wait(timeout=WAIT_S)
    while any(alive(k) for k in kids):
        assert time.monotonic() < deadline, [k for k in kids if alive(k)]
        time.sleep(0.05)


def hold(arg: tuple[str, str]) -> str:
    """Write this worker's pid to ``arg[1]`` and sleep (a long item, to be killed mid-way); or return at once."""
    how, value = arg
    if how == "hold":
        Path(value + ".tmp").write_text(str(os.getpid()), encoding="utf-8")
        os.replace(value + ".tmp", value)
        time.sleep(600)
    return value.upper()


def _pid_in(path: Path) -> int:
    deadline = time.monotonic() + WAIT_S
    while not path.exists():
        assert time.monotonic() < deadline, "the item never started"
        time.sleep(0.02)
    return int(path.read_text(encoding="utf-8"))


@pytest.mark.parametrize("attempts", [1, 2])
def test_kill_9_mid_item_charges_that_item_alone_and_the_rest_complete(tmp_path, attempts):
    pid_file = tmp_path / "pid"
    items = [(f"good{i}", ("ok", f"v{i}")) for i in range(6)]
    items.insert(1, ("held", ("hold", str(pid_file))))

    def killer() -> None:  # kills the worker that holds the item, each time it is run
        for _ in range(attempts):
            pid = _pid_in(pid_file)
            pid_file.unlink()  # the next run writes it again
            os.kill(pid, signal.SIGKILL)

    thread = threading.Thread(target=killer, daemon=True)
    thread.start()
    got, lost = {}, {}
    run_isolated(items, hold, got.__setitem__, lost.__setitem__, workers=2, attempts=attempts)
    thread.join(WAIT_S)
    assert got == {f"good{i}": f"V{i}" for i in range(6)}
    assert lost == {"held": "its worker process was killed by SIGKILL while evaluating it, "
                            f"{'once' if attempts == 1 else 'twice'} (a crash in native code, or killed from outside)"}


def test_a_worker_that_cannot_start_stops_the_pool_with_its_error():
    with pytest.raises(DepthfixError) as err:
        with WorkerPool([WorkerSpec(refuse_to_start, ("no such bundle",))]) as pool:
            pool.wait_ready(WAIT_S)
    assert (err.value.message, err.value.hint) == ("no such bundle", "check the path")  # as in this process


def refuse_to_start(message: str):
    raise DepthfixError(message, hint="check the path")


def test_pool_parameters_are_named():
    with pytest.raises(ParameterError, match="attempts = 0 must be a whole number, at least 1"):
        WorkerPool([WorkerSpec.of(hold)], attempts=0)
    with pytest.raises(ParameterError, match="specs"):
        WorkerPool([])


ORPHAN = """
import os, sys, time
from depthfix.workerprocess import watch_lifeline
r, w = os.pipe()
pid = os.fork()
if pid == 0:  # the child watches the lifeline alone: no prctl, no pid polling
    os.close(w)
    watch_lifeline(r)
    time.sleep(600)
    os._exit(0)
print(pid, flush=True)
time.sleep(600)
"""


def test_the_lifeline_alone_ends_a_worker_whose_parent_died():
    proc = subprocess.Popen([sys.executable, "-c", ORPHAN], stdout=subprocess.PIPE, encoding="utf-8")
    assert proc.stdout is not None
    child = int(proc.stdout.readline())
    assert alive(child)
    proc.kill()  # the parent's end of the pipe closes with it
    proc.wait(timeout=WAIT_S)
    deadline = time.monotonic() + WAIT_S
    while alive(child):  # reparented to init (or a subreaper), which reaps it
        assert time.monotonic() < deadline, "the orphan outlived its lifeline"
        time.sleep(0.05)


CTRL_C = """
import os, sys, time
from depthfix.campaign.workers import run_isolated
from depthfix.interrupts import termination_as_interrupt
print(os.getpid(), flush=True)
try:
    with termination_as_interrupt():
        run_isolated([(str(i), 600) for i in range(4)], time.sleep, print, print, workers=2)
except KeyboardInterrupt:
    sys.exit(130)
"""


@pytest.mark.parametrize("when", ["starting", "running"])
def test_ctrl_c_stops_the_parent_alone_which_stops_its_workers(when):
    proc = subprocess.Popen([sys.executable, "-c", CTRL_C], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            encoding="utf-8", start_new_session=True)
    assert proc.stdout is not None
    int(proc.stdout.readline())
    deadline = time.monotonic() + WAIT_S
    kids: list[int] = []
    while len(kids) < 2:
        assert time.monotonic() < deadline, kids
        kids = _children(proc.pid)
    while not all(b"depthfix.workerprocess" in _cmdline(k) and (when == "starting" or _ignores_sigint(k))
                  for k in kids):  # started: the workers run Python (their first instruction or a later one)
        assert time.monotonic() < deadline
        time.sleep(0.002)
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal does: the whole foreground group
    _, stderr = proc.communicate(timeout=WAIT_S)
    assert proc.returncode == 130 and stderr == ""  # no worker printed a KeyboardInterrupt
    while any(alive(k) for k in kids):
        assert time.monotonic() < deadline, [k for k in kids if alive(k)]
        time.sleep(0.05)


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


def _ignores_sigint(pid: int) -> bool:
    """Whether the process ignores SIGINT (its bit in SigIgn of /proc/PID/status)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text(encoding="utf-8")
    except OSError:
        return False
    ign = int(next(line.split()[1] for line in status.splitlines() if line.startswith("SigIgn:")), 16)
    return bool(ign & (1 << (signal.SIGINT - 1)))
