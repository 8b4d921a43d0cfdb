"""Answers that are what they say (issue 27, part 4): strict JSON on stdout, request ids,
over-long requests, physical depth units, colour and camera matrices, a library's novelty
scale, and ``thor serve`` answering from the one library it loaded.

Most requests go to ``thor serve`` in this process (``--workers 1``, stdin replaced), every
output line parsed by a strict JSON parser; the library pinning runs a real server with two
worker processes, kills one, and replaces the library folder under it.
"""

from __future__ import annotations

import ast
import io
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from _forge import copy_library, rehash
from _library import CLASSES
from thor.camera import DEPTH_UNIT_RANGE, CameraIntrinsics, check_depth_unit
from thor.cli import main
from thor.cli.serve import MAX_REQUEST_BYTES, recover_id
from thor.errors import IntrinsicsError, InvalidParameterError, LibraryFormatError
from thor.library import Library
from thor.synthetic.procedural import make_object
from thor.synthetic.scene_format import read_frame
from thor.synthetic.scenes import SceneParams, generate_scenes

REPO = Path(__file__).resolve().parents[1]


def strict(line: str) -> Any:
    """``line`` parsed as RFC 8259 JSON: NaN, Infinity and -Infinity are errors."""

    def refuse(name: str) -> None:
        raise ValueError(f"non-standard JSON constant {name} in {line[:200]!r}")

    return json.loads(line, parse_constant=refuse)


class Frames:
    """Two three-object frames as .npy images with their camera files, and a grey PNG."""

    def __init__(self, root: Path) -> None:
        self.root = root
        scenes = root / "scenes"
        generate_scenes({n: make_object(n) for n in CLASSES}, scenes, n=1, seed=6, params=SceneParams(n_objects=(3, 3)))
        self.frames = []
        for k, path in enumerate(sorted(scenes.glob("*.json"))):
            f = read_frame(path)
            depth, labels, camera = root / f"depth{k}.npy", root / f"labels{k}.npy", root / f"camera{k}.json"
            np.save(depth, f.depth)
            np.save(labels, f.labels)
            f.intrinsics.save(camera)
            self.frames.append((depth, labels, camera, f.intrinsics))
        depth0 = np.load(self.frames[0][0])
        self.grey = root / "grey.png"
        Image.fromarray(np.full(depth0.shape, 128, np.uint8), mode="L").save(self.grey)
        self.rgb = root / "rgb.png"
        Image.fromarray(np.full((*depth0.shape, 3), 128, np.uint8)).save(self.rgb)


@pytest.fixture(scope="module")
def frames(tmp_path_factory: pytest.TempPathFactory) -> Frames:
    return Frames(tmp_path_factory.mktemp("answers"))


def serve_in_process(
    lib: Path, lines: list[bytes], monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], *extra: str
) -> tuple[int, list[Any], str]:
    """``thor serve LIB --workers 1`` on ``lines``: (exit code, each stdout line parsed strictly, stderr)."""
    stdin = io.TextIOWrapper(io.BytesIO(b"".join(line + b"\n" for line in lines)))
    monkeypatch.setattr(sys, "stdin", stdin)
    try:
        code = main(["serve", str(lib), "--workers", "1", *extra])
    except SystemExit as exc:
        code = int(exc.code or 0)
    out, err = capsys.readouterr()
    return code, [strict(line) for line in out.splitlines()], err


