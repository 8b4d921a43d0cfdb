"""``thor build-library``, ``thor inspect`` and ``thor calibrate``: making, reading and
calibrating a classifier library (:mod:`thor.library`)."""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from thor._extras import check_extra
from thor._io import recover_output
from thor._outputs import check_output_path
from thor.cli.common import given, load_library, log, mesh_source, print_json, progress
from thor.cli.options import (
    add_command,
    add_mesh_source,
    add_scheduler,
    config_default,
    coverage,
    figure_path,
    layer_sizes,
    non_negative_int,
    positive_float,
    positive_int,
    seed,
    worker_count,
)
from thor.errors import CommandError, MissingExtraError

__all__ = ["cmd_build_library", "cmd_calibrate", "cmd_inspect", "register"]


# --------------------------------------------------------------------------- build-library
def _library_config(args: argparse.Namespace) -> Any:
    """The LibraryConfig of the options; an option not given keeps the config's default."""
    from thor.library import LibraryConfig  # these import scikit-learn
    from thor.library.classifiers import ClassifierConfig
    from thor.library.config import PAPER_TRAINSET, TrainsetConfig

    base = PAPER_TRAINSET if args.paper else TrainsetConfig()
    trainset = replace(base, **given(view_step_deg=args.view_step, occluded_copies=args.occluded_copies))
    classifier = ClassifierConfig(**given(kind=args.classifier, hidden_layers=args.hidden, max_epochs=args.epochs))
    return LibraryConfig(trainset=trainset, classifier=classifier, **given(n_jobs=args.jobs))


def _trainsets() -> tuple[Any, Any]:
    """The default and the ``--paper`` TrainsetConfig, for help."""
    from thor.library.config import PAPER_TRAINSET, TrainsetConfig  # scikit-learn

    return TrainsetConfig(), PAPER_TRAINSET


def _trainset_default(field: str) -> str:
    """A TrainsetConfig field's default as help shows it, with ``--paper``'s where it differs."""
    default, paper = (getattr(t, field) for t in _trainsets())
    return str(default) if default == paper else f"{default}; --paper {paper}"


def _classifier() -> Any:
    from thor.library.classifiers import ClassifierConfig  # scikit-learn

    return ClassifierConfig()


def _jobs() -> int:
    from thor.library import LibraryConfig  # scikit-learn

    return int(LibraryConfig().n_jobs)


def cmd_build_library(args: argparse.Namespace) -> int:
    check_extra("train", "thor build-library")
    from thor.library import build_library  # Open3D, scikit-learn
    from thor.library.format import is_thor_library

    source = mesh_source(args)
    config = _library_config(args)
    out: Path = args.output
    # Everything about -o is checked before the build, not after minutes of rendering and training.
    check_output_path(out, "library", parent_must_exist=True, inputs=[source])
    if args.cache is not None:
        check_output_path(args.cache, "cache", inputs=[source], others={"library": out})
    recover_output(out)  # an interrupted --overwrite is finished (or rolled back) first
    if out.exists() or out.is_symlink():
        if not args.overwrite:
            raise CommandError(f"library {out}: already exists; pass --overwrite to replace it, or choose another -o")
        if not is_thor_library(out):
            raise CommandError(
                f"library {out}: exists and is not a thor library; refusing to replace it even with --overwrite"
            )
    if args.scheduler is not None:
        check_extra("cluster", "thor build-library --scheduler")
    report = build_library(
        source,
        out,
        config,
        cache_dir=args.cache,
        overwrite=args.overwrite,
        progress=not args.json and progress(),
        scheduler=args.scheduler,
    )
    if args.json:
        print_json(report.to_dict())
        return 0
    accs = [m["heldout_accuracy"] for m in report.metrics.values() if m.get("heldout_accuracy") is not None]
    print(
        f"library {report.path}: {len(report.n_samples)} classes, {sum(report.n_samples.values())} samples, "
        f"{len(report.metrics)} models, built in {report.stage_seconds['total']:.1f} s "
        f"(peak memory {report.peak_rss_mib:.0f} MiB"
        + (
            f"; workers up to {max(report.worker_peak_rss_mib.values()):.0f} MiB each"
            if report.worker_peak_rss_mib
            else ""
        )
        + ")"
    )
    if accs:
        print(f"held-out accuracy per model: mean {np.mean(accs):.3f}, min {np.min(accs):.3f}")
    return 0


