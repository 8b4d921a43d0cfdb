"""An output never lands on an input (issue 27, part 1): every command refuses, before any
work, an output that is one of its inputs (also through a symlink, ``..`` or a hard link),
lies inside a library or dataset it reads, holds one, is a file of any thor library, is the
filesystem root, is another output of the same command, or (a report or demo folder) holds
unrelated files -- with one :class:`~thor.errors.OutputPathError` line naming the path and
the fix, and every input and sibling byte for byte as it was.  ``thor calibrate`` draws its
figure before it rewrites the library, so a failure leaves the library as it was.

The commands run in-process (``thor.cli.main``); what each does first is replaced by a
tripwire, so a refusal that came after any work fails the test.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from unittest import mock

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from _trees import tree_digest
from thor._outputs import LIBRARY_FORMAT, LIBRARY_MANIFEST, check_output_path, is_library_folder
from thor.cli import main
from thor.cli.parser import build_parser
from thor.errors import OutputPathError
from thor.evaluation.report import REPORT_FILES
from thor.library import Library
from thor.synthetic.procedural import make_object
from thor.synthetic.scenes import LOWER_CAMERA, SceneParams, generate_scenes
from thor.synthetic.views import DEFAULT_INTRINSICS

FRAME = "0000_lower"  # the one frame of the dataset


@pytest.fixture(scope="module")
def tree(small_library: Library, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The inputs: ``lib`` (a thor library), ``data`` (a thor-scene dataset), ``frame`` (one
    frame's depth, labels and camera), ``cloud.npy``, ``meshes/``; ``links/`` holds symlinks
    and hard links to them, ``fake_lib`` a library that no command reads (found by its
    manifest), ``home`` someone's folder."""
    root = tmp_path_factory.mktemp("guard")
    shutil.copytree(small_library.path, root / "lib")
    scenes = SceneParams(n_objects=(2, 2), intrinsics=DEFAULT_INTRINSICS.scaled(0.2), cameras=(LOWER_CAMERA,))
    generate_scenes(None, root / "data", 1, seed=1, params=scenes)
    frame = root / "frame"
    frame.mkdir()
    shutil.copy(root / "data" / f"{FRAME}_depth.png", frame / "depth.png")
    shutil.copy(root / "data" / f"{FRAME}_labels.png", frame / "labels.png")
    scenes.intrinsics.save(frame / "cam.json")
    np.save(root / "cloud.npy", np.random.default_rng(0).random((500, 3)) * 0.1)
    (root / "meshes").mkdir()
    for name in ("mug", "bottle"):
        make_object(name).export(root / "meshes" / f"{name}.ply")
    (root / "fake_lib").mkdir()
    (root / "fake_lib" / LIBRARY_MANIFEST).write_text(json.dumps({"format": LIBRARY_FORMAT}))
    (root / "home").mkdir()
    (root / "home" / "thesis.tex").write_text("precious")
    links = root / "links"
    links.mkdir()
    for name, to in {
        "lib": "lib",
        "data": "data",
        "manifest.png": "lib/manifest.json",
        "depth.png": "frame/depth.png",
        "cloud.png": "cloud.npy",
    }.items():
        (links / name).symlink_to(root / to)
    os.link(root / "frame" / "depth.png", links / "depth_hard.png")
    os.link(root / "lib" / "manifest.json", links / "manifest_hard.png")
    return root


class _WorkStarted(Exception):
    """Raised by the tripwires: the command began its work before refusing."""


def _tripwire(*_: Any, **__: Any) -> Any:
    raise _WorkStarted("the command read or computed before refusing its output")


@contextmanager
def _tripwires() -> Iterator[None]:
    """What each command does first after its checks: loading the library, reading the
    camera or the cloud, generating scenes, building a library."""
    import thor.library
    import thor.synthetic.scenes

    targets = [
        *(f"thor.cli.{m}.load_library" for m in ("evaluate", "recognize", "library", "describe")),
        "thor.cli.segment.read_intrinsics",
        "thor.cli.describe.read_cloud",
    ]
    with ExitStack() as stack:
        for t in targets:
            stack.enter_context(mock.patch(t, _tripwire))
        stack.enter_context(mock.patch.object(thor.synthetic.scenes, "generate_scenes", _tripwire))
        stack.enter_context(mock.patch.object(thor.library, "build_library", _tripwire, create=True))
        yield


