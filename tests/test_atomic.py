"""Outputs written whole or not at all, never over an input, never over a folder depthfix did not write."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from depthfix.atomic import MARKER_FILE, atomic_directory, atomic_write_bytes, check_target, is_depthfix_output
from depthfix.errors import DepthfixError


def _write(target, files, force=False, inputs=()):
    with atomic_directory(target, force=force, inputs=inputs) as tmp:
        for name, text in files.items():
            (tmp / name).write_text(text)


def test_an_error_inside_leaves_nothing_and_the_old_output_intact(tmp_path):
    _write(tmp_path / "out", {"a": "1"})
    with pytest.raises(RuntimeError), atomic_directory(tmp_path / "out", force=True) as tmp:
        (tmp / "a").write_text("2")
        raise RuntimeError("boom")
    assert (tmp_path / "out" / "a").read_text() == "1"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_replacing_keeps_files_a_user_put_beside_depthfix_outputs(tmp_path):
    _write(tmp_path / "out", {"result.json": "{}", "errors.ply": "x"})
    (tmp_path / "out" / "notes.txt").write_text("mine")
    _write(tmp_path / "out", {"result.json": '{"v": 2}'}, force=True)
    assert (tmp_path / "out" / "notes.txt").read_text() == "mine"
    assert (tmp_path / "out" / "result.json").read_text() == '{"v": 2}'
    assert not (tmp_path / "out" / "errors.ply").exists()  # depthfix wrote it before and not now
    assert json.loads((tmp_path / "out" / MARKER_FILE).read_text())["files"] == ["result.json"]


@pytest.mark.parametrize("content", [{"thesis.tex": "..."}, {"sub/deep.txt": "x"}])
def test_force_refuses_a_folder_depthfix_did_not_write(tmp_path, content):
    for name, text in content.items():
        (tmp_path / "home" / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / "home" / name).write_text(text)
    assert not is_depthfix_output(tmp_path / "home")
    with pytest.raises(DepthfixError, match="holds files depthfix did not write"):
        _write(tmp_path / "home", {"a": "1"}, force=True)
    for name, text in content.items():
        assert (tmp_path / "home" / name).read_text() == text


def test_outputs_are_never_inputs_or_inside_them_even_with_force(tmp_path):
    (tmp_path / "cap").mkdir()
    (tmp_path / "cap" / "color.png").write_bytes(b"x")
    for target in (tmp_path / "cap", tmp_path, tmp_path / "cap" / "sub", tmp_path / "cap" / "color.png"):
        with pytest.raises(DepthfixError, match="input"):
            check_target(target, force=True, inputs=[tmp_path / "cap"])
    with pytest.raises(DepthfixError, match="current folder"):
        check_target(".", force=True)
    with pytest.raises(DepthfixError, match="is a file, not a folder"):
        _write(tmp_path / "cap" / "color.png", {}, force=True)


def test_a_killed_writers_temporaries_are_removed_by_the_next_run(tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          encoding="utf-8")
    stale_pid = int(dead.stdout)
    (tmp_path / f".out.{stale_pid}.abc.tmp").mkdir()
    (tmp_path / f".out.{stale_pid}.old").mkdir()
    live = tmp_path / f".out.{proc.pid}.xyz.tmp"  # a writer still running is left alone
    live.mkdir()
    try:
        _write(tmp_path / "out", {"a": "1"})
        assert sorted(p.name for p in tmp_path.iterdir()) == [live.name, "out"]
    finally:
        proc.kill()
        proc.wait()


def test_a_file_output_refuses_a_folder_and_leaves_no_temporary(tmp_path):
    (tmp_path / "d").mkdir()
    with pytest.raises(DepthfixError, match="is a folder, not a file"):
        atomic_write_bytes(tmp_path / "d", b"x")
    atomic_write_bytes(tmp_path / "f.html", b"<p>")
    assert sorted(os.listdir(tmp_path)) == ["d", "f.html"]


@pytest.mark.parametrize("where", ["directory", "file"])
def test_a_signal_just_after_the_temporary_is_made_leaves_none_behind(tmp_path, monkeypatch, where):
    """A real SIGINT the instant mkdtemp/mkstemp returned is held until the temporary is known, then removes it:
    the temporary used to be made before the block that removes it began (a live run's folder was left once)."""
    import signal

    import depthfix.atomic as atomic

    made = atomic._temporary

    def then_signalled(target, make):
        out = made(target, make)
        os.kill(os.getpid(), signal.SIGINT)  # lands as _temporary returns
        return out

    monkeypatch.setattr(atomic, "_temporary", then_signalled)
    with pytest.raises(KeyboardInterrupt):
        if where == "directory":
            with atomic_directory(tmp_path / "out"):
                pass
        else:
            atomic_write_bytes(tmp_path / "out.json", b"{}")
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_a_live_output_interrupted_before_it_names_its_folder_removes_it(tmp_path):
    """The live output sink whose temporary folder is on its stack but not yet its own (a signal between the two)
    removes it when closed, instead of leaving it behind."""
    from depthfix.live.records import OutSink

    sink = OutSink(tmp_path / "o")
    sink._stack.enter_context(atomic_directory(sink.out, False, (), kind="live"))  # made, not yet sink._tmp
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".o.")]
    sink.close(None, True)
    assert sorted(p.name for p in tmp_path.iterdir()) == []