# --------------------------------------------------------------------------- inspect
def _inspect_doc(lib: Any) -> dict[str, Any]:
    m = lib.manifest
    return {
        "path": str(lib.path),
        "format": m.get("format"),
        "format_version": m.get("format_version"),
        "package_version": m.get("package_version"),
        "created": m.get("created"),
        "classes": lib.classes_,
        "n_slices": lib.n_slices_,
        "params": lib.params_.to_dict(),
        "config": lib.config_.to_dict(),
        "n_samples": m.get("n_samples", {}),
        "metrics": m.get("metrics", {}),
        "rule_codes": {k: sorted(v) for k, v in lib.rule_codes_.items()},
        "open_set": _open_set_doc(lib),
    }


def _open_set_doc(lib: Any) -> dict[str, Any]:
    """What ``inspect`` says about a library's novelty statistics and calibration."""
    cal = lib.calibration_
    return {
        "mahalanobis_models": len(lib.novelty_),
        "calibration": None if cal is None else {k: v for k, v in cal.to_dict().items() if k != "reference"},
    }


def cmd_inspect(args: argparse.Namespace) -> int:
    from thor.groups import GROUPS

    lib = load_library(args.library)
    doc = _inspect_doc(lib)
    if args.json:
        print_json(doc)
        return 0
    cfg = lib.config_
    print(
        f"library {lib.path} (format {doc['format']} v{doc['format_version']}, thor {doc['package_version']}, "
        f"created {doc['created']})"
    )
    print(f"classes ({len(lib.classes_)}): {', '.join(lib.classes_)}")
    p = lib.params_
    print(
        f"TOPS: sigma_s {p.sigma_s}, sigma1 {p.sigma1}, sigma2 {p.sigma2} (scaled units), "
        f"{p.pi_size} persistence-image pixels per slice, Ns = {lib.n_slices_} slices"
    )
    t, c = cfg.trainset, cfg.classifier
    print(
        f"training views: {t.view_step_deg}° steps, polar {t.polar_min_deg}-{t.polar_max_deg}°, "
        f"voxel {t.voxel_size * 1000:.1f} mm, mirror {t.mirror}, "
        f"{t.occluded_copies} occluded copies per view (visible {t.visible_range[0]:g}-{t.visible_range[1]:g})"
    )
    ext = lib.view_extents_
    print(
        "size check: "
        + (
            f"{ext.extents.shape[0]} distinct view extents, {ext.extents.min() * 1000:.0f}-"
            f"{ext.extents.max() * 1000:.0f} mm"
            if ext is not None
            else "off (the library records no view extents: built by an older thor)"
        )
    )
    clf = (
        f"MLP {c.hidden_layers}, <= {c.max_epochs} epochs"
        if c.kind == "mlp"
        else f"SVM C={c.svm_c}, gamma={c.svm_gamma}"
    )
    print(f"classifier: {clf}; held-out fraction {cfg.heldout_fraction}")
    n_stats = len(lib.novelty_)
    print(
        f"open set: Mahalanobis statistics for {n_stats} of {len(lib.models_)} models"
        if n_stats
        else "open set: no Mahalanobis statistics (built by an older thor, or SVMs): support novelty only"
    )
    cal = lib.calibration_
    if cal is None:
        print(f"calibration: none (run: thor calibrate {lib.path})")
    else:
        thresholds = ", ".join(f"{k} {t:.3f}" for k, t in cal.thresholds.items()) or "none (version 1)"
        temps = ", ".join(f"{g} {t:.3f}" for g, t in cal.temperatures.items())
        print(
            f"calibration v{cal.version}: {cal.n_scenes} scenes x seeds {list(cal.seeds)}, temperatures {temps}, "
            f"ECE {cal.ece_before:.3f} -> {cal.ece_after:.3f}, novelty thresholds {thresholds}"
        )
    metrics = doc["metrics"]
    print("held-out accuracy per model (group x slice count n):")
    print(f"{'':<8}" + "".join(f"{'n=' + str(n):>8}" for n in range(1, lib.n_slices_ + 1)))
    for g in GROUPS:
        cells = []
        for n in range(1, lib.n_slices_ + 1):
            a = metrics.get(f"{g}/{n}", {}).get("heldout_accuracy")
            cells.append(f"{a:>8.3f}" if a is not None else f"{'-':>8}")
        print(f"{g:<8}" + "".join(cells))
    return 0


