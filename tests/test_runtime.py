"""The base install: recognition without the ``train`` and ``report`` extras.

A robot installs ``thor-tops`` without Open3D, trimesh or matplotlib (``thor._extras``).  The
test below runs the whole recognition path -- library load, one frame, a small dataset
evaluated and summarized, ``thor recognize`` -- in a fresh interpreter whose import system
refuses those modules, and checks that the commands that need an extra fail in one line
naming it.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from _library import CLASSES
from thor._extras import EXTRAS, check_extra, requires
from thor.errors import MissingExtraError
from thor.library import Library
from thor.synthetic.procedural import make_object
from thor.synthetic.scene_format import read_frame
from thor.synthetic.scenes import SceneParams, generate_scenes

#: Modules the base install does not have; the blocker refuses each, and its submodules.
BLOCKED = sorted(EXTRAS["train"] - {"joblib"} | EXTRAS["report"])  # joblib: a scikit-learn dependency

BLOCKER = f"""
import importlib.abc, sys

class _Blocked(importlib.abc.MetaPathFinder):
    refused = []

    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in {BLOCKED!r}:
            self.refused.append(name)
            raise ModuleNotFoundError(f"No module named {{name!r}} (blocked by the test)", name=name)
        return None

BLOCKER = _Blocked()
sys.meta_path.insert(0, BLOCKER)
"""


def _run(code: str, *args: str) -> subprocess.CompletedProcess[str]:
    script = BLOCKER + textwrap.dedent(code)
    return subprocess.run([sys.executable, "-c", script, *args], capture_output=True, text=True, timeout=240)


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory, small_library: Library) -> tuple[Path, Path]:
    """The session's small library and a 2-frame scene folder (made with the extras, in this process)."""
    root = tmp_path_factory.mktemp("runtime")
    meshes = {n: make_object(n) for n in CLASSES}
    generate_scenes(
        meshes, root / "scenes", n=1, seed=5, params=SceneParams(n_objects=(3, 3), cameras=SceneParams().cameras)
    )
    return small_library.path, root / "scenes"


def test_recognition_path_runs_without_the_extras(built: tuple[Path, Path]) -> None:
    lib, scenes = built
    out = _run(
        """
        import json, sys
        from thor import Library, Recognizer, open_dataset, evaluate_dataset, summarize
        from thor.evaluation import records_from_recognition

        lib = Library.load(sys.argv[1])
        ds = open_dataset(sys.argv[2], "thor", classes=lib.classes_)
        frame = next(iter(ds))
        rec = Recognizer(lib)
        result = rec.recognize_frame(frame.depth, frame.labels, frame.intrinsics)
        records = evaluate_dataset(rec, ds, fold_by="seed")
        summary = summarize(records, lib.classes_)
        heavy = sorted(m for m in sys.modules if m.partition(".")[0] in ("open3d", "trimesh", "matplotlib"))
        print(json.dumps({
            "statuses": [r.status for r in result.instances],
            "frames": len(ds),
            "records": len(records),
            "accuracy": summary.accuracy.mean,
            "refused": BLOCKER.refused,
            "heavy": heavy,
        }))
        """,
        str(lib),
        str(scenes),
    )
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout.strip().splitlines()[-1])
    assert doc["refused"] == [] and doc["heavy"] == []  # never even tried
    assert doc["frames"] == 2 and doc["records"] >= 6
    assert doc["statuses"] and "ok" in doc["statuses"]
    assert 0.0 <= doc["accuracy"] <= 1.0


def test_thor_recognize_runs_without_the_extras(built: tuple[Path, Path], tmp_path: Path) -> None:
    lib, scenes = built
    frame = read_frame(sorted(scenes.glob("*.json"))[0])
    np.save(tmp_path / "depth.npy", frame.depth)
    np.save(tmp_path / "labels.npy", frame.labels)
    frame.intrinsics.save(tmp_path / "camera.json")
    out = _run(
        """
        import sys
        from thor.cli import main
        sys.exit(main(sys.argv[1:]))
        """,
        "recognize",
        str(lib),
        "--depth",
        str(tmp_path / "depth.npy"),
        "--labels",
        str(tmp_path / "labels.npy"),
        "--intrinsics",
        str(tmp_path / "camera.json"),
    )
    assert out.returncode == 0, out.stderr
    assert len(json.loads(out.stdout)["instances"]) == 3


