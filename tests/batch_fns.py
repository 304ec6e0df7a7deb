"""Functions the executor tests map over (importable by spawned worker processes)."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path


def square_or_fail(item):
    """item = (x, flag_dir): x == 3 raises; x == 5 kills its worker the first time; x == 7 hangs."""
    x, flag_dir = item
    if x == 3:
        raise ValueError("three is refused")
    if x == 5:
        flag = Path(flag_dir) / "killed-once"
        if not flag.exists():
            flag.write_text("x")
            os.kill(os.getpid(), signal.SIGKILL)
    if x == 7:
        time.sleep(60)
    return x * x


def pid_of_worker(x):
    """The worker's pid, after a pause long enough that every worker takes a share."""
    time.sleep(0.05)
    return os.getpid()


def always_die(x):
    os.kill(os.getpid(), signal.SIGKILL)
