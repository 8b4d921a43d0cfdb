"""Hostile state (issue 14, classes 4 and 5): nothing lost, nothing half-written, no silent
wrong result.

- a replacement (library ``--overwrite``, ``thor scenes --overwrite``) interrupted at any
  point -- a failing rename, a ``kill -9`` at a random moment -- leaves the old folder or the
  new one, and the next open or write finishes the swap and removes dead writers' folders;
- ``thor scenes`` never mixes two runs in one folder, and does what was asked or says why;
- every ``-o`` is checked before any work;
- workers of a killed build exit;
- intrinsics outside physical ranges are refused, a numeric failure of one instance stays
  that instance's result;
- a consistently rehashed, tampered library is refused at load time.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import resource
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import skops.io
from sklearn.exceptions import ConvergenceWarning

from _processes import assert_workers_exit
from thor._io import StagedOutput, recover_output
from thor._outputs import check_output_path
from thor.camera import CameraIntrinsics
from thor.errors import (
    IntrinsicsError,
    InvalidCloudError,
    InvalidParameterError,
    LibraryFormatError,
    OutputPathError,
    SceneError,
)
from thor.library import Library, LibraryConfig
from thor.library.classifiers import ClassifierConfig, make_classifier
from thor.library.config import TrainsetConfig
from thor.library.format import load_library, write_library
from thor.params import TopsParams
from thor.synthetic.scenes import LOWER_CAMERA, SceneParams, generate_scenes
from thor.synthetic.views import DEFAULT_INTRINSICS, GROUPS

REPO = Path(__file__).resolve().parents[1]
MEM_CAP = 3 << 30  # 3 GiB address space for every child process


def _cap() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEM_CAP, MEM_CAP))


def _entries(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


# ------------------------------------------------------------------------ a real, tiny library
CLASSES = ["bowl", "can", "mug"]
CONFIG = LibraryConfig(classifier=ClassifierConfig(hidden_layers=(4,), max_epochs=2, batch_size=8))


def _tiny_models(config: LibraryConfig = CONFIG, n_slices: int = 1, seed: int = 0) -> dict[tuple[str, int], Any]:
    pi = config.trainset.tops.pi_size
    rng = np.random.default_rng(seed)
    y = np.arange(30) % len(CLASSES)
    models = {}
    for g in GROUPS:
        for n in range(1, n_slices + 1):
            x = rng.normal(size=(30, n * pi)).astype(config.classifier.dtype)
            clf = make_classifier(config.classifier, 0)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ConvergenceWarning)
                clf.fit(x, y)
            models[(g, n)] = clf
    return models


@pytest.fixture(scope="module")
def models() -> dict[tuple[str, int], Any]:
    return _tiny_models()


def _manifest(tag: str = "v1", config: LibraryConfig = CONFIG, n_slices: int = 1) -> dict[str, Any]:
    return {
        "params": config.trainset.tops.to_dict(),
        "config": config.to_dict(),
        "classes": CLASSES,
        "n_slices": n_slices,
        "groups": list(GROUPS),
        "metrics": {
            f"{g}/{n}": {"classes_trained": CLASSES, "tag": tag} for g in GROUPS for n in range(1, n_slices + 1)
        },
        "rule_codes": {c: [1] for c in CLASSES},
    }


def _tag(lib: Path) -> str:
    return str(load_library(lib)[0]["metrics"]["front/1"]["tag"])


# ------------------------------------------------------------------------ class 5: the swap
def test_rename_failing_after_the_first_step_is_completed_by_the_next_open(
    tmp_path: Path, models: dict[tuple[str, int], Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    lib = write_library(tmp_path / "lib", _manifest("v1"), models)
    real = os.rename
    calls = []

    def crash_after_first(src: Any, dst: Any) -> None:  # the process "dies" after one rename
        calls.append((src, dst))
        if len(calls) > 1:
            raise OSError("simulated crash")
        real(src, dst)

    monkeypatch.setattr(os, "rename", crash_after_first)
    with pytest.raises(OSError, match="simulated crash"):
        write_library(lib, _manifest("v2"), models, overwrite=True)
    monkeypatch.undo()
    assert not lib.exists()  # the state a kill between the renames used to leave forever
    assert Library.load(lib).manifest["metrics"]["front/1"]["tag"] == "v2"  # the open finishes the swap
    assert _entries(tmp_path) == ["lib"]


def test_a_kill_while_writing_keeps_the_old_library_and_the_next_open_cleans_up(
    tmp_path: Path, models: dict[tuple[str, int], Any]
) -> None:
    lib = write_library(tmp_path / "lib", _manifest("v1"), models)
    pid = os.fork()
    if pid == 0:  # the child is killed in the middle of writing the new library's models
        try:
            real, count = skops.io.dumps, [0]

            def dumps(obj: Any) -> bytes:
                count[0] += 1
                if count[0] == 2:
                    os.kill(os.getpid(), signal.SIGKILL)
                return real(obj)

            skops.io.dumps = dumps
            write_library(lib, _manifest("v2"), models, overwrite=True)
        finally:
            os._exit(1)
    os.waitpid(pid, 0)
    (stale,) = [e for e in _entries(tmp_path) if e != "lib"]
    assert stale.startswith(f".lib.tmp-{pid}-")  # used to stay forever
    assert _tag(lib) == "v1"
    assert _entries(tmp_path) == ["lib"]


def test_a_live_writers_staging_folder_is_left_alone(tmp_path: Path) -> None:
    target = tmp_path / "out"
    with StagedOutput(target) as staged:
        assert staged.path is not None
        (staged.path / "f").write_text("x")
        assert recover_output(target) == []  # locked by a live writer
        assert staged.path.exists()
        staged.publish(replace=False)
    assert _entries(tmp_path) == ["out"] and (target / "f").read_text() == "x"


def test_a_dead_writers_staging_folder_is_removed(tmp_path: Path) -> None:
    target = tmp_path / "out"
    pid = os.fork()
    if pid == 0:  # the child makes a staging folder and is killed holding it
        try:
            staged = StagedOutput(target).__enter__()
            assert staged.path is not None
            (staged.path / "partial").write_text("x")
            os.kill(os.getpid(), signal.SIGKILL)
        finally:
            os._exit(1)
    os.waitpid(pid, 0)
    assert [e.startswith(f".out.tmp-{pid}-") for e in _entries(tmp_path)] == [True]
    notes = recover_output(target)
    assert len(notes) == 1 and f"pid {pid}" in notes[0]
    assert _entries(tmp_path) == []


def test_a_swap_marker_its_writer_never_finished_is_removed(tmp_path: Path, models: dict[tuple[str, int], Any]) -> None:
    """A writer killed inside atomic_write_text of the swap marker (before the swap was
    decided) leaves the marker's temporary; the next open removes it and keeps the library."""
    lib = write_library(tmp_path / "lib", _manifest("v1"), models)
    (tmp_path / "..lib.swap.0badf00d.tmp").write_text('{"tmp": ".lib.tmp-1-0123456789ab"')
    notes = recover_output(lib)
    assert len(notes) == 1 and "never finished" in notes[0]
    assert _entries(tmp_path) == ["lib"] and _tag(lib) == "v1"


