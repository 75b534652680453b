"""Ctrl-C, SIGTERM and SIGHUP at any moment: held while a module imports, named, and nothing half-written; and
what ``live`` says it wrote when it is stopped before its first frame (issue 18, items 6 and 7)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from live_recordings import render_frames, write_sequence
from signal_masks import catches

from depthfix import load_bundle
from depthfix.cli import main
from depthfix.interrupts import Interrupted, termination_as_interrupt

CLI = Path(sys.executable).with_name("depthfix")
WAIT_S = 120.0  # a generous bound on a loaded 2-core machine; nothing is asserted about how long it takes

# A module that, like trimesh, catches BaseException while it imports: a KeyboardInterrupt raised inside it is lost.
SWALLOWING = '''
import os, signal, time
swallowed = []
try:
    os.kill(os.getpid(), signal.{sig})
    for _ in range(200):
        time.sleep(0.001)  # bytecode runs: Python's handler is called here
except BaseException as exc:
    swallowed.append(type(exc).__name__)
finished = True
'''


def _import_fresh(tmp_path: Path, name: str, sig: str):
    (tmp_path / f"{name}.py").write_text(SWALLOWING.format(sig=sig), encoding="utf-8")
    sys.path.insert(0, str(tmp_path))
    try:
        __import__(name)
    finally:
        sys.path.remove(str(tmp_path))
    return sys.modules.pop(name)


def _spin():
    """Run bytecode until a held signal is delivered (it is offered again every few ms)."""
    for _ in range(20000):
        time.sleep(0.001)


@pytest.mark.parametrize(("sig", "reason", "code"), [("SIGINT", "interrupted", 130), ("SIGTERM", "terminated", 143),
                                                     ("SIGHUP", "hung up", 129)])
def test_a_signal_during_an_import_is_held_until_the_import_returns(tmp_path, sig, reason, code):
    with termination_as_interrupt(), pytest.raises(Interrupted) as info:
        module = _import_fresh(tmp_path, f"swallowing_{sig.lower()}", sig)
        _spin()
    assert module.swallowed == [] and module.finished  # the import ran to its end, untouched
    assert (info.value.reason, info.value.exit_code) == (reason, code)


def test_without_the_hold_the_module_swallows_ctrl_c(tmp_path):
    """The oracle of the test above: Python's own handler raises inside the import, and trimesh-like code eats it."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        module = _import_fresh(tmp_path, "swallowing_default", "SIGINT")
    finally:
        signal.signal(signal.SIGINT, previous)
    assert module.swallowed == ["KeyboardInterrupt"]


def test_outside_an_import_the_signal_is_raised_where_it_lands():
    with termination_as_interrupt(), pytest.raises(Interrupted) as info:
        os.kill(os.getpid(), signal.SIGTERM)
        _spin()
    assert info.value.reason == "terminated" and info.value.cause == "SIGTERM"
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # restored


@pytest.mark.parametrize(("outcome", "sig", "code", "line"), [("[2]", "SIGINT", 2, ""), ("[0]", "SIGTERM", 0, ""),
                                                             ("[]", "SIGHUP", 129, "hung up\n"),
                                                             ("[]", "SIGINT", 130, "interrupted\n")])
def test_a_signal_once_the_command_has_ended_keeps_its_exit_code(outcome, sig, code, line):
    """The CLI's process after its command: a signal while the interpreter shuts down changes nothing. Before the
    command's outcome is known (``[]``: the moment before its own handlers are in place) it was stopped, and says so
    in the one line the CLI prints (before: exit 130 and no line, 1 in 25-40 Ctrl-Cs at the CLI's first moment)."""
    script = ("import os, signal, time\nfrom depthfix.interrupts import exit_on_signal\n"
              f"exit_on_signal({outcome})\nos.kill(os.getpid(), signal.{sig})\ntime.sleep(30)\nos._exit(99)\n")
    p = subprocess.run([sys.executable, "-c", script], capture_output=True, encoding="utf-8", timeout=WAIT_S)
    assert (p.returncode, p.stderr) == (code, line)


# --- real processes, signalled at several moments of their first second -------------------------------------------


