"""Hostile inputs (issue 14, classes 2 and 3): memory bombs in small files and inputs that
used to print a traceback.

Every command is run as a subprocess (``python -m thor.cli``) on a table of corrupt inputs
generated in ``tmp_path``, under a 3 GiB address-space cap and a timeout, so a bomb can never
take the machine down; each must exit 1 (2 for usage errors) with exactly one stderr line
``thor <command>: error: ...`` naming the input, and never a traceback.  The checked readers
of :mod:`thor._files` and the library/cache validation have unit tests below.
"""

from __future__ import annotations

import hashlib
import json
import os
import resource
import shutil
import struct
import subprocess
import sys
import zipfile
import zlib
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

from thor import _files
from thor.camera import CameraIntrinsics
from thor.errors import (
    CacheMismatchError,
    DatasetError,
    InputFileError,
    LibraryFormatError,
    LibraryIntegrityError,
    MeshError,
)
from thor.library import Library, LibraryConfig, build_library
from thor.library.classifiers import ClassifierConfig
from thor.library.config import TrainsetConfig
from thor.library.trainset import check_cache_dir, load_samples
from thor.synthetic.procedural import CLASS_NAMES

CLI = (sys.executable, "-m", "thor.cli")
MEMORY_CAP = 3 * 2**30  # bytes of address space per command
TIMEOUT = 300.0  # seconds per command: a hang guard, generous for a loaded 2-core machine
ENV = {**os.environ, "PYTHONIOENCODING": "utf-8", "MPLBACKEND": "Agg"}
CLASSES = ("cracker_box", "soup_can", "bottle")
#: A 3-class library in ~3 s (tests/test_cli.py's settings).
CONFIG = LibraryConfig(
    trainset=TrainsetConfig(view_step_deg=45.0, polar_min_deg=30.0, polar_max_deg=150.0),
    classifier=ClassifierConfig(hidden_layers=(32,), max_epochs=20, patience=4),
    n_jobs=1,
)
#: 343 bytes whose one entry expands to 9^9 strings (the entry has no label, so the old
#: error message formatted all of it).
BILLION_LAUGHS = (
    'obj: {pose: [&a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"], '
    + ", ".join(f"&{chr(98 + i)} [{','.join(['*' + chr(97 + i)] * 9)}]" for i in range(8))
    + "]}\n"
)


def _cap() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_CAP, MEMORY_CAP))


@dataclass(frozen=True)
class Run:
    argv: tuple[str, ...]
    code: int
    out: str
    err: str

    def __str__(self) -> str:
        head = f"$ {' '.join(self.argv)}\n-> exit {self.code}\n"
        return head + f"--- stdout ---\n{self.out[-1500:]}\n--- stderr ---\n{self.err[-3000:]}"


def thor(*args: object, stdout: Any = subprocess.PIPE) -> Run:
    argv = (*CLI, *(str(a) for a in args))
    proc = subprocess.Popen(
        argv,
        env=ENV,
        stdin=subprocess.DEVNULL,
        stdout=stdout,
        stderr=subprocess.PIPE,
        text=True,
        errors="replace",
        preexec_fn=_cap,
    )
    try:
        out, err = proc.communicate(timeout=TIMEOUT)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"timed out after {TIMEOUT:.0f} s (a bomb?): {' '.join(argv)}\n{err[-2000:]}")
    return Run(argv, proc.returncode, out or "", err)


