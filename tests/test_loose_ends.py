"""Loose ends (issue 27, part 5): no traceback from a worker whose sibling died, typed
one-line errors for huge numbers and malformed scheduler addresses, worker counts bounded by
the machine, a bounded instance count per frame, and ``calibrate --meshes FILE``."""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from _forge import copy_library, rehash
from thor.camera import CameraIntrinsics
from thor.cli import main
from thor.errors import ClusterError, CommandError, FrameError, ThorError, WorkerError
from thor.frames import MAX_INSTANCES_PER_FRAME, extract_instances
from thor.library import Library
from thor.parallel.cluster import connect, parse_scheduler
from thor.parallel.pool import WorkerPool
from thor.parallel.workers import fd_workers, max_workers, usable_cpus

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


# --------------------------------------------------------------------------- huge numbers: typed errors
def _numeric_leaves(doc: Any, path: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    if isinstance(doc, dict):
        return [p for k, v in doc.items() for p in _numeric_leaves(v, (*path, k))]
    if isinstance(doc, list):
        return [p for k, v in enumerate(doc[:2]) for p in _numeric_leaves(v, (*path, k))]
    return [path] if isinstance(doc, (int, float)) and not isinstance(doc, bool) else []


@pytest.fixture(scope="module")
def manifest_leaves(small_library: Library) -> list[tuple[Any, ...]]:
    leaves = _numeric_leaves(json.loads((small_library.path / "manifest.json").read_text()))
    return [p for p in leaves if p[0] not in ("files", "sizes")]  # those are the checksums' business


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data(), value=st.sampled_from([10**400, -(10**400), 5e-324, 1e308, -1e308]))
def test_a_huge_number_in_any_manifest_field_loads_or_is_a_typed_error(
    small_library: Library, manifest_leaves: list[tuple[Any, ...]], tmp_path_factory: pytest.TempPathFactory,
    data: st.DataObject, value: float,
) -> None:  # fmt: skip
    leaf = data.draw(st.sampled_from(manifest_leaves))
    lib = copy_library(small_library.path, tmp_path_factory.mktemp("forged") / "lib")

    def edit(m: dict[str, Any]) -> None:
        node = m
        for key in leaf[:-1]:
            node = node[key]
        node[leaf[-1]] = value

    rehash(lib, edit)
    try:
        Library.load(lib)
    except ThorError as exc:
        assert "\n" not in str(exc)
    shutil.rmtree(lib.parent)


@pytest.mark.parametrize(
    ("camera", "phrase"),
    [
        ({"fx": 10**400}, "fx="),
        ({"cy": -(10**400)}, "cy="),
        ({"width": 10**400}, "width="),
        ({"depth_scale": 10**400}, "depth_scale"),
        ({"intrinsic_matrix": [10**400] * 9}, "intrinsic_matrix"),
    ],
)
def test_huge_numbers_in_a_camera_file_are_one_typed_line(
    small_library: Library, tmp_path: Path, capsys: pytest.CaptureFixture[str], camera: dict[str, Any], phrase: str
) -> None:
    intr = CameraIntrinsics(fx=100.0, fy=100.0, cx=3.5, cy=2.5, width=8, height=6)
    np.save(tmp_path / "d.npy", np.full((6, 8), 800, np.uint16))
    np.save(tmp_path / "l.npy", np.ones((6, 8), np.uint8))
    (tmp_path / "cam.json").write_text(json.dumps({**intr.to_dict(), **camera}))
    argv = ["recognize", str(small_library.path), "--depth", str(tmp_path / "d.npy"), "--labels"]
    with pytest.raises(SystemExit) as exc:
        main([*argv, str(tmp_path / "l.npy"), "--intrinsics", str(tmp_path / "cam.json")])
    err = capsys.readouterr().err
    assert exc.value.code == 1 and len(err.splitlines()) == 1, err
    assert err.startswith("thor recognize: error: ") and phrase in err and "unexpected" not in err, err


@pytest.mark.parametrize("key", ["depth_unit", "tolerance_ms", "start", "end", "every"])
@pytest.mark.parametrize("value", [10**400, 1e400, float("nan")])
def test_huge_numbers_in_a_bag_request_are_command_errors(key: str, value: float) -> None:
    pytest.importorskip("rosbags")
    from thor.cli.recording import request_recording

    if key == "every" and not isinstance(value, int):
        value = 10**400  # every is an integer
    with pytest.raises(CommandError, match=f"request key '{key}': expected a finite number"):
        request_recording({"bag": "rec.mcap", "depth_topic": "/depth", key: value}, (0,))