# --------------------------------------------------------------------------- strict JSON, request ids
def test_serve_answers_are_strict_json_and_ids_are_echoed_or_refused(
    frames: Frames, small_library: Library, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    d0, l0, c0, _ = frames.frames[0]
    one = {"depth": str(d0), "labels": str(l0), "intrinsics": str(c0)}
    big = "x" * (MAX_REQUEST_BYTES + 10)
    requests: list[bytes] = [
        json.dumps({"id": "ok", **one}).encode(),
        b'{"id": NaN, "depth": "%s", "labels": "%s"}' % (str(d0).encode(), str(l0).encode()),
        b'{"id": Infinity}',
        b'{"id": [1, -Infinity]}',
        b'{"id": 1e400}',  # parsed as infinity
        json.dumps({"id": 10**40, **one}).encode(),  # a big integer is standard JSON: echoed
        json.dumps({"id": 7, "depth": big}).encode(),  # over-long, id first: recovered
        json.dumps({"depth": big, "id": 8}).encode(),  # over-long, id after the cut: said so
        b"[" + big.encode() + b"]",
        b'{"id": ' + b"9" * 5000 + b"}",  # beyond Python's 4300-digit int limit
    ]
    code, docs, err = serve_in_process(small_library.path, requests, monkeypatch, capsys)
    assert code == 0 and err == "", err
    assert [d["id"] for d in docs] == ["ok", None, None, None, None, 10**40, 7, None, None, None]
    assert docs[-1]["error_type"] == "CommandError" and "4300 digits" in docs[-1]["error"]
    assert len(docs[0]["instances"]) == 3 and len(docs[5]["instances"]) == 3
    for d in docs[1:5]:
        assert d["error_type"] == "CommandError" and 'request "id"' in d["error"] and "not standard JSON" in d["error"]
    assert "longer than" in docs[6]["error"] and "put" not in docs[6]["error"]
    for d in docs[7:9]:
        assert "longer than" in d["error"] and 'its "id" is not in its first bytes' in d["error"]


@pytest.mark.parametrize(
    ("head", "expected"),
    [
        (b'{"id": 7, "depth": "xx', (True, 7)),
        (b' {"depth": "a", "id": ["r", 2], "labels": "', (True, ["r", 2])),
        (b'{"a": {"id": 3}, "id": 4, "b": "', (True, 4)),  # the top-level id, not a nested one
        (b'{"id": 12', (False, None)),  # may be cut from 1234
        (b'{"id": "abc', (False, None)),
        (b'{"depth": "aaaa', (False, None)),
        (b'{"id": NaN, "x": 1', (False, None)),
        (b"[1, 2", (False, None)),
        (b'{"id": "\xc3', (False, None)),  # cut inside a character
    ],
)
def test_recover_id_reads_only_a_complete_top_level_id(head: bytes, expected: tuple[bool, Any]) -> None:
    assert recover_id(head) == expected


@settings(max_examples=60, deadline=None)
@given(rid=st.one_of(st.integers(), st.text(max_size=20), st.lists(st.integers(), max_size=3)), cut=st.integers(0, 200))
def test_recover_id_never_answers_a_wrong_id(rid: Any, cut: int) -> None:
    line = json.dumps({"id": rid, "depth": "d" * 100}).encode()
    found, got = recover_id(line[:cut])
    assert not found or got == rid


def _json_calls() -> list[tuple[str, int, bool]]:
    """Every ``json.dump``/``json.dumps`` call in the package: (file, line, passes allow_nan=False)."""
    out = []
    for path in sorted((REPO / "python" / "thor").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Attribute)
                and node.func.attr in ("dump", "dumps")
                and isinstance(node.func.value, ast.Name)
                and node.func.value.id == "json"
            ):
                strict_kw = any(
                    k.arg == "allow_nan" and isinstance(k.value, ast.Constant) and k.value.value is False
                    for k in node.keywords
                )
                out.append((str(path.relative_to(REPO)), node.lineno, strict_kw))
    return out


def test_every_json_the_package_writes_is_strict() -> None:
    calls = _json_calls()
    assert len(calls) > 10
    # _io.py: the swap journal (strings and a pid); models.py: skops's own schema, re-serialized
    # as skops wrote it (never an answer; skops reads it back)
    exempt = {"python/thor/_io.py", "python/thor/library/format/models.py"}
    loose = [(f, n) for f, n, ok in calls if not ok and f not in exempt]
    assert loose == [], f"json.dump(s) without allow_nan=False: {loose}"