def test_an_old_thor_interrupted_between_renames_is_restored(
    tmp_path: Path, models: dict[tuple[str, int], Any]
) -> None:
    lib = write_library(tmp_path / "lib", _manifest("v1"), models)
    os.rename(lib, tmp_path / ".lib.old-0123456789ab")  # what thor <= 0.1 left behind
    assert _tag(lib) == "v1"
    assert _entries(tmp_path) == ["lib"]


_WRITER = r"""
import os, sys, time, pickle
from pathlib import Path
from thor.library.format import write_library
models, manifests = pickle.load(open(sys.argv[2], "rb"))
real = os.rename
def slow_rename(a, b):  # widen the windows between the steps, so random kills land in them
    time.sleep(0.02)
    real(a, b)
os.rename = slow_rename
print("ready", flush=True)
k = 0
while True:
    k += 1
    write_library(Path(sys.argv[1]), manifests[k % 2], models, overwrite=True)
"""


def test_kill_9_at_random_points_never_loses_the_library(tmp_path: Path, models: dict[tuple[str, int], Any]) -> None:
    import pickle

    lib = write_library(tmp_path / "lib", _manifest("v1"), models)
    blob = tmp_path.parent / f"{tmp_path.name}-writer.pkl"
    blob.write_bytes(pickle.dumps((models, [_manifest("v1"), _manifest("v2")])))
    rnd = random.Random(14)
    seen = set()
    for _ in range(3):  # each child writes in a loop and is killed at a random moment
        with subprocess.Popen(
            [sys.executable, "-c", _WRITER, str(lib), str(blob)],
            stdout=subprocess.PIPE,
            preexec_fn=_cap,
        ) as child:
            try:
                assert child.stdout is not None and child.stdout.readline().strip() == b"ready"
                time.sleep(rnd.uniform(0.05, 1.0))
            finally:
                child.kill()
                child.wait(timeout=30)
        seen.add(_tag(lib))  # the open recovers: always a complete library, old or new
        assert _entries(tmp_path) == ["lib"]
    assert seen <= {"v1", "v2"}
    blob.unlink()