# --------------------------------------------------------------------------- corrupt files
def png_header(path: Path, width: int, height: int) -> Path:
    """A tiny PNG whose IHDR claims ``width`` x ``height`` 8-bit grey pixels."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    idat = zlib.compress(b"\0" * 1000)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b""))
    return path


def npy_header(path: Path, shape: tuple[int, ...], descr: str = "<f8", data: bytes = b"\0" * 64) -> Path:
    """A ``.npy`` file whose header claims ``shape`` but holds only ``data``."""
    header = repr({"descr": descr, "fortran_order": False, "shape": shape}).encode()
    header += b" " * (63 - (10 + len(header)) % 64) + b"\n"
    path.write_bytes(b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header + data)
    return path


def ply_header(path: Path, vertices: int = 10**9) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(
        b"ply\nformat binary_little_endian 1.0\n"
        + f"element vertex {vertices}\n".encode()
        + b"property float x\nproperty float y\nproperty float z\n"
        + b"element face 1\nproperty list uchar int vertex_indices\nend_header\n"
        + b"\0" * 100
    )
    return path


BINARY = bytes(range(256)) * 8


@dataclass
class Inputs:
    root: Path
    lib: Path

    def file(self, name: str, content: bytes | str) -> Path:
        p = self.root / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(content.encode() if isinstance(content, str) else content)
        return p

    def good_depth(self) -> Path:
        return self._png("good/depth.png", np.full((48, 64), 700, np.uint16))

    def good_labels(self) -> Path:
        return self._png("good/labels.png", np.zeros((48, 64), np.uint8))

    def good_intrinsics(self) -> Path:
        return self.file(
            "good/intr.json", json.dumps({"fx": 50.0, "fy": 50.0, "cx": 32.0, "cy": 24.0, "width": 64, "height": 48})
        )

    def _png(self, name: str, arr: np.ndarray) -> Path:
        p = self.root / name
        p.parent.mkdir(parents=True, exist_ok=True)
        if not p.exists():
            Image.fromarray(arr).save(p)
        return p

    def tampered(self, name: str, edit: Callable[[dict[str, Any]], None]) -> Path:
        """A copy of the library with its manifest edited and rehashed with its sidecar."""
        out = self.root / "libs" / name
        shutil.copytree(self.lib, out)
        doc = json.loads((out / "manifest.json").read_text())
        edit(doc)
        text = (json.dumps(doc, indent=2, sort_keys=True) + "\n").encode()
        (out / "manifest.json").write_bytes(text)
        (out / "manifest.sha256").write_text(f"{hashlib.sha256(text).hexdigest()}  manifest.json\n")
        return out

    def skops_bomb(self) -> Path:
        """A copy of the library whose first model's schema.json inflates to 200 MB (rehashed)."""
        out = self.root / "libs" / "skops-bomb"
        if out.exists():
            return out
        shutil.copytree(self.lib, out)
        doc = json.loads((out / "manifest.json").read_text())
        key, entry = sorted(doc["models"].items())[0]
        model = out / entry["file"]
        with zipfile.ZipFile(model, "w", zipfile.ZIP_DEFLATED) as z, z.open("schema.json", "w") as fh:
            fh.write(b'{"__class__": "dict", "__module__": "builtins", "__loader__": "DictNode", "pad": "')
            block = b" " * 2**20
            for _ in range(200):
                fh.write(block)
            fh.write(b'"}')
        data = model.read_bytes()
        digest = hashlib.sha256(data).hexdigest()
        doc["files"][entry["file"]] = digest
        doc["sizes"][entry["file"]] = len(data)
        doc["models"][key]["sha256"] = digest
        text = (json.dumps(doc, indent=2, sort_keys=True) + "\n").encode()
        (out / "manifest.json").write_bytes(text)
        (out / "manifest.sha256").write_text(f"{hashlib.sha256(text).hexdigest()}  manifest.json\n")
        return out

    def uwis(self, name: str, poses: bytes | str) -> Path:
        images = self.root / "uwis" / name / "0041" / "images"
        images.mkdir(parents=True)  # the UW-IS camera's 1280 x 720
        Image.fromarray(np.full((720, 1280), 700, np.uint16)).save(images / "000000_depth.png")
        Image.fromarray(np.ones((720, 1280), np.uint8)).save(images / "000000_labels.png")
        (images / "000000_poses.yaml").write_bytes(poses.encode() if isinstance(poses, str) else poses)
        return images.parents[1]

    def thor_scene(self, name: str, doc: bytes | str | dict[str, Any]) -> Path:
        root = self.root / "thor" / name
        root.mkdir(parents=True)
        shutil.copy(self.good_depth(), root / "s_depth.png")
        shutil.copy(self.good_labels(), root / "s_labels.png")
        text = json.dumps(doc) if isinstance(doc, dict) else doc
        (root / "s.json").write_bytes(text.encode() if isinstance(text, str) else text)
        return root

    def scene_doc(self, **changes: Any) -> dict[str, Any]:
        intr = json.loads(self.good_intrinsics().read_text())
        doc = {
            "format": "thor-scene",
            "version": 1,
            "scene_id": "s",
            "intrinsics": intr,
            "camera_to_world": np.eye(4).tolist(),
            "depth_unit_m": 0.001,
            "depth_file": "s_depth.png",
            "labels_file": "s_labels.png",
            "instances": [],
        }
        doc.update(changes)
        return doc

    def ocid(self, class_map: bytes) -> tuple[Path, Path]:
        seq = self.root / "ocid" / "seq01"
        for sub in ("depth", "label"):
            (seq / sub).mkdir(parents=True)
        shutil.copy(self.good_depth(), seq / "depth" / "a.png")
        shutil.copy(self.good_labels(), seq / "label" / "a.png")
        return seq.parent, self.file("ocid-classes.csv", class_map)

    def cache(self, name: str, content: Callable[[Path], None] | None = None, stamp: str | None = None) -> Path:
        cdir = self.root / "caches" / name
        cdir.mkdir(parents=True)
        if stamp is not None:
            (cdir / "trainset.json").write_text(stamp)
            return cdir
        check_cache_dir(cdir, TrainsetConfig(view_step_deg=45.0))
        assert content is not None
        for cls in CLASS_NAMES:  # every procedural object cached: the build reads, never renders
            content(cdir / f"{cls}.npz")
        return cdir