def _signal_after(argv: list[str], delay_s: float, sig: int = signal.SIGINT) -> tuple[int, str]:
    """Start ``depthfix ARGV``, wait until its handlers are in place, then ``delay_s`` more, and signal it."""
    proc = subprocess.Popen([str(CLI), *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE, encoding="utf-8",
                            env={**os.environ, "CI": "1"})
    deadline = time.monotonic() + WAIT_S
    # until depthfix's handlers are in place: Python alone leaves SIGTERM at its default
    while proc.poll() is None and not catches(proc.pid, signal.SIGTERM):
        assert time.monotonic() < deadline
        time.sleep(0.001)
    time.sleep(delay_s)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=WAIT_S)
    return proc.returncode, err


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


@pytest.fixture(scope="module")
def sequence(tmp_path_factory, vertical_cylinders_bundle):
    bundle = load_bundle(vertical_cylinders_bundle)
    return write_sequence(tmp_path_factory.mktemp("signals") / "seq", bundle, render_frames(bundle, 3))


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="reads the signal mask from /proc")
@pytest.mark.parametrize("delay_s", [0.0, 0.1, 0.3, 0.6, 1.0])
def test_ctrl_c_in_the_first_second_of_evaluate_is_interrupted(sequence, vertical_cylinders_bundle, tmp_path,
                                                               delay_s):
    """Before: tracebacks (KeyboardInterrupt in numpy's import, death by signal) up to 0.3 s, and from 0.45 s the
    Ctrl-C was lost in trimesh's import and evaluate ran to its end, exit 0."""
    out = tmp_path / "r"
    code, err = _signal_after(["evaluate", str(sequence), "--fixture", str(vertical_cylinders_bundle),
                               "--out", str(out)], delay_s)
    assert "Traceback" not in err, err
    if code == 0:  # finished before the signal (a fast machine): then the result is whole
        assert json.loads((out / "result.json").read_text(encoding="utf-8"))["schema"].startswith("depthfix.result")
    else:  # one line says so; before it only the progress lines of the frames evaluated so far
        *progress, last = err.splitlines()
        assert (code, last) == (130, "interrupted") and all(x.startswith("evaluate: ") for x in progress), err
        assert not out.exists()
    assert _leftovers(tmp_path) == []


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="reads the signal mask from /proc")
@pytest.mark.parametrize(("delay_s", "sig"), [(0.0, signal.SIGINT), (0.3, signal.SIGINT), (1.0, signal.SIGINT),
                                              (0.3, signal.SIGTERM), (0.6, signal.SIGHUP)])
def test_a_signal_while_live_starts_is_one_line_and_writes_nothing(sequence, vertical_cylinders_bundle, tmp_path,
                                                                  delay_s, sig):
    out, rec = tmp_path / "o", tmp_path / "rec"
    code, err = _signal_after(["live", str(sequence), "--fixture", str(vertical_cylinders_bundle), "--out", str(out),
                               "--record", str(rec)], delay_s, sig)
    assert "Traceback" not in err, err
    name = {signal.SIGINT: "Ctrl-C", signal.SIGTERM: "SIGTERM", signal.SIGHUP: "SIGHUP"}[sig]
    if out.exists():  # the loop had begun (or ended): what it says it wrote exists, and is whole
        summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
        assert len((out / "live.jsonl").read_text(encoding="utf-8").splitlines()) == summary["frames"]
        if summary["ended"] != "end of the recording":
            assert err.splitlines()[-1].startswith(f"stopped by {name}; wrote {out / 'live.jsonl'}")
            assert (f", {rec}" in err) == rec.exists()
    else:
        assert err == {signal.SIGINT: "interrupted\n", signal.SIGTERM: "terminated\n",
                       signal.SIGHUP: "hung up\n"}[sig], err
        assert code == 128 + sig and not rec.exists()
    assert _leftovers(tmp_path) == []


# --- live stopped before its first frame (item 7) ------------------------------------------------------------------


@pytest.mark.parametrize(("sig", "code", "ended"), [(signal.SIGINT, 0, "interrupted (Ctrl-C)"),
                                                    (signal.SIGTERM, 143, "terminated (SIGTERM)")])
