"""Library builds and evaluations on a Dask cluster (thor.parallel.cluster): the same library file for
file as a local build, a killed worker retried, a broken mesh failing once with its name, the
same evaluation records, and every bad scheduler / cache input a typed error."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import trimesh

distributed = pytest.importorskip("distributed", reason="the 'cluster' extra (dask, distributed) is not installed")

from _library import CLASSES, CONFIG  # noqa: E402
from thor.errors import ClusterError, MeshError  # noqa: E402
from thor.library import Library, build_library  # noqa: E402
from thor.parallel.cluster import connect, parse_scheduler  # noqa: E402
from thor.synthetic.procedural import make_object  # noqa: E402

#: The shared small config, with held-out views (so the metrics are compared too).
BUILD = replace(CONFIG, heldout_fraction=0.15)


def _files(lib: Path) -> dict[str, str]:
    """The manifest's sha256 of every file (models), and the manifest less its time fields."""
    manifest = json.loads((lib / "manifest.json").read_text())
    return manifest["files"]


def _same_manifest(a: Path, b: Path) -> None:
    ma, mb = (json.loads((p / "manifest.json").read_text()) for p in (a, b))
    for m in (ma, mb):
        m.pop("created")
        for metrics in m["metrics"].values():
            metrics.pop("fit_seconds")
    assert ma == mb


@pytest.fixture(scope="module")
def meshes() -> dict[str, trimesh.Trimesh]:
    return {n: make_object(n) for n in CLASSES}


