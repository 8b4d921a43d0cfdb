"""The ``thor demo`` pipeline as a function: the 12 embedded procedural objects -> a library ->
cluttered scenes on unseen seeds (both cameras, sensor noise) -> recognition with and without
heuristics -> a report folder.  :func:`run` returns what ``thor demo`` prints.

It needs the ``train`` and ``report`` extras (rendering, figures); they are imported when
:func:`run` starts, so importing this module stays cheap.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from thor._extras import check_extra
from thor._outputs import check_output_path
from thor._validate import check_bool, check_int

if TYPE_CHECKING:
    from thor.evaluation.summary import EvaluationSummary

__all__ = ["DEMO_FILES", "FIRST_SEED", "DemoLibrary", "DemoParams", "DemoResult", "DemoScenes", "run"]

#: Scene seed ``k`` of a demo is ``FIRST_SEED + k``: seeds no training view or calibration uses.
FIRST_SEED = 1000

#: What a demo folder holds (see :class:`DemoParams`); a folder holding anything else is not
#: written into.
DEMO_FILES = ("library", "scenes", "report")

#: The order of the occlusion levels in the report's breakdowns.
_ORDER = {"occlusion": ["none", "low", "high"]}


@dataclass(frozen=True)
class DemoParams:
    """What the demo runs.

    Attributes:
        output: the folder written (``library/``, ``scenes/seed-<seed>/``, ``report/``).
        quick: the coarse library (:data:`thor.library.DEMO_QUICK_CONFIG`) and fewer scenes.
        n_seeds: scene seeds, the folds of the accuracy's mean ± std (``None``: 3, 2 with ``quick``).
        n_scenes: scenes per seed, each seen by both cameras (``None``: 8, 2 with ``quick``).
        workers: worker processes of the library build and of recognition.

    Raises:
        InvalidParameterError: a count below 1, or ``quick`` not a bool.
    """

    output: Path = Path("thor-demo")
    quick: bool = False
    n_seeds: int | None = None
    n_scenes: int | None = None
    workers: int = 2

    def __post_init__(self) -> None:
        check_bool("DemoParams", "quick", self.quick)
        for name in ("n_seeds", "n_scenes"):
            if getattr(self, name) is not None:
                check_int("DemoParams", name, getattr(self, name), lo=1)
        check_int("DemoParams", "workers", self.workers, lo=1)

    @property
    def seeds(self) -> tuple[int, ...]:
        """The scene seeds: ``FIRST_SEED``, ``FIRST_SEED + 1``, ..."""
        n = self.n_seeds if self.n_seeds is not None else (2 if self.quick else 3)
        return tuple(FIRST_SEED + k for k in range(n))

    @property
    def scenes_per_seed(self) -> int:
        """Scenes generated for each seed."""
        return self.n_scenes if self.n_scenes is not None else (2 if self.quick else 8)


@dataclass(frozen=True)
class DemoLibrary:
    """The library the demo built: ``n_views`` training views, ``seconds`` to build, and the
    mean held-out view accuracy of its ``n_models`` models."""

    path: Path
    n_classes: int
    n_models: int
    n_views: int
    seconds: float
    heldout_accuracy: float


@dataclass(frozen=True)
class DemoScenes:
    """The scene folders (one per seed, ``n_frames`` frames in all) and ``seconds`` to make them."""

    folders: tuple[Path, ...]
    seeds: tuple[int, ...]
    n_frames: int
    seconds: float


@dataclass(frozen=True)
class DemoResult:
    """What :func:`run` made and measured.

    Attributes:
        summary, plain: the accuracy over the scenes with and without heuristics.
        frame_ms, instance_ms: recognition time per frame and per recognized instance (ms),
            with heuristics.
        report: the report's ``summary.md`` (beside it confusion.png, overlay.png, describe.png,
            instances.csv).
        seconds: the whole run after its imports of the extras (output check to report).
    """

    params: DemoParams
    library: DemoLibrary
    scenes: DemoScenes
    summary: EvaluationSummary
    plain: EvaluationSummary
    frame_ms: tuple[float, ...]
    instance_ms: tuple[float, ...]
    report: Path
    seconds: float


#: What :func:`run` tells its ``on_stage`` callback as it goes.
Stage = DemoParams | DemoLibrary | DemoScenes


@dataclass(frozen=True)
class _Recognition:
    runs: dict[bool, list[Any]]  # heuristics on/off -> instance records
    frame_ms: tuple[float, ...]
    instance_ms: tuple[float, ...]
    first: Any  # the first frame's FrameOutcome (for the figures), or None
    preprocess: Any  # the recognizer's PreprocessParams


def run(
    params: DemoParams | None = None, *, progress: bool = False, on_stage: Callable[[Stage], None] | None = None
) -> DemoResult:
    """Run the demo into ``params.output`` (replacing an earlier demo's library and scenes there).

    ``progress``: tqdm bars on stderr.  ``on_stage`` is called with ``params`` once the output
    folder is checked, then with the :class:`DemoLibrary` and the :class:`DemoScenes` as each
    is done (``thor demo`` prints a line for each).

    Raises:
        MissingExtraError: the ``train`` or ``report`` extra is not installed.
        OutputPathError: ``params.output`` cannot be written, or holds other files than
            :data:`DEMO_FILES` (an earlier demo's are replaced).
    """
    params = DemoParams() if params is None else params
    check_extra("train", "thor.demo.run")
    check_extra("report", "thor.demo.run")
    from thor.datasets import open_dataset
    from thor.evaluation.report import write_report
    from thor.evaluation.summary import summarize
    from thor.library import DEMO_CONFIG, DEMO_QUICK_CONFIG, Library, build_library  # Open3D, scikit-learn
    from thor.synthetic.scenes import SceneParams, generate_scenes

    t_all = time.perf_counter()
    out = params.output
    check_output_path(out, "demo folder", own=DEMO_FILES)
    out.mkdir(parents=True, exist_ok=True)
    notify = on_stage if on_stage is not None else (lambda stage: None)
    notify(params)

    t = time.perf_counter()
    config = replace(DEMO_QUICK_CONFIG if params.quick else DEMO_CONFIG, n_jobs=params.workers)
    report = build_library(None, out / "library", config, overwrite=True, progress=progress)
    t_build = time.perf_counter() - t
    lib = Library.load(report.path)
    heldout = [m["heldout_accuracy"] for m in report.metrics.values() if m.get("heldout_accuracy") is not None]
    built = DemoLibrary(
        report.path,
        len(lib.classes_),
        len(report.metrics),
        sum(report.n_samples.values()),
        t_build,
        float(np.mean(heldout)),
    )
    notify(built)

    t = time.perf_counter()
    scene_params = SceneParams(n_objects=(4, 6), region_m=(0.9, 0.6))  # the room 6 objects need on every seed tried
    datasets, folders = [], []
    for seed in params.seeds:
        folder = out / "scenes" / f"seed-{seed}"
        generate_scenes(None, folder, n=params.scenes_per_seed, seed=seed, params=scene_params, overwrite=True)
        datasets.append(open_dataset(folder, "thor", classes=lib.classes_))
        folders.append(folder)
    scenes = DemoScenes(tuple(folders), params.seeds, sum(len(d) for d in datasets), time.perf_counter() - t)
    notify(scenes)

    rec = _recognize(lib, datasets, scenes.n_frames, params.workers, progress)
    summary = summarize(rec.runs[True], lib.classes_, value_order=_ORDER)
    plain = summarize(rec.runs[False], lib.classes_, value_order=_ORDER)
    report_dir = out / "report"
    report_dir.mkdir(parents=True, exist_ok=True)
    figures = _figures(rec, lib, report_dir)
    md = write_report(
        summary, rec.runs[True], report_dir, title="thor demo: procedural objects in synthetic clutter", figures=figures
    )
    return DemoResult(
        params, built, scenes, summary, plain, rec.frame_ms, rec.instance_ms, md, time.perf_counter() - t_all
    )


def _recognize(lib: Any, datasets: list[Any], n_frames: int, workers: int, progress: bool) -> _Recognition:
    """Every frame of ``datasets`` recognized with and then without heuristics."""
    from tqdm.auto import tqdm

    from thor.evaluation.run import evaluate_frame  # scikit-learn
    from thor.recognize import Recognizer, RecognizerParams

    runs: dict[bool, list[Any]] = {True: [], False: []}
    frame_ms: list[float] = []
    inst_ms: list[float] = []
    first: Any = None
    with Recognizer(lib, RecognizerParams(max_workers=workers)).start() as rec:
        for heur in (True, False):
            bar = tqdm(
                total=n_frames,
                desc=f"recognize ({'heuristics' if heur else 'no heuristics'})",
                unit="frame",
                leave=False,
                disable=not progress,
            )
            for ds in datasets:
                for frame in ds:
                    outcome = evaluate_frame(rec, frame, use_heuristics=heur, fold_by="seed")
                    if heur and outcome.recognition is not None:
                        frame_ms.append(outcome.recognition.total_ms)
                        inst_ms += [
                            sum(r.timings_ms.values()) for r in outcome.recognition.instances if r.status != "failed"
                        ]
                        if first is None:
                            first = outcome
                    runs[heur] += outcome.records
                    bar.update()
            bar.close()
    return _Recognition(runs, tuple(frame_ms), tuple(inst_ms), first, rec.params.preprocess)


def _figures(rec: _Recognition, lib: Any, report_dir: Path) -> dict[str, str]:
    """The report's figures of the first frame: its labels, and the TOPS of its best-seen instance."""
    from thor.figures import depth_to_rgb, save_describe_figure, save_overlay  # matplotlib

    first = rec.first
    figures: dict[str, str] = {}
    if first is None or first.recognition is None:
        return figures
    f = first.frame
    save_overlay(depth_to_rgb(f.depth), f.labels, first.recognition, report_dir / "overlay.png")
    figures[f"Labels on frame {f.frame_id} (depth shown as grey)"] = "overlay.png"
    seen = _best_instance_view(f, rec.preprocess)
    if seen is not None:
        instance_id, view = seen
        truth = f.instances[instance_id].class_name
        save_describe_figure(
            view,
            report_dir / "describe.png",
            lib.params_,
            normalized=True,
            title=f"TOPS of instance {instance_id} ({truth}) in frame {f.frame_id}",
        )
        figures[f"TOPS descriptor of instance {instance_id} ({truth})"] = "describe.png"
    return figures


def _best_instance_view(f: Any, preprocess: Any) -> tuple[int, Any] | None:
    """The frame's instance with the most cloud points, extracted, preprocessed and
    view-normalized as recognition does: (its instance id, its normalized view), or ``None``."""
    from thor.frames import extract_instances, process_instance  # SciPy

    clouds = [
        r
        for r in extract_instances(f.depth, f.labels, f.intrinsics, params=f.frame_params()).values()
        if r.cloud is not None
    ]
    # largest first, and only as many processed as it takes to find one that normalizes
    for extracted in sorted(clouds, key=lambda r: -(0 if r.cloud is None else r.cloud.points.shape[0])):
        res = process_instance(extracted, preprocess)
        if res.view is not None:
            return res.instance_id, res.view
    return None
