"""Describe the machine a benchmark ran on (printed at the top of every benchmark)."""

from __future__ import annotations

import os
import platform

__all__ = ["describe_machine"]


def describe_machine() -> str:
    """One line: CPU model, cores, memory, Python, OS and the load average (1, 5, 15 min)."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    mem = ""
    try:
        pages, size = os.sysconf("SC_PHYS_PAGES"), os.sysconf("SC_PAGE_SIZE")
        mem = f", {pages * size / 2**30:.0f} GiB"
    except (ValueError, OSError):
        pass
    load = ""
    try:
        load = "; load average {:.1f} {:.1f} {:.1f}".format(*os.getloadavg())  # wall times grow with it
    except (AttributeError, OSError):
        pass
    return (f"machine: {cpu}, {os.cpu_count()} cores{mem}; Python {platform.python_version()}; "
            f"{platform.system()} {platform.release()}{load}")
