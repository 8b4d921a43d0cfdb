"""The ``thor`` command line, driven as subprocesses (``python -m thor.cli`` and the
installed ``thor`` script): help with units, exit codes 0 / 1 / 2, stdout and ``--json``
content, report and figure files, and the error contract -- one stderr line
``thor <command>: error: ...`` naming the offending file, never a traceback.

Every command pays ~3-4 s of imports (Open3D, scikit-learn, skops) in its own process, so
the commands that need the shared inputs (a tiny library, a scene folder, frame images,
clouds) are started together by the module fixture ``cli`` and run three at a time; each
test waits for the runs it declared with :func:`needs` (only the runs of the selected
tests are started).  ``thor demo`` runs with ``--workers 1``: on a 2-core machine the
worker pool's start-up costs more than it saves at this size.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import pytest
import trimesh
import yaml
from PIL import Image

import thor
from thor.figures import depth_to_rgb
from thor.groups import GROUPS
from thor.library import Library, LibraryConfig, build_library
from thor.library.classifiers import ClassifierConfig
from thor.library.config import TrainsetConfig
from thor.synthetic.procedural import CLASS_NAMES, make_object
from thor.synthetic.scene_format import read_frame

CLI = (sys.executable, "-m", "thor.cli")
CLASSES = ("cracker_box", "soup_can", "bottle")
#: ~3 s in-process: coarse views, a small MLP (the recognition quality is not under test).
CONFIG = LibraryConfig(
    trainset=TrainsetConfig(view_step_deg=45.0, polar_min_deg=30.0, polar_max_deg=150.0),
    classifier=ClassifierConfig(hidden_layers=(32,), max_epochs=20, patience=4),
    n_jobs=1,
)
TIMEOUT = 600.0  # seconds per command: a hang guard for loaded machines (the demo gets more)
ENV = {**os.environ, "PYTHONIOENCODING": "utf-8", "COLUMNS": "100", "MPLBACKEND": "Agg"}
REPORT_FILES = ("summary.md", "summary.html", "summary.json", "confusion.png", "instances.csv")


def installed_script() -> str | None:
    """The console script of this interpreter's environment (preferred), else on PATH."""
    return shutil.which("thor", path=os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")]))


# --------------------------------------------------------------------------- running commands
@dataclass(frozen=True)
class Run:
    argv: tuple[str, ...]
    code: int
    out: str
    err: str
    seconds: float

    def __str__(self) -> str:  # shown by a failing assert
        return (
            f"$ {' '.join(self.argv)}\n-> exit {self.code} in {self.seconds:.1f} s\n"
            f"--- stdout ---\n{self.out[-3000:]}\n--- stderr ---\n{self.err[-3000:]}"
        )

    def json(self) -> Any:
        assert self.code == 0, str(self)
        return json.loads(self.out)


_LIVE: set[subprocess.Popen[str]] = set()
_LIVE_LOCK = threading.Lock()
_CLOSING = threading.Event()  # set while the batch shuts down: no new processes


def thor_cmd(*args: object, cwd: Path, exe: Sequence[str] = CLI, timeout: float = TIMEOUT) -> Run:
    """Run one command; its process is killed (by its own handle) on timeout or teardown."""
    argv = (*exe, *(str(a) for a in args))
    t = time.perf_counter()
    with _LIVE_LOCK:
        if _CLOSING.is_set():
            raise RuntimeError(f"not started, the test module is tearing down: {' '.join(argv)}")
        proc = subprocess.Popen(
            argv,
            cwd=cwd,
            env=ENV,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            encoding="utf-8",
            errors="replace",
        )
        _LIVE.add(proc)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"timed out after {timeout:.0f} s: {' '.join(argv)}\n{err[-2000:]}")
    finally:
        with _LIVE_LOCK:
            _LIVE.discard(proc)
    return Run(argv, proc.returncode, out, err, time.perf_counter() - t)


def assert_user_error(r: Run, command: str, *names: str) -> str:
    """Exit 1, nothing on stdout, one stderr line ``thor <command>: error:`` naming ``names``."""
    assert r.code == 1, str(r)
    assert "Traceback" not in r.err, str(r)
    lines = r.err.splitlines()
    assert len(lines) == 1, f"expected one stderr line:\n{r}"
    line = lines[0]
    assert line.startswith(f"thor {command}: error: "), str(r)
    for name in names:
        assert name in line, f"{name!r} not named in: {line}"
    assert r.out == "", str(r)
    return line


def assert_usage_error(r: Run, prog: str, *phrases: str) -> str:
    """Exit 2 with argparse's usage and a last line ``<prog>: error: ...``."""
    assert r.code == 2, str(r)
    assert "Traceback" not in r.err, str(r)
    last = r.err.splitlines()[-1]
    assert last.startswith(f"{prog}: error: "), str(r)
    assert "usage: " in r.err, str(r)
    for p in phrases:
        assert p in last, f"{p!r} not in: {last}"
    assert r.out == "", str(r)
    return last


def assert_ok(r: Run) -> None:
    assert r.code == 0, str(r)
    assert "Traceback" not in r.err, str(r)
    # Progress bars are for terminals only; anything left on a pipe is a one-line warning.
    assert all(line.startswith("thor: warning: ") for line in r.err.splitlines()), str(r)