def test_segmentation_runs_without_the_extras(built: tuple[Path, Path], tmp_path: Path) -> None:
    """``thor segment`` and ``thor recognize`` without ``--labels`` (thor.segment) on the base install."""
    lib, scenes = built
    frame = read_frame(sorted(scenes.glob("*.json"))[0])
    np.save(tmp_path / "depth.npy", frame.depth)
    frame.intrinsics.save(tmp_path / "camera.json")
    out = _run(
        """
        import contextlib, io, json, sys
        from thor.cli import main
        depth, cam, labels, lib = sys.argv[1:5]
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            assert main(["segment", "--depth", depth, "--intrinsics", cam, "-o", labels, "--json"]) == 0
            assert main(["recognize", lib, "--depth", depth, "--intrinsics", cam]) == 0
        seg_doc, _, rec_doc = buf.getvalue().partition("\\n{")
        heavy = sorted(m for m in sys.modules if m.partition(".")[0] in ("open3d", "trimesh", "matplotlib"))
        print(json.dumps({"segments": json.loads(seg_doc)["n_instances"],
                          "instances": len(json.loads("{" + rec_doc)["instances"]),
                          "refused": BLOCKER.refused, "heavy": heavy}))
        """,
        str(tmp_path / "depth.npy"),
        str(tmp_path / "camera.json"),
        str(tmp_path / "labels.png"),
        str(lib),
    )
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout.strip().splitlines()[-1])
    assert doc["refused"] == [] and doc["heavy"] == []
    assert doc["segments"] >= 2 and doc["instances"] == doc["segments"]
    assert (tmp_path / "labels.png").is_file()


@pytest.mark.parametrize(
    ("args", "extra"),
    [
        (["build-library", "--procedural", "-o", "{tmp}/lib"], "train"),
        (["scenes", "--procedural", "-o", "{tmp}/scenes"], "train"),
        (["demo", "-o", "{tmp}/demo"], "train"),
        (["describe", "{tmp}/cloud.npy"], "report"),
        (["evaluate", "{tmp}/lib", "{tmp}/scenes", "-o", "{tmp}/report"], "report"),
    ],
)
def test_a_command_needing_a_missing_extra_fails_in_one_line(args: list[str], extra: str, tmp_path: Path) -> None:
    out = _run(
        """
        import sys
        from thor.cli import main
        sys.exit(main(sys.argv[1:]))
        """,
        *[a.format(tmp=tmp_path) for a in args],
    )
    assert out.returncode == 1
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert f"thor-tops[{extra}]" in lines[0] and "not installed" in lines[0]
    assert f"error: thor {args[0]}" in lines[0]  # the command's own check, before any import of the extra
    assert list(tmp_path.iterdir()) == []  # refused before any work


def test_an_import_of_a_missing_extra_module_is_a_missing_extra_error() -> None:
    out = _run(
        """
        from thor.errors import MissingExtraError
        try:
            import thor.library.build
        except MissingExtraError as exc:
            print(type(exc.__cause__).__name__, "|", exc)
        """
    )
    assert out.returncode == 0, out.stderr
    cause, message = out.stdout.strip().split(" | ")
    assert cause == "ModuleNotFoundError"
    assert "needs open3d" in message and "thor-tops[train]" in message


def test_requires_translates_only_the_extras_own_modules() -> None:
    with pytest.raises(MissingExtraError, match=r"figures needs matplotlib.*thor-tops\[report\]") as info:
        with requires("report", "figures"):
            raise ModuleNotFoundError("No module named 'matplotlib.pyplot'", name="matplotlib.pyplot")
    assert isinstance(info.value, ImportError)
    with pytest.raises(ModuleNotFoundError, match="no_such_module") as other:
        with requires("report", "figures"):
            import no_such_module  # type: ignore[import-not-found]  # noqa: F401
    assert not isinstance(other.value, MissingExtraError)


def test_check_extra_passes_when_installed() -> None:
    check_extra("train", "this test")
    check_extra("report", "this test")