def _refused(root: Path, argv: list[str], output: str) -> str:
    """Run ``thor argv`` in-process: it must raise OutputPathError naming ``output`` and the
    fix, before any work, leaving every file under ``root`` as it was; and ``main`` must say
    it in one line (exit 1).  Returns the message."""
    before = tree_digest(root)
    args = build_parser().parse_args(argv)
    with _tripwires(), pytest.raises(OutputPathError) as info:
        args.handler(args)
    message = str(info.value)
    assert "\n" not in message and str(Path(output)) in message, message
    assert any(fix in message for fix in ("choose", "write it", "give", "remove", "create")), message
    assert tree_digest(root) == before
    return message


def _one_line(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    with _tripwires(), pytest.raises(SystemExit) as info:
        main(argv)
    err = capsys.readouterr().err
    assert info.value.code == 1 and err.count("\n") == 1 and err.startswith(f"thor {argv[0]}: error: "), err
    return err


# ------------------------------------------------------------------------ the issue's cases
def _cases(r: Path) -> list[tuple[list[str], str, str]]:
    """(argv, the refused output, a phrase of the reason)."""
    lib, data, fr = r / "lib", r / "data", r / "frame"
    ev = ["evaluate", str(lib), str(data), "-o"]
    rec = ["recognize", str(lib), "--depth", str(fr / "depth.png"), "--labels", str(fr / "labels.png")]
    rec += ["--intrinsics", str(fr / "cam.json"), "--overlay"]
    seg = ["segment", "--depth", str(fr / "depth.png"), "--intrinsics", str(fr / "cam.json")]
    build = ["build-library", str(r / "meshes"), "-o"]
    return [
        ([*ev, str(lib)], str(lib), "is the command's input"),
        ([*ev, str(lib / "models")], str(lib / "models"), "inside the input folder"),
        ([*ev, str(data)], str(data), "is the command's input"),
        ([*ev, str(data / "reports")], str(data / "reports"), "inside the input folder"),
        ([*ev, "/"], "/", "filesystem root"),
        ([*ev, str(r)], str(r), "holds the input"),
        ([*ev, str(r / "links" / "lib")], str(r / "links" / "lib"), "resolved"),
        ([*ev, str(r / "home")], str(r / "home"), "holds 'thesis.tex'"),
        ([*ev, str(r / "fake_lib" / "r")], str(r / "fake_lib" / "r"), "inside the thor library"),
        ([*rec, str(lib / "manifest.json")], str(lib / "manifest.json"), "inside the input folder"),
        ([*rec, str(lib / "overlay.png")], str(lib / "overlay.png"), "inside the input folder"),
        ([*rec, str(fr / "depth.png")], str(fr / "depth.png"), "is the command's input"),
        ([*rec, str(r / "links" / "depth.png")], str(r / "links" / "depth.png"), "is the command's input"),
        ([*rec, str(r / "links" / "depth_hard.png")], str(r / "links" / "depth_hard.png"), "a hard link"),
        ([*rec, f"{fr}/../frame/labels.png"], f"{fr}/../frame/labels.png", "is the command's input"),
        ([*seg, "-o", str(fr / "depth.png")], str(fr / "depth.png"), "is the command's input"),
        ([*seg, "-o", str(r / "l.png"), "--overlay", str(r / "l.png")], str(r / "l.png"), "is also the overlay"),
        ([*seg, "-o", str(r / "links" / "manifest_hard.png")], str(r / "links" / "manifest_hard.png"), "hard links"),
        ([*seg, "-o", str(r / "fake_lib" / "l.png")], str(r / "fake_lib" / "l.png"), "inside the thor library"),
        (["calibrate", str(lib), "--figure", str(lib / "x.png")], str(lib / "x.png"), "inside the input folder"),
        (["calibrate", str(lib), "--figure", str(r / "none" / "x.png")], str(r / "none" / "x.png"), "does not exist"),
        (["describe", str(r / "cloud.npy"), "--save-vector", str(r / "cloud")], str(r / "cloud.npy"), "input"),
        (
            ["describe", str(r / "cloud.npy"), "-o", str(r / "links" / "cloud.png")],
            str(r / "links" / "cloud.png"),
            "input",
        ),
        ([*build, str(r / "new"), "--cache", str(r / "new")], str(r / "new"), "is also the library"),
        ([*build, str(r / "new"), "--cache", str(r / "new" / "c")], str(r / "new" / "c"), "one inside the other"),
        ([*build, str(r / "meshes" / "lib")], str(r / "meshes" / "lib"), "inside the input folder"),
        ([*build, str(lib / "sub")], str(lib / "sub"), "inside the thor library"),
        (["scenes", str(r / "meshes"), "-o", str(r / "meshes")], str(r / "meshes"), "is the command's input"),
        (["scenes", "--procedural", "-o", str(lib / "scenes")], str(lib / "scenes"), "inside the thor library"),
        (["demo", "-o", str(r / "home")], str(r / "home"), "holds 'thesis.tex'"),
        (["demo", "-o", str(lib)], str(lib), "is a thor library"),
    ]


def test_every_case_of_the_issue_is_refused_before_any_work(tree: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for argv, output, reason in _cases(tree):
        if argv[0] == "demo":  # thor.demo.run checks its folder itself
            from thor.demo import DemoParams, run

            before = tree_digest(tree)
            with _tripwires(), pytest.raises(OutputPathError, match=reason):
                run(DemoParams(output=Path(output), quick=True))
            assert tree_digest(tree) == before
            continue
        message = _refused(tree, argv, output)
        assert reason in message, (argv, message)
    err = _one_line(_cases(tree)[0][0], capsys)
    assert f"report folder {tree / 'lib'}: is the command's input" in err


def test_outputs_beside_the_inputs_and_earlier_outputs_are_accepted(tree: Path) -> None:
    """The guard refuses what it must and nothing else: the usual places pass."""
    inputs = [tree / "lib", tree / "data", tree / "frame" / "depth.png"]
    assert check_output_path(tree / "report", "report folder", inputs=inputs, own=REPORT_FILES)
    assert check_output_path(tree / "frame" / "overlay.png", "overlay", kind="file", inputs=inputs)
    assert check_output_path(tree / "lib-reliability.png", "figure", kind="file", inputs=[tree / "lib"])
    earlier = tree / "earlier"
    earlier.mkdir()
    for name in ("summary.md", "summary.json", "accuracy_by_seed.png", ".openset.json.0badf00d.tmp"):
        (earlier / name).write_text("x")
    assert check_output_path(earlier, "report folder", inputs=inputs, own=REPORT_FILES)  # an earlier report
    demo = tree / "demo"
    for name in ("library", "scenes", "report", ".library.tmp-1-0123456789ab"):
        (demo / name).mkdir(parents=True)
    assert check_output_path(demo, "demo folder", own=("library", "scenes", "report"))
    (demo / "library.bak").mkdir()  # a visible name is not a writer's temporary
    with pytest.raises(OutputPathError, match="holds 'library.bak'"):
        check_output_path(demo, "demo folder", own=("library", "scenes", "report"))
    shutil.rmtree(earlier)
    shutil.rmtree(demo)


def test_build_library_still_refuses_to_replace_a_folder_that_is_not_a_library(
    tree: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Not an input, so the guard lets it pass; the command's own check (only a thor library
    is replaced) refuses it, still before the build."""
    before = tree_digest(tree)
    err = _one_line(["build-library", str(tree / "meshes"), "-o", str(tree / "home"), "--overwrite"], capsys)
    assert f"library {tree / 'home'}: exists and is not a thor library" in err
    assert tree_digest(tree) == before


def test_file_outputs_that_are_not_regular_files_are_refused(tree: Path) -> None:
    with pytest.raises(OutputPathError, match="not a regular file"):
        check_output_path("/dev/null", "overlay", kind="file")
    fifo = tree / "fifo.png"
    os.mkfifo(fifo)
    try:
        with pytest.raises(OutputPathError, match="not a regular file"):
            check_output_path(fifo, "overlay", kind="file")
    finally:
        fifo.unlink()


def test_the_library_detection_matches_the_library_format(tree: Path) -> None:
    from thor._outputs import _MANIFEST_LIMIT
    from thor.library.format import FORMAT_NAME, MANIFEST_NAME, is_thor_library
    from thor.library.format.manifest import MAX_MANIFEST_BYTES

    assert (LIBRARY_MANIFEST, LIBRARY_FORMAT, _MANIFEST_LIMIT) == (MANIFEST_NAME, FORMAT_NAME, MAX_MANIFEST_BYTES)
    for folder in ("lib", "fake_lib", "data", "home", "frame"):
        assert is_library_folder(tree / folder) == is_thor_library(tree / folder), folder
    assert not is_library_folder(tree / "links" / "manifest.png")  # a file, not a folder


# ------------------------------------------------------------------------ calibrate: figure before library
def test_calibrate_leaves_the_library_as_it_was_when_the_figure_fails(
    small_library: Library, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The issue: ``--figure`` failing after the library was rewritten.  The figure is now
    checked first and drawn before the library is replaced; a failure while drawing it (a
    full disk) leaves every byte of the library as it was."""
    lib = tmp_path / "lib"
    shutil.copytree(small_library.path, lib)
    before = tree_digest(tmp_path)

    def disk_full(*_: Any, **__: Any) -> Path:
        raise OSError(28, "No space left on device", str(tmp_path / "r.png"))

    argv = ["calibrate", str(lib), "--scenes", "1", "--seed", "9000", "--figure", str(tmp_path / "r.png")]
    with mock.patch("thor.figures.reliability.save_reliability_figure", disk_full), pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 1 and "No space left on device" in capsys.readouterr().err
    assert tree_digest(tmp_path) == before
    assert Library.load(lib).calibration_ is None


# ------------------------------------------------------------------------ property: paths from the inputs' tree
@dataclass(frozen=True)
class _Command:
    """A command (its paths relative to the tree) with one output slot ``{}``, and outputs it
    must refuse there (a figure slot's all carry a figure suffix, which argparse checks)."""

    argv: tuple[str, ...]
    refused: tuple[str, ...]


_LIB = ("lib", "lib/models", "lib/novelty", "lib/manifest.json", "lib/manifest.sha256", "lib/models/front_01.skops")
_DATA = ("data", f"data/{FRAME}.json", f"data/{FRAME}_depth.png", f"data/{FRAME}_labels.png")
_COMMANDS = (
    _Command(
        ("evaluate", "lib", "data", "-o", "{}"),
        (*_LIB, *_DATA, ".", "lib/new", "lib/models/new", "data/new", "links/lib", "links/data", "fake_lib/r"),
    ),
    _Command(
        ("recognize", "lib", "--folder", "data", "--overlay", "{}"),
        (*_LIB, *_DATA, ".", "lib/new.png", "data/new.png", "links/manifest.png", "links/manifest_hard.png"),
    ),
    _Command(
        ("recognize", "lib", "--depth", "frame/depth.png", "--labels", "frame/labels.png", "--intrinsics")
        + ("frame/cam.json", "--overlay", "{}"),
        ("frame/depth.png", "frame/labels.png", "frame/cam.json", "links/depth.png", "links/depth_hard.png", "frame"),
    ),
    _Command(
        ("segment", "--depth", "frame/depth.png", "--intrinsics", "frame/cam.json", "-o", "seg.png", "--overlay", "{}"),
        (
            "frame/depth.png",
            "frame/cam.json",
            "frame",
            "seg.png",
            "links/depth.png",
            "links/depth_hard.png",
            "lib/manifest.json",
            "lib/new.png",
            "links/lib/new.png",
            "links/manifest_hard.png",
            "fake_lib/x.png",
        ),
    ),
    _Command(
        ("calibrate", "lib", "--figure", "{}"),
        ("lib/new.png", "lib/models/new.png", "links/lib/new.png", "links/manifest.png", "links/manifest_hard.png"),
    ),
    _Command(
        ("describe", "cloud.npy", "--library", "lib", "-o", "{}"),
        ("links/cloud.png", "links/manifest.png", "lib/new.png", "links/depth_hard.png", "fake_lib/d.svg"),
    ),
    _Command(
        ("describe", "cloud.npy", "-o", "d.png", "--save-vector", "{}"),
        ("cloud", "cloud.npy", "lib/v.npy", "links/lib/v", "lib/models/front_01.skops", "fake_lib/v"),
    ),
)
_SPELLINGS: tuple[Callable[[str], str], ...] = (
    lambda rel: rel,
    lambda rel: rel + "/" if "." not in rel.rsplit("/", 1)[-1] else rel,
    lambda rel: f"./{rel}",
    lambda rel: rel.replace("/", "/./", 1),
    lambda rel: f"{rel.split('/')[0]}/../{rel}" if "/" in rel else f"frame/../{rel}",
    lambda rel: rel.replace("lib/", "links/lib/", 1).replace("data/", "links/data/", 1),
)


@settings(max_examples=120, deadline=None)
@given(data=st.data())
def test_property_every_output_from_the_inputs_own_tree_is_refused(tree: Path, data: st.DataObject) -> None:
    command = data.draw(st.sampled_from(_COMMANDS))
    rel = data.draw(st.sampled_from(command.refused))
    spelled = data.draw(st.sampled_from(_SPELLINGS))(rel)
    output = os.path.join(tree, spelled)  # spelled as drawn: "./", "..", symlinks, a trailing "/"
    argv = [command.argv[0]] + [
        output if a == "{}" else a if a.startswith("-") else str(tree / a) for a in command.argv[1:]
    ]
    _refused(tree, argv, output)