# --------------------------------------------------------------------------- the batch of runs
F = TypeVar("F", bound=Callable[..., Any])


def needs(*jobs: str) -> Callable[[F], F]:
    """Declare the batch runs a test reads (the ``cli`` fixture starts only those)."""

    def mark(fn: F) -> F:
        fn.cli_jobs = jobs  # type: ignore[attr-defined]
        return fn

    return mark


class Batch:
    """Named background runs (three processes at a time); ``batch[name]`` waits for one."""

    def __init__(self, wanted: set[str], workers: int = 3) -> None:
        self.wanted = wanted
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="thor-cli")
        self._jobs: dict[str, Future[Any]] = {}

    def submit(self, name: str, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> None:
        if name in self.wanted:
            self._jobs[name] = self._pool.submit(fn, *args, **kwargs)

    def __getitem__(self, name: str) -> Any:
        return self._jobs[name].result()

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)
        with _LIVE_LOCK:
            _CLOSING.set()
            live = list(_LIVE)
        for proc in live:  # only processes this module started (normally none are left)
            proc.kill()
        self._pool.shutdown(wait=True)
        _CLOSING.clear()


@dataclass(frozen=True)
class Inputs:
    root: Path  # cwd of every batch run
    lib: Path  # the in-process 3-class library
    meshes: Path  # cracker_box.ply, soup_can.obj, bottle.ply
    scenes: Path  # `thor scenes MESHES -n 1 --seed 3`: 2 frames of the library's classes
    scenes_run: Run
    frame: Path  # the JSON of the first scene frame
    depth: Path
    labels: Path
    labels_cropped: Path
    rgb: Path
    intrinsics: Path
    intrinsics_other: Path
    cloud_npy: Path
    cloud_ply: Path
    cloud_bad: Path
    cloud_unknown: Path
    bogus_lib: Path
    empty_dataset: Path
    uwis: Path
    script: str | None
    batch: Batch


def _png(path: Path, arr: np.ndarray) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(arr).save(path, format="PNG")
    return path


def _uwis_fixture(root: Path) -> Path:
    """A UW-IS Occluded video folder whose poses name 'mug', a class the library lacks."""
    images = root / "0041" / "images"
    lab = np.zeros((720, 1280), np.uint8)
    lab[200:330, 400:560] = 1
    _png(images / "000001_depth.png", np.where(lab > 0, 700, 900).astype(np.uint16))
    _png(images / "000001_labels.png", lab)
    _png(images / "000001_rgb.png", np.full((720, 1280, 3), 120, np.uint8))
    poses = {"mug": {"label": 1, "pose": [0.0, 0.0, 0.7, 0, 0, 0, 1]}}
    (images / "000001_poses.yaml").write_text(yaml.safe_dump(poses))
    return root


def _build_then_inspect(root: Path, meshes: Path) -> tuple[Run, Run, Run, Run]:
    out = root / "cli-lib"
    args = ("build-library", meshes, "--view-step", 45, "--epochs", 5, "--hidden", 16, "--jobs", 1)
    built = thor_cmd(*args, "-o", out, "--json", cwd=root)
    inspected = thor_cmd("inspect", out, "--json", cwd=root)
    again = thor_cmd(*args, "-o", out, cwd=root)  # the folder exists now and --overwrite is not given
    not_a_library = thor_cmd(*args, "-o", meshes, "--overwrite", cwd=root)
    return built, inspected, again, not_a_library


def _scenes_then_evaluate(root: Path, lib: Path) -> tuple[Run, Run]:
    out = root / "procedural-scenes"
    scenes = thor_cmd("scenes", "--procedural", "-o", out, "-n", 1, "--seed", 3, "--json", cwd=root)
    evaluated = thor_cmd("evaluate", lib, out, "-o", root / "report-procedural", "--workers", 1, cwd=root)
    return scenes, evaluated