def test_commands_print_strict_json(
    frames: Frames, small_library: Library, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (d0, l0, c0, _), (d1, l1, _, _) = frames.frames
    lib = str(small_library.path)
    runs = {
        "inspect": ["inspect", lib, "--json"],
        "recognize one": ["recognize", lib, "--depth", str(d0), "--labels", str(l0), "--intrinsics", str(c0)],
        "recognize two": ["recognize", lib, "--depth", str(d0), "--labels", str(l0), "--depth", str(d1), "--labels",
                          str(l1), "--intrinsics", str(c0)],
        "segment": ["segment", "--depth", str(d0), "--intrinsics", str(c0), "-o", str(tmp_path / "seg.png"), "--json"],
    }  # fmt: skip
    for name, argv in runs.items():
        assert main(argv) == 0, name
        out = capsys.readouterr().out
        docs = [strict(out)] if name != "recognize two" else [strict(line) for line in out.splitlines()]
        assert docs and all(isinstance(d, dict) for d in docs), name


def test_a_non_finite_answer_is_a_typed_error_not_a_json_line(capsys: pytest.CaptureFixture[str]) -> None:
    from thor.cli.common import json_text, print_json
    from thor.errors import CommandError

    with pytest.raises(CommandError, match=r"answer\.instances\[1\]\.distance"):
        print_json({"instances": [{"distance": 1.0}, {"distance": math.inf}]})
    assert capsys.readouterr().out == ""
    assert json_text({"a": np.float32(0.5), "b": np.int64(3), "p": Path("x")}) == '{"a": 0.5, "b": 3, "p": "x"}'


# --------------------------------------------------------------------------- what a request may say
def test_serve_refuses_what_a_frame_cannot_be(
    frames: Frames, small_library: Library, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    d0, l0, c0, intr = frames.frames[0]
    one = {"depth": str(d0), "labels": str(l0), "intrinsics": str(c0)}
    k = intr.matrix
    cases: list[tuple[dict[str, Any], str]] = [
        ({"depth_unit": 1e-300}, "depth_unit"),
        ({"depth_unit": 1e308}, "depth_unit"),
        ({"depth_unit": 10**400}, "depth_unit"),
        ({"depth_unit": 11}, "[1e-06, 10]"),
        ({"depth_unit": 1e-7}, "[1e-06, 10]"),
        ({"rgb": str(frames.grey)}, "grey: one channel"),
        ({"kind": "bogus"}, "'auto', 'uwis', 'ocid', 'ycbv', 'thor'"),
        ({"kind": "auto"}, "a one-frame request"),
        ({"frobnicate": 1}, "unknown request keys ['frobnicate']; a request has"),
        ({"intrinsics": {"width": intr.width, "height": intr.height, "intrinsic_matrix": k.reshape(-1).tolist()}},
         "looks transposed"),  # row-major where Open3D is column-major
        ({"intrinsics": {**intr.to_dict(), "fx": 10**400}}, "not a finite number a double can hold"),
        ({"intrinsics": {"K": [10**400, 0, 1, 0, 1, 1, 0, 0, 1], "width": 4, "height": 4}}, "9 numbers"),
    ]  # fmt: skip
    lines = [json.dumps({"id": n, **one, **change}).encode() for n, (change, _) in enumerate(cases)]
    lines.append(json.dumps({"id": "folder", "folder": str(frames.root / "scenes"), "kind": "bogus"}).encode())
    lines.append(json.dumps({"id": "fine", **one, "rgb": str(frames.rgb), "depth_unit": 0.001}).encode())
    code, docs, err = serve_in_process(small_library.path, lines, monkeypatch, capsys)
    assert code == 0 and err == "", err
    by_id = {d["id"]: d for d in docs}
    for n, (change, phrase) in enumerate(cases):
        assert "error" in by_id[n], (change, by_id[n])
        assert phrase in by_id[n]["error"], (change, by_id[n]["error"])
    assert "'auto'" in by_id["folder"]["error"]
    assert len(by_id["fine"]["instances"]) == 3


@pytest.mark.parametrize(
    ("values", "phrase"),
    [
        ([600, 0, 0, 0, 600, 0, 320, 240, 1], "looks transposed"),  # ROS K written column-major
        ([600, 2, 320, 0, 600, 240, 0, 0, 1], "not a pinhole matrix"),  # skew
        ([600, 0, 320, 0, 600, 240, 0, 0, 2], "not a pinhole matrix"),  # not normalized
        ([600, 0, 320, 0, -600, 240, 0, 0, 1], "not a pinhole matrix"),
        ([600, 0, 320, 1, 600, 240, 0, 0, 1], "not a pinhole matrix"),
        ([600, 0, 320, 0, 600, 240, 1, 0, 1], "not a pinhole matrix"),
        ([600, 0, 320, 0, 600, 240, 0, 0, 1e400], "9 numbers"),
    ],
)
def test_a_camera_matrix_must_have_the_pinhole_zeros(values: list[float], phrase: str, tmp_path: Path) -> None:
    path = tmp_path / "camera_info.yaml"
    path.write_text(f"width: 640\nheight: 480\nK: {json.dumps(values)}\n".replace("Infinity", ".inf"))
    with pytest.raises(IntrinsicsError, match=phrase):
        CameraIntrinsics.read(path)
    ok = CameraIntrinsics.read({"width": 640, "height": 480, "K": [600, 0, 320, 0, 610, 240, 0, 0, 1]})
    assert (ok.fx, ok.fy, ok.cx, ok.cy) == (600, 610, 320, 240)


@settings(max_examples=100, deadline=None)
@given(unit=st.one_of(st.floats(), st.integers(-(10**400), 10**400)))
def test_depth_unit_is_refused_outside_its_physical_range(unit: float) -> None:
    lo, hi = DEPTH_UNIT_RANGE
    try:
        got = check_depth_unit(unit)
    except InvalidParameterError as exc:
        assert "metres per raw depth unit" in str(exc)
        assert not (isinstance(unit, float) and lo <= unit <= hi)
        return
    assert lo <= got <= hi


def test_depth_unit_option_is_bounded(capsys: pytest.CaptureFixture[str]) -> None:
    for bad in ("1e-300", "11", "nan", "x"):
        with pytest.raises(SystemExit) as exc:
            main(["segment", "--depth", "d.npy", "--intrinsics", "c.json", "-o", "o.png", "--depth-unit", bad])
        assert exc.value.code == 2
        assert "--depth-unit" in capsys.readouterr().err


# --------------------------------------------------------------------------- a library's novelty scale
@pytest.mark.parametrize(
    "scale",
    [5e-324, 0.0, -1.0, 1e13, 10**400, "1", None, True],
    ids=["subnormal", "zero", "negative", "1e13", "400 digits", "string", "null", "bool"],
)
def test_a_novelty_scale_outside_its_range_is_refused_at_load(
    small_library: Library, tmp_path: Path, scale: Any
) -> None:
    lib = copy_library(small_library.path, tmp_path / "lib")

    def edit(m: dict[str, Any]) -> None:
        next(iter(m["novelty"]["models"].values()))["scale"] = scale

    rehash(lib, edit)
    with pytest.raises(LibraryFormatError, match=r"a scale in \[1e-12, 1e\+12\]"):
        Library.load(lib)


def test_a_novelty_scale_at_its_floor_loads_and_gives_finite_distances(small_library: Library, tmp_path: Path) -> None:
    lib = copy_library(small_library.path, tmp_path / "lib")

    def edit(m: dict[str, Any]) -> None:
        for entry in m["novelty"]["models"].values():
            entry["scale"] = 1e-12

    rehash(lib, edit)
    loaded = Library.load(lib)
    stats = next(iter(loaded.novelty_.values()))
    for hidden in (np.zeros((1, stats.dim)), np.full((1, stats.dim), 1e6)):
        assert np.isfinite(stats.distance(hidden)).all()


# --------------------------------------------------------------------------- one library per server
def _children(pid: int) -> list[int]:
    text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    return [int(p) for p in text.split()]


def _ask(proc: subprocess.Popen[str], request: dict[str, Any]) -> Any:
    assert proc.stdin is not None and proc.stdout is not None
    proc.stdin.write(json.dumps(request) + "\n")
    proc.stdin.flush()
    return strict(proc.stdout.readline())


@pytest.mark.parametrize("change", ["replaced", "removed"])
def test_serve_stops_rather_than_restart_workers_on_another_library(
    frames: Frames, small_library: Library, tmp_path: Path, change: str
) -> None:
    d0, l0, c0, _ = frames.frames[0]
    lib = copy_library(small_library.path, tmp_path / "lib")
    one = {"depth": str(d0), "labels": str(l0), "intrinsics": str(c0)}
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO / "python"), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen(
        [sys.executable, "-m", "thor", "serve", str(lib), "--workers", "2"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        first = _ask(proc, {"id": 1, **one})
        assert len(first["instances"]) == 3, first
        if change == "replaced":  # the same models, another library: its manifest differs
            rehash(lib, lambda m: m.update(created="2000-01-01T00:00:00+00:00"))
        else:
            shutil.rmtree(lib)
        zygote = _children(proc.pid)
        assert zygote, "no worker process"
        os.kill(zygote[0], signal.SIGKILL)
        time.sleep(0.5)
        second = _ask(proc, {"id": 2, **one})  # the pool finds its worker dead
        assert second["error_type"] == "WorkerError", second
        third = _ask(proc, {"id": 3, **one})  # a new pool would load the folder's library: refused
        assert third["id"] == 3 and third["error_type"] == "LibraryChangedError", third
        assert ("changed or replaced" if change == "replaced" else "can no longer be read") in third["error"]
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 1
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("thor serve: error: library"), err
    assert "Traceback" not in err
