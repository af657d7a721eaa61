"""Where a result came from: machine, git revision, date (written next to benchmarks/results)."""

from __future__ import annotations

import datetime as dt
import os
import platform
import subprocess
from pathlib import Path

_SOURCE_ROOT = Path(__file__).resolve().parents[2]


def cpu_model() -> str:
    """E.g. ``Intel(R) Xeon(R) Processor (x86_64), 2 cores``."""
    model = platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = f"{line.split(':', 1)[1].strip()} ({platform.machine()})"
                break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores"


def git_revision() -> str:
    """``<sha>`` of the source tree, with ``-dirty`` when it has uncommitted changes."""
    try:
        sha = subprocess.run(["git", "-C", str(_SOURCE_ROOT), "rev-parse", "HEAD"],
                             capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(_SOURCE_ROOT), "status", "--porcelain",
                                "--untracked-files=no"],
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return sha + ("-dirty" if dirty else "")


def utc_now() -> str:
    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