@pytest.fixture(scope="module")
def cli(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Inputs]:
    wanted = {j for item in request.session.items for j in getattr(getattr(item, "function", None), "cli_jobs", ())}
    batch = Batch(wanted)
    root = tmp_path_factory.mktemp("cli")
    script = installed_script()
    try:
        # The longest runs first; they need nothing built here.
        batch.submit(
            "demo",
            thor_cmd,
            "demo",
            "--quick",
            "-o",
            root / "demo",
            "--seeds",
            1,
            "--scenes",
            1,
            "--workers",
            1,
            cwd=root,
            timeout=840,  # a hang guard, not a speed check: ~50 s on a quiet machine, > 280 s at load 10
        )
        meshes = root / "meshes"
        meshes.mkdir()
        for name, ext in zip(CLASSES, (".ply", ".obj", ".ply"), strict=True):
            make_object(name).export(meshes / f"{name}{ext}")
        batch.submit("build", _build_then_inspect, root, meshes)
        batch.submit("build_both", thor_cmd, "build-library", meshes, "--procedural", "-o", root / "x", cwd=root)
        batch.submit("build_neither", thor_cmd, "build-library", "-o", root / "x", cwd=root)

        lib = root / "lib"
        build_library({n: make_object(n) for n in CLASSES}, lib, CONFIG, progress=False)
        scenes = root / "scenes"
        scenes_run = thor_cmd("scenes", meshes, "-o", scenes, "-n", 1, "--seed", 3, cwd=root)
        assert_ok(scenes_run)

        jsons = sorted(scenes.glob("*.json"))
        assert jsons, str(scenes_run)
        f = read_frame(jsons[0])
        files = root / "frame"
        depth = _png(files / "depth.png", f.depth)
        labels = _png(files / "labels.png", f.labels)
        labels_cropped = _png(files / "labels_cropped.png", f.labels[:-16])
        rgb = _png(files / "rgb.png", depth_to_rgb(f.depth))
        intrinsics = files / "intrinsics.json"
        f.intrinsics.save(intrinsics)
        intrinsics_other = files / "intrinsics_320x240.json"
        replace(f.intrinsics, width=320, height=240, cx=159.5, cy=119.5).save(intrinsics_other)

        clouds = root / "clouds"
        clouds.mkdir()
        pts, _ = trimesh.sample.sample_surface(make_object("soup_can"), 4000, seed=0)
        pts = pts - pts.mean(axis=0) + [0.0, 0.0, 0.8]  # camera frame, 0.8 m in front (metres)
        np.save(clouds / "can.npy", pts)
        trimesh.PointCloud(pts).export(clouds / "can.ply")
        np.save(clouds / "flat.npy", pts[:, :2])
        (clouds / "can.xyzw").write_text("0 0 0.8\n")

        bogus = root / "bogus-lib"
        bogus.mkdir()
        (bogus / "manifest.json").write_text('{"format": "not-a-library"}')
        empty = root / "empty-dataset"
        empty.mkdir()
        uwis = _uwis_fixture(root / "UW-IS-Occluded")

        inputs = Inputs(
            root,
            lib,
            meshes,
            scenes,
            scenes_run,
            jsons[0],
            depth,
            labels,
            labels_cropped,
            rgb,
            intrinsics,
            intrinsics_other,
            clouds / "can.npy",
            clouds / "can.ply",
            clouds / "flat.npy",
            clouds / "can.xyzw",
            bogus,
            empty,
            uwis,
            script,
            batch,
        )
        sub = batch.submit
        sub("inspect_text", thor_cmd, "inspect", lib, cwd=root, exe=(script,) if script else CLI)
        sub("inspect_missing", thor_cmd, "inspect", root / "no-such-lib", cwd=root)
        sub("inspect_bogus", thor_cmd, "inspect", bogus, cwd=root)
        sub(
            "evaluate_json",
            thor_cmd,
            "evaluate",
            lib,
            scenes,
            "-o",
            root / "report-json",
            "--json",
            "--both",
            "--fold-by",
            "seed",
            "--workers",
            1,
            cwd=root,
        )
        sub("evaluate_text", thor_cmd, "evaluate", lib, scenes, "-o", root / "report-text", "--workers", 1, cwd=root)
        sub(
            "evaluate_fold_bad",
            thor_cmd,
            "evaluate",
            lib,
            scenes,
            "-o",
            root / "r",
            "--fold-by",
            "nonexistent",
            cwd=root,
        )
        sub("evaluate_empty", thor_cmd, "evaluate", lib, empty, "-o", root / "r", cwd=root)
        sub("evaluate_uwis", thor_cmd, "evaluate", lib, uwis, "-o", root / "r", "--workers", 1, cwd=root)
        sub("procedural", _scenes_then_evaluate, root, lib)
        sub(
            "recognize",
            thor_cmd,
            "recognize",
            lib,
            "--depth",
            depth,
            "--labels",
            labels,
            "--intrinsics",
            intrinsics,
            "--rgb",
            rgb,
            "--overlay",
            root / "overlay.png",
            cwd=root,
        )
        sub(
            "recognize_sizes",
            thor_cmd,
            "recognize",
            lib,
            "--depth",
            depth,
            "--labels",
            labels_cropped,
            "--intrinsics",
            intrinsics,
            cwd=root,
        )
        sub(
            "recognize_no_depth",
            thor_cmd,
            "recognize",
            lib,
            "--depth",
            files / "missing_depth.png",
            "--labels",
            labels,
            "--intrinsics",
            intrinsics,
            cwd=root,
        )
        sub(
            "recognize_intrinsics",
            thor_cmd,
            "recognize",
            lib,
            "--depth",
            depth,
            "--labels",
            labels,
            "--intrinsics",
            intrinsics_other,
            cwd=root,
        )
        sub("describe_npy", thor_cmd, "describe", clouds / "can.npy", "-o", root / "describe-npy.png", cwd=root)
        sub(
            "describe_ply",
            thor_cmd,
            "describe",
            clouds / "can.ply",
            "-o",
            root / "describe-ply.png",
            "--json",
            "--save-vector",
            root / "can-tops.npy",
            cwd=root,
        )
        sub("describe_shape", thor_cmd, "describe", clouds / "flat.npy", cwd=root)
        sub("describe_format", thor_cmd, "describe", clouds / "can.xyzw", cwd=root)
        yield inputs
    finally:
        batch.close()


