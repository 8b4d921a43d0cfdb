"""thor.parallel.pool: a zygote worker pool that never imports the caller's script."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from _processes import alive, assert_workers_exit
from thor.errors import WorkerError
from thor.parallel.pool import WorkerPool

TESTS = Path(__file__).resolve().parent
sys.path.insert(0, str(TESTS))
import _pool_tasks  # noqa: E402


@pytest.fixture(autouse=True)
def _tasks_importable(monkeypatch: pytest.MonkeyPatch) -> None:
    # the tests folder first, then whatever thor is under test (an owner script imports it too)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(TESTS), *filter(None, [os.environ.get("PYTHONPATH")])]))


def test_map_returns_results_in_task_order_from_every_worker() -> None:
    pool = WorkerPool(2, _pool_tasks.setup, ("ok",), env={"OPENBLAS_NUM_THREADS": "1"})
    try:
        assert pool.map([("double", float(k)) for k in range(7)]) == [2.0 * k for k in range(7)]
        pids = pool.map([("pid", 0.3), ("pid", 0.3)])
        assert len(set(pids)) == 2 and os.getpid() not in pids
        assert pool.map([]) == []
    finally:
        pool.close()


def test_a_worker_that_dies_is_a_worker_error_and_the_pool_restarts() -> None:
    pool = WorkerPool(2, _pool_tasks.setup, ("ok",))
    try:
        with pytest.raises(WorkerError, match="died"):
            pool.map([("die",), ("double", 1.0)])
        assert pool.map([("double", 2.0)]) == [4.0]
        with pytest.raises(WorkerError, match="a bug in the task"):
            pool.map([("raise",)])
    finally:
        pool.close()


def test_a_set_up_that_fails_is_a_worker_error_with_its_reason() -> None:
    pool = WorkerPool(2, _pool_tasks.setup, ("fail",))
    with pytest.raises(WorkerError, match="ValueError: cannot set up: the test said so"):
        pool.start()


_OWNER = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1])
import _pool_tasks
from thor.parallel.pool import WorkerPool
pool = WorkerPool(2, _pool_tasks.setup, ("ok",))
print(json.dumps(pool.map([("pid", 0.3), ("pid", 0.3)])), flush=True)
time.sleep(600)
"""


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_workers_exit_when_their_owner_is_killed() -> None:
    owner = subprocess.Popen([sys.executable, "-c", _OWNER, str(TESTS)], stdout=subprocess.PIPE, text=True)
    try:
        assert owner.stdout is not None
        pids = json.loads(owner.stdout.readline())
        assert len(set(pids)) == 2 and all(alive(p) for p in pids)
    finally:
        owner.kill()
        owner.wait(timeout=30)
        if owner.stdout is not None:
            owner.stdout.close()
    assert_workers_exit(pids, "owner", poll=0.1)


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs /proc")
def test_forked_workers_start_without_blas_threads() -> None:
    pool = WorkerPool(2, _pool_tasks.setup, ("ok",), env={"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"})
    try:
        counts = pool.map([("threads",), ("threads",)])
    finally:
        pool.close()
    assert counts == [2, 2]  # the main thread and the exit-with-parent watchdog
