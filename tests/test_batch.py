"""evaluate-batch: discovery (links, odd names, sequences), resuming, failures and crashes charged to their capture
alone, outputs that keep users' files, and stopping by Ctrl-C, SIGTERM and SIGKILL."""

from __future__ import annotations

import csv
import io
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from test_workers import alive

from depthfix.campaign.batch import BatchOptions, evaluate_batch
from depthfix.campaign.discovery import discover
from depthfix.campaign.results import load_records
from depthfix.campaign.resume import LOCK_FILE
from depthfix.errors import DepthfixError
from depthfix.evaluator import EvaluateOptions

CAPTURES = ("D415/angled-plates/000", "D415/angled-plates/001", "D415/vertical-cylinders/000",
            "D415/vertical-cylinders/001")
WAIT_S = 120.0  # bound of the polling loops, not a timed assertion


def _copy(small_campaign: tuple[Path, Path], tmp_path: Path) -> Path:
    root = tmp_path / "campaign"
    shutil.copytree(small_campaign[0], root)
    return root


def _mtimes(out: Path) -> dict[str, int]:
    return {c: (out / c / "result.json").stat().st_mtime_ns for c in CAPTURES}


def _opts(**kw) -> BatchOptions:
    return BatchOptions(workers=1, progress=False, **kw)


def _check_results(out: Path, expected: int) -> None:
    """Every visible result folder is complete and readable; no temporaries remain."""
    recs = load_records(out)
    assert len(recs) == expected and all(r.ok for r in recs)
    for r in recs:
        data = json.loads((r.folder / "result.json").read_text(encoding="utf-8"))
        assert data["schema"] == "depthfix.result/3" and data["metrics"]["totals"]["points"] > 1000
        assert (r.folder / "errors.ply").stat().st_size > 1000
    assert not [p for p in out.rglob(".*") if p.name not in ("campaign.json", ".depthfix.json")]


def test_discover_layout(small_campaign: tuple[Path, Path], tmp_path: Path) -> None:
    root, fixtures = small_campaign
    camp = discover(root, fixtures)
    assert [str(c.rel) for c in camp.captures] == list(CAPTURES)
    assert camp.captures[0].groups == {"camera": "D415", "fixture": "angled-plates", "sample": "000"}
    assert camp.captures[0].bundle == fixtures / "angled-plates"
    with pytest.raises(DepthfixError, match="no captures found"):
        discover(tmp_path, fixtures)
    with pytest.raises(DepthfixError, match="does not fit its layout") as exc:
        discover(root / "D415", fixtures)
    assert any("2 folder levels but the layout" in p for p in exc.value.problems)
    other = tmp_path / "other"
    shutil.copytree(root / "D415", other / "610mm" / "D415")
    (other / "campaign.toml").write_text('layout = "{distance}/{camera}/{fixture}/{sample}"\n'
                                         '[groups]\nsite = "lab"\n', encoding="utf-8")
    camp = discover(other, fixtures)
    assert camp.fields == ("distance", "camera", "fixture", "sample")
    assert camp.captures[0].groups == {"site": "lab", "distance": "610mm", "camera": "D415",
                                       "fixture": "angled-plates", "sample": "000"}
    (other / "campaign.toml").write_text('layout = "{camera}/{fixture}/{sample}"\n', encoding="utf-8")
    with pytest.raises(DepthfixError, match="does not fit"):
        discover(other, fixtures)
    with pytest.raises(DepthfixError, match="no bundle"):
        discover(root, tmp_path)