def _npz(**arrays: np.ndarray) -> Callable[[Path], None]:
    def write(path: Path) -> None:
        with open(path, "wb") as fh:
            np.savez(fh, **arrays)

    return write


def _samples(images: np.ndarray, m: int) -> dict[str, np.ndarray]:
    meta = np.frombuffer(json.dumps({"skipped": {}, "mesh_sha256": "x"}).encode(), dtype=np.uint8)
    return {
        "images": images,
        "n_slices": np.ones(m, np.int16),
        "groups": np.ones((m, 3), bool),
        "view": np.arange(m, dtype=np.int32),
        "mirror": np.zeros(m, np.int8),
        "relation": np.zeros(m, np.int16),
        "extents": np.full((m, 3), 0.1, np.float32),
        "occluded": np.zeros(m, bool),
        "meta": meta,
    }


@dataclass(frozen=True)
class Case:
    name: str
    args: tuple[object, ...]
    code: int = 1
    names: str = ""  # a substring the error line must hold (the input named)


def _cases(x: Inputs) -> list[Case]:
    lib = x.lib
    depth, labels, intr = x.good_depth(), x.good_labels(), x.good_intrinsics()

    def recognize(**files: Path) -> tuple[object, ...]:
        f = {"depth": depth, "labels": labels, "intrinsics": intr, **files}
        return ("recognize", lib, "--depth", f["depth"], "--labels", f["labels"], "--intrinsics", f["intrinsics"])

    cases = [
        # class 2: memory bombs
        Case("png-bomb-20000", recognize(depth=png_header(x.root / "bomb.png", 20000, 20000)), names="bomb.png"),
        Case("png-over-limit", recognize(depth=png_header(x.root / "big.png", 10000, 10000)), names="big.png"),
        Case("npy-1e12", recognize(depth=npy_header(x.root / "huge.npy", (10**6, 10**6))), names="huge.npy"),
        Case("npy-truncated", recognize(labels=npy_header(x.root / "short.npy", (48, 64))), names="short.npy"),
        Case("npy-object", recognize(depth=npy_header(x.root / "obj.npy", (2,), "|O")), names="obj.npy"),
        Case(
            "npy-bad-header",
            recognize(depth=x.file("badhdr.npy", b"\x93NUMPY\x01\x00\x10\x00{'descr': 1}    \n")),
            names="badhdr.npy",
        ),
        Case("npy-not-npy", recognize(depth=x.file("garbage.npy", BINARY)), names="garbage.npy"),
        Case(
            "cloud-npy-1e12",
            ("describe", npy_header(x.root / "cloud.npy", (10**12, 3)), "-o", x.root / "f.png"),
            names="cloud.npy",
        ),
        Case("cloud-ply-1e9", ("describe", ply_header(x.root / "cloud.ply")), names="cloud.ply"),
        Case(
            "cloud-pcd-1e9",
            (
                "describe",
                x.file(
                    "cloud.pcd",
                    "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\n"
                    "COUNT 1 1 1\nWIDTH 1000000000\nHEIGHT 1\nPOINTS 1000000000\nDATA binary\n" + "\0" * 64,
                ),
            ),
            names="cloud.pcd",
        ),
        Case("cloud-binary-xyz", ("describe", x.file("cloud.xyz", BINARY)), names="cloud.xyz"),
        Case(
            "mesh-ply-1e9",
            ("build-library", ply_header(x.root / "meshes" / "box.ply").parent, "-o", x.root / "o1"),
            names="box.ply",
        ),
        Case(
            "yaml-billion-laughs",
            ("evaluate", lib, x.uwis("laughs", BILLION_LAUGHS), "--workers", "1", "-o", x.root / "r1"),
            names="poses",
        ),
        Case(
            "yaml-nested",
            ("evaluate", lib, x.uwis("nested", "a: " + "[" * 20000), "--workers", "1", "-o", x.root / "r2"),
            names="poses",
        ),
        Case(
            "yaml-binary",
            ("evaluate", lib, x.uwis("binary", BINARY), "--workers", "1", "-o", x.root / "r3"),
            names="poses",
        ),
        Case(
            "manifest-n-slices-1e7",
            ("inspect", x.tampered("nslices", lambda d: d.update(n_slices=10**7))),
            names="n_slices",
        ),
        Case("skops-schema-bomb", ("inspect", x.skops_bomb()), names="zip bomb"),
        # class 3: one line, never a traceback
        Case("intrinsics-binary", recognize(intrinsics=x.file("ib.json", BINARY)), names="ib.json"),
        Case("intrinsics-nested", recognize(intrinsics=x.file("in.json", "[" * 100_000)), names="in.json"),
        Case(
            "intrinsics-typed",
            recognize(
                intrinsics=x.file("it.json", '{"fx": "a", "fy": [], "cx": 1, "cy": 1, "width": 64, "height": 48}')
            ),
            names="fx",
        ),
        Case(
            "intrinsics-matrix-typed",
            recognize(
                intrinsics=x.file("im.json", json.dumps({"width": 64, "height": 48, "intrinsic_matrix": ["a"] * 9}))
            ),
            names="im.json",
        ),
        Case("hidden-letters", ("build-library", "--procedural", "-o", x.root / "o2", "--hidden", "a,b"), code=2),
        Case("hidden-empty", ("build-library", "--procedural", "-o", x.root / "o3", "--hidden", "32,,8"), code=2),
        Case(
            "cache-garbage-stamp",
            (
                "build-library",
                "--procedural",
                "-o",
                x.root / "o4",
                "--view-step",
                "45",
                "--cache",
                x.cache("garbage", stamp="\x00garbage{"),
            ),
            names="trainset.json",
        ),
        Case(
            "cache-list-stamp",
            (
                "build-library",
                "--procedural",
                "-o",
                x.root / "o5",
                "--view-step",
                "45",
                "--cache",
                x.cache("list", stamp="[1, 2]"),
            ),
            names="trainset.json",
        ),
        Case(
            "cache-truncated-npz",
            (
                "build-library",
                "--procedural",
                "-o",
                x.root / "o6",
                "--view-step",
                "45",
                "--cache",
                x.cache("trunc", lambda p: p.write_bytes(b"PK\x03\x04" + b"\0" * 40)),
            ),
            names=".npz",
        ),
        Case(
            "cache-empty-npz",
            (
                "build-library",
                "--procedural",
                "-o",
                x.root / "o7",
                "--view-step",
                "45",
                "--cache",
                x.cache("empty", _npz(**_samples(np.zeros((0, 1, 4), np.float32), 0))),
            ),
            names=".npz",
        ),
        Case(
            "cache-nan-npz",
            (
                "build-library",
                "--procedural",
                "-o",
                x.root / "o8",
                "--view-step",
                "45",
                "--cache",
                x.cache("nan", _npz(**_samples(np.full((2, 1, 4), np.nan, np.float32), 2))),
            ),
            names=".npz",
        ),
        Case("scenes-negative-seed", ("scenes", "--procedural", "-o", x.root / "sc", "--seed", "-5"), code=2),
        Case(
            "thor-scene-binary",
            ("evaluate", lib, x.thor_scene("binary", BINARY), "--kind", "thor", "-o", x.root / "r4"),
            names="s.json",
        ),
        Case(
            "thor-scene-nested",
            ("evaluate", lib, x.thor_scene("nested", "[" * 100_000), "--kind", "thor", "-o", x.root / "r5"),
            names="s.json",
        ),
        Case(
            "thor-scene-background",
            (
                "evaluate",
                lib,
                x.thor_scene("bg", x.scene_doc(background_label="x")),
                "--kind",
                "thor",
                "--workers",
                "1",
                "-o",
                x.root / "r6",
            ),
            names="background_label",
        ),
        Case("ocid-binary-classes", ("evaluate", lib, *_ocid_args(x)), names="ocid-classes.csv"),
        Case("describe-bad-suffix", ("describe", x.root / "cloud.npy", "-o", x.root / "x.xyz"), code=2),
        Case("manifest-config-empty", ("inspect", x.tampered("cfg0", lambda d: d.update(config={}))), names="config"),
        Case(
            "manifest-config-unknown",
            ("inspect", x.tampered("cfg1", lambda d: d["config"].update(bogus=1))),
            names="bogus",
        ),
        Case(
            "manifest-metrics-number",
            ("inspect", x.tampered("met0", lambda d: d["metrics"].update({"front/1": 5}))),
            names="metrics",
        ),
        Case(
            "manifest-metrics-string",
            ("inspect", x.tampered("met1", lambda d: d["metrics"]["front/1"].update(heldout_accuracy="x"))),
            names="metrics",
        ),
        Case(
            "manifest-rule-codes-list",
            ("inspect", x.tampered("rc", lambda d: d.update(rule_codes=[]))),
            names="rule_codes",
        ),
        Case(
            "manifest-params-empty",
            (
                "recognize",
                x.tampered("par", lambda d: d.update(params={})),
                "--depth",
                depth,
                "--labels",
                labels,
                "--intrinsics",
                intr,
            ),
            names="TopsParams",
        ),
        Case("demo-zero-seeds", ("demo", "--seeds", "0"), code=2),
    ]
    return cases


