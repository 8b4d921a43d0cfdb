"""Helpers for tests that kill an owner process and check that its workers follow it."""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Sequence
from pathlib import Path


def alive(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie (Linux ``/proc``)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def assert_workers_exit(pids: Sequence[int], owner: str, timeout: float = 60.0, poll: float = 0.25) -> None:
    """Wait up to ``timeout`` s for every process in ``pids`` to end; kill any left (so a
    failing test never leaves them running) and fail naming them and their ``owner``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and any(alive(p) for p in pids):
        time.sleep(poll)
    left = [p for p in pids if alive(p)]
    for p in left:
        os.kill(p, signal.SIGKILL)
    assert not left, f"workers {left} outlived their killed {owner}"