# ------------------------------------------------------------------------ class 5: scenes
SMALL_SCENES = SceneParams(
    n_objects=(2, 2), intrinsics=DEFAULT_INTRINSICS.scaled(0.2), cameras=(LOWER_CAMERA,), noise=None
)


def _seed_of(folder: Path) -> set[int]:
    return {json.loads(p.read_text())["seed"] for p in folder.glob("*.json")}


def test_scenes_refuse_a_non_empty_folder_and_overwrite_replaces_it_whole(tmp_path: Path) -> None:
    out = tmp_path / "scenes"
    generate_scenes(None, out, 2, seed=1, params=SMALL_SCENES)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    with pytest.raises(SceneError, match="not empty.*overwrite"):
        generate_scenes(None, out, 1, seed=2, params=SMALL_SCENES)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # untouched
    paths = generate_scenes(None, out, 1, seed=2, params=SMALL_SCENES, overwrite=True)
    assert _seed_of(out) == {2} and sorted(p.name for p in out.glob("*.json")) == [p.name for p in paths]
    assert _entries(tmp_path) == ["scenes"]
    empty = tmp_path / "empty"
    empty.mkdir()
    generate_scenes(None, empty, 1, seed=3, params=SMALL_SCENES)  # an empty folder is fine
    assert _seed_of(empty) == {3}
    nested = tmp_path / "a" / "b" / "seed-4"
    generate_scenes(None, nested, 1, seed=4, params=SMALL_SCENES)  # parents are made, as before
    assert _seed_of(nested) == {4} and _entries(nested.parent) == ["seed-4"]


def test_scenes_overwrite_never_deletes_a_folder_of_other_files(tmp_path: Path) -> None:
    home = tmp_path / "home"
    home.mkdir()
    (home / "thesis.tex").write_text("precious")
    with pytest.raises(SceneError, match="thesis.tex"):
        generate_scenes(None, home, 1, seed=1, params=SMALL_SCENES, overwrite=True)
    assert (home / "thesis.tex").read_text() == "precious" and _entries(tmp_path) == ["home"]


def test_scenes_swap_interrupted_is_finished_by_the_next_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "scenes"
    generate_scenes(None, out, 1, seed=1, params=SMALL_SCENES)
    real = os.rename
    calls = []

    def crash_after_first(src: Any, dst: Any) -> None:
        calls.append(src)
        if len(calls) > 1:
            raise OSError("simulated crash")
        real(src, dst)

    monkeypatch.setattr(os, "rename", crash_after_first)
    with pytest.raises(OSError, match="simulated crash"):
        generate_scenes(None, out, 1, seed=2, params=SMALL_SCENES, overwrite=True)
    monkeypatch.undo()
    assert not out.exists()
    recover_output(out)
    assert _seed_of(out) == {2} and _entries(tmp_path) == ["scenes"]


def test_scenes_do_what_was_asked_or_say_why(tmp_path: Path) -> None:
    with pytest.raises(SceneError, match="12 classes.*at most 12"):
        generate_scenes(None, tmp_path / "a", 1, seed=0, params=SceneParams(n_objects=(200, 200)))
    with pytest.raises(SceneError, match="at most 12"):  # the neighbour: a range reaching past the classes
        generate_scenes(None, tmp_path / "b", 1, seed=0, params=SceneParams(n_objects=(3, 13)))
    for region in ((1e9, 1e9), (2.0, 0.5), (0.5, 1.3)):
        with pytest.raises(InvalidParameterError, match="fit on the table"):
            SceneParams(region_m=region)
    assert _entries(tmp_path) == []