def _ocid_args(x: Inputs) -> tuple[object, ...]:
    root, class_map = x.ocid(BINARY)
    return (root, "--kind", "ocid", "--class-map", class_map, "-o", x.root / "r7")


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> Inputs:
    root = tmp_path_factory.mktemp("hostile")
    lib = build_library({c: _mesh(c) for c in CLASSES}, root / "lib", CONFIG, progress=False).path
    return Inputs(root, Path(lib))


def _mesh(name: str) -> Any:
    from thor.synthetic.procedural import make_object

    return make_object(name)


@pytest.fixture(scope="module")
def runs(inputs: Inputs) -> dict[str, tuple[Case, Run]]:
    cases = _cases(inputs)
    assert [c.name for c in cases] == CASE_NAMES  # the parametrization below covers the whole table
    with ThreadPoolExecutor(max_workers=3) as pool:
        done = list(pool.map(lambda c: (c, thor(*c.args)), cases))
    return {c.name: (c, r) for c, r in done}


CASE_NAMES = [
    "png-bomb-20000",
    "png-over-limit",
    "npy-1e12",
    "npy-truncated",
    "npy-object",
    "npy-bad-header",
    "npy-not-npy",
    "cloud-npy-1e12",
    "cloud-ply-1e9",
    "cloud-pcd-1e9",
    "cloud-binary-xyz",
    "mesh-ply-1e9",
    "yaml-billion-laughs",
    "yaml-nested",
    "yaml-binary",
    "manifest-n-slices-1e7",
    "skops-schema-bomb",
    "intrinsics-binary",
    "intrinsics-nested",
    "intrinsics-typed",
    "intrinsics-matrix-typed",
    "hidden-letters",
    "hidden-empty",
    "cache-garbage-stamp",
    "cache-list-stamp",
    "cache-truncated-npz",
    "cache-empty-npz",
    "cache-nan-npz",
    "scenes-negative-seed",
    "thor-scene-binary",
    "thor-scene-nested",
    "thor-scene-background",
    "ocid-binary-classes",
    "describe-bad-suffix",
    "manifest-config-empty",
    "manifest-config-unknown",
    "manifest-metrics-number",
    "manifest-metrics-string",
    "manifest-rule-codes-list",
    "manifest-params-empty",
    "demo-zero-seeds",
]


