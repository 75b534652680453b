"""The Dask executor (LocalCluster, 2 workers) gives the same results as the local one."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from depthfix.campaign.batch import BatchOptions, evaluate_batch
from depthfix.errors import DepthfixError

SAME = 1e-12  # the same computation on the same inputs: equal to rounding
WAIT_S = 120.0  # bound of the polling loops, not a timed assertion


@pytest.mark.slow
def test_dask_matches_local(small_campaign: tuple[Path, Path], tmp_path: Path, json_leaves) -> None:
    root, fixtures = small_campaign
    local = evaluate_batch(root, fixtures, tmp_path / "local", BatchOptions(workers=2, progress=False))
    dask = evaluate_batch(root, fixtures, tmp_path / "dask", BatchOptions(workers=2, executor="dask",
                                                                          progress=False))
    assert local.count("ok") == dask.count("ok") == 4 and dask.executor == "dask" and dask.workers == 2
    for o in local.outcomes:
        a = json.loads((tmp_path / "local" / o.rel / "result.json").read_text(encoding="utf-8"))
        b = json.loads((tmp_path / "dask" / o.rel / "result.json").read_text(encoding="utf-8"))
        for section in ("metrics", "registration", "crop", "inputs", "parameters", "campaign"):
            fa, fb = json_leaves(a[section]), json_leaves(b[section])
            assert fa.keys() == fb.keys()
            for key, va in fa.items():
                if isinstance(va, float):
                    np.testing.assert_allclose(fb[key], va, rtol=0, atol=SAME, err_msg=key)
                else:
                    assert fb[key] == va, key
        ply_a = (tmp_path / "local" / o.rel / "errors.ply").read_bytes()
        assert (tmp_path / "dask" / o.rel / "errors.ply").read_bytes() == ply_a
    again = evaluate_batch(root, fixtures, tmp_path / "dask", BatchOptions(workers=2, executor="dask",
                                                                           progress=False))
    assert again.count("skipped") == 4  # resuming works the same on Dask


def poisoned(task):
    """Evaluate normally, except that the capture whose sample is ``poison-segv`` crashes its worker natively."""
    from depthfix.campaign.task import evaluate_task

    if task.capture.groups["sample"] == "poison-segv":
        os.kill(os.getpid(), signal.SIGSEGV)
    evaluate_task(task)


@pytest.mark.slow
def test_dask_chunks_write_the_local_bytes_and_a_crash_is_charged_to_its_capture_alone(
        small_campaign: tuple[Path, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import depthfix.campaign.cluster as cluster

    root = tmp_path / "campaign"
    shutil.copytree(small_campaign[0], root)
    shutil.copytree(root / "D415" / "angled-plates" / "000", root / "D415" / "angled-plates" / "poison-segv")
    fixtures = small_campaign[1]
    monkeypatch.setattr(cluster, "CHUNKS_PER_WORKER", 1)  # 5 captures on 2 workers: chunks of 3 and 2
    assert cluster.chunk_size(5, 2) == 3
    local = evaluate_batch(root, fixtures, tmp_path / "local", BatchOptions(workers=2, progress=False),
                           evaluate=poisoned)
    dask = evaluate_batch(root, fixtures, tmp_path / "dask", BatchOptions(workers=2, executor="dask",
                                                                          progress=False), evaluate=poisoned)
    bad = "D415/angled-plates/poison-segv"
    for s in (local, dask):
        assert (s.count("ok"), s.count("failed")) == (4, 1) and s.failed[0].rel == bad
    assert dask.failed[0].message.startswith("the Dask task failed: KilledWorker")
    err = json.loads((tmp_path / "dask" / bad / "error.json").read_text(encoding="utf-8"))
    assert err["error"]["kind"] == "worker"
    for o in local.outcomes:
        if o.status == "ok":  # the same evaluation, the same bytes, whichever executor ran it
            for name in ("result.json", "errors.ply"):
                assert (tmp_path / "dask" / o.rel / name).read_bytes() == (tmp_path / "local" / o.rel / name
                                                                           ).read_bytes(), (o.rel, name)


def test_a_chunk_is_a_few_captures_a_worker_and_each_capture_comes_back_alone() -> None:
    from depthfix.campaign.cluster import CHUNK_MAX, CHUNKS_PER_WORKER, chunk_size, run_chunk

    assert chunk_size(120, 2) == -(-120 // (2 * CHUNKS_PER_WORKER))  # 15: 8 chunks for 2 workers
    assert chunk_size(1, 4) == 1 and chunk_size(10**6, 1) == CHUNK_MAX
    sizes = [chunk_size(n, w) for n in range(1, 300) for w in (1, 2, 3, 8)]
    assert min(sizes) == 1 and max(sizes) == CHUNK_MAX
    assert run_chunk(str.upper, ["a", "b", "c"]) == ["A", "B", "C"]


def test_dask_options() -> None:
    with pytest.raises(DepthfixError, match="--scheduler needs --executor dask"):
        BatchOptions(scheduler="tcp://127.0.0.1:8786")
    with pytest.raises(DepthfixError, match="--executor 'ray' is unknown"):
        BatchOptions(executor="ray")


def test_unreachable_scheduler(small_campaign: tuple[Path, Path], tmp_path: Path,
                               monkeypatch: pytest.MonkeyPatch) -> None:
    import depthfix.campaign.cluster as cluster

    monkeypatch.setattr(cluster, "DASK_CONNECT_TIMEOUT_S", 1.0)
    root, fixtures = small_campaign
    with pytest.raises(DepthfixError, match="cannot reach the Dask scheduler"):
        evaluate_batch(root, fixtures, tmp_path / "r", BatchOptions(executor="dask", scheduler="tcp://127.0.0.1:9",
                                                                    progress=False))


@pytest.mark.parametrize(("address", "why"), [
    ("not a url", "Invalid url scheme"),
    ("tcp://host:notaport", "invalid literal"),
    ("http://10.0.0.5:8786", "unknown scheme 'http'"),
    ("tcp://127.0.0.1:99999", "port 99999 is not 1 to 65535"),
])
def test_malformed_scheduler_is_one_error_line_before_anything_runs(small_campaign: tuple[Path, Path],
                                                                     tmp_path: Path, address: str, why: str) -> None:
    root, fixtures = small_campaign
    p = subprocess.run([sys.executable, "-m", "depthfix.cli", "evaluate-batch", str(root), "--fixtures",
                        str(fixtures), "--out", str(tmp_path / "r"), "--executor", "dask", "--scheduler", address],
                       capture_output=True, encoding="utf-8", check=False)
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    lines = p.stderr.strip().splitlines()
    assert lines[0].startswith(f"error: --scheduler {address!r} is not a Dask scheduler address") and why in lines[0]
    assert lines[1].startswith("  hint:") and len(lines) == 2
    assert not (tmp_path / "r").exists()  # refused before the results folder was made


def worker_settings(task):
    """Record, in the capture's result folder, what the Dask worker that runs it was started with."""
    import dask

    task.out.mkdir(parents=True, exist_ok=True)
    (task.out / "worker.json").write_text(json.dumps({
        "MALLOC_TRIM_THRESHOLD_": os.environ.get("MALLOC_TRIM_THRESHOLD_"),
        "profile": dask.config.get("distributed.worker.profile.enabled"),
        "pid": os.getpid(), "parent": Path(f"/proc/{os.getppid()}/cmdline").read_bytes().decode("utf-8", "replace")
        if sys.platform == "linux" else None}), encoding="utf-8")


