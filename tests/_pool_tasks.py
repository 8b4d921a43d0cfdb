"""Set-up and task functions for tests/test_pool.py's worker pools (imported by the workers)."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any


def setup(kind: str) -> Callable[..., Any]:
    if kind == "fail":
        raise ValueError("cannot set up: the test said so")
    return task


def task(what: str, value: float = 0.0) -> Any:
    if what == "double":
        return 2 * value
    if what == "pid":
        time.sleep(value)
        return os.getpid()
    if what == "die":
        os._exit(3)
    if what == "raise":
        raise RuntimeError("a bug in the task")
    if what == "threads":
        return len(os.listdir(f"/proc/{os.getpid()}/task"))
    raise AssertionError(what)