@pytest.mark.parametrize("name", CASE_NAMES)
def test_corrupt_input_gives_one_line(runs: dict[str, tuple[Case, Run]], name: str) -> None:
    case, r = runs[name]
    command = str(case.args[0])
    assert r.code == case.code, str(r)
    assert "Traceback" not in r.err, str(r)
    lines = r.err.strip().splitlines()
    if case.code == 1:
        assert len(lines) == 1, str(r)
    assert lines[-1].startswith(f"thor {command}: error: ") or lines[-1].startswith("thor "), str(r)
    assert "unexpected" not in lines[-1], f"reached the catch-all, not a typed check:\n{r}"
    assert case.names in lines[-1], str(r)


def test_broken_pipe_exits_quietly(inputs: Inputs) -> None:
    read_end, write_end = os.pipe()
    os.close(read_end)  # the reader is gone before thor writes (`thor inspect LIB | head -0`)
    try:
        r = thor("inspect", inputs.lib, stdout=write_end)
    finally:
        os.close(write_end)
    assert r.code == 141, str(r)
    assert r.err == "", str(r)


def test_unexpected_error_is_one_line_and_vv_shows_the_traceback(tmp_path: Path) -> None:
    """The catch-all: an error no check anticipated (here a bug injected with sitecustomize)."""
    (tmp_path / "sitecustomize.py").write_text(
        "import thor.cli.scenes as s\ndef boom(args):\n    raise KeyError('injected')\ns.cmd_scenes = boom\n"
    )
    env = {**ENV, "PYTHONPATH": f"{tmp_path}{os.pathsep}{ENV.get('PYTHONPATH', '')}"}
    base = [*CLI, "scenes", "--procedural", "-o", str(tmp_path / "o")]
    r = subprocess.run(base, env=env, capture_output=True, text=True, timeout=TIMEOUT, preexec_fn=_cap)
    assert r.returncode == 1, r.stderr
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.startswith("thor scenes: error: unexpected KeyError") and "-vv" in r.stderr
    r = subprocess.run([*base, "-vv"], env=env, capture_output=True, text=True, timeout=TIMEOUT, preexec_fn=_cap)
    assert r.returncode == 1 and "Traceback" in r.stderr, r.stderr