@pytest.mark.parametrize("workers", ["1", "2"])
def test_live_stopped_before_its_first_frame_says_only_what_it_wrote(sequence, vertical_cylinders_bundle, tmp_path,
                                                                     capsys, monkeypatch, sig, code, ended, workers):
    """The signal lands as the frames would start (the pool started, the feed not yet): the outputs are open."""
    from depthfix.live.feed import FrameFeed

    def stopped(*args, **kwargs):
        raise Interrupted(sig)

    monkeypatch.setattr(FrameFeed, "start", stopped)
    if workers == "2":  # the signal comes while the worker processes start
        import depthfix.live.pool as pool

        monkeypatch.setattr(pool, "EvaluatorPool", stopped)
    out, rec = tmp_path / "o", tmp_path / "rec"
    assert main(["live", str(sequence), "--fixture", str(vertical_cylinders_bundle), "--out", str(out),
                 "--record", str(rec), "--workers", workers]) == code
    err = capsys.readouterr().err
    cause = "Ctrl-C" if sig == signal.SIGINT else "SIGTERM"
    assert err == (f"stopped by {cause}; wrote {out / 'live.jsonl'}, {out / 'summary.json'}; no frame was taken: "
                   f"{rec} not written\n")
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert (summary["frames"], summary["ended"], summary["interrupted"]) == (0, ended, True)
    assert (out / "live.jsonl").read_text(encoding="utf-8") == ""
    assert not rec.exists() and _leftovers(tmp_path) == []


@pytest.mark.parametrize("failing", ["record", "rerun"])
def test_a_sink_that_cannot_start_leaves_no_temporary_of_the_others(sequence, vertical_cylinders_bundle, tmp_path,
                                                                    failing):
    """The issue's --rerun-save case left --out's ``.o.PID.*.tmp``: every sink started is closed unwritten."""
    from depthfix.live.loop import Sink, run_live
    from depthfix.live.records import OutSink, RecordSink
    from depthfix.sources.registry import open_recording

    class Failing(Sink):
        def start(self, context):
            raise Interrupted(signal.SIGINT) if failing == "record" else RuntimeError("the SDK could not open it")

    sinks = [OutSink(tmp_path / "o"), RecordSink(tmp_path / "rec"), Failing()]
    with open_recording(sequence) as source, pytest.raises((Interrupted, RuntimeError)):
        list(run_live(source, vertical_cylinders_bundle, sinks=sinks))
    assert sorted(p.name for p in tmp_path.iterdir()) == []


@pytest.fixture(scope="module")
def long_sequence(tmp_path_factory, vertical_cylinders_bundle):
    """60 frames (three rendered ones in turn): the frames' second half in a forked child, for a second or more."""
    bundle = load_bundle(vertical_cylinders_bundle)
    return write_sequence(tmp_path_factory.mktemp("signals-long") / "seq", bundle, render_frames(bundle, 3) * 20)


def _children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (from /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:  # gone meanwhile
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the frames' child is forked on Linux only")
@pytest.mark.parametrize(("sig", "code", "last"), [(signal.SIGINT, 130, "interrupted"),
                                                   (signal.SIGTERM, 143, "terminated")])
def test_a_signal_while_a_forked_child_evaluates_frames_ends_both(long_sequence, vertical_cylinders_bundle, tmp_path,
                                                                  sig, code, last):
    out = tmp_path / "r"
    proc = subprocess.Popen([str(CLI), "evaluate", str(long_sequence), "--fixture", str(vertical_cylinders_bundle),
                             "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, encoding="utf-8",
                            env={**os.environ, "CI": "1"})
    lines = [proc.stderr.readline()]  # the first progress line: a few frames done, the child forked after the first
    children = _children(proc.pid)
    proc.send_signal(sig)
    _, rest = proc.communicate(timeout=WAIT_S)
    err = lines[0] + rest
    assert lines[0].startswith("evaluate: "), err
    assert children, "no forked child was running"
    *progress, final = err.splitlines()
    assert (proc.returncode, final) == (code, last) and all(x.startswith("evaluate: ") for x in progress), err
    assert not out.exists() and _leftovers(tmp_path) == []
    assert [c for c in children if Path(f"/proc/{c}").exists()] == []  # killed and reaped by the parent
