"""Which signals a process catches, read from Linux's ``/proc/PID/status`` (for tests that signal real processes)."""

from __future__ import annotations

import signal
from pathlib import Path


def catches(pid: int, sig: int = signal.SIGINT) -> bool:
    """Whether process ``pid`` has a handler for ``sig`` (the SigCgt mask); false once it has gone."""
    try:
        status = Path(f"/proc/{pid}/status").read_text(encoding="ascii")
    except FileNotFoundError:
        return False
    mask = int(next(line.split()[1] for line in status.splitlines() if line.startswith("SigCgt:")), 16)
    return bool(mask >> (sig - 1) & 1)