@pytest.mark.slow
def test_the_batch_s_own_cluster_runs_its_workers_as_local_ones_run(small_campaign: tuple[Path, Path],
                                                                     tmp_path: Path) -> None:
    # Dask's default MALLOC_TRIM_THRESHOLD_ turns off glibc's dynamic mmap threshold (2.5x the system CPU of an
    # evaluation); the worker inherits this process's environment instead, as a local worker does
    root, fixtures = small_campaign
    ours = os.environ.get("MALLOC_TRIM_THRESHOLD_")  # before: Dask's nanny writes its settings into this process
    s = evaluate_batch(root, fixtures, tmp_path / "out", BatchOptions(workers=2, executor="dask", progress=False),
                       evaluate=worker_settings)
    assert s.count("ok") == 4
    seen = [json.loads(p.read_text(encoding="utf-8")) for p in (tmp_path / "out").rglob("worker.json")]
    assert len(seen) == 4 and all(w["pid"] != os.getpid() for w in seen)  # in worker processes
    if sys.platform == "linux":  # forked from multiprocessing's server process (Dask imported once), not spawned
        assert all("multiprocessing.forkserver" in w["parent"] for w in seen), seen
    assert {(w["MALLOC_TRIM_THRESHOLD_"], w["profile"]) for w in seen} == {(ours, False)}
    assert os.environ.get("MALLOC_TRIM_THRESHOLD_") == ours


def _in_session(sid: int) -> list[int]:
    """The live processes of session ``sid`` (Linux: ``/proc/PID/stat``'s sixth field; zombies excluded)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text(encoding="utf-8").rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[3]) == sid and fields[0] != "Z":
            found.append(int(stat.parent.name))
    return found


@pytest.mark.slow
@pytest.mark.skipif(sys.platform != "linux", reason="reads the session's processes from /proc")
def test_a_terminal_s_ctrl_c_stops_a_dask_batch_with_no_traceback_and_no_process_left(
        small_campaign: tuple[Path, Path], tmp_path: Path) -> None:
    root = tmp_path / "campaign"
    shutil.copytree(small_campaign[0], root)
    for cap in [p for p in root.glob("*/*/*") if p.is_dir()]:  # 4 captures -> 24: the batch outlasts the signal
        for k in range(5):
            shutil.copytree(cap, cap.parent / f"copy{k}-{cap.name}")
    out = tmp_path / "results"
    proc = subprocess.Popen([sys.executable, "-m", "depthfix.cli", "evaluate-batch", str(root), "--fixtures",
                             str(small_campaign[1]), "--out", str(out), "--workers", "2", "--executor", "dask",
                             "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, encoding="utf-8",
                            start_new_session=True)
    deadline = time.monotonic() + WAIT_S
    while not [p for p in out.glob("*/*/*/result.json")  # not yet renamed into place: a ".NAME.PID.tmp" folder
               if not any(s.startswith(".") for s in p.relative_to(out).parts)]:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no result appeared"
        time.sleep(0.02)
    assert len(_in_session(proc.pid)) >= 4  # the batch, the forkserver and the two Dask workers at least
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal does: the whole foreground group
    _, stderr = proc.communicate(timeout=WAIT_S)
    assert proc.returncode == 130 and "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr
    assert stderr.rstrip().endswith("interrupted") and "captures not evaluated" in stderr, stderr
    while _in_session(proc.pid):  # the server and its workers end with the batch
        assert time.monotonic() < deadline, _in_session(proc.pid)
        time.sleep(0.05)