# --------------------------------------------------------------------------- checked readers
def test_brief_is_bounded() -> None:
    deep: list[Any] = []
    for _ in range(10_000):
        deep = [deep] * 9  # a repr of 9^10000 characters if computed
    assert len(_files.brief(deep)) <= 80
    assert _files.brief("x" * 10**6, 20).endswith("...")


def test_read_yaml_refuses_aliases_nesting_and_binary(tmp_path: Path) -> None:
    p = tmp_path / "a.yaml"
    p.write_text(BILLION_LAUGHS)
    with pytest.raises(DatasetError, match="aliases"):
        _files.read_yaml(p, "poses", error=DatasetError)
    p.write_text("a: " + "[" * 20000)
    with pytest.raises(DatasetError, match="nested"):
        _files.read_yaml(p, "poses", error=DatasetError)
    p.write_bytes(BINARY)
    with pytest.raises(DatasetError, match="UTF-8"):
        _files.read_yaml(p, "poses", error=DatasetError)
    p.write_text("obj: {label: 3}\n")
    assert _files.read_yaml(p, "poses") == {"obj": {"label": 3}}


def test_read_json_refuses_nesting_binary_and_missing(tmp_path: Path) -> None:
    p = tmp_path / "a.json"
    p.write_text("[" * 100_000)
    with pytest.raises(InputFileError, match="nested"):
        _files.read_json(p, "doc")
    p.write_text("[" * 70 + "]" * 70)  # parses, but deeper than MAX_NESTING
    with pytest.raises(InputFileError, match="nested"):
        _files.read_json(p, "doc")
    p.write_bytes(BINARY)
    with pytest.raises(InputFileError, match="UTF-8"):
        _files.read_json(p, "doc")
    with pytest.raises(InputFileError, match="no such file"):
        _files.read_json(tmp_path / "none.json", "doc")
    p.write_text('{"a": NaN}')
    with pytest.raises(InputFileError, match="NaN"):
        _files.read_json(p, "doc", allow_nan=False)