# --------------------------------------------------------------------------- help, version, usage
HELP_PHRASES = {
    "": [
        "COMMAND",
        "demo",
        "build-library",
        "inspect",
        "recognize",
        "evaluate",
        "scenes",
        "describe",
        "metres",
        "degrees",
        "milliseconds",
        "Exit codes",
    ],
    "demo": ["--quick", "--seeds", "--scenes", "--workers", "--verbose"],
    "build-library": ["meshes", "--procedural", "--view-step", "degrees", "metres", "--overwrite", "--json"],
    "inspect": ["library", "--json", "--verbose"],
    "recognize": [
        "--depth",
        "--labels",
        "--intrinsics",
        "--overlay",
        "metres per raw depth unit",
        "pixels",
        "(ms)",
        "--reject-below",
    ],
    "evaluate": ["dataset", "--kind", "--fold-by", "--both", "--json", "UW-IS", "OCID"],
    "scenes": ["--procedural", "--seed", "--region", "(m)", "0.45 m"],
    "calibrate": ["library", "--meshes", "--scenes", "--seed", "--per-group", "--coverage", "--figure", "ECE"],
    "describe": ["cloud", "metres per cloud unit", "(m; 0: none)", "--json", ".npy", ".ply"],
}


@pytest.mark.parametrize("command", list(HELP_PHRASES), ids=lambda c: c or "thor")
def test_help_exits_0_and_names_options_and_units(command: str, tmp_path: Path) -> None:
    r = thor_cmd(*([command] if command else []), "--help", cwd=tmp_path)
    assert r.code == 0 and r.err == "", str(r)
    assert r.out.startswith(f"usage: thor {command}".rstrip()), str(r)
    text = " ".join(r.out.split())  # help wraps lines
    for phrase in HELP_PHRASES[command]:
        assert phrase in text, f"{phrase!r} missing from `thor {command} --help`"


def _subcommand_helps() -> dict[str, str]:
    """Every subcommand's ``--help`` text, rendered in this process."""
    from thor.cli.parser import build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return {name: p.format_help() for name, p in sub.choices.items()}


def _help_entries(text: str) -> dict[str, str]:
    """Option (and positional) name -> its help entry, whitespace-joined: an entry starts on a
    line indented by two spaces and goes on over the lines indented further."""
    entries: dict[str, list[str]] = {}
    current: list[str] = []
    for line in text.splitlines():
        if re.match(r"  \S", line):
            current = entries.setdefault(line.split()[0].rstrip(","), [])
        elif not line.startswith("   "):
            current = []
            continue
        current.append(line)
    return {name: " ".join(" ".join(lines).split()) for name, lines in entries.items()}


def test_help_shows_each_default_once_from_the_config(monkeypatch: pytest.MonkeyPatch) -> None:
    """Options whose parser default is None show the default of the config dataclass the
    command reads; no help says "(default: None)" or "(default: [])", none says it twice."""
    from thor.calibrate import CalibrationParams
    from thor.demo import DemoParams
    from thor.recognize import RecognizerParams
    from thor.segment import SegmentParams

    monkeypatch.setenv("COLUMNS", "200")
    helps = _subcommand_helps()
    assert set(helps) >= set(HELP_PHRASES) - {""} | {"segment", "serve"}
    shown: dict[tuple[str, str], str] = {}
    for command, text in helps.items():
        for bad in ("(default: None)", "(default: [])", "(default: False)", "(default: ())"):
            assert bad not in text, f"`thor {command} --help` says {bad}"
        for name, entry in _help_entries(text).items():
            defaults = re.findall(r"\(default: ([^()]*)\)", entry)
            assert len(defaults) <= 1, f"thor {command} {name}: {entry}"
            if defaults:
                shown[command, name] = defaults[0]
    trainset, classifier, calibration = TrainsetConfig(), ClassifierConfig(), CalibrationParams()
    expected = {
        ("build-library", "--view-step"): str(trainset.view_step_deg),
        ("build-library", "--occluded-copies"): str(trainset.occluded_copies),
        ("build-library", "--classifier"): classifier.kind,
        ("build-library", "--hidden"): ",".join(str(n) for n in classifier.hidden_layers),
        ("build-library", "--epochs"): str(classifier.max_epochs),
        ("build-library", "--jobs"): str(LibraryConfig().n_jobs),
        ("recognize", "--top-k"): str(RecognizerParams().top_k),
        ("recognize", "--workers"): str(RecognizerParams().max_workers),
        ("segment", "--min-pixels"): str(SegmentParams().min_pixels),
        ("segment", "--plane-threshold"): str(SegmentParams().plane_threshold_m),
        ("segment", "--min-height"): str(SegmentParams().min_height_m),
        ("segment", "--max-height"): str(SegmentParams().max_height_m),
        ("segment", "--seed"): str(SegmentParams().random_state),
        ("calibrate", "--scenes"): str(calibration.n_scenes),
        ("calibrate", "--seed"): " ".join(str(s) for s in calibration.seeds),
        ("calibrate", "--coverage"): str(calibration.coverage),
        ("demo", "-o"): str(DemoParams().output),
        ("demo", "--workers"): str(DemoParams().workers),
        ("demo", "--seeds"): f"{len(DemoParams().seeds)}; --quick {len(DemoParams(quick=True).seeds)}",
    }
    assert {k: shown.get(k) for k in expected} == expected


