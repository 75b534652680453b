"""The progress contract (depthfix.progress): a bar with a total and an ETA on a terminal, plain lines with counts
and never a carriage return in a pipe, nothing with --quiet; checked on the library's bar and on a real
``depthfix import`` run under a pseudo-terminal, into a pipe and with --quiet."""

from __future__ import annotations

import fcntl
import io
import os
import pty
import re
import select
import struct
import subprocess
import sys
import termios
import time

import numpy as np
import pytest

from depthfix.camera import Intrinsics
from depthfix.cli import build_parser, main
from depthfix.progress import Step, progress_bar
from depthfix.sequence import CaptureInfo, Frame, SequenceWriter

FRAMES = 10
K = Intrinsics(width=16, height=12, fx=20.0, fy=20.0, ppx=7.5, ppy=5.5, depth_scale=0.001)


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_pipe_gets_one_plain_line_per_tenth_with_its_count():
    out = io.StringIO()
    with progress_bar(True, 50, "simulate", "frame", stream=out) as bar:
        for _ in range(50):
            bar.update()
    text = out.getvalue()
    assert "\r" not in text
    counts = [int(m) for m in re.findall(r"^simulate: (\d+)/50 frames \(\d+%\)", text, re.M)]
    assert counts == [5, 10, 15, 20, 25, 30, 35, 40, 45, 50]
    assert len(text.splitlines()) == 10


def test_without_a_total_lines_come_at_1_2_5_10_and_the_end_says_the_count():
    out = io.StringIO()
    with progress_bar(True, None, "import", "frame", stream=out) as bar:
        for _ in range(37):
            bar.update()
    counts = [int(m) for m in re.findall(r"^import: (\d+) frames", out.getvalue(), re.M)]
    assert counts == [1, 2, 5, 10, 20, 37]


def test_an_error_ends_the_lines_without_a_final_count():
    out = io.StringIO()
    with pytest.raises(ValueError), progress_bar(True, None, "import", "frame", stream=out) as bar:
        for _ in range(7):
            bar.update()
        raise ValueError
    assert [ln.split(":")[1].split()[0] for ln in out.getvalue().splitlines()] == ["1", "2", "5"]


def test_a_terminal_gets_a_tqdm_bar_with_the_total_and_the_time_left():
    out = _Terminal()
    with progress_bar(True, 4, "evaluate", "capture", stream=out) as bar:
        for _ in range(4):
            bar.update()
    text = out.getvalue()
    assert "\r" in text and "4/4" in text and re.search(r"\[\d\d:\d\d<\d\d:\d\d", text), text


def test_a_callback_gets_every_step_and_false_says_nothing():
    steps: list[Step] = []
    with progress_bar(steps.append, 3, "generate", "definition", initial=1) as bar:
        bar.set_note("failed 1")
        bar.update()
        bar.update()
    assert [(s.done, s.total, s.note) for s in steps] == [(2, 3, "failed 1"), (3, 3, "failed 1")]
    out = io.StringIO()
    with progress_bar(False, 3, "x", stream=out) as bar:
        bar.update(3)
    assert out.getvalue() == ""


def test_every_command_takes_quiet():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    missing = [name for name, p in sub.choices.items() if not any("--quiet" in a.option_strings for a in p._actions)]
    assert not missing
    batch = parser.parse_args(["evaluate-batch", "r", "--fixtures", "f", "--out", "o", "--no-progress"])
    demo = parser.parse_args(["demo", "--out", "o", "--no-progress"])
    assert batch.quiet is True and demo.quiet is True  # the older name stays
    assert parser.parse_args(["simulate", "b", "--out", "o"]).quiet is False


# --- a real command: depthfix import of a 10-frame sequence folder (the total from the folder's index) --------


@pytest.fixture
def recording(tmp_path, rng):
    folder = tmp_path / "rec"
    folder.mkdir()
    w = SequenceWriter(folder, K, CaptureInfo(source={"kind": "test"}, device={"name": "cam", "serial": "9"}))
    for i in range(FRAMES):
        w.add(Frame(np.full((12, 16, 3), i, np.uint8), rng.integers(1, 65535, (12, 16), dtype=np.uint16),
                    timestamp_s=i / 30, index=i))
    w.close()
    return folder


def _on_pty(argv: list[str]) -> tuple[int, str]:
    """Run ``argv`` with its standard error on a pseudo-terminal of 100 columns; ``(exit code, what it wrote)``."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))
    proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=slave)
    os.close(slave)
    chunks, deadline = [], time.monotonic() + 120
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([master], [], [], 1.0)
            if not ready:
                if proc.poll() is not None:
                    break
                continue
            try:
                data = os.read(master, 4096)
            except OSError:  # EIO: the child closed the terminal
                break
            if not data:
                break
            chunks.append(data)
    finally:
        os.close(master)
    return proc.wait(timeout=60), b"".join(chunks).decode("utf-8", "replace")


def test_import_on_a_terminal_draws_a_bar_with_the_total_from_the_index(recording, tmp_path):
    rc, text = _on_pty([sys.executable, "-m", "depthfix.cli", "import", str(recording), "--out", str(tmp_path / "o")])
    assert rc == 0, text
    updates = [p for p in text.split("\r") if p.strip()]
    assert len(updates) >= 2 and all(f"/{FRAMES}" in p for p in updates), text
    assert f"{FRAMES}/{FRAMES}" in updates[-1] and re.search(r"<\d\d:\d\d", updates[-1]), text


def test_import_into_a_pipe_writes_plain_lines_with_counts(recording, tmp_path):
    p = subprocess.run([sys.executable, "-m", "depthfix.cli", "import", str(recording), "--out", str(tmp_path / "o")],
                       capture_output=True, encoding="utf-8", check=False)
    assert p.returncode == 0, p.stderr
    assert "\r" not in p.stderr
    counts = [int(m) for m in re.findall(rf"^import: (\d+)/{FRAMES} frames \(\d+%\)", p.stderr, re.M)]
    assert counts == list(range(1, FRAMES + 1)) and len(p.stderr.splitlines()) == FRAMES, p.stderr


def test_quiet_leaves_only_errors_on_stderr(recording, tmp_path, capsys):
    assert main(["import", str(recording), "--out", str(tmp_path / "o"), "--quiet"]) == 0
    cap = capsys.readouterr()
    assert cap.err == "" and f"wrote {FRAMES} frames" in cap.out
    assert main(["import", str(recording), "--out", str(tmp_path / "o"), "-q"]) == 2  # exists: an error, alone
    err = capsys.readouterr().err
    assert err.startswith("error: ") and all(ln.startswith(("error: ", "  ")) for ln in err.splitlines()), err