def test_resumable_and_changed_capture(small_campaign: tuple[Path, Path], tmp_path: Path) -> None:
    root = _copy(small_campaign, tmp_path)
    fixtures, out = small_campaign[1], tmp_path / "results"
    first = evaluate_batch(root, fixtures, out, _opts())
    assert (first.count("ok"), first.count("skipped"), first.count("failed")) == (4, 0, 0)
    _check_results(out, 4)
    before = _mtimes(out)
    second = evaluate_batch(root, fixtures, out, _opts())
    assert (second.count("ok"), second.count("skipped"), second.count("failed")) == (0, 4, 0)
    assert _mtimes(out) == before
    # change one capture: one depth pixel inside the pattern
    depth_path = root / CAPTURES[2] / "depth.png"
    depth = cv2.imread(str(depth_path), cv2.IMREAD_UNCHANGED)
    v, u = np.argwhere(depth > 0)[len(np.argwhere(depth > 0)) // 2]
    depth[v, u] += 7
    cv2.imwrite(str(depth_path), depth)
    third = evaluate_batch(root, fixtures, out, _opts())
    assert [o.rel for o in third.outcomes if o.status == "ok"] == [CAPTURES[2]]
    assert third.count("skipped") == 3
    after = _mtimes(out)
    assert [c for c in CAPTURES if after[c] != before[c]] == [CAPTURES[2]]
    data = json.loads((out / CAPTURES[2] / "result.json").read_text(encoding="utf-8"))
    assert data["campaign"]["groups"] == {"camera": "D415", "fixture": "vertical-cylinders", "sample": "000"}
    assert data["inputs"]["depth.png"]["path"] == str(depth_path.resolve())
    # other parameters make every result stale
    fourth = evaluate_batch(root, fixtures, out, _opts(evaluate=EvaluateOptions(tolerance_mm=1.5)))
    assert fourth.count("ok") == 4
    data = json.loads((out / CAPTURES[0] / "result.json").read_text(encoding="utf-8"))
    assert data["parameters"]["tolerance_mm"] == 1.5


def test_failed_capture_recorded(small_campaign: tuple[Path, Path], tmp_path: Path) -> None:
    root = _copy(small_campaign, tmp_path)
    fixtures, out = small_campaign[1], tmp_path / "results"
    color = root / CAPTURES[1] / "color.png"
    cv2.imwrite(str(color), np.full((720, 1280, 3), 128, np.uint8))  # no markers to see
    s = evaluate_batch(root, fixtures, out, _opts())
    assert (s.count("ok"), s.count("skipped"), s.count("failed")) == (3, 0, 1)
    assert s.failed[0].rel == CAPTURES[1] and "marker" in s.failed[0].message
    err = json.loads((out / CAPTURES[1] / "error.json").read_text(encoding="utf-8"))
    assert err["schema"] == "depthfix.campaign-error/1" and err["error"]["kind"] == "depthfix"
    assert err["inputs"]["color.png"]["path"] == str(color.resolve())
    assert "failed D415/angled-plates/001:" in s.text() and "3 ok, 0 skipped, 1 failed" in s.text()
    again = evaluate_batch(root, fixtures, out, _opts())
    assert (again.count("ok"), again.count("skipped"), again.count("failed")) == (0, 3, 1)
    assert again.failed[0].earlier
    retried = evaluate_batch(root, fixtures, out, _opts(retry_failed=True))
    assert (retried.count("ok"), retried.count("failed")) == (0, 1) and not retried.failed[0].earlier
    shutil.copy(small_campaign[0] / CAPTURES[1] / "color.png", color)  # fixed: the changed input re-runs it
    fixed = evaluate_batch(root, fixtures, out, _opts())
    assert (fixed.count("ok"), fixed.count("skipped"), fixed.count("failed")) == (1, 3, 0)
    assert not (out / CAPTURES[1] / "error.json").exists()


def _grow(root: Path, copies: int) -> int:
    """Add copies of each capture as further samples; return the capture count."""
    for cap in CAPTURES:
        src = root / cap
        for k in range(copies):
            shutil.copytree(src, src.parent / f"{int(src.name) + 2 * (k + 1):03d}")
    return len(CAPTURES) * (copies + 1)


def _start(root: Path, fixtures: Path, out: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "depthfix.cli", "evaluate-batch", str(root), "--fixtures",
                             str(fixtures), "--out", str(out), "--workers", "2", "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, encoding="utf-8", start_new_session=True)


def _results_written(out: Path) -> list[Path]:
    """The result.json files in place: pathlib's ``*`` also matches atomic_directory's hidden ``.NAME.PID.*.tmp``
    folders, whose results are not written until they are renamed into place."""
    return [p for p in out.glob("*/*/*/result.json") if not any(part.startswith(".") for part in
                                                                  p.relative_to(out).parts)]


def _wait_first_result(proc: subprocess.Popen, out: Path) -> None:
    deadline = time.monotonic() + WAIT_S
    while not _results_written(out):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no result appeared"
        time.sleep(0.02)


def _workers_of(pid: int) -> list[int]:
    children = Path(f"/proc/{pid}/task/{pid}/children").read_text(encoding="utf-8").split()
    out = []
    for c in map(int, children):
        try:
            cmd = Path(f"/proc/{c}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if "depthfix.workerprocess import serve" in cmd:
            out.append(c)
    return out


@pytest.mark.slow
def test_worker_killed_mid_run(small_campaign: tuple[Path, Path], tmp_path: Path) -> None:
    root = _copy(small_campaign, tmp_path)
    total = _grow(root, 3)
    fixtures, out = small_campaign[1], tmp_path / "results"
    proc = _start(root, fixtures, out)
    _wait_first_result(proc, out)
    workers = _workers_of(proc.pid)
    assert workers, "no worker processes found"
    os.kill(workers[0], signal.SIGKILL)
    stdout, stderr = proc.communicate(timeout=WAIT_S)
    assert proc.returncode == 0, stderr
    assert f"{total} ok, 0 skipped, 0 failed" in stdout
    _check_results(out, total)


def test_results_into_the_campaign_root_are_refused(small_campaign):
    from depthfix.campaign.batch import BatchOptions, evaluate_batch

    root, fixtures = small_campaign
    with pytest.raises(DepthfixError, match=r"is or holds the input .*; writing it would destroy the input"):
        evaluate_batch(root, fixtures, root, BatchOptions(workers=1, progress=False))


# --- one crashing capture fails alone -------------------------------------------------------------------------


def poisoned(task):
    """Evaluate normally, except that a capture whose sample is ``poison-abort`` / ``poison-segv`` crashes natively."""
    from depthfix.campaign.task import evaluate_task

    sample = task.capture.groups["sample"]
    if sample == "poison-abort":
        os.abort()
    if sample == "poison-segv":
        os.kill(os.getpid(), signal.SIGSEGV)
    evaluate_task(task)


class FixtureMismatch(DepthfixError):
    """Stands for the evaluator's refusal of a capture that does not show the bundle's pattern."""


def mismatched(task):
    """Refuse the angled plates the way a fixture-mismatch check does; evaluate the rest."""
    from depthfix.campaign.task import evaluate_task

    if task.capture.groups["fixture"] == "angled-plates":
        raise FixtureMismatch(f"{task.capture.path} does not show the pattern of {task.capture.bundle.name}",
                              hint="check --fixture (or the [fixtures] mapping of campaign.toml)")
    evaluate_task(task)


@pytest.mark.slow
@pytest.mark.parametrize(("workers", "crash", "signame"),
                         [(1, "poison-abort", "SIGABRT"), (2, "poison-segv", "SIGSEGV")])
def test_poisoned_capture_fails_alone(small_campaign, tmp_path, workers, crash, signame):
    root = _copy(small_campaign, tmp_path)
    shutil.copytree(root / CAPTURES[0], root / "D415" / "angled-plates" / crash)
    fixtures, out = small_campaign[1], tmp_path / "results"
    s = evaluate_batch(root, fixtures, out, BatchOptions(workers=workers, progress=False), evaluate=poisoned)
    bad = f"D415/angled-plates/{crash}"
    assert (s.count("ok"), s.count("failed")) == (4, 1) and s.failed[0].rel == bad
    assert s.failed[0].message == (f"its worker process was killed by {signame} while evaluating it, twice (a crash "
                                   "in native code, or killed from outside)")
    err = json.loads((out / bad / "error.json").read_text(encoding="utf-8"))
    assert err["error"]["kind"] == "worker" and err["error"]["message"] == s.failed[0].message
    recs = {str(r.folder.relative_to(out)): r for r in load_records(out)}
    assert sorted(recs) == sorted([*CAPTURES, bad]) and [k for k, r in recs.items() if not r.ok] == [bad]
    assert not (out / LOCK_FILE).exists()
    assert not [p for p in out.rglob(".*") if p.name != ".depthfix.json"]
    again = evaluate_batch(root, fixtures, out, _opts(), evaluate=poisoned)  # a crash is always retried
    assert (again.count("skipped"), again.count("failed")) == (4, 1)


def test_a_refusal_inside_the_evaluation_is_recorded_with_its_message(small_campaign, tmp_path):
    fixtures, out = small_campaign[1], tmp_path / "results"
    s = evaluate_batch(small_campaign[0], fixtures, out, _opts(), evaluate=mismatched)
    assert (s.count("ok"), s.count("failed")) == (2, 2)
    for o in s.failed:
        assert o.rel.startswith("D415/angled-plates/") and "does not show the pattern of angled-plates" in o.message
        err = json.loads((out / o.rel / "error.json").read_text(encoding="utf-8"))["error"]
        assert err["kind"] == "depthfix" and err["type"] == "FixtureMismatch"
        assert err["hint"] == "check --fixture (or the [fixtures] mapping of campaign.toml)"
    assert "failed D415/angled-plates/000: " in s.text()
    again = evaluate_batch(small_campaign[0], fixtures, out, _opts(), evaluate=mismatched)
    assert [o.earlier for o in again.failed] == [True, True]  # a refusal is not re-run until its inputs change


# --- names, links and folders it passes over ------------------------------------------------------------------


@pytest.mark.slow
def test_a_capture_folder_named_in_bytes_that_are_not_utf8(small_campaign, tmp_path):
    root = _copy(small_campaign, tmp_path)
    odd = os.fsdecode(b"s\xff\xfe")
    os.rename(root / CAPTURES[3], root / "D415" / "vertical-cylinders" / odd)
    fixtures, out = small_campaign[1], tmp_path / "results"
    p = subprocess.run([sys.executable, "-m", "depthfix.cli", "evaluate-batch", str(root), "--fixtures",
                        str(fixtures), "--out", str(out), "--workers", "1"],
                       capture_output=True, encoding="utf-8", check=False)
    assert p.returncode == 0 and "4 ok, 0 skipped, 0 failed" in p.stdout, p.stderr
    # progress into a pipe: a plain line per capture (each a tenth or more of 4), never a carriage return
    assert "\r" not in p.stderr and re.findall(r"^evaluate: (\d)/4 captures", p.stderr, re.M) == list("1234"), p.stderr
    data = json.loads((out / "D415" / "vertical-cylinders" / odd / "result.json").read_text(encoding="utf-8"))
    assert data["campaign"]["groups"]["sample"] == odd and data["metrics"]["totals"]["points"] > 1000
    p = subprocess.run([sys.executable, "-m", "depthfix.cli", "compare", str(out), "--out", str(tmp_path / "t")],
                       capture_output=True, encoding="utf-8", check=False)
    assert p.returncode == 0 and "Traceback" not in p.stderr, p.stderr
    rows = list(csv.DictReader(io.StringIO((tmp_path / "t" / "compare.csv").read_text(encoding="utf-8"))))
    assert {r["sample"] for r in rows if r["fixture"] == "vertical-cylinders"} == {"000", "s\\xff\\xfe"}  # a line each


def _link_campaign(small_campaign, tmp_path):
    """One real capture and four reached through links: two capture folders, one fixture level, one camera level."""
    elsewhere = tmp_path / "elsewhere"
    shutil.copytree(small_campaign[0], elsewhere)
    root = tmp_path / "linked"
    (root / "D415" / "vertical-cylinders").mkdir(parents=True)
    shutil.copytree(elsewhere / CAPTURES[2], root / CAPTURES[2])
    (root / CAPTURES[3]).symlink_to(elsewhere / CAPTURES[3], target_is_directory=True)
    (root / "D415" / "angled-plates").symlink_to(elsewhere / "D415" / "angled-plates", target_is_directory=True)
    (root / "D435").symlink_to(elsewhere / "D415", target_is_directory=True)  # a camera level: D435/<fixture>/<s>
    return root


def test_discovery_follows_links_and_says_what_it_passed_over(small_campaign, tmp_path):
    root = _link_campaign(small_campaign, tmp_path)
    # what it passes over, each with its reason
    (root / "D415" / "vertical-cylinders" / "loop").symlink_to(root / "D415", target_is_directory=True)
    (root / "D415" / "vertical-cylinders" / "gone").symlink_to(tmp_path / "nowhere", target_is_directory=True)
    half = root / "D415" / "vertical-cylinders" / "007"
    half.mkdir()
    shutil.copy(root / CAPTURES[2] / "color.png", half / "color.png")
    shutil.copy(root / CAPTURES[2] / "intrinsics.json", half / "intrinsics.json")
    camp = discover(root, small_campaign[1])
    rels = [str(c.rel) for c in camp.captures]
    assert rels == [f"{camera}/{c.split('/', 1)[1]}" for camera in ("D415", "D435") for c in CAPTURES]
    assert {c.groups["camera"] for c in camp.captures} == {"D415", "D435"}
    ignored = dict((str(p), why) for p, why in camp.ignored)
    assert set(ignored) == {"D415/vertical-cylinders/loop", "D415/vertical-cylinders/gone",
                            "D415/vertical-cylinders/007"}
    assert ignored["D415/vertical-cylinders/loop"].endswith("a folder above it (a loop)")
    assert "which does not exist" in ignored["D415/vertical-cylinders/gone"]
    assert "lacks depth.png" in ignored["D415/vertical-cylinders/007"]


def test_a_loop_through_two_links_ends(tmp_path, small_campaign):
    from depthfix.campaign.discovery import find_captures

    root = tmp_path / "r"
    (root / "a").mkdir(parents=True)
    (root / "b").mkdir()
    (root / "a" / "to-b").symlink_to(root / "b", target_is_directory=True)
    (root / "b" / "to-a").symlink_to(root / "a", target_is_directory=True)
    shutil.copytree(small_campaign[0] / CAPTURES[0], root / "b" / "cap")
    found, ignored = find_captures(root)
    assert sorted(str(p.relative_to(root)) for p, _ in found) == ["a/to-b/cap", "b/cap"]
    assert sorted(str(p) for p, _ in ignored) == ["a/to-b/to-a", "b/to-a/to-b"]


@pytest.mark.slow
def test_linked_captures_are_evaluated(small_campaign, tmp_path):
    root = _link_campaign(small_campaign, tmp_path)
    (root / "D435").unlink()
    s = evaluate_batch(root, small_campaign[1], tmp_path / "results", BatchOptions(workers=2, progress=False))
    assert (s.count("ok"), s.count("failed")) == (4, 0) and s.ignored == ()
    data = json.loads((tmp_path / "results" / CAPTURES[3] / "result.json").read_text(encoding="utf-8"))
    assert data["inputs"]["color.png"]["path"] == str((tmp_path / "elsewhere" / CAPTURES[3] / "color.png").resolve())


# --- outputs: users' files, foreign folders, files where a folder goes ----------------------------------------


def test_out_that_is_a_file_or_someone_elses_folder(small_campaign, tmp_path):
    root, fixtures = small_campaign
    (tmp_path / "file").write_text("mine", encoding="utf-8")
    with pytest.raises(DepthfixError, match="is a file, not a folder"):
        evaluate_batch(root, fixtures, tmp_path / "file", _opts())
    home = tmp_path / "home"
    home.mkdir()
    (home / "thesis.tex").write_text("mine", encoding="utf-8")
    for force in (False, True):
        with pytest.raises(DepthfixError, match="holds files that are not the results of depthfix evaluate-batch"):
            evaluate_batch(root, fixtures, home, _opts(force=force))
    assert [p.name for p in home.iterdir()] == ["thesis.tex"]
    p = subprocess.run([sys.executable, "-m", "depthfix.cli", "evaluate-batch", str(root), "--fixtures",
                        str(fixtures), "--out", str(tmp_path / "file"), "--force"],
                       capture_output=True, encoding="utf-8", check=False)
    assert p.returncode == 2 and p.stderr.startswith("error: --out") and "Traceback" not in p.stderr
    assert (tmp_path / "file").read_text(encoding="utf-8") == "mine"


@pytest.mark.slow
def test_users_files_are_kept_and_foreign_result_folders_refused(small_campaign, tmp_path):
    root = _copy(small_campaign, tmp_path)
    fixtures, out = small_campaign[1], tmp_path / "results"
    assert evaluate_batch(root, fixtures, out, _opts()).count("ok") == 4
    foreign = out / CAPTURES[1]
    shutil.rmtree(foreign)
    foreign.mkdir()
    (foreign / "photo.jpg").write_bytes(b"not depthfix's")
    notes = out / CAPTURES[0] / "notes.txt"
    notes.write_text("lens cleaned", encoding="utf-8")
    again = evaluate_batch(root, fixtures, out, _opts(evaluate=EvaluateOptions(tolerance_mm=1.5)))
    assert (again.count("ok"), again.count("failed")) == (3, 1) and again.failed[0].rel == CAPTURES[1]
    assert "holds files depthfix did not write" in again.failed[0].message
    assert [p.name for p in foreign.iterdir()] == ["photo.jpg"]  # untouched, nothing written beside it
    assert notes.read_text(encoding="utf-8") == "lens cleaned"  # kept when its folder was written again
    assert json.loads((out / CAPTURES[0] / "result.json").read_text(encoding="utf-8"))["parameters"][
        "tolerance_mm"] == 1.5
    cv2.imwrite(str(root / CAPTURES[0] / "color.png"), np.full((720, 1280, 3), 128, np.uint8))
    third = evaluate_batch(root, fixtures, out, _opts(force=True, evaluate=EvaluateOptions(tolerance_mm=1.5)))
    assert sorted(o.rel for o in third.failed) == [CAPTURES[0], CAPTURES[1]]
    # the failure replaced depthfix's result.json and errors.ply, and kept the user's notes
    assert sorted(p.name for p in (out / CAPTURES[0]).iterdir()) == [".depthfix.json", "error.json", "notes.txt"]


# --- sequences --------------------------------------------------------------------------------------------------


def _sequence_from(captures: list[Path], folder: Path) -> None:
    from depthfix.atomic import atomic_directory
    from depthfix.camera import load_intrinsics
    from depthfix.images import read_image_file
    from depthfix.pose import read_truth
    from depthfix.sequence import CaptureInfo, Frame, SequenceWriter

    k = load_intrinsics(captures[0] / "intrinsics.json")
    with atomic_directory(folder) as tmp:
        w = SequenceWriter(tmp, k, CaptureInfo(source={"kind": "test"}))
        for i, c in enumerate(captures):
            w.add(Frame(read_image_file(c / "color.png", depth=8), read_image_file(c / "depth.png", depth=16),
                        timestamp_s=i / 30, index=i, truth=read_truth(c / "truth.json")))
        w.close()


@pytest.mark.slow
def test_a_sequence_capture_is_found_and_evaluated_whole(small_campaign, tmp_path):
    src, fixtures = small_campaign
    root = tmp_path / "campaign"
    _sequence_from([src / CAPTURES[2], src / CAPTURES[3]], root / "D415" / "vertical-cylinders" / "seq")
    for c in CAPTURES[2:]:
        shutil.copytree(src / c, root / c)
    camp = discover(root, fixtures)
    assert [(str(c.rel), c.layout) for c in camp.captures] == [(CAPTURES[2], "frame"), (CAPTURES[3], "frame"),
                                                              ("D415/vertical-cylinders/seq", "sequence")]
    out = tmp_path / "results"
    s = evaluate_batch(root, fixtures, out, _opts())
    assert s.count("ok") == 3
    frames = [json.loads((out / c / "result.json").read_text(encoding="utf-8")) for c in CAPTURES[2:]]
    seq = json.loads((out / "D415/vertical-cylinders/seq/result.json").read_text(encoding="utf-8"))
    # each frame of the sequence holds the very pixels of a single-frame capture: the same per-frame figures
    assert [f["status"] for f in seq["sequence"]["series"]] == ["ok", "ok"]
    for entry, frame in zip(seq["sequence"]["series"], frames, strict=True):
        for key in ("rmse_mm", "density_px_per_mm2", "points", "completeness"):
            np.testing.assert_allclose(entry[key], frame["metrics"]["totals"][key], rtol=0, atol=0)
    rmse = [f["metrics"]["totals"]["rmse_mm"] for f in frames]
    np.testing.assert_allclose(seq["metrics"]["per_frame"]["totals"]["rmse_mm"]["median"], np.mean(rmse),
                               atol=1e-9)  # the median of two values is their mean (result.json keeps 9 decimals)
    # the headline is what one frame gives: the median over the frames (of two: their mean), as each frame reads
    np.testing.assert_allclose(seq["metrics"]["totals"]["rmse_mm"], np.mean(rmse), atol=1e-9)
    # the temporal-median frame's (metrics.systematic): two frames' independent noise averaged, so lower
    assert seq["metrics"]["systematic"]["totals"]["rmse_mm"] < min(rmse)
    assert seq["metrics"]["temporal"]["frames"] == 2 and seq["metrics"]["temporal"]["noise_median_mm"] > 0
    assert sorted(seq["inputs"]) == ["capture.json", "fixture.json", *(f"frames/00000{k}/{n}" for k in range(2)
                                     for n in ("color.png", "depth.png", "truth.json")), "intrinsics.json"]
    assert (out / "D415/vertical-cylinders/seq/temporal_sigma_um.png").is_file()
    assert evaluate_batch(root, fixtures, out, _opts()).count("skipped") == 3


# --- signals ----------------------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("how", ["ctrl-c", "sigterm", "sigkill"])
def test_stopping_the_batch(small_campaign, tmp_path, how):
    root = _copy(small_campaign, tmp_path)
    total = _grow(root, 3)
    fixtures, out = small_campaign[1], tmp_path / "results"
    proc = _start(root, fixtures, out)
    _wait_first_result(proc, out)
    children = [int(c) for c in Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text(encoding="utf-8").split()]
    assert len(children) == 2  # the two workers
    if how == "ctrl-c":
        os.killpg(proc.pid, signal.SIGINT)  # what a terminal does: the whole foreground group
    else:
        os.kill(proc.pid, signal.SIGTERM if how == "sigterm" else signal.SIGKILL)  # the batch's process alone
    _, stderr = proc.communicate(timeout=WAIT_S)
    deadline = time.monotonic() + WAIT_S
    while any(alive(c) for c in children):  # every worker dies with the batch
        assert time.monotonic() < deadline, [c for c in children if alive(c)]
        time.sleep(0.05)
    kept = load_records(out)
    assert 1 <= len(kept) < total and all(r.ok for r in kept)  # stopped before the end
    for r in kept:  # whatever is visible is whole
        assert json.loads((r.folder / "result.json").read_text(encoding="utf-8"))["schema"] == "depthfix.result/3"
    if how == "sigkill":
        assert proc.returncode == -signal.SIGKILL
        assert (out / LOCK_FILE).exists()  # left by the killed run; the next run takes it over
    else:
        assert proc.returncode == (130 if how == "ctrl-c" else 143) and "Traceback" not in stderr, stderr
        assert f"kept {len(kept)} result{'s' if len(kept) != 1 else ''} written by this run ({len(kept)} ok, " \
               f"0 failed)" in stderr
        assert f"{total - len(kept)} captures not evaluated" in stderr and stderr.rstrip().endswith(
            "interrupted" if how == "ctrl-c" else "terminated")
        index = json.loads((out / "campaign.json").read_text(encoding="utf-8"))
        assert index["state"] == "interrupted"
        assert index["counts"] == {"ok": len(kept), "skipped": 0, "failed": 0, "pending": total - len(kept)}
        assert not (out / LOCK_FILE).exists()
        assert not [p for p in out.rglob(".*") if p.name not in ("campaign.json", ".depthfix.json")]
    s = evaluate_batch(root, fixtures, out, BatchOptions(workers=2, progress=False))
    assert (s.count("skipped"), s.count("ok"), s.count("failed")) == (len(kept), total - len(kept), 0)
    _check_results(out, total)
    assert not (out / LOCK_FILE).exists()


def _unwritable(tmp_path: Path) -> list[tuple[Path, str]]:
    """Output folders that cannot be made, and the system's reason (as root, permissions alone stop nothing)."""
    (tmp_path / "a-file").write_text("mine", encoding="utf-8")
    places = [(tmp_path / "a-file" / "out", f"{tmp_path / 'a-file'} is not a folder"),
              (Path("/proc/depthfix-test/out"), "/proc does not take new files"),
              (Path("/sys/depthfix-test"), "/sys is not writable")]
    if os.geteuid() != 0:
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o555)
        places.append((locked / "out", "permission denied"))
    return places


@pytest.mark.parametrize("command", ["evaluate-batch", "demo"])
def test_an_output_that_cannot_be_made_is_one_error_line(small_campaign, tmp_path, command):
    root, fixtures = small_campaign
    for out, reason in _unwritable(tmp_path):
        args = ([command, str(root), "--fixtures", str(fixtures), "--out", str(out)] if command == "evaluate-batch"
                else [command, "--out", str(out), "--cameras", "D415", "--fixtures", "spheres"])
        p = subprocess.run([sys.executable, "-m", "depthfix.cli", *args, "--no-progress"], capture_output=True,
                           encoding="utf-8", check=False)
        assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
        assert p.stderr.startswith(f"error: cannot write {out}: "), p.stderr
        assert reason in p.stderr.splitlines()[0] and not out.exists()
    assert (tmp_path / "a-file").read_text(encoding="utf-8") == "mine"