def test_options_not_given_keep_the_configs_defaults() -> None:
    """Parser defaults of None leave the config's own default: the same configs as before."""
    from thor.cli.common import recognizer_params, segment_params
    from thor.cli.library import _library_config
    from thor.cli.parser import build_parser
    from thor.library.config import PAPER_TRAINSET
    from thor.recognize import RecognizerParams
    from thor.segment import SegmentParams

    parse = build_parser().parse_args
    build = ["build-library", "--procedural", "-o", "lib"]
    assert _library_config(parse(build)) == LibraryConfig()
    assert _library_config(parse([*build, "--paper"])).trainset == PAPER_TRAINSET
    given = _library_config(parse([*build, "--view-step", "10", "--hidden", "8,4", "--epochs", "7", "--jobs", "1"]))
    assert given.trainset.view_step_deg == 10 and given.n_jobs == 1
    assert given.classifier == ClassifierConfig(hidden_layers=(8, 4), max_epochs=7)
    segment = ["segment", "--depth", "d.png", "--intrinsics", "c.json", "-o", "l.png"]
    assert segment_params(parse(segment), 0.001) == SegmentParams(depth_unit=0.001)
    assert segment_params(parse([*segment, "--seed", "3"]), 0.001) == SegmentParams(depth_unit=0.001, random_state=3)
    assert recognizer_params(parse(["recognize", "lib"])) == RecognizerParams()
    assert recognizer_params(parse(["serve", "lib"])).max_workers == 2  # serve's own default


def test_version(tmp_path: Path) -> None:
    r = thor_cmd("--version", cwd=tmp_path)
    assert r.code == 0 and r.out.strip() == f"thor {thor.__version__}", str(r)


def test_installed_script(tmp_path: Path) -> None:
    """The console script (entry point thor.cli:main) behaves like ``python -m thor.cli``
    (``test_inspect_text`` runs through it too)."""
    script = installed_script()
    if script is None:
        pytest.skip("no `thor` console script next to this interpreter or on PATH (package not installed?)")
    r = thor_cmd("--version", cwd=tmp_path, exe=(script,))
    assert r.code == 0 and r.out.strip() == f"thor {thor.__version__}", str(r)
    assert_usage_error(thor_cmd(cwd=tmp_path, exe=(script,)), "thor", "COMMAND")


def test_the_old_commands_module_warns_and_forwards() -> None:
    """``thor.cli.commands`` (split by command) keeps working for one release."""
    import thor.cli.commands as old
    from thor.cli.scenes import cmd_scenes

    with pytest.warns(DeprecationWarning, match=r"thor\.cli\.commands\.cmd_scenes is deprecated.*thor\.cli\.scenes"):
        assert old.cmd_scenes is cmd_scenes
    with pytest.raises(AttributeError, match="no_such_command"):
        old.no_such_command  # noqa: B018


