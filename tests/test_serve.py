"""``thor serve`` (JSON-line requests on stdin, one result line per frame), ``thor recognize``
with several frames, and recognizer workers started from a plain script (no ``__main__``
guard)."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from _library import CLASSES
from thor.library import Library
from thor.synthetic.procedural import make_object
from thor.synthetic.scene_format import read_frame
from thor.synthetic.scenes import SceneParams, generate_scenes


class Setup:
    def __init__(self, root: Path, lib: Path) -> None:
        self.root = root
        self.lib = lib  # the session's small library (read-only)
        self.scenes = root / "scenes"
        meshes = {n: make_object(n) for n in CLASSES}
        generate_scenes(meshes, self.scenes, n=1, seed=6, params=SceneParams(n_objects=(3, 3)))
        self.frames = []
        for k, path in enumerate(sorted(self.scenes.glob("*.json"))):
            f = read_frame(path)
            depth, labels, camera = root / f"depth{k}.npy", root / f"labels{k}.npy", root / f"camera{k}.json"
            np.save(depth, f.depth)
            np.save(labels, f.labels)
            f.intrinsics.save(camera)
            n = len(set(np.unique(f.labels).tolist()) - {0})
            self.frames.append((depth, labels, camera, n))


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory, small_library: Library) -> Setup:
    return Setup(tmp_path_factory.mktemp("serve"), small_library.path)


def thor(*args: object, stdin: str = "", cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "thor", *map(str, args)],
        input=stdin,
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=240,
    )


def test_serve_answers_each_request_and_survives_bad_ones(setup: Setup) -> None:
    (d0, l0, c0, n0), (d1, l1, c1, n1) = setup.frames
    requests = [
        {"id": 1, "depth": str(d0), "labels": str(l0)},  # serve's --intrinsics
        "this is not json",  # named by its character
        {"id": "x", "depth": str(d1), "labels": str(l1), "intrinsics": str(c1), "frobnicate": 1},
        {"id": 3, "depth": str(setup.root / "missing.npy"), "labels": str(l0)},
        [1, 2],
        {"id": 5, "labels": str(l0)},
        {"id": 6, "depth": str(d1), "labels": str(l1), "intrinsics": str(c1), "use_heuristics": False},
        {"id": 7, "depth": str(d0), "labels": str(l1), "intrinsics": json.loads(c0.read_text()), "top": 1},
        {"id": 8, "depth": str(d0), "labels": str(l0), "depth_unit": -1},
        {"id": 9, "depth": str(d0), "labels": str(l0), "instance_ids": [999]},
        {"id": 10, "folder": str(setup.scenes)},
        {"id": 11, "depth": str(d0), "labels": str(l0), "instance_ids": "all"},
        {"id": 12, "depth": str(d0)},  # no labels: segmented first, as thor recognize does
        {"id": 13, "depth": str(d0), "instance_ids": [1]},
        '{"id": 14, "depth": "d.png",',  # cut short
    ]
    text = "\n".join(r if isinstance(r, str) else json.dumps(r) for r in requests) + "\n\n"
    r = thor("serve", setup.lib, "--intrinsics", c0, "--workers", "2", stdin=text, cwd=setup.root)
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""
    lines = [json.loads(line) for line in r.stdout.splitlines()]
    ok = {d["id"]: d for d in lines if "error" not in d}
    errors = {d["id"]: d for d in lines if "error" in d}
    assert len(lines) == 16  # 15 requests, the folder's answered by 2 lines
    assert len(ok[1]["instances"]) == n0 and ok[1]["frame"] == str(d0) and ok[1]["total_ms"] > 0
    assert len(ok[6]["instances"]) == n1
    assert all(set(i["groups"]) == {"front", "side", "top"} for i in ok[6]["instances"] if i["status"] == "ok")
    folder = [d for d in lines if d["id"] == 10]
    assert len(folder) == 2 and len({d["frame"] for d in folder}) == 2
    anonymous = [d for d in lines if d["id"] is None]  # the non-JSON line, the JSON list
    assert [d["error_type"] for d in anonymous] == ["CommandError", "CommandError", "CommandError"]
    assert (
        "not JSON: expecting value at character 1 of the line" in anonymous[0]["error"]
        and "JSON list; expected an object" in anonymous[1]["error"]
    )
    # A line cut short is named by its character, not as "line 2" of a one-line request.
    assert "expecting property name" in anonymous[2]["error"] and "at the end of the line" in anonymous[2]["error"]
    assert "line 2" not in anonymous[2]["error"]
    segmented = ok[12]
    assert segmented["frame"] == str(d0) and segmented["segmentation"]["n_instances"] == len(segmented["instances"])
    assert len(segmented["instances"]) >= 1 and segmented["total_ms"] >= segmented["timings_ms"]["segment"]
    assert "need" in errors[13]["error"] and "labels" in errors[13]["error"]
    assert "frobnicate" in errors["x"]["error"]
    assert "missing.npy" in errors[3]["error"] and "no such file" in errors[3]["error"]
    assert "needs its" in errors[5]["error"] and "depth" in errors[5]["error"]
    assert "top" in errors[7]["error"]
    assert "depth_unit" in errors[8]["error"] and errors[8]["error_type"] == "InvalidParameterError"
    assert "[999]" in errors[9]["error"] and errors[9]["error_type"] == "FrameError"
    assert "instance_ids" in errors[11]["error"]
    assert all("\n" not in d["error"] for d in errors.values())


def test_serve_without_intrinsics_names_the_fix_and_goes_on(setup: Setup) -> None:
    d0, l0, c0, n0 = setup.frames[0]
    text = json.dumps({"depth": str(d0), "labels": str(l0)}) + "\n"
    text += json.dumps({"depth": str(d0), "labels": str(l0), "intrinsics": str(c0)}) + "\n"
    r = thor("serve", setup.lib, "--workers", "1", stdin=text, cwd=setup.root)
    assert r.returncode == 0, r.stderr
    first, second = (json.loads(line) for line in r.stdout.splitlines())
    assert "--intrinsics" in first["error"]
    assert len(second["instances"]) == n0


def test_serve_over_long_request_is_one_error(setup: Setup) -> None:
    d0, l0, c0, _ = setup.frames[0]
    text = "x" * (2 << 20) + "\n" + json.dumps({"id": 2, "depth": str(d0), "labels": str(l0), "intrinsics": str(c0)})
    r = thor("serve", setup.lib, "--workers", "1", stdin=text, cwd=setup.root)
    assert r.returncode == 0, r.stderr
    first, second = (json.loads(line) for line in r.stdout.splitlines())
    assert "longer than" in first["error"] and second["id"] == 2


def test_recognize_several_frames_and_a_folder(setup: Setup) -> None:
    (d0, l0, c0, n0), (d1, l1, _, n1) = setup.frames
    r = thor("recognize", setup.lib, "--depth", d0, "--labels", l0, "--depth", d1, "--labels", l1, "--intrinsics", c0,
             cwd=setup.root)  # fmt: skip
    assert r.returncode == 0, r.stderr
    docs = [json.loads(line) for line in r.stdout.splitlines()]
    assert [d["frame"] for d in docs] == [str(d0), str(d1)]
    assert [len(d["instances"]) for d in docs] == [n0, n1]
    r = thor("recognize", setup.lib, "--folder", setup.scenes, "--workers", "2", cwd=setup.root)
    assert r.returncode == 0, r.stderr
    assert len(r.stdout.splitlines()) == 2


@pytest.mark.parametrize(
    ("extra", "phrase"),
    [
        # (--depth without --labels segments the depth first: tests/test_segment.py)
        (["--depth", "{d}", "--depth", "{d}", "--labels", "{l}", "--intrinsics", "{c}"], "2 --depth but 1 --labels"),
        (["--intrinsics", "{c}"], "give --depth (with --labels"),
        (["--depth", "{d}", "--labels", "{l}"], "--intrinsics is required"),
        (["--folder", "{s}", "--depth", "{d}"], "--folder reads each frame's own"),
        (["--depth", "{d}", "--labels", "{l}", "--rgb", "{d}", "--rgb", "{d}", "--intrinsics", "{c}"], "2 --rgb"),
        (
            ["--depth", "{d}", "--labels", "{l}", "--depth", "{d}", "--labels", "{l}", "--intrinsics", "{c}",
             "--overlay", "o.png"],
            "--overlay draws one frame",
        ),
    ],
)  # fmt: skip
def test_recognize_frame_arguments_that_do_not_fit_are_usage_errors(
    setup: Setup, extra: list[str], phrase: str
) -> None:
    d0, l0, c0, _ = setup.frames[0]
    args = [a.format(d=d0, l=l0, c=c0, s=setup.scenes) for a in extra]
    r = thor("recognize", setup.lib, *args, cwd=setup.root)
    assert r.returncode == 2, r.stderr
    assert phrase in r.stderr and r.stdout == ""


def test_recognize_folder_that_is_missing(setup: Setup) -> None:
    r = thor("recognize", setup.lib, "--folder", setup.root / "nowhere", cwd=setup.root)
    assert r.returncode == 1 and "nowhere: no such folder" in r.stderr


def test_workers_start_from_a_script_without_a_main_guard(setup: Setup, tmp_path: Path) -> None:
    d0, l0, c0, n0 = setup.frames[0]
    script = tmp_path / "plain.py"
    script.write_text(
        textwrap.dedent(
            f"""
            import numpy as np
            from thor import CameraIntrinsics, Library, Recognizer, RecognizerParams

            lib = Library.load({str(setup.lib)!r})
            depth, labels = np.load({str(d0)!r}), np.load({str(l0)!r})
            intr = CameraIntrinsics.read({str(c0)!r})
            with Recognizer(lib, RecognizerParams(max_workers=2)).start() as rec:
                result = rec.recognize_frame(depth, labels, intr)
            print("instances", len(result.instances))
            """
        )
    )
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, cwd=tmp_path, timeout=240)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["instances", str(n0)] and r.stderr == ""


def test_a_job_without_labels_is_not_recognized_as_if_it_had_them() -> None:
    from thor.camera import CameraIntrinsics
    from thor.cli.serve import FrameJob, recognize_job
    from thor.errors import UsageError

    intr = CameraIntrinsics(fx=100.0, fy=100.0, cx=2.0, cy=2.0, width=4, height=4)
    job = FrameJob("f.png", np.zeros((4, 4), np.uint16), None, None, intr, 1e-3, (0,))
    with pytest.raises(UsageError, match="f.png has no labels: segment it first"):
        recognize_job(object(), job)


def _table_folder(setup: Setup, root: Path, classes: dict[str, str] | None) -> Path:
    """A YCB-Video-style class-table folder (<name>-depth/-labels.png, camera.json and, if
    ``classes``, a classes.json) holding the setup's first frame."""
    from PIL import Image

    d0, l0, c0, _ = setup.frames[0]
    root.mkdir()
    Image.fromarray(np.load(d0).astype(np.uint16)).save(root / "f-depth.png")
    Image.fromarray(np.load(l0).astype(np.uint16)).save(root / "f-labels.png")
    cam = json.loads(c0.read_text())
    (root / "camera.json").write_text(json.dumps({**cam, "depth_scale": 1000.0}))
    if classes is not None:
        (root / "classes.json").write_text(json.dumps({"f": classes}))
    return root


@pytest.mark.parametrize("classes", [None, {"1": "power_drill", "2": None}], ids=["no-classes-json", "unknown-class"])
def test_recognize_and_serve_a_folder_whatever_its_class_table_says(
    setup: Setup, tmp_path: Path, classes: dict[str, str] | None
) -> None:
    """Recognition needs no ground truth: a folder without classes.json, or one naming classes
    the library lacks, is recognized (evaluation without --open-set is what refuses those)."""
    folder = _table_folder(setup, tmp_path / "frames", classes)
    n = setup.frames[0][3]
    r = thor("recognize", setup.lib, "--folder", folder, "--workers", "1", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert len(json.loads(r.stdout)["instances"]) == n
    r = thor(
        "serve", setup.lib, "--workers", "1", stdin=json.dumps({"id": 1, "folder": str(folder)}) + "\n", cwd=tmp_path
    )
    assert r.returncode == 0, r.stderr
    (doc,) = (json.loads(line) for line in r.stdout.splitlines())
    assert "error" not in doc and len(doc["instances"]) == n
