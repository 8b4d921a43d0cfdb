"""Loose ends (issue 27, part 5): no traceback from a worker whose sibling died, typed
one-line errors for huge numbers and malformed scheduler addresses, worker counts bounded by
the machine, a bounded instance count per frame, and ``calibrate --meshes FILE``."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import pytest

from thor.errors import WorkerError
from thor.parallel.pool import WorkerPool

TESTS = Path(__file__).resolve().parent
sys.path.insert(0, str(TESTS))
import _pool_tasks  # noqa: E402


# --------------------------------------------------------------------------- a worker whose sibling died
def test_a_busy_worker_whose_sibling_died_ends_without_a_traceback(
    monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(TESTS), *filter(None, [os.environ.get("PYTHONPATH")])]))
    for busy in (0.5, 1.0):  # the survivor answers after the owner closed the pool
        pool = WorkerPool(2, _pool_tasks.setup, ("ok",))
        try:
            with pytest.raises(WorkerError, match="died"):
                pool.map([("die",), ("pid", busy)])
        finally:
            pool.close()
        time.sleep(busy + 0.5)
    err = capfd.readouterr().err
    assert "Traceback" not in err and "BrokenPipeError" not in err, err