@pytest.mark.parametrize(
    ("args", "prog", "phrases"),
    [
        ((), "thor", ["required", "COMMAND"]),
        (("frobnicate",), "thor", ["invalid choice", "frobnicate"]),
        (("--frobnicate", "inspect", "lib"), "thor", ["unrecognized arguments: --frobnicate"]),
        (("scenes", "--procedural", "-o", "out", "--frobnicate"), "thor", ["unrecognized arguments: --frobnicate"]),
        (("inspect",), "thor inspect", ["required", "library"]),
        (
            (
                "recognize",
                "lib",
                "--depth",
                "d.png",
                "--labels",
                "l.png",
                "--intrinsics",
                "i.json",
                "--reject-below",
                "2",
            ),
            "thor recognize",
            ["--reject-below", "probability in [0, 1]"],
        ),
        (
            ("build-library", "--procedural", "-o", "lib", "--view-step", "-5"),
            "thor build-library",
            ["--view-step", "positive"],
        ),
        (
            ("build-library", "--procedural", "-o", "lib", "--occluded-copies", "-1"),
            "thor build-library",
            ["--occluded-copies", ">= 0"],
        ),
        (("scenes", "--procedural", "-o", "out", "-n", "0"), "thor scenes", ["-n", ">= 1"]),
        (("evaluate", "lib", "data", "--kind", "kitti"), "thor evaluate", ["--kind", "invalid choice"]),
        (("calibrate", "lib", "--coverage", "0"), "thor calibrate", ["--coverage", "fraction in (0, 1]"]),
        (("calibrate", "lib", "--figure", "r.txt"), "thor calibrate", ["--figure", "suffix"]),
        (
            ("recognize", "lib", "--depth", "d.png", "--max-novelty", "calibrate"),
            "thor recognize",
            ["--max-novelty", "'calibrated'"],
        ),
    ],
    ids=[
        "no-command",
        "unknown-command",
        "unknown-top-option",
        "unknown-option",
        "missing-argument",
        "reject-below-2",
        "negative-view-step",
        "negative-occluded-copies",
        "zero-scenes",
        "bad-kind",
        "calibrate-coverage-0",
        "calibrate-figure-suffix",
        "max-novelty-typo",
    ],
)
def test_usage_errors_exit_2(args: tuple[str, ...], prog: str, phrases: list[str], tmp_path: Path) -> None:
    assert_usage_error(thor_cmd(*args, cwd=tmp_path), prog, *phrases)
    assert list(tmp_path.iterdir()) == []  # nothing written


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["build-library", "-o", "{tmp}/lib"], "give a MESHES folder or --procedural"),  # the command's own check
        (["scenes", "--procedural", "-o", "{tmp}/s", "-n", "0"], "argument -n: 0 must be >= 1"),  # argparse's
    ],
    ids=["command-check", "argparse"],
)
def test_a_usage_error_shows_the_commands_usage(
    args: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The usage line before ``thor <command>: error:`` is the command's, not the top level's."""
    from thor.cli import main

    with pytest.raises(SystemExit) as exc:
        main([a.format(tmp=tmp_path) for a in args])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith(f"usage: thor {args[0]} [-h] [-v]"), err
    assert err.splitlines()[-1].startswith(f"thor {args[0]}: error: {message}"), err
    assert list(tmp_path.iterdir()) == []


@needs("build_both", "build_neither")
def test_build_library_needs_meshes_xor_procedural(cli: Inputs) -> None:
    for name in ("build_both", "build_neither"):
        assert_usage_error(cli.batch[name], "thor build-library", "MESHES", "--procedural", "not both or neither")
        assert cli.batch[name].err.startswith("usage: thor build-library "), str(cli.batch[name])
    assert not (cli.root / "x").exists()


# --------------------------------------------------------------------------- build-library, inspect
@needs("build")
def test_build_library_subprocess_then_inspect_json(cli: Inputs) -> None:
    built, inspected, again, not_a_library = cli.batch["build"]
    report = built.json()
    assert_ok(built)
    lib = cli.root / "cli-lib"
    assert Path(report["path"]) == lib.absolute()
    assert sorted(report["n_samples"]) == sorted(CLASSES) and all(v > 0 for v in report["n_samples"].values())
    assert report["stage_seconds"]["total"] > 0
    assert (lib / "manifest.json").is_file() and (lib / "manifest.sha256").is_file() and (lib / "models").is_dir()
    doc = inspected.json()
    assert doc["format"] == "thor-library" and doc["package_version"] == thor.__version__
    assert doc["classes"] == sorted(CLASSES)
    ns = doc["n_slices"]
    assert isinstance(ns, int) and ns >= 1
    assert set(doc["metrics"]) == {f"{g}/{n}" for g in GROUPS for n in range(1, ns + 1)}
    assert set(doc["metrics"]) == set(report["metrics"])
    assert all(0 <= m["heldout_accuracy"] <= 1 for m in doc["metrics"].values())
    assert doc["config"]["trainset"]["view_step_deg"] == 45.0
    assert doc["config"]["classifier"]["hidden_layers"] == [16] and doc["config"]["classifier"]["max_epochs"] == 5
    # Rebuilding onto the folder fails at once (before rendering), asking for --overwrite,
    # and leaves the library as it was.
    assert_user_error(again, "build-library", str(lib), "already exists", "--overwrite")
    assert Library.load(lib).classes_ == sorted(CLASSES)
    assert_user_error(not_a_library, "build-library", str(cli.meshes), "is the command's input")  # issue 27
    assert sorted(p.name for p in cli.meshes.iterdir()) == ["bottle.ply", "cracker_box.ply", "soup_can.obj"]


@needs("inspect_text")
def test_inspect_text(cli: Inputs) -> None:
    r = cli.batch["inspect_text"]
    assert_ok(r)
    if cli.script is not None:
        assert r.argv[0] == cli.script  # through the installed console script
    lib = Library.load(cli.lib)
    assert f"library {cli.lib}" in r.out
    assert f"classes (3): {', '.join(sorted(CLASSES))}" in r.out
    assert f"Ns = {lib.n_slices_} slices" in r.out and "45.0° steps" in r.out and "MLP (32,)" in r.out
    assert lib.view_extents_ is not None and "0 occluded copies per view" in r.out
    assert f"size check: {lib.view_extents_.extents.shape[0]} distinct view extents" in r.out
    header = "".join(f"{'n=' + str(n):>8}" for n in range(1, lib.n_slices_ + 1))
    assert header in r.out
    rows = [line for line in r.out.splitlines() if line.split()[:1] in ([g] for g in GROUPS)]
    assert len(rows) == len(GROUPS) and all(len(row.split()) == 1 + lib.n_slices_ for row in rows)


@needs("inspect_missing", "inspect_bogus")
def test_inspect_errors_name_the_folder(cli: Inputs) -> None:
    line = assert_user_error(cli.batch["inspect_missing"], "inspect", "no-such-lib", "no such folder")
    assert "thor build-library" in line
    assert_user_error(cli.batch["inspect_bogus"], "inspect", str(cli.bogus_lib))


# --------------------------------------------------------------------------- scenes, evaluate
def _instances(frame_json: Path) -> int:
    f = read_frame(frame_json)
    return len((set(np.unique(f.labels).tolist()) - {0}) & set(f.instances))


def test_scenes_from_a_mesh_folder(cli: Inputs) -> None:
    r = cli.scenes_run
    assert r.out.strip() == f"2 frames (1 scenes x 2 cameras) written to {cli.scenes}", str(r)
    stems = sorted(p.stem for p in cli.scenes.glob("*.json"))
    assert stems == ["0000_lower", "0000_upper"]
    for s in stems:
        assert (cli.scenes / f"{s}_depth.png").is_file() and (cli.scenes / f"{s}_labels.png").is_file()
        f = read_frame(cli.scenes / f"{s}.json")
        assert f.meta["seed"] == 3 and {i.class_name for i in f.instances.values()} <= set(CLASSES)


@needs("procedural")
def test_procedural_scenes_and_classes_the_library_lacks(cli: Inputs) -> None:
    scenes, evaluated = cli.batch["procedural"]
    assert_ok(scenes)
    paths = [Path(p) for p in scenes.json()]
    assert [p.name for p in paths] == ["0000_lower.json", "0000_upper.json"]
    assert all((cli.root / p).is_file() for p in paths)
    classes = {i.class_name for p in paths for i in read_frame(cli.root / p).instances.values()}
    assert classes <= set(CLASS_NAMES) and classes - set(CLASSES)
    # The 12-object scenes hold classes the 3-class library lacks: named with the frame file.
    line = assert_user_error(evaluated, "evaluate", "procedural-scenes", ".json", "is not one of the library's classes")
    assert str(sorted(CLASSES)) in line and "--open-set" in line


@needs("evaluate_json")
def test_evaluate_json_both_fold_by_seed(cli: Inputs) -> None:
    r = cli.batch["evaluate_json"]
    doc = r.json()
    assert_ok(r)
    n = sum(_instances(p) for p in cli.scenes.glob("*.json"))
    assert set(doc) == {"heuristics", "no_heuristics", "calibration"}
    assert doc["calibration"]["ece"] is not None and doc["calibration"]["ece_uncalibrated"] is None
    for s in (doc["heuristics"], doc["no_heuristics"]):
        assert s["n_instances"] == n and 0 <= s["n_correct"] <= n
        assert s["classes"] == sorted(CLASSES)
        assert s["folds"] == ["3"] and s["accuracy"]["n_folds"] == 1 and 0 <= s["accuracy"]["mean"] <= 1
        assert {"camera", "occlusion", "seed", "truncated"} <= set(s["breakdowns"])
        assert [c["name"] for c in s["per_class"]] == sorted(CLASSES)
    report = cli.root / "report-json"
    for name in (*REPORT_FILES, "accuracy_by_seed.png", "accuracy_by_camera.png"):
        assert (report / name).is_file(), name
    assert json.loads((report / "summary.json").read_text())["n_correct"] == doc["heuristics"]["n_correct"]
    with (report / "instances.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == n and {row["fold"] for row in rows} == {"3"}
    assert {row["truth"] for row in rows} <= set(CLASSES)


@needs("evaluate_text")
def test_evaluate_text(cli: Inputs) -> None:
    r = cli.batch["evaluate_text"]
    assert_ok(r)
    report = cli.root / "report-text"
    assert "mean per-class accuracy" in r.out and re.search(r"^class\s+n\s+correct", r.out, re.M), str(r)
    for c in CLASSES:
        assert re.search(rf"^{c}\s+\d", r.out, re.M), c
    assert r.out.rstrip().endswith(f"report: {report / 'summary.md'}")
    assert "without heuristics" not in r.out  # only with --both
    for name in REPORT_FILES:
        assert (report / name).is_file(), name
    with Image.open(report / "confusion.png") as im:
        assert im.format == "PNG" and im.width > 100
    assert "<html" in (report / "summary.html").read_text().lower()


@needs("evaluate_fold_bad", "evaluate_empty", "evaluate_uwis")
def test_evaluate_errors_name_the_file(cli: Inputs) -> None:
    assert_user_error(cli.batch["evaluate_fold_bad"], "evaluate", str(cli.scenes), "'nonexistent'", "seed")
    assert_user_error(cli.batch["evaluate_empty"], "evaluate", str(cli.empty_dataset))
    line = assert_user_error(cli.batch["evaluate_uwis"], "evaluate", "000001_poses.yaml", "'mug'")
    assert "is not one of the library's classes" in line
    assert not (cli.root / "r").exists()  # no report for a failed run


# --------------------------------------------------------------------------- recognize
@needs("recognize")
def test_recognize_json_and_overlay(cli: Inputs) -> None:
    r = cli.batch["recognize"]
    doc = r.json()
    assert_ok(r)
    with Image.open(cli.labels) as im:
        labels = np.asarray(im)
    ids = sorted(set(np.unique(labels).tolist()) - {0})
    assert sorted(i["instance_id"] for i in doc["instances"]) == ids
    for inst in doc["instances"]:
        assert inst["status"] in ("ok", "unknown", "failed")
        if inst["status"] == "ok":
            assert inst["label"] in CLASSES and 0 < inst["probability"] <= 1
            assert 1 <= len(inst["top_k"]) <= 3 and inst["top_k"][0][0] == inst["label"]
            assert set(inst["groups"]) <= set(GROUPS) and inst["n_slices"] >= 1
        else:
            assert inst["reason"]
    assert doc["total_ms"] > 0
    with Image.open(cli.root / "overlay.png") as im:
        assert im.format == "PNG" and im.size == (labels.shape[1], labels.shape[0]) and im.mode == "RGB"


@needs("recognize_sizes", "recognize_no_depth", "recognize_intrinsics")
def test_recognize_errors_name_the_files(cli: Inputs) -> None:
    line = assert_user_error(cli.batch["recognize_sizes"], "recognize", "labels_cropped.png", "depth.png")
    assert "must be the same size" in line
    assert_user_error(cli.batch["recognize_no_depth"], "recognize", "missing_depth.png", "no such file")
    line = assert_user_error(cli.batch["recognize_intrinsics"], "recognize", "intrinsics_320x240.json", "depth.png")
    assert "320x240" in line and "640x480" in line


# --------------------------------------------------------------------------- describe
@needs("describe_npy")
def test_describe_npy_text_and_figure(cli: Inputs) -> None:
    r = cli.batch["describe_npy"]
    assert_ok(r)
    assert r.out.startswith(f"{cli.cloud_npy}: 4000 points"), str(r)
    assert re.search(r"^\d+ slices of", r.out, re.M) and "persistence pairs per slice" in r.out
    fig = cli.root / "describe-npy.png"
    assert r.out.rstrip().endswith(f"figure: {fig}")
    with Image.open(fig) as im:
        assert im.format == "PNG" and im.width > 200 and im.height > 200


@needs("describe_ply")
def test_describe_ply_json_has_diagrams(cli: Inputs) -> None:
    r = cli.batch["describe_ply"]
    doc = r.json()
    assert_ok(r)
    assert doc["n_points"] == 4000 and 0 < doc["n_points_after_voxel"] <= 4000
    ns = doc["n_slices"]
    assert ns >= 1 and len(doc["diagrams"]) == ns and len(doc["pairs_per_slice"]) == ns
    for dgm, n_pairs in zip(doc["diagrams"], doc["pairs_per_slice"], strict=True):
        assert len(dgm) == n_pairs and all(len(pair) == 2 and pair[0] <= pair[1] for pair in dgm)
    assert Path(doc["figure"]) == cli.root / "describe-ply.png" and Path(doc["figure"]).is_file()
    vec = np.load(cli.root / "can-tops.npy")
    assert vec.shape == (doc["descriptor_length"],) and np.all(np.isfinite(vec))


@needs("describe_shape", "describe_format")
def test_describe_errors_name_the_file(cli: Inputs) -> None:
    line = assert_user_error(cli.batch["describe_shape"], "describe", "flat.npy", "n x 3")
    assert "(4000, 2)" in line
    assert_user_error(cli.batch["describe_format"], "describe", "can.xyzw", "unknown format", ".npy")
    assert not list(cli.root.glob("flat_tops.png")) and not list(cli.root.glob("can_tops.png"))


# --------------------------------------------------------------------------- demo
def _check_demo(r: Run, out: Path) -> None:
    assert_ok(r)
    assert re.search(r"^class\s+n\s+correct\s+unknown\s+failed\s+accuracy %$", r.out, re.M), str(r)
    for c in CLASS_NAMES:
        assert re.search(rf"^{c}\s+\d", r.out, re.M), c
    assert "mean per-class accuracy" in r.out and "without heuristics" in r.out
    assert re.search(r"^timings: library [\d.]+ s; scenes [\d.]+ s; per frame median", r.out, re.M), str(r)
    assert re.search(rf"^report: {re.escape(str(out / 'report' / 'summary.md'))} ", r.out, re.M), str(r)
    for name in ("summary.md", "confusion.png", "overlay.png", "describe.png", "instances.csv"):
        assert (out / "report" / name).is_file(), name
    assert (out / "library" / "manifest.json").is_file()
    with Image.open(out / "report" / "overlay.png") as im:
        assert im.size == (640, 480)


@needs("demo")
def test_demo_quick_one_seed_one_scene(cli: Inputs) -> None:
    r = cli.batch["demo"]
    _check_demo(r, cli.root / "demo")
    assert "1 x 1 cluttered scenes x 2 cameras" in r.out and "scenes: 2 frames" in r.out
    lines = r.out.splitlines()  # a line per stage, in order, then the table and the totals
    assert lines[0].startswith("thor demo --quick: 12 embedded procedural objects -> library -> "), str(r)
    assert lines[1].startswith("library: 12 classes, ") and lines[2].startswith("scenes: 2 frames (640x480, ")
    assert "seeds [1000] unseen in training" in lines[2]
    with (cli.root / "demo" / "report" / "instances.csv").open(newline="") as fh:
        assert {row["seed"] for row in csv.DictReader(fh)} == {"1000"}


def test_demo_params_resolve_the_defaults(tmp_path: Path) -> None:
    """``thor.demo.DemoParams``: what ``thor demo`` runs without --seeds/--scenes, checked counts."""
    from thor.demo import DemoParams, run
    from thor.errors import InvalidParameterError, OutputPathError

    assert DemoParams().seeds == (1000, 1001, 1002) and DemoParams().scenes_per_seed == 8
    quick = DemoParams(quick=True)
    assert quick.seeds == (1000, 1001) and quick.scenes_per_seed == 2
    assert DemoParams(quick=True, n_seeds=1, n_scenes=5).seeds == (1000,)
    with pytest.raises(InvalidParameterError, match="n_scenes"):
        DemoParams(n_scenes=0)
    (tmp_path / "file").write_text("")
    seen: list[object] = []
    with pytest.raises(OutputPathError):
        run(DemoParams(output=tmp_path / "file"), on_stage=seen.append)
    assert seen == []  # nothing reported before the output folder is checked


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_demo_quick_defaults(tmp_path: Path) -> None:
    r = thor_cmd("demo", "--quick", "-o", tmp_path / "demo", cwd=tmp_path, timeout=840)
    _check_demo(r, tmp_path / "demo")
    assert "2 x 2 cluttered scenes x 2 cameras" in r.out and "over 2 seeds" in r.out