def test_open_image_checks_the_header_before_decoding(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="pixels"):
        with _files.open_image(png_header(tmp_path / "a.png", 20000, 20000), "depth", error=DatasetError):
            pass
    with pytest.raises(InputFileError, match=r"10000x10000 pixels.*limit"):
        with _files.open_image(png_header(tmp_path / "b.png", 10000, 10000), "depth"):
            pass
    with pytest.raises(InputFileError, match="corrupt"):  # header fine, data short
        with _files.open_image(png_header(tmp_path / "c.png", 640, 480), "depth"):
            pass
    Image.fromarray(np.ones((3, 4), np.uint16)).save(tmp_path / "d.png")
    with _files.open_image(tmp_path / "d.png", "depth") as im:
        assert im.size == (4, 3)


def test_read_npy_checks_the_header_before_loading(tmp_path: Path) -> None:
    with pytest.raises(InputFileError, match="limit"):
        _files.read_npy(npy_header(tmp_path / "a.npy", (10**6, 10**6)), "cloud")
    with pytest.raises(InputFileError, match="file holds"):
        _files.read_npy(npy_header(tmp_path / "b.npy", (100,)), "cloud")
    with pytest.raises(InputFileError, match="objects"):
        _files.read_npy(npy_header(tmp_path / "c.npy", (2,), "|O"), "cloud")
    (tmp_path / "d.npy").write_bytes(BINARY)
    with pytest.raises(InputFileError, match="not a readable"):
        _files.read_npy(tmp_path / "d.npy", "cloud")
    a = np.arange(12.0).reshape(4, 3)
    np.save(tmp_path / "e.npy", a)
    np.save(tmp_path / "f.npy", np.asfortranarray(a))
    assert np.array_equal(_files.read_npy(tmp_path / "e.npy", "cloud"), a)
    assert np.array_equal(_files.read_npy(tmp_path / "f.npy", "cloud"), a)


