"""Every output goes through one check: unwritable paths and inputs are refused, naming the path and the reason,
and nothing is left behind (issue 18, items 4 and 5)."""

from __future__ import annotations

import errno
import os
import tempfile
from pathlib import Path

import pytest
from live_recordings import render_frames, write_sequence

from depthfix import load_bundle
from depthfix.atomic import atomic_directory, atomic_write_bytes, check_output, check_target
from depthfix.cli import main
from depthfix.errors import DepthfixError

PROC = Path("/proc")
needs_proc = pytest.mark.skipif(not (PROC / "self").is_dir(), reason="needs Linux /proc")


@pytest.fixture(scope="module")
def sequence(tmp_path_factory, vertical_cylinders_bundle):
    """A two-frame sequence capture of the small camera."""
    bundle = load_bundle(vertical_cylinders_bundle)
    return write_sequence(tmp_path_factory.mktemp("outputs") / "seq", bundle, render_frames(bundle, 2))


def _tree(folder: Path) -> list[str]:
    """Every path under ``folder``, hidden ones too (temporaries are hidden)."""
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def _one_error(capsys) -> str:
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "Traceback" not in err, err
    assert len([ln for ln in err.splitlines() if ln.startswith("error:")]) == 1, err
    return err


# --- the library check ---------------------------------------------------------------------------------------


@needs_proc
@pytest.mark.parametrize("target", ["/proc/x", "/proc/self/x.rrd"])
def test_a_folder_that_takes_no_files_is_named(target):
    """/proc passes every permission check for root, so the check must try: mkdtemp there fails with ENOENT."""
    with pytest.raises(DepthfixError) as info:
        check_output(target)
    assert str(info.value).startswith(f"cannot write {target}: {Path(target).parent} does not take new files")


@pytest.mark.parametrize("below", ["f/x", "f/deeper/still/x"])
def test_a_file_where_a_folder_should_be_is_named(tmp_path, below):
    (tmp_path / "f").write_text("mine")
    with pytest.raises(DepthfixError, match=rf"{tmp_path / 'f'} is not a folder"):
        check_output(tmp_path / below)
    assert _tree(tmp_path) == ["f"] and (tmp_path / "f").read_text() == "mine"


@pytest.mark.parametrize(("code", "words"), [(errno.EROFS, "read-only file system"),
                                             (errno.ENOSPC, "full disk"),
                                             (errno.EACCES, "permission denied"),
                                             (errno.EDQUOT, "quota")])
def test_the_systems_refusal_is_named_with_its_reason(tmp_path, monkeypatch, code, words):
    """The refusal the kernel gives when the probe file is made (a read-only mount, a full disk...)."""
    def refuse(*args, **kwargs):
        raise OSError(code, os.strerror(code))

    monkeypatch.setattr(tempfile, "mkstemp", refuse)
    with pytest.raises(DepthfixError, match=words) as info:
        check_output(tmp_path / "new" / "out")
    assert f"cannot write {tmp_path / 'new' / 'out'}: {tmp_path} " in str(info.value) and info.value.hint
    assert _tree(tmp_path) == []


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root writes into a mode-555 folder")
def test_a_folder_without_write_permission_is_refused(tmp_path):
    (tmp_path / "ro").mkdir()
    (tmp_path / "ro").chmod(0o555)
    try:
        with pytest.raises(DepthfixError, match="permission denied"):
            check_target(tmp_path / "ro" / "out")
    finally:
        (tmp_path / "ro").chmod(0o755)


def test_a_disk_with_no_free_block_is_full(tmp_path, monkeypatch):
    real = os.statvfs(tmp_path)
    fields = {n: getattr(real, n) for n in ("f_bsize", "f_frsize", "f_blocks", "f_files", "f_ffree", "f_favail",
                                              "f_flag", "f_namemax")}

    class Full:
        f_bfree = f_bavail = 0

    for name, value in fields.items():
        setattr(Full, name, value)
    monkeypatch.setattr(os, "statvfs", lambda path: Full)
    with pytest.raises(DepthfixError, match="full disk"):
        check_output(tmp_path / "out")