@pytest.fixture(scope="module")
def serial(meshes: dict[str, trimesh.Trimesh], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The reference: a build in this process (n_jobs = 1)."""
    path = tmp_path_factory.mktemp("serial") / "lib"
    build_library(meshes, path, replace(BUILD, n_jobs=1), progress=False)
    return path


@pytest.fixture(scope="module")
def cluster() -> Iterator[Any]:
    """A LocalCluster of 2 single-threaded worker processes, and its client."""
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0", silence_logs=50
    ) as lc:
        with distributed.Client(lc) as client:
            yield lc, client


# --------------------------------------------------------------------------- bit-identical
def test_cluster_build_equals_the_serial_build_file_by_file(
    serial: Path, meshes: dict[str, trimesh.Trimesh], cluster: Any, tmp_path: Path
) -> None:
    _, client = cluster
    report = build_library(meshes, tmp_path / "lib", BUILD, progress=False, scheduler=client)
    assert _files(tmp_path / "lib") == _files(serial)
    _same_manifest(tmp_path / "lib", serial)
    # every task ran on a worker process, and the report says where and how long
    kinds = {t.kind for t in report.tasks}
    assert kinds == {"samples", "model"}
    assert {t.worker for t in report.tasks} <= set(report.worker_peak_rss_mib)
    assert all(w.split(":")[1] != str(os.getpid()) for w in report.worker_peak_rss_mib)
    assert all(t.seconds > 0 for t in report.tasks)


@pytest.mark.slow  # 15 s at load 2; the bit-identical cluster build stays in the default suite
def test_local_processes_and_a_resumed_build_give_the_same_files(
    serial: Path, meshes: dict[str, trimesh.Trimesh], tmp_path: Path
) -> None:
    build_library(meshes, tmp_path / "a", replace(BUILD, n_jobs=2), cache_dir=tmp_path / "cache", progress=False)
    assert _files(tmp_path / "a") == _files(serial)
    again = build_library(meshes, tmp_path / "b", BUILD, cache_dir=tmp_path / "cache", progress=False)
    assert sorted(again.cached_objects) == sorted(CLASSES)
    assert _files(tmp_path / "b") == _files(serial)
    assert not list((tmp_path / "cache").glob(".train-*"))  # the training matrices are removed


def test_local_scheduler_spec_starts_and_stops_its_own_cluster(
    serial: Path, meshes: dict[str, trimesh.Trimesh], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    build_library(meshes, tmp_path / "lib", BUILD, progress=True, scheduler="local:2")
    assert _files(tmp_path / "lib") == _files(serial)
    err = capsys.readouterr().err
    assert "Dask dashboard: http://" in err
    assert "classifiers" in err and "/18 [" in err, err[-2000:]  # the task bar: done/total, ETA


# --------------------------------------------------------------------------- failures
@pytest.mark.slow  # 27 s at load 2; the bit-identical cluster build stays in the default suite
def test_a_killed_worker_is_retried_and_the_library_is_unchanged(
    serial: Path, meshes: dict[str, trimesh.Trimesh], tmp_path: Path
) -> None:
    killed: list[int] = []
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0", silence_logs=50
    ) as lc:
        with distributed.Client(lc) as client:
            stop = threading.Event()
            pids = client.run(os.getpid)  # before the build: a dying worker cannot answer
            problems: list[BaseException] = []

            def killer() -> None:
                # kill the worker running the first rendering task it sees, once
                try:
                    while not stop.is_set() and not killed:
                        busy = [w for w, keys in client.processing().items() if any("samples" in str(k) for k in keys)]
                        if busy:
                            os.kill(pids[busy[0]], signal.SIGKILL)
                            killed.append(pids[busy[0]])
                            return
                        time.sleep(0.02)
                except BaseException as exc:  # reported by the test below
                    problems.append(exc)

            thread = threading.Thread(target=killer, daemon=True)
            thread.start()
            try:
                report = build_library(meshes, tmp_path / "lib", BUILD, progress=False, scheduler=client)
            finally:
                stop.set()
                thread.join()
    assert not problems and killed, f"no rendering task was seen running ({problems})"
    assert _files(tmp_path / "lib") == _files(serial)
    assert str(killed[0]) not in {w.split(":")[1] for w in report.worker_peak_rss_mib}


class _Count:
    """Scheduler plugin: how often each task key started processing."""

    name = "thor-test-count"

    def __init__(self) -> None:
        self.started: dict[str, int] = {}

    def transition(self, key: Any, start: str, finish: str, *args: Any, **kwargs: Any) -> None:
        if finish == "processing":
            self.started[str(key)] = self.started.get(str(key), 0) + 1


def test_a_broken_mesh_fails_the_build_once_with_its_name(
    meshes: dict[str, trimesh.Trimesh], cluster: Any, tmp_path: Path
) -> None:
    from distributed.diagnostics.plugin import SchedulerPlugin

    lc, client = cluster
    plugin = type("Count", (_Count, SchedulerPlugin), {})()
    lc.scheduler.add_plugin(plugin)
    try:
        broken = dict(meshes)
        broken["zz_broken"] = trimesh.Trimesh(vertices=np.zeros((3, 3)), faces=np.zeros((0, 3), dtype=np.int64))
        with pytest.raises(MeshError, match=r"samples of class 'zz_broken', views \d+-\d+: .*zz_broken.* no triangles"):
            build_library(broken, tmp_path / "lib", BUILD, progress=False, scheduler=client)
    finally:
        lc.scheduler.remove_plugin(name=plugin.name)
    mine = {k: v for k, v in plugin.started.items() if "zz_broken" in k}
    assert mine and set(mine.values()) == {1}  # each of its tasks ran once: no retries
    assert not (tmp_path / "lib").exists()


def test_a_remote_cluster_needs_a_shared_cache_folder(
    serial: Path, meshes: dict[str, trimesh.Trimesh], cluster: Any, tmp_path: Path
) -> None:
    lc, _ = cluster
    address = lc.scheduler_address  # a URL: treated like any remote scheduler
    with pytest.raises(ClusterError, match=r"needs cache_dir \(--cache-dir\) on a path every worker can read"):
        build_library(meshes, tmp_path / "lib", BUILD, progress=False, scheduler=address)
    build_library(meshes, tmp_path / "lib", BUILD, cache_dir=tmp_path / "cache", progress=False, scheduler=address)
    assert _files(tmp_path / "lib") == _files(serial)


@pytest.mark.parametrize(
    "spec, message",
    [
        ("local", "neither local:N"),
        ("local:0", "1 <= N <= 1024"),
        ("local:x", "neither local:N"),
        ("127.0.0.1:8786", "neither local:N"),
        ("tcp://", "neither local:N"),
        ("", "neither local:N"),
    ],
)
def test_bad_scheduler_specs_are_typed_errors(spec: str, message: str) -> None:
    with pytest.raises(ClusterError, match=message):
        parse_scheduler(spec)


def test_good_scheduler_specs() -> None:
    assert parse_scheduler("local:3") == ("local", 3)
    assert parse_scheduler(" tcp://10.0.0.5:8786 ") == ("address", "tcp://10.0.0.5:8786")
    assert parse_scheduler("tls://host:8786") == ("address", "tls://host:8786")


def test_an_unreachable_scheduler_is_a_typed_error() -> None:
    with pytest.raises(ClusterError, match=r"cannot reach the Dask scheduler at tcp://127.0.0.1:9 within 2 s"):
        with connect("tcp://127.0.0.1:9", timeout_s=2.0):
            pass


# --------------------------------------------------------------------------- evaluation
def test_cluster_evaluation_gives_the_local_records(small_library: Library, cluster: Any, tmp_path: Path) -> None:
    from thor.datasets import open_dataset
    from thor.evaluation.run import evaluate_dataset
    from thor.recognize import Recognizer, RecognizerParams
    from thor.synthetic.scenes import LOWER_CAMERA, SceneParams, generate_scenes
    from thor.synthetic.views import DEFAULT_INTRINSICS

    _, client = cluster
    params = SceneParams(
        n_objects=(2, 3), intrinsics=DEFAULT_INTRINSICS.scaled(0.5), cameras=(LOWER_CAMERA,), noise=None
    )
    generate_scenes({n: make_object(n) for n in CLASSES}, tmp_path / "scenes", 4, seed=5, params=params)
    ds = open_dataset(tmp_path / "scenes", "thor", classes=small_library.classes_)
    rec = Recognizer(small_library, RecognizerParams(max_workers=1))
    local = evaluate_dataset(rec, ds, progress=False)
    remote = evaluate_dataset(rec, ds, progress=False, scheduler=client)
    assert len(local) >= 8
    assert [replace(r, time_ms=None) for r in remote] == [replace(r, time_ms=None) for r in local]


# --------------------------------------------------------------------------- command line
def test_cli_refuses_a_bad_scheduler_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from thor.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["build-library", "--procedural", "-o", str(tmp_path / "lib"), "--scheduler", "head:8786"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--scheduler: scheduler 'head:8786' is neither local:N" in err and "tcp://HOST:8786" in err
    assert not (tmp_path / "lib").exists()


def test_cli_evaluate_on_a_cluster_prints_the_local_summary(
    small_library: Library, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from thor.cli import main
    from thor.synthetic.scenes import LOWER_CAMERA, SceneParams, generate_scenes
    from thor.synthetic.views import DEFAULT_INTRINSICS

    params = SceneParams(n_objects=(2, 3), intrinsics=DEFAULT_INTRINSICS.scaled(0.5), cameras=(LOWER_CAMERA,))
    generate_scenes({n: make_object(n) for n in CLASSES}, tmp_path / "scenes", 3, seed=8, params=params)
    docs = []
    for extra in ([], ["--scheduler", "local:2"]):
        args = ["evaluate", str(small_library.path), str(tmp_path / "scenes"), "-o", str(tmp_path / f"r{len(docs)}")]
        assert main([*args, "--json", *extra]) == 0
        doc = json.loads(capsys.readouterr().out)
        doc["heuristics"].pop("time")
        docs.append(doc)
    assert docs[0] == docs[1]
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", str(small_library.path), str(tmp_path / "scenes"), "--segment", "--scheduler", "local:2"])
    assert exc.value.code == 2
    assert "--scheduler cannot be combined with --segment" in capsys.readouterr().err


def test_local_workers_run_without_dasks_malloc_trim_setting() -> None:
    # Dask's nanny sets MALLOC_TRIM_THRESHOLD_, which made MLP fits ~45 % slower (thor.parallel.cluster).
    import dask

    with connect("local:1", progress=False) as client:
        env = client.run(
            lambda: (os.environ.get("MALLOC_TRIM_THRESHOLD_"), dask.config.get("distributed.worker.profile.enabled"))
        )
    assert list(env.values()) == [(None, False)]