def test_mesh_headers_are_checked_against_the_file_size(tmp_path: Path) -> None:
    with pytest.raises(MeshError, match="vertex elements"):
        _files.check_mesh_header(ply_header(tmp_path / "a.ply"), "mesh", error=MeshError)
    with pytest.raises(MeshError, match="limit"):
        _files.check_mesh_header(ply_header(tmp_path / "b.ply", 10**12), "mesh", error=MeshError)
    (tmp_path / "c.stl").write_bytes(b"\0" * 80 + struct.pack("<I", 10**9) + b"\0" * 50)
    with pytest.raises(MeshError, match="triangles"):
        _files.check_mesh_header(tmp_path / "c.stl", "mesh", error=MeshError)
    from thor.synthetic.meshes import load_mesh

    with pytest.raises(MeshError, match="vertex elements"):
        load_mesh(tmp_path / "a.ply")
    import trimesh

    box = trimesh.creation.box((0.1, 0.1, 0.1))
    for suffix in (".ply", ".stl"):
        box.export(tmp_path / f"box{suffix}")
        _files.check_mesh_header(tmp_path / f"box{suffix}", "mesh")  # a real file passes
        assert len(load_mesh(tmp_path / f"box{suffix}").faces) == 12


def test_check_zip_refuses_inflating_members(tmp_path: Path) -> None:
    p = tmp_path / "a.zip"
    with zipfile.ZipFile(p, "w", zipfile.ZIP_DEFLATED) as z, z.open("x", "w") as fh:
        for _ in range(40):
            fh.write(b"\0" * 2**20)
    with zipfile.ZipFile(p) as z, pytest.raises(InputFileError, match="zip bomb"):
        _files.check_zip(z, p.stat().st_size, str(p))


def test_library_refuses_a_skops_bomb_and_huge_counts(inputs: Inputs) -> None:
    with pytest.raises(LibraryIntegrityError, match="zip bomb|schema.json"):
        Library.load(inputs.skops_bomb())
    with pytest.raises(LibraryFormatError, match="n_slices"):
        Library.load(inputs.tampered("unit-nslices", lambda d: d.update(n_slices=10**7)))
    with pytest.raises(LibraryFormatError, match="rule_codes"):
        Library.load(inputs.tampered("unit-rc", lambda d: d.update(rule_codes={"x": [1]})))


def test_cache_files_are_validated(tmp_path: Path) -> None:
    bad = {
        "truncated": lambda p: p.write_bytes(b"PK\x03\x04" + b"\0" * 40),
        "empty": _npz(**_samples(np.zeros((0, 1, 4), np.float32), 0)),
        "nan": _npz(**_samples(np.full((2, 1, 4), np.nan, np.float32), 2)),
        "shapes": _npz(**{**_samples(np.zeros((2, 1, 4), np.float32), 2), "view": np.zeros(5, np.int32)}),
        "missing": _npz(images=np.zeros((2, 1, 4), np.float32)),
        "older": _npz(**{k: v for k, v in _samples(np.zeros((2, 1, 4), np.float32), 2).items() if k != "occluded"}),
        "extents": _npz(**{**_samples(np.zeros((2, 1, 4), np.float32), 2), "extents": np.zeros((2, 2), np.float32)}),
        "flags": _npz(**{**_samples(np.zeros((2, 1, 4), np.float32), 2), "occluded": np.zeros(2, np.int8)}),
    }
    for name, write in bad.items():
        p = tmp_path / f"{name}.npz"
        write(p)
        with pytest.raises(CacheMismatchError, match="delete"):
            load_samples(p)
    _npz(**_samples(np.zeros((2, 1, 4), np.float32), 2))(tmp_path / "ok.npz")
    samples, meta = load_samples(tmp_path / "ok.npz")
    assert samples.n_samples == 2 and meta == {"mesh_sha256": "x"}
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "trainset.json").write_text("[1, 2]")
    with pytest.raises(CacheMismatchError, match="trainset.json"):
        check_cache_dir(tmp_path / "c", TrainsetConfig())


def test_intrinsics_reader_errors_are_typed(tmp_path: Path) -> None:
    from thor.errors import IntrinsicsError

    p = tmp_path / "i.json"
    for text in ("[" * 100_000, '{"width": 64, "height": 48, "intrinsic_matrix": ["a", 1]}', '{"fx": [1]}'):
        p.write_text(text)
        with pytest.raises(IntrinsicsError):
            CameraIntrinsics.read(p)