def test_scenes_frames_without_any_visible_object_are_an_error(tmp_path: Path) -> None:
    from thor.synthetic.scenes import CameraRig

    # a camera so low and flat it sees over the objects' heads: every frame would be empty
    grazing = CameraRig("grazing", height_m=5.0, pitch=0.05)
    with pytest.raises(SceneError, match="sees none of its"):
        generate_scenes(None, tmp_path / "s", 1, seed=0, params=SceneParams(cameras=(grazing,), noise=None))
    assert _entries(tmp_path) == []  # nothing half-written


# ------------------------------------------------------------------------ output paths before work
def _thor(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "thor", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        preexec_fn=_cap,
        cwd=REPO,
    )


def test_unwritable_outputs_fail_before_any_work(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    missing = tmp_path / "nope"
    cloud = tmp_path / "c.npy"
    np.save(cloud, np.random.default_rng(0).random((50, 3)) * 0.1)
    runs = [  # (arguments, the path the one line must name); a file or a missing folder as parent
        (["build-library", "--procedural", "-o", str(missing / "lib")], missing),
        (["demo", "--quick", "-o", str(blocker / "demo")], blocker),
        (["scenes", "--procedural", "-n", "1", "-o", str(blocker / "scenes")], blocker),
        (["describe", str(cloud), "-o", str(blocker / "fig.png")], blocker),
        (["evaluate", str(tmp_path / "nolib"), str(tmp_path), "-o", str(blocker / "report")], blocker),
    ]
    before = sorted(tmp_path.rglob("*"))
    for args, named in runs:
        r = _thor(*args)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 1 and len(lines) == 1 and "Traceback" not in r.stderr, (args, r.stderr)
        assert str(named) in lines[0], (args, lines)
        # Refused before any work: not a file was made (no cache, no staging folder, no
        # half-built library), which a check after the build would have left behind.
        assert sorted(tmp_path.rglob("*")) == before, args


def test_output_path_helper(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("x")
    assert check_output_path(tmp_path / "new" / "deep", "out") == tmp_path / "new" / "deep"
    with pytest.raises(OutputPathError, match="is a file"):
        check_output_path(tmp_path / "f" / "x", "out")
    with pytest.raises(OutputPathError, match="not a folder"):
        check_output_path(tmp_path / "f", "out")
    with pytest.raises(OutputPathError, match="is a folder"):
        check_output_path(tmp_path, "figure", kind="file")
    with pytest.raises(OutputPathError, match="does not exist; create it first"):
        check_output_path(tmp_path / "a" / "lib", "library", parent_must_exist=True)
    assert list(tmp_path.iterdir()) == [tmp_path / "f"]  # the write probe leaves nothing


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_output_parent(tmp_path: Path) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        with pytest.raises(OutputPathError, match="cannot write"):
            check_output_path(ro / "lib", "library", parent_must_exist=True)
    finally:
        ro.chmod(0o755)


# ------------------------------------------------------------------------ orphaned workers
def _children(pid: int) -> set[int]:
    kids = set()
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = Path(f"/proc/{d}/stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                kids.add(int(d))
    return kids


_BUILD = r"""
import sys
from thor.library import LibraryConfig, build_library
from thor.library.classifiers import ClassifierConfig
from thor.library.config import TrainsetConfig
cfg = LibraryConfig(
    trainset=TrainsetConfig(view_step_deg=10.0),
    classifier=ClassifierConfig(hidden_layers=(8,), max_epochs=2),
    n_jobs=2,
)
build_library(None, sys.argv[1], cfg, progress=False)
"""


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_workers_of_a_killed_build_exit(tmp_path: Path) -> None:
    build = subprocess.Popen([sys.executable, "-c", _BUILD, str(tmp_path / "lib")], preexec_fn=_cap)
    workers: set[int] = set()
    try:
        deadline = time.monotonic() + 300  # a hang guard: seconds when quiet, far longer at load 10
        while time.monotonic() < deadline:
            workers = {
                k
                for k in _children(build.pid)
                if "popen_loky" in Path(f"/proc/{k}/cmdline").read_bytes().decode(errors="replace")
            }
            if len(workers) >= 2:
                break
            time.sleep(0.2)
        assert len(workers) >= 2, "the build never started its workers"
        time.sleep(3)  # the workers are busy with their first tasks
    finally:
        build.kill()
        build.wait(timeout=30)
    assert_workers_exit(workers, "build")


# ------------------------------------------------------------------------ class 4: intrinsics
@pytest.mark.parametrize(
    "change",
    [
        {"fx": 1e-300},
        {"fy": 1e-300},
        {"fx": 0.5},
        {"fx": 2e6},
        {"cx": 1e300},
        {"cy": -1e300},
        {"cx": -20000.0},
        {"width": 100_000},
        {"height": 16385},
    ],
)
def test_intrinsics_outside_physical_ranges_are_refused(change: dict[str, float]) -> None:
    fields = {**DEFAULT_INTRINSICS.to_dict(), **change}
    with pytest.raises(IntrinsicsError, match=next(iter(change))):
        CameraIntrinsics(**fields)


def test_intrinsics_at_the_edges_of_the_ranges_are_accepted() -> None:
    for change in ({"fx": 1.0}, {"fy": 1e6}, {"cx": -16384.0}, {"cx": 640 + 16384.0}, {"width": 16384}):
        CameraIntrinsics(**{**DEFAULT_INTRINSICS.to_dict(), **change})
    CameraIntrinsics(fx=525.0, fy=525.0, cx=312.0, cy=240.0, width=128, height=96)  # a corner crop


def test_a_numeric_failure_of_one_instance_stays_that_instances_result(monkeypatch: pytest.MonkeyPatch) -> None:
    import thor.frames as frames

    intr = CameraIntrinsics(fx=60.0, fy=60.0, cx=20.0, cy=20.0, width=40, height=40)
    depth = np.full((40, 40), 800, np.uint16)
    labels = np.zeros((40, 40), np.uint8)
    labels[2:18, 2:18] = 1
    labels[22:38, 22:38] = 2
    real = frames.preprocess_cloud

    def scipy_like(points: Any, *args: Any, name: str = "", **kwargs: Any) -> Any:
        if name == "instance 1":
            raise ValueError("array must not contain infs or NaNs")  # what scipy raises
        return real(points, *args, name=name, **kwargs)

    monkeypatch.setattr(frames, "preprocess_cloud", scipy_like)
    out = frames.process_frame(depth, labels, intr)
    assert sorted(out) == [1, 2]
    assert out[1].stage == "preprocess" and isinstance(out[1].error, InvalidCloudError)
    assert "numeric failure" in str(out[1].error) and "infs or NaNs" in str(out[1].error)
    assert out[2].error is None or out[2].stage != "preprocess" or "numeric" not in str(out[2].error)


# ------------------------------------------------------------------------ class 4: forged libraries
def _rehash(lib: Path) -> None:
    """Make manifest and sidecar consistent with the files again (a deliberate forgery)."""
    m = json.loads((lib / "manifest.json").read_text())
    for rel in m["files"]:
        data = (lib / rel).read_bytes()
        m["files"][rel] = hashlib.sha256(data).hexdigest()
        m["sizes"][rel] = len(data)
    for entry in m["models"].values():
        entry["sha256"] = m["files"][entry["file"]]
    text = (json.dumps(m, indent=2, sort_keys=True) + "\n").encode()
    (lib / "manifest.json").write_bytes(text)
    (lib / "manifest.sha256").write_text(f"{hashlib.sha256(text).hexdigest()}  manifest.json\n")


def _edit(lib: Path, **fields: Any) -> None:
    m = json.loads((lib / "manifest.json").read_text())
    m.update(fields)
    (lib / "manifest.json").write_text(json.dumps(m))
    _rehash(lib)


@pytest.fixture()
def good_lib(tmp_path: Path, models: dict[tuple[str, int], Any]) -> Path:
    lib = write_library(tmp_path / "lib", _manifest(), models)
    assert Library.load(lib).classes_ == CLASSES
    return lib


def test_forged_params_are_refused(good_lib: Path) -> None:
    _edit(good_lib, params={})
    with pytest.raises(LibraryFormatError, match="missing field"):
        Library.load(good_lib)


def test_params_differing_from_the_training_parameters_are_refused(good_lib: Path) -> None:
    params = json.loads((good_lib / "manifest.json").read_text())["params"]
    _edit(good_lib, params={**params, "sigma_s": params["sigma_s"] * 2})
    with pytest.raises(LibraryFormatError, match="config.trainset.tops"):
        Library.load(good_lib)


def test_a_classifier_kind_other_than_the_models_is_refused(good_lib: Path) -> None:
    config = CONFIG.to_dict()
    config["classifier"]["kind"] = "svm"
    _edit(good_lib, config=config)
    with pytest.raises(LibraryFormatError, match="MLPClassifier.*kind is 'svm'"):
        Library.load(good_lib)


def test_fewer_classes_than_the_models_predict_are_refused(good_lib: Path) -> None:
    _edit(good_lib, classes=CLASSES[:2], rule_codes={c: [1] for c in CLASSES[:2]})
    with pytest.raises(LibraryFormatError, match="not distinct indices into the 2 library classes"):
        Library.load(good_lib)


@pytest.mark.parametrize("rule_codes", [[], {}, {c: 3 for c in CLASSES}, {c: ["x"] for c in CLASSES}])
def test_malformed_rule_codes_are_refused(good_lib: Path, rule_codes: object) -> None:
    _edit(good_lib, rule_codes=rule_codes)
    with pytest.raises(LibraryFormatError, match="rule_codes"):
        Library.load(good_lib)


def test_a_library_without_view_extents_loads_without_the_size_check(good_lib: Path) -> None:
    assert Library.load(good_lib).view_extents_ is None  # built before thor recorded them


@pytest.mark.parametrize(
    "extents",
    [
        [],
        {c: [[30, 20, 10]] for c in CLASSES[:-1]},
        {c: [] for c in CLASSES},
        {c: [[10, 20, 30]] for c in CLASSES},  # not largest first
        {c: [[30, 20, 0]] for c in CLASSES},
        {c: [[30.5, 20, 10]] for c in CLASSES},
        {c: [[True, 1, 1]] for c in CLASSES},
        {c: [[30, 20]] for c in CLASSES},
        {c: "30x20x10" for c in CLASSES},
    ],
)
def test_malformed_view_extents_are_refused(good_lib: Path, extents: object) -> None:
    _edit(good_lib, view_extents_mm=extents)
    with pytest.raises(LibraryFormatError, match="view_extents_mm"):
        Library.load(good_lib)


def test_well_formed_view_extents_load(good_lib: Path) -> None:
    _edit(good_lib, view_extents_mm={c: [[300, 200, 100], [90, 90, 5]] for c in CLASSES})
    ext = Library.load(good_lib).view_extents_
    assert ext is not None and ext.extents.shape == (2 * len(CLASSES), 3) and ext.extents.max() == 0.3


def test_relabelled_classes_are_refused(good_lib: Path) -> None:
    m = json.loads((good_lib / "manifest.json").read_text())
    m["metrics"]["side/1"]["classes_trained"] = ["mug", "can", "bowl"]
    _edit(good_lib, metrics=m["metrics"])
    with pytest.raises(LibraryFormatError, match="side/1 predicts classes"):
        Library.load(good_lib)


def test_a_model_of_another_feature_count_is_refused(good_lib: Path) -> None:
    other = TopsParams.from_dict({**CONFIG.trainset.tops.to_dict(), "pi_pixel_size": 0.05})
    small = LibraryConfig(trainset=TrainsetConfig(tops=other), classifier=CONFIG.classifier)
    swapped = _tiny_models(small)[("top", 1)]
    (good_lib / "models" / "top_01.skops").write_bytes(skops.io.dumps(swapped))
    _rehash(good_lib)
    with pytest.raises(LibraryFormatError, match=r"top/1: step 'constant' takes 256 features, expected 1024"):
        Library.load(good_lib)


def _main(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, list[str]]:
    from thor.cli.entry import main

    try:
        code = main(list(args))
    except SystemExit as exc:
        code = int(exc.code or 0)
    return code, capsys.readouterr().err.strip().splitlines()


def test_cli_scenes_refuse_existing_output_and_impossible_requests(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "s"
    out.mkdir()
    (out / "0000_lower.json").write_text("{}")
    for args, says in (
        (["-o", str(out)], "not empty"),
        (["-o", str(tmp_path / "t"), "--objects", "200", "200"], "at most 12"),
        (["-o", str(tmp_path / "t"), "--region", "1e9", "1e9"], "fit on the table"),
    ):
        code, err = _main(capsys, "scenes", "--procedural", "-n", "1", *args)
        assert code == 1 and len(err) == 1 and says in err[0], (args, err)
    assert _entries(tmp_path) == ["s"] and _entries(out) == ["0000_lower.json"]
