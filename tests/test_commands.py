"""The generator's commands: Ctrl-C stops OCCT at once, and output failures end as one error line."""

from __future__ import annotations

import errno
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from signal_masks import catches

from depthfix.cli import main


def _many_spheres(path, n: int = 150) -> None:
    """A data-only spec whose fusion runs for minutes: n overlapping spheres."""
    tables = []
    for i in range(n):
        x, y, r = -30 + (i * 7.3) % 60, -30 + (i * 11.9) % 60, 4 + (i % 5)
        tables.append(f'[[feature]]\nkind = "sphere"\nlabel = "s{i}"\n'
                      f"position = [{x:.2f}, {y:.2f}, {6.35 + 0.8 * r:.2f}]\nradius_mm = {r:.1f}\n")
    path.write_text("\n".join(tables), encoding="utf-8")


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="reads the signal mask from Linux's /proc")
@pytest.mark.parametrize("command", ["check", "generate"])
def test_ctrl_c_stops_a_long_build_with_the_default_action(tmp_path, command):
    spec = tmp_path / "many.toml"
    _many_spheres(spec)
    args = [str(Path(sys.executable).parent / "depthfix"), command, str(spec)]
    if command == "generate":
        args += ["--out", str(tmp_path / "out")]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=tmp_path)
    # wait until the command has given SIGINT back its default action (Python's handler is gone from the
    # process's caught signals), then a little longer, into the imports and the fusion (which alone takes minutes)
    for caught in (False, True):  # Python starts and installs its handler; then the command removes it
        while proc.poll() is None and catches(proc.pid) == caught:
            time.sleep(0.02)
    time.sleep(2.0)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    # killed by SIGINT itself, not a KeyboardInterrupt raised after OCCT returned ("interrupted", exit 130)
    assert proc.returncode == -signal.SIGINT, (proc.returncode, err.decode())
    assert out == b"" and b"Traceback" not in err
    assert not (tmp_path / "out").exists() or [p.name for p in (tmp_path / "out").iterdir()
                                                if not p.name.startswith(".")] == []


@pytest.mark.parametrize(("where", "code"), [("mkdtemp", errno.EROFS), ("mkdtemp", errno.EACCES),
                                            ("write_stl", errno.ENOSPC)])
def test_an_unwritable_or_full_output_is_one_error_line(tmp_path, capsys, monkeypatch, where, code):
    import os
    import tempfile

    from depthfix.generator import export

    def fail(*args, **kwargs):
        raise OSError(code, os.strerror(code), str(tmp_path / "out"))

    monkeypatch.setattr(tempfile if where == "mkdtemp" else export, where, fail)
    assert main(["generate", "vertical-cylinders", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    reason = {errno.EROFS: "read-only file system", errno.EACCES: "permission denied", errno.ENOSPC: "full disk"}
    assert err.startswith(f"error: cannot write {tmp_path / 'out'}") and reason[code] in err.splitlines()[0], err
    assert "Traceback" not in err
    assert not (tmp_path / "out").exists() or list((tmp_path / "out").iterdir()) == []