# --------------------------------------------------------------------------- scheduler addresses
@pytest.mark.parametrize(
    ("spec", "phrase"),
    [
        ("tcp://localhost:abc", "port 'abc' is not a number in 1..65535"),
        ("ws://localhost:99999", "port '99999'"),
        ("tcp://h:0", "port '0'"),
        ("inproc://x", "inside the same process only"),
        ("ucx://h:1", "ucx-py"),
        ("http://h:80", "not a Dask transport"),
        ("tcp://" + "a" * 5000 + ":8786", "is not a host name"),
        ("tcp://" + "a" * 64 + ".org:8786", "is not a host name"),  # a DNS label is at most 63
        ("tcp://a..b:1", "is not a host name"),
        ("tcp://[::1:8786", "is not a host name"),
        ("tcp://[::g]:8786", "not an IPv6 address"),
        ("tcp://", "neither local:N"),
    ],
)
def test_malformed_scheduler_addresses_are_cluster_errors(
    spec: str, phrase: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(ClusterError, match=re.escape(phrase)):
        parse_scheduler(spec)
    with pytest.raises(SystemExit) as exc:
        main(["build-library", "--procedural", "-o", str(tmp_path / "lib"), "--scheduler", spec])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and phrase in err and len(err) < 1000 and "Traceback" not in err


@settings(max_examples=200, deadline=None)
@given(
    spec=st.one_of(
        st.text(max_size=60),
        st.builds("{}://{}".format, st.sampled_from(["tcp", "tls", "ws", "inproc", "x"]), st.text(max_size=40)),
    )
)
def test_any_scheduler_text_parses_or_is_a_cluster_error(spec: str) -> None:
    try:
        kind, value = parse_scheduler(spec)
    except ClusterError as exc:
        assert "\n" not in str(exc) and len(str(exc)) < 600
        return
    assert kind in ("local", "address")


def test_a_tls_address_without_certificates_is_a_cluster_error() -> None:
    pytest.importorskip("distributed")
    assert parse_scheduler("tls://host:8786") == ("address", "tls://host:8786")
    with pytest.raises(ClusterError, match=r"tls:// address needs Dask's TLS configuration"):
        with connect("tls://localhost:8786", timeout_s=1.0):
            pass


# --------------------------------------------------------------------------- worker counts
def test_worker_counts_are_bounded_by_the_machine(
    small_library: Library, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    most = max_workers()
    assert most >= 2 and most <= max(2, usable_cpus())
    for argv in (
        ["serve", str(small_library.path), "--workers", str(most + 1)],
        ["recognize", str(small_library.path), "--workers", "100000"],
        ["evaluate", str(small_library.path), str(tmp_path), "--workers", str(most + 1)],
        ["build-library", "--procedural", "-o", str(tmp_path / "lib"), "--jobs", str(most + 1)],
        ["demo", "--quick", "--workers", str(most + 1)],
    ):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        err = capsys.readouterr().err
        assert exc.value.code == 2 and f"at most {most} (" in err and "usable CPUs" in err, (argv, err)
    helps = [_help(cmd) for cmd in ("serve", "recognize", "evaluate", "build-library", "demo")]
    assert all("at most the CPUs" in " ".join(h.split()) for h in helps)


def _help(command: str) -> str:
    from thor.cli.parser import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[command].format_help()


def test_a_pool_beyond_the_open_file_limit_is_refused_before_any_process_starts() -> None:
    pool = WorkerPool(fd_workers() + 1, _pool_tasks.setup, ("ok",))
    with pytest.raises(WorkerError, match="open files"):
        pool.start()
    assert pool._zygote is None


# --------------------------------------------------------------------------- instances per frame
def test_a_label_map_of_thousands_of_ids_is_refused_quickly() -> None:
    intr = CameraIntrinsics(fx=500.0, fy=500.0, cx=320.0, cy=240.0, width=640, height=480)
    depth = np.full((480, 640), 800, np.uint16)
    for n in (MAX_INSTANCES_PER_FRAME + 1, 65535):
        labels = (np.arange(640 * 480) % n + 1).reshape(480, 640).astype(np.uint16)
        t = time.perf_counter()
        with pytest.raises(FrameError, match=f"the frame has {n} instances.*more than the {MAX_INSTANCES_PER_FRAME}"):
            extract_instances(depth, labels, intr)
        assert time.perf_counter() - t < 5.0
    labels = (np.arange(640 * 480) % MAX_INSTANCES_PER_FRAME + 1).reshape(480, 640).astype(np.uint16)
    assert len(extract_instances(depth, labels, intr)) == MAX_INSTANCES_PER_FRAME
    with pytest.raises(FrameError, match="pass instance_ids"):
        extract_instances(depth, labels, intr, instance_ids=range(1, MAX_INSTANCES_PER_FRAME + 2))
    assert len(extract_instances(depth, labels, intr, instance_ids=[1, 2])) == 2


# --------------------------------------------------------------------------- calibrate --meshes FILE
def test_a_mesh_file_is_one_class_everywhere_meshes_are_read(
    small_library: Library, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from thor.synthetic.meshes import load_mesh_set
    from thor.synthetic.procedural import make_object

    path = tmp_path / "soup_can.ply"
    make_object("soup_can").export(path)
    assert list(load_mesh_set(path)) == ["soup_can"]
    lib = copy_library(small_library.path, tmp_path / "lib")
    before = {p: p.read_bytes() for p in lib.rglob("*") if p.is_file()}
    with pytest.raises(SystemExit) as exc:
        main(["calibrate", str(lib), "--meshes", str(path), "--figure", str(tmp_path / "r.png")])
    err = capsys.readouterr().err
    assert exc.value.code == 1 and "not a folder" not in err and "a mesh file holds one class" in err, err
    assert {p: p.read_bytes() for p in lib.rglob("*") if p.is_file()} == before
    assert "a mesh file is one class" in " ".join(_help("calibrate").split())