# --------------------------------------------------------------------------- calibrate
def _calibration_meshes(args: argparse.Namespace, lib: Any) -> dict[str, Any]:
    """The meshes of the library's classes: ``--meshes``, else the embedded procedural objects."""
    from thor.synthetic.meshes import load_mesh_set  # trimesh
    from thor.synthetic.procedural import CLASS_NAMES, default_objects

    if args.meshes is None:
        foreign = [c for c in lib.classes_ if c not in CLASS_NAMES]
        if foreign:
            raise CommandError(
                f"library {args.library}: classes {foreign[:5]} are not embedded procedural objects; give their "
                "meshes with --meshes FOLDER"
            )
        return default_objects(lib.classes_)
    if not args.meshes.exists():
        raise CommandError(f"meshes {args.meshes}: no such file or folder")
    found = load_mesh_set(args.meshes)
    meshes = {c: m for c, m in found.items() if c in lib.classes_}
    missing = sorted(set(lib.classes_) - set(meshes))
    if len(meshes) < 2:
        fix = "the meshes the library was built from"
        fix = f"a mesh file holds one class: give a folder of {fix}" if args.meshes.is_file() else f"give {fix}"
        raise CommandError(
            f"meshes {args.meshes}: {len(meshes)} of the library's {len(lib.classes_)} classes found "
            f"(missing e.g. {missing[:5]}); calibrating needs at least two: {fix}"
        )
    if missing:
        log.warning("calibrating without scenes of %d classes the meshes lack: %s", len(missing), missing[:10])
    return meshes


def cmd_calibrate(args: argparse.Namespace) -> int:
    check_extra("train", "thor calibrate (it renders the calibration scenes)")
    from thor.calibrate import CalibrationParams, calibrate_library_report  # Open3D, scikit-learn
    from thor.synthetic.scenes import SceneParams

    figure = args.figure
    if figure is None:
        figure = args.library.parent / f"{args.library.resolve().name}-reliability.png"
    no_figure = None  # why no reliability diagram is drawn
    try:
        check_extra("report", "thor calibrate's reliability diagram")
    except MissingExtraError as exc:
        no_figure = str(exc)
    draw = no_figure is None
    # (a missing library's default figure would fail for want of a folder: the load says why)
    if draw and (args.figure is not None or args.library.parent.is_dir()):
        check_output_path(figure, "reliability diagram", kind="file", inputs=[args.library, args.meshes])
    lib = load_library(args.library)
    meshes = _calibration_meshes(args, lib)
    k = len(meshes)
    scenes = SceneParams(n_objects=(min(4, k), min(6, k)), region_m=(0.9, 0.6))
    seeds = None if args.seed is None else tuple(args.seed)
    params = CalibrationParams(
        scenes=scenes, per_group=args.per_group, **given(seeds=seeds, n_scenes=args.scenes, coverage=args.coverage)
    )
    drawn: list[Path] = []

    def draw_figure(report: Any) -> None:  # before the library is rewritten: a failure leaves it as it was
        from thor.figures.reliability import save_reliability_figure  # matplotlib

        panels = {"uncalibrated": report.before, "temperature-scaled": report.after}
        title = f"{args.library}: calibration scenes (seeds {list(report.calibration.seeds)})"
        drawn.append(save_reliability_figure(panels, figure, title=title))

    t0 = time.perf_counter()
    report = calibrate_library_report(args.library, meshes, params, before_store=draw_figure if draw else None)
    cal = report.calibration
    written = drawn[0] if drawn else None
    if args.json:
        doc = cal.to_dict()
        doc.pop("reference", None)
        doc["reliability_png"] = None if written is None else str(written)
        print_json(doc)
        return 0
    print(
        f"calibrated {args.library} on {sum(cal.n_instances.values())} group answers of "
        f"{int(report.after.count.sum())} instances ({cal.n_scenes} scenes x seeds {list(cal.seeds)}, "
        f"{time.perf_counter() - t0:.0f} s)"
    )
    print(f"ECE (15 bins): {cal.ece_before:.3f} before -> {cal.ece_after:.3f} after")
    print("temperatures: " + ", ".join(f"{g} {t:.3f}" for g, t in cal.temperatures.items()))
    print(
        f"novelty thresholds keeping {100 * (cal.coverage or 0):.0f} % of known instances: "
        + ", ".join(f"{k} {t:.3f}" for k, t in cal.thresholds.items())
        + ("" if "combined" in cal.thresholds else " (no Mahalanobis statistics: rebuild the library for 'combined')")
    )
    print(f"reliability diagram: {written}" if written is not None else f"reliability diagram: not drawn ({no_figure})")
    return 0