@pytest.mark.parametrize("where", ["out", "a/b/out"])
def test_a_write_that_fails_midway_leaves_nothing_not_even_the_folders_it_made(tmp_path, monkeypatch, where):
    """ENOSPC while writing a folder, EROFS while moving a file into place: one error naming the output, and the
    temporary and the folders made for it removed."""
    with pytest.raises(DepthfixError, match=f"cannot write {tmp_path / where}: .* full disk"):
        with atomic_directory(tmp_path / where) as tmp:
            (tmp / "half.bin").write_bytes(b"x")
            raise OSError(errno.ENOSPC, "No space left on device")
    assert _tree(tmp_path) == []

    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(os, "replace", read_only)
    with pytest.raises(DepthfixError, match="read-only file system"):
        atomic_write_bytes(tmp_path / where / "report.html", b"<p>")
    assert _tree(tmp_path) == []


# --- every command ---------------------------------------------------------------------------------------------


@needs_proc
@pytest.mark.parametrize("flag", ["--out", "--record", "--rerun-save"])
def test_live_refuses_an_unwritable_output_before_it_starts(sequence, vertical_cylinders_bundle, tmp_path, capsys,
                                                             flag, monkeypatch):
    """The issue's case: --rerun-save /proc/x.rrd raised a RuntimeError and left --out's temporary folder."""
    pytest.importorskip("rerun")
    monkeypatch.chdir(tmp_path)
    bad = "/proc/x.rrd" if flag == "--rerun-save" else "/proc/x"
    others = {"--out": "o", "--record": "r", "--rerun-save": "v.rrd"}
    args = [a for f, v in others.items() if f != flag for a in (f, v)]
    assert main(["live", str(sequence), "--fixture", str(vertical_cylinders_bundle), flag, bad, *args]) == 2
    assert _one_error(capsys).startswith(f"error: cannot write {bad}: /proc does not take new files")
    assert _tree(tmp_path) == []


@pytest.mark.parametrize("command", ["evaluate", "simulate", "import", "compare", "report", "generate",
                                     "evaluate-batch", "demo"])
def test_every_command_names_a_file_in_the_way_of_its_out(sequence, vertical_cylinders_bundle, tmp_path, capsys,
                                                          command):
    (tmp_path / "f").write_text("mine")
    bad = str(tmp_path / "f" / "out")
    b = str(vertical_cylinders_bundle)
    argv = {"evaluate": ["evaluate", str(sequence), "--fixture", b, "--out", bad],
            "simulate": ["simulate", b, "--out", bad],
            "import": ["import", str(sequence), "--out", bad],
            "compare": ["compare", str(tmp_path / "results"), "--out", bad],
            "report": ["report", str(tmp_path / "results"), "--out", bad + ".html"],
            "generate": ["generate", "vertical-cylinders", "--out", bad],
            "evaluate-batch": ["evaluate-batch", str(sequence.parent), "--fixtures", str(Path(b).parent),
                               "--out", bad],
            "demo": ["demo", "--out", bad]}[command]
    if command in ("compare", "report"):  # a results folder to read: one evaluated capture
        assert main(["evaluate", str(sequence), "--fixture", b, "--out", str(tmp_path / "results" / "one")]) == 0
        capsys.readouterr()
    before = _tree(tmp_path)
    assert main(argv) == 2
    err = _one_error(capsys)
    assert f"{tmp_path / 'f'} is not a folder" in err, err
    assert _tree(tmp_path) == before and (tmp_path / "f").read_text() == "mine"


@pytest.mark.parametrize("inside", ["source", "bundle"])
def test_rerun_save_is_never_written_into_an_input(sequence, vertical_cylinders_bundle, capsys, inside):
    pytest.importorskip("rerun")
    folder = sequence if inside == "source" else Path(vertical_cylinders_bundle)
    before = _tree(folder)
    assert main(["live", str(sequence), "--fixture", str(vertical_cylinders_bundle), "--rerun-save",
                 str(folder / "view.rrd")]) == 2
    assert "lies inside the input folder" in _one_error(capsys)
    assert _tree(folder) == before


@pytest.mark.parametrize("inside", ["source", "bundle"])
def test_simulate_and_import_refuse_an_out_inside_their_input_before_any_work(sequence, vertical_cylinders_bundle,
                                                                            capsys, inside):
    b = Path(vertical_cylinders_bundle)
    argv = (["simulate", str(b), "--out", str(b / "cap")] if inside == "bundle"
            else ["import", str(sequence), "--out", str(sequence / "again")])
    before = _tree(b if inside == "bundle" else sequence)
    assert main(argv) == 2
    assert "input" in _one_error(capsys)
    assert _tree(b if inside == "bundle" else sequence) == before
