"""``depthfix live --workers auto``: two workers only when two cores are free, and the choice in summary.json."""

import json
import os

import pytest
from live_recordings import render_frames, write_sequence

from depthfix import load_bundle
from depthfix.cli import main
from depthfix.errors import DepthfixError
from depthfix.live import pool
from depthfix.live.pool import AUTO_FREE_CORES, choose_workers, free_cores

LOADAVG_STEP = 2.0  # /proc/loadavg is updated every 5 s: two reads a moment apart differ by one update at most


@pytest.mark.parametrize(("cores", "load", "workers"), [
    (2, 0.0, 2), (2, 2 - AUTO_FREE_CORES, 2),  # idle, or just enough free
    (2, 0.6, 1), (2, 7.0, 1),  # one core busy, or the shared machine this was measured on
    (1, 0.0, 1),  # one core: nothing to share it with
    (16, 3.0, 2),  # many cores free: still two (one process already keeps pace with a camera)
])
def test_auto_starts_two_workers_only_when_two_cores_are_free(cores, load, workers):
    choice = choose_workers("auto", cores=cores, load=load)
    assert choice.workers == workers
    assert choice.reason.startswith("auto: ") and f"load average {load:.2f}" in choice.reason


def test_a_number_is_taken_as_given_and_anything_else_is_refused():
    assert choose_workers(3, cores=1, load=9.0) == pool.WorkerChoice(3, "--workers 3")
    for bad in (0, 65, "two", True, 1.5):
        with pytest.raises(DepthfixError, match="must be auto or a whole number from 1 to 64"):
            choose_workers(bad)


def test_the_free_cores_are_this_process_s_cores_less_the_load_average():
    with open("/proc/loadavg", encoding="ascii") as fh:  # read independently of os.getloadavg
        load = float(fh.read().split()[0])
    cores, got, free = free_cores()
    assert cores == len(os.sched_getaffinity(0))
    assert abs(got - load) <= LOADAVG_STEP and free == max(0.0, cores - got)


@pytest.fixture(scope="module")
def frames(tmp_path_factory, vertical_cylinders_bundle):
    bundle = load_bundle(vertical_cylinders_bundle)
    return write_sequence(tmp_path_factory.mktemp("choice") / "seq", bundle, render_frames(bundle, 2))


def test_the_summary_records_the_worker_count_and_why(frames, vertical_cylinders_bundle, tmp_path, monkeypatch,
                                                      capsys):
    monkeypatch.setattr(pool, "free_cores", lambda cores=None, load=None: (2, 1.25, 0.75))  # a shared machine
    out = tmp_path / "auto"
    assert main(["live", str(frames), "--fixture", str(vertical_cylinders_bundle), "--out", str(out)]) == 0
    opts = json.loads((out / "summary.json").read_text(encoding="utf-8"))["options"]
    assert opts["workers"] == 1
    assert opts["workers_reason"] == ("auto: one process (2 cores, load average 1.25: 0.8 free; two workers need "
                                      f"{AUTO_FREE_CORES} free)")
    out = tmp_path / "one"
    assert main(["live", str(frames), "--fixture", str(vertical_cylinders_bundle), "--out", str(out),
                 "--workers", "1"]) == 0
    opts = json.loads((out / "summary.json").read_text(encoding="utf-8"))["options"]
    assert (opts["workers"], opts["workers_reason"]) == (1, "--workers 1")
    capsys.readouterr()
    with pytest.raises(SystemExit) as stop:  # argparse's refusal: usage, then one line naming the flag
        main(["live", str(frames), "--fixture", str(vertical_cylinders_bundle), "--workers", "0"])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert "argument --workers: 0 is not from 1 to 64" in err and "Traceback" not in err
