"""SIGTERM and SIGHUP stop every command like Ctrl-C, named: exit 128 + N, one line, nothing half-written."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

CLI = Path(sys.executable).with_name("depthfix")


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_a_terminated_simulate_stops_cleanly_and_leaves_nothing(sig, vertical_cylinders_bundle, tmp_path):
    out = tmp_path / "caps"
    proc = subprocess.Popen([str(CLI), "simulate", str(vertical_cylinders_bundle), "--out", str(out), "--n", "50",
                             "--noise", "stereo"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, encoding="utf-8")
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not any(p.name.startswith(".caps.") for p in tmp_path.iterdir()):
        time.sleep(0.05)  # the temporary output exists: the command is writing
    time.sleep(0.5)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + sig  # 143 and 129, as a shell reports them
    assert err.strip().splitlines()[-1] == {signal.SIGTERM: "terminated", signal.SIGHUP: "hung up"}[sig]
    assert list(tmp_path.iterdir()) == []