# --------------------------------------------------------------------------- parsers
def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``build-library``, ``inspect`` and ``calibrate`` to the subcommands."""
    _register_build_library(sub)
    p = add_command(
        sub,
        "inspect",
        help="show a library's classes, parameters and per-model metrics",
        description="Verify and load a library; print its classes, TOPS parameters, training "
        "configuration and held-out accuracy per model.",
    )
    p.add_argument("library", type=Path, help="library folder")
    p.add_argument("--json", action="store_true", help="print as JSON")
    p.set_defaults(handler=cmd_inspect)
    _register_calibrate(sub)


def _register_build_library(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = add_command(
        sub,
        "build-library",
        help="render training views of meshes and train the classifier library",
        description="Render views of every mesh (OBJ/PLY/STL/GLB in metres; class = file or folder "
        "name), compute TOPS descriptors and train one classifier per view group and slice "
        "count.  The library folder appears atomically and is verified on load.",
    )
    add_mesh_source(p)
    p.add_argument("-o", "--output", type=Path, required=True, help="library folder to create")
    config_default(
        p.add_argument("--view-step", type=positive_float, help="view-sphere step (degrees; the paper's 5)"),
        lambda: _trainset_default("view_step_deg"),
    )
    p.add_argument(
        "--paper",
        action="store_true",
        help="training views as the paper makes them (ideal depth, one distance, 4 mm voxels, no outlier "
        "removal) instead of through the sensor model and the test-time preprocessing",
    )
    config_default(
        p.add_argument(
            "--occluded-copies",
            type=non_negative_int,
            help="occluded copies of every training view (an occluder edge at a random angle keeping 40-90 %% of "
            "the view, boundary-flagged)",
        ),
        lambda: _trainset_default("occluded_copies"),
    )
    config_default(
        p.add_argument("--classifier", choices=["mlp", "svm"], help="classifier kind"), lambda: _classifier().kind
    )
    config_default(
        p.add_argument("--hidden", type=layer_sizes, help="MLP hidden layer sizes, comma separated"),
        lambda: ",".join(str(n) for n in _classifier().hidden_layers),
    )
    config_default(
        p.add_argument("--epochs", type=positive_int, help="MLP maximum epochs"), lambda: _classifier().max_epochs
    )
    config_default(
        p.add_argument(
            "--jobs", type=worker_count, help="local worker processes for rendering and training (at most the CPUs)"
        ),
        _jobs,
    )
    p.add_argument(
        "--cache",
        "--cache-dir",
        type=Path,
        default=None,
        help="per-object sample cache (resumes interrupted builds; with a remote --scheduler, a path every worker "
        "can read)",
    )
    add_scheduler(p, "the rendering and training tasks (the library is the same file for file)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing thor library at --output")
    p.add_argument("--json", action="store_true", help="print the build report as JSON")
    p.set_defaults(handler=cmd_build_library)


def _calibration() -> Any:
    from thor.calibrate import CalibrationParams

    return CalibrationParams()


def _register_calibrate(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = add_command(
        sub,
        "calibrate",
        help="calibrate a library on held-out scenes (temperatures, open-set thresholds)",
        description="Render held-out scenes of the library's own meshes (seeds never used for testing), fit the "
        "temperature scaling of the model groups and the novelty thresholds that keep --coverage of the known "
        "instances, and store them in the library's manifest (thor.library.calibration).  Prints the ECE (15 "
        "bins) before and after, the temperatures and the thresholds; writes a reliability diagram.",
    )
    p.add_argument("library", type=Path, help="library folder (rewritten in place, atomically)")
    p.add_argument(
        "--meshes",
        type=Path,
        default=None,
        help="mesh folder of the library's classes, at least two (a mesh file is one class) "
        "[the embedded procedural objects]",
    )
    config_default(
        p.add_argument("--scenes", type=positive_int, help="scenes per seed (each seen by both cameras)"),
        lambda: _calibration().n_scenes,
    )
    config_default(
        p.add_argument("--seed", type=seed, nargs="+", help="scene seeds (never those of a test set)"),
        lambda: _calibration().seeds,
    )
    p.add_argument("--per-group", action="store_true", help="one temperature per model group (default: shared)")
    config_default(
        p.add_argument("--coverage", type=coverage, help="fraction of known instances the thresholds accept"),
        lambda: _calibration().coverage,
    )
    p.add_argument(
        "--figure",
        type=figure_path,
        default=None,
        help="reliability diagram before/after [<library>-reliability.png beside the library; needs matplotlib]",
    )
    p.add_argument("--json", action="store_true", help="print the stored calibration as JSON")
    p.set_defaults(handler=cmd_calibrate)
