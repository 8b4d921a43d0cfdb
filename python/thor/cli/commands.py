"""The commands: one ``cmd_<name>(args) -> exit code`` per ``thor`` subcommand.

Imports of the pipeline happen inside each command, so ``thor --help`` and a command
that fails on its arguments start in a fraction of a second.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from thor._extras import check_extra
from thor._io import check_output_path
from thor.cli._common import (
    _load_library,
    _mesh_source,
    _ms_stats,
    _print_json,
    _progress,
    _read_cloud,
    _read_image,
    _recognizer_params,
    log,
)
from thor.errors import CommandError, UsageError


# --------------------------------------------------------------------------- build-library / inspect
def _library_config(args: argparse.Namespace) -> Any:
    from thor.library import LibraryConfig
    from thor.library.classifiers import ClassifierConfig
    from thor.library.config import PAPER_TRAINSET, TrainsetConfig

    base = PAPER_TRAINSET if args.paper else TrainsetConfig()
    copies = base.occluded_copies if args.occluded_copies is None else args.occluded_copies
    trainset = replace(base, view_step_deg=args.view_step, occluded_copies=copies)
    hidden = args.hidden if args.hidden else ClassifierConfig().hidden_layers
    classifier = ClassifierConfig(kind=args.classifier, hidden_layers=hidden, max_epochs=args.epochs)
    return LibraryConfig(trainset=trainset, classifier=classifier, n_jobs=args.jobs)


def cmd_build_library(args: argparse.Namespace) -> int:
    check_extra("train", "thor build-library")
    from thor._io import recover_output
    from thor.library import build_library
    from thor.library.format import is_thor_library

    source = _mesh_source(args)
    config = _library_config(args)
    out: Path = args.output
    # Everything about -o is checked before the build, not after minutes of rendering and training.
    check_output_path(out, "library", parent_must_exist=True)
    if args.cache is not None:
        check_output_path(args.cache, "cache")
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
        progress=not args.json and _progress(),
        scheduler=args.scheduler,
    )
    if args.json:
        sys.stdout.write(report.to_json() + "\n")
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

    lib = _load_library(args.library)
    doc = _inspect_doc(lib)
    if args.json:
        _print_json(doc)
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


# --------------------------------------------------------------------------- recognize
def _recognize_jobs(args: argparse.Namespace, lib: Any) -> list[Any]:
    """The frames of ``thor recognize``: ``--folder``, or the ``--depth/--labels`` pairs."""
    from thor.cli.serve import file_job, folder_jobs, read_intrinsics

    if args.folder is not None:
        if args.depth or args.labels or args.rgb or args.intrinsics is not None:
            raise UsageError(
                "--folder reads each frame's own images and camera; do not add --depth/--labels/--rgb/--intrinsics"
            )
        if not args.folder.is_dir():
            raise CommandError(f"folder {args.folder}: no such folder")
        return list(folder_jobs(args.folder, args.kind, lib.classes_))
    if args.labels and len(args.depth) != len(args.labels):
        raise UsageError(
            f"{len(args.depth)} --depth but {len(args.labels)} --labels; give them in pairs, or no --labels "
            "to segment the depth first"
        )
    if not args.depth:
        raise UsageError("give --depth (with --labels, or without to segment it first), or --folder")
    if args.rgb and len(args.rgb) != len(args.depth):
        raise UsageError(f"{len(args.rgb)} --rgb for {len(args.depth)} frames; give one per frame or none")
    if args.intrinsics is None:
        raise UsageError("--intrinsics is required with --depth/--labels")
    intr, stated = read_intrinsics(args.intrinsics)
    depth_unit = args.depth_unit
    if depth_unit is None:  # a camera file that states its depth scale is believed
        depth_unit = 0.001 if stated is None else stated
    log.info("depth unit %g m per raw unit", depth_unit)
    rgbs = args.rgb or [None] * len(args.depth)
    if not args.labels:  # segmented from depth (thor.segment): the label image is made per frame
        return [_depth_job(d, c, intr, str(args.intrinsics), depth_unit) for d, c in zip(args.depth, rgbs, strict=True)]
    return [
        file_job(d, lab, c, intr, str(args.intrinsics), depth_unit, args.background)
        for d, lab, c in zip(args.depth, args.labels, rgbs, strict=True)
    ]


def _depth_job(depth_path: Path, rgb_path: Path | None, intr: Any, intr_name: str, depth_unit: float) -> Any:
    """A frame without labels: its depth (and colour), checked as :func:`file_job` checks them;
    ``labels`` is ``None`` until segmentation."""
    from thor.cli.serve import FrameJob

    depth = _read_image(depth_path, "depth")
    if depth.ndim != 2:
        raise CommandError(f"depth image {depth_path}: expected one channel (H, W), got shape {depth.shape}")
    if (intr.height, intr.width) != depth.shape:
        raise CommandError(
            f"intrinsics {intr_name} are for {intr.width}x{intr.height} images but depth image "
            f"{depth_path} is {depth.shape[1]}x{depth.shape[0]}"
        )
    rgb = None
    if rgb_path is not None:
        rgb = _read_image(rgb_path, "colour")
        if rgb.ndim != 3 or rgb.shape[2] < 3 or rgb.shape[:2] != depth.shape:
            raise CommandError(
                f"colour image {rgb_path}: expected RGB of the depth image's size {depth.shape[1]}x{depth.shape[0]}, "
                f"got shape {rgb.shape}"
            )
        rgb = np.ascontiguousarray(rgb[:, :, :3])
    return FrameJob(str(depth_path), depth, None, rgb, intr, depth_unit, (0,))


def _segment_params(args: argparse.Namespace, depth_unit: float) -> Any:
    """The SegmentParams of the segmentation options (``parser._add_segment_options``)."""
    from thor.segment import SegmentParams

    return SegmentParams(
        depth_unit=depth_unit,
        min_pixels=args.min_pixels,
        max_pixels=args.max_pixels,
        plane_threshold_m=args.plane_threshold,
        min_height_m=args.min_height,
        max_height_m=args.max_height,
        merge=args.merge,
        random_state=args.seed,
    )


def _recognize_segmented(rec: Any, job: Any, args: argparse.Namespace) -> tuple[Any, dict[str, Any]]:
    """Segment a depth-only job, recognize its segments: (the job with its labels, the JSON document)."""
    from dataclasses import asdict

    seg, result = rec.recognize_depth(
        job.depth, job.intrinsics, _segment_params(args, job.depth_unit), job.rgb, confident_merges=True
    )
    doc = {**asdict(result), "segmentation": seg.to_dict()}
    return replace(job, labels=seg.labels), {"result": result, "doc": doc}


def cmd_recognize(args: argparse.Namespace) -> int:
    import json

    from thor.cli.serve import recognize_job, result_doc
    from thor.recognize import Recognizer

    if args.overlay is not None:
        check_output_path(args.overlay, "overlay", kind="file")
    lib = _load_library(args.library)
    jobs = _recognize_jobs(args, lib)
    if args.overlay is not None and len(jobs) != 1:
        raise UsageError(f"--overlay draws one frame; {len(jobs)} frames were given")
    params = _recognizer_params(args)
    with Recognizer(lib, params) as rec:
        for job in jobs:
            if job.labels is None:
                job, out = _recognize_segmented(rec, job, args)
                result, doc = out["result"], out["doc"]
            else:
                result = recognize_job(rec, job)
                doc = result_doc(result, job.frame)
            if len(jobs) == 1:  # one frame: one JSON document, as before
                doc.pop("frame", None)
                sys.stdout.write(json.dumps(doc, indent=1) + "\n")
            else:  # several: JSON Lines, one frame per line, as soon as each is done
                sys.stdout.write(json.dumps({"frame": job.frame, **doc}) + "\n")
                sys.stdout.flush()
    if args.overlay is not None:
        from thor.figures import depth_to_rgb, save_overlay

        base = job.rgb if job.rgb is not None else depth_to_rgb(job.depth)
        save_overlay(base, job.labels, result, args.overlay)
        log.info("overlay written to %s", args.overlay)
    return 0


# --------------------------------------------------------------------------- segment
def cmd_segment(args: argparse.Namespace) -> int:
    from PIL import Image

    from thor._io import atomic_write
    from thor.cli.serve import read_intrinsics
    from thor.segment import segment_depth

    if args.output.suffix.lower() != ".png":
        raise UsageError(f"-o {args.output}: the label image is written as a 16-bit PNG; give a .png path")
    check_output_path(args.output, "label image", kind="file")
    if args.overlay is not None:
        check_output_path(args.overlay, "overlay", kind="file")
    intr, stated = read_intrinsics(args.intrinsics)
    depth_unit = args.depth_unit if args.depth_unit is not None else (0.001 if stated is None else stated)
    job = _depth_job(args.depth, args.rgb, intr, str(args.intrinsics), depth_unit)
    seg = segment_depth(job.depth, intr, _segment_params(args, depth_unit))
    if seg.n_instances > np.iinfo(np.uint16).max:
        raise CommandError(f"depth image {args.depth}: {seg.n_instances} segments do not fit a 16-bit label PNG")
    labels16 = seg.labels.astype(np.uint16)
    atomic_write(args.output, lambda tmp: Image.fromarray(labels16).save(tmp, format="PNG"))
    if args.overlay is not None:
        from thor.figures import depth_to_rgb, overlay_labels
        from thor.recognize import InstanceRecognition

        base = job.rgb if job.rgb is not None else depth_to_rgb(job.depth)
        marks = [InstanceRecognition(i, "ok", label=f"segment {i}") for i in range(1, seg.n_instances + 1)]
        arr = overlay_labels(base, seg.labels, marks)
        atomic_write(args.overlay, lambda tmp: Image.fromarray(arr).save(tmp, format="PNG"))
    doc = {"depth": str(args.depth), "labels": str(args.output), **seg.to_dict()}
    if args.json:
        _print_json(doc)
        return 0
    merged = "; ".join(f"{list(m.parts)} -> {m.into} (behind {m.occluder})" for m in seg.merges)
    print(
        f"{args.depth}: {seg.n_instances} instances written to {args.output} in {sum(seg.timings_ms.values()):.1f} ms; "
        f"plane {', '.join(f'{c:.3f}' for c in seg.plane.coefficients())} (camera {seg.plane.offset:.3f} m above it)"
        + (f"; merged {merged}" if merged else "")
    )
    return 0


# --------------------------------------------------------------------------- evaluate
def _evaluate_runs(
    lib: Any,
    datasets: Sequence[Any],
    modes: Sequence[bool],
    workers: int,
    fold_by: str | None,
    limit: int | None,
    size_check: bool = True,
    open_set: dict[str, Any] | None = None,
    scheduler: Any = None,
) -> dict[bool, list[Any]]:
    """Records per heuristics mode; with ``scheduler`` (a Dask client) the frames run on its workers."""
    from thor.evaluation.run import evaluate_dataset
    from thor.recognize import Recognizer, RecognizerParams

    out: dict[bool, list[Any]] = {}
    local = 1 if scheduler is not None else workers
    params = RecognizerParams(max_workers=local, size_check=size_check, **(open_set or {}))
    with Recognizer(lib, params).start() as rec:
        for heur in modes:
            records: list[Any] = []
            for ds in datasets:
                label = "heuristics" if heur else "no heuristics"
                records += evaluate_dataset(
                    rec,
                    ds,
                    use_heuristics=heur,
                    fold_by=fold_by,
                    limit=limit,
                    progress=_progress(),
                    desc=f"recognize ({label})",
                    scheduler=scheduler,
                )
            out[heur] = records
    return out


def cmd_evaluate(args: argparse.Namespace) -> int:
    from thor.datasets import open_dataset
    from thor.evaluation.report import calibration_summary, format_table, write_report
    from thor.evaluation.summary import summarize

    if not args.open_set and (args.max_novelty is not None or args.reject_below is not None):
        raise UsageError("--max-novelty and --reject-below need --open-set")
    if args.open_set and args.segment:
        raise UsageError("--open-set cannot be combined with --segment")
    if args.scheduler is not None and args.segment:
        raise UsageError("--scheduler cannot be combined with --segment (segmented evaluation runs locally)")
    check_extra("report", "thor evaluate (the report's figures)")
    if args.scheduler is not None:
        check_extra("cluster", "thor evaluate --scheduler")
    check_output_path(args.output, "report folder")
    lib = _load_library(args.library)
    # Open set: ground truth of classes the library does not know is kept (the unknowns).
    ds = open_dataset(
        args.dataset, args.kind, classes=None if args.open_set else lib.classes_, class_map=args.class_map
    )
    if len(ds) == 0:
        raise CommandError(f"dataset {args.dataset}: no frames found")
    if args.fold_by is not None and args.fold_by not in ds.attribute_names():
        raise CommandError(
            f"dataset {args.dataset}: no attribute {args.fold_by!r} to fold by; it has {ds.attribute_names()}"
        )
    modes = [True, False] if args.both else [not args.no_heuristics]
    if args.segment:
        return _evaluate_segmented(args, lib, ds, modes)
    open_set = {"max_novelty": args.max_novelty, "reject_below": args.reject_below} if args.open_set else None
    with contextlib.ExitStack() as stack:
        client = None
        if args.scheduler is not None:
            from thor.parallel.cluster import connect

            client = stack.enter_context(connect(args.scheduler, progress=_progress()))
        runs = _evaluate_runs(
            lib,
            [ds],
            modes,
            args.workers,
            args.fold_by,
            args.limit,
            not args.no_size_check,
            open_set=open_set,
            scheduler=client,
        )
    open_summary = None
    if args.open_set:
        from thor.evaluation.openset import format_open_set, summarize_open_set, write_open_set

        if not any(runs.values()):
            raise CommandError(f"dataset {args.dataset}: {len(ds)} frames but no instance with ground truth")
        open_summary = summarize_open_set(runs[modes[0]], lib.classes_)
        known = set(lib.classes_)
        runs = {h: [r for r in recs if r.truth in known] for h, recs in runs.items()}
    order = {"occlusion": ["none", "low", "high"]}
    summaries = {h: summarize(r, lib.classes_, value_order=order) for h, r in runs.items() if r}
    if not summaries:
        raise CommandError(
            f"dataset {args.dataset}: {len(ds)} frames but no instance with ground truth of a library class"
        )
    main_mode = modes[0]
    s = summaries[main_mode]
    path = write_report(
        s,
        runs[main_mode],
        args.output,
        title=f"THOR evaluation of {args.dataset} with {lib.path}",
        calibration=lib.calibration_,
    )
    if open_summary is not None:
        write_open_set(open_summary, args.output)
    cal_doc, _ = calibration_summary(runs[main_mode], lib.calibration_)
    if args.json:
        doc = {("heuristics" if h else "no_heuristics"): v.to_dict() for h, v in summaries.items()}
        if open_summary is not None:
            doc["open_set"] = open_summary.to_dict()
        doc["calibration"] = cal_doc
        _print_json(doc)
        return 0
    print(format_table(s))
    if cal_doc["ece"] is not None:
        before = cal_doc["ece_uncalibrated"]
        print(
            f"ECE (15 bins) of the {cal_doc['n_answers']} answers: {cal_doc['ece']:.3f}"
            + ("" if before is None else f" (uncalibrated {before:.3f})")
        )
    if open_summary is not None:
        print(format_open_set(open_summary))
    if len(summaries) > 1:
        other = summaries[not main_mode]
        print(
            f"without heuristics: mean per-class accuracy {100 * other.accuracy.mean:.1f} ± "
            f"{100 * other.accuracy.std:.1f} %"
        )
    print(f"report: {path}")
    return 0


# --------------------------------------------------------------------------- calibrate
def cmd_calibrate(args: argparse.Namespace) -> int:
    check_extra("train", "thor calibrate (it renders the calibration scenes)")
    from thor.calibrate import CalibrationParams, calibrate_library_report
    from thor.errors import MissingExtraError
    from thor.synthetic.meshes import load_mesh_set
    from thor.synthetic.procedural import CLASS_NAMES, default_objects
    from thor.synthetic.scenes import SceneParams

    lib = _load_library(args.library)
    figure = args.figure
    if figure is None:
        figure = args.library.parent / f"{args.library.resolve().name}-reliability.png"
    no_figure = None  # why no reliability diagram is drawn
    try:
        check_extra("report", "thor calibrate's reliability diagram")
    except MissingExtraError as exc:
        no_figure = str(exc)
    draw = no_figure is None
    if draw:
        check_output_path(figure, "reliability diagram", kind="file")
    if args.meshes is None:
        foreign = [c for c in lib.classes_ if c not in CLASS_NAMES]
        if foreign:
            raise CommandError(
                f"library {args.library}: classes {foreign[:5]} are not embedded procedural objects; give their "
                "meshes with --meshes FOLDER"
            )
        meshes = default_objects(lib.classes_)
    else:
        if not args.meshes.exists():
            raise CommandError(f"meshes {args.meshes}: no such file or folder")
        found = load_mesh_set(args.meshes)
        meshes = {c: m for c, m in found.items() if c in lib.classes_}
        missing = sorted(set(lib.classes_) - set(meshes))
        if len(meshes) < 2:
            raise CommandError(
                f"meshes {args.meshes}: {len(meshes)} of the library's {len(lib.classes_)} classes found "
                f"(missing e.g. {missing[:5]}); give the meshes the library was built from"
            )
        if missing:
            log.warning("calibrating without scenes of %d classes the meshes lack: %s", len(missing), missing[:10])
    k = len(meshes)
    scenes = SceneParams(n_objects=(min(4, k), min(6, k)), region_m=(0.9, 0.6))
    params = CalibrationParams(
        seeds=tuple(args.seed),
        n_scenes=args.scenes,
        scenes=scenes,
        per_group=args.per_group,
        coverage=args.coverage,
    )
    t0 = time.perf_counter()
    report = calibrate_library_report(args.library, meshes, params)
    cal = report.calibration
    written = None
    if draw:
        from thor.figures.reliability import save_reliability_figure

        written = save_reliability_figure(
            {"uncalibrated": report.before, "temperature-scaled": report.after},
            figure,
            title=f"{args.library}: calibration scenes (seeds {list(cal.seeds)})",
        )
    if args.json:
        doc = cal.to_dict()
        doc.pop("reference", None)
        doc["reliability_png"] = None if written is None else str(written)
        _print_json(doc)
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


# --------------------------------------------------------------------------- scenes
def cmd_scenes(args: argparse.Namespace) -> int:
    check_extra("train", "thor scenes")
    from thor.synthetic.meshes import load_mesh_set
    from thor.synthetic.procedural import default_objects
    from thor.synthetic.scenes import SceneParams, generate_scenes

    source = _mesh_source(args)
    check_output_path(args.output, "scene folder")
    # An explicit --objects is done as asked or refused; the default adapts to small mesh sets.
    region = tuple(args.region)
    SceneParams(region_m=region)  # a region off the table fails before the meshes load
    meshes = dict(default_objects()) if source is None else dict(load_mesh_set(source))
    objects = tuple(args.objects) if args.objects is not None else (min(4, len(meshes)), min(6, len(meshes)))
    params = SceneParams(n_objects=objects, region_m=region)
    paths = generate_scenes(meshes, args.output, n=args.n, seed=args.seed, params=params, overwrite=args.overwrite)
    if args.json:
        _print_json([str(p) for p in paths])
    else:
        print(f"{len(paths)} frames ({args.n} scenes x {len(params.cameras)} cameras) written to {args.output}")
    return 0


# --------------------------------------------------------------------------- describe
def cmd_describe(args: argparse.Namespace) -> int:
    check_extra("report", "thor describe (the TOPS figure)")
    from thor.descriptor import diagrams, tops_descriptor
    from thor.figures import save_describe_figure
    from thor.normalize import normalize_view
    from thor.params import TopsParams
    from thor.preprocess import PreprocessParams, preprocess_cloud

    out = args.output if args.output is not None else Path(f"{args.cloud.stem}_tops.png")
    check_output_path(out, "figure", kind="file")
    if args.save_vector is not None:
        check_output_path(args.save_vector, "descriptor file", kind="file")
    params = _load_library(args.library).params_ if args.library is not None else TopsParams()
    pts = _read_cloud(args.cloud) * args.unit
    pre = preprocess_cloud(
        pts,
        PreprocessParams(
            voxel_size=args.voxel if args.voxel > 0 else None,
            outlier_radius=None,
            outlier_min_neighbours=1,
            sigma_s=params.sigma_s,
        ),
        name=str(args.cloud),
    )
    view = normalize_view(pre.points, name=str(args.cloud))
    dgms = diagrams(view.points, params)
    vec = tops_descriptor(view.points, params)
    save_describe_figure(view, out, params, title=f"TOPS of {args.cloud.name}", normalized=True)
    if args.save_vector is not None:
        np.save(args.save_vector, vec)
    doc: dict[str, Any] = {
        "cloud": str(args.cloud),
        "n_points": int(pts.shape[0]),
        "n_points_after_voxel": int(view.points.shape[0]),
        "extents_scaled": [float(e) for e in view.extents],
        "n_slices": len(dgms),
        "pairs_per_slice": [int(d.shape[0]) for d in dgms],
        "descriptor_length": int(vec.shape[0]),
        "figure": str(out),
    }
    if args.json:
        doc["diagrams"] = [d.tolist() for d in dgms]
        _print_json(doc)
        return 0
    e = doc["extents_scaled"]
    print(
        f"{args.cloud}: {doc['n_points']} points, {doc['n_points_after_voxel']} after the voxel grid; "
        f"normalized extents {e[0]:.3f} x {e[1]:.3f} x {e[2]:.3f} (scaled units, sigma_s {params.sigma_s})"
    )
    print(
        f"{doc['n_slices']} slices of {params.sigma1} (scaled units); persistence pairs per slice: "
        f"{doc['pairs_per_slice']}; descriptor {doc['descriptor_length']} values"
    )
    print(f"figure: {out}")
    return 0


# --------------------------------------------------------------------------- demo
def cmd_demo(args: argparse.Namespace) -> int:
    check_extra("train", "thor demo")
    check_extra("report", "thor demo")
    from thor.datasets import open_dataset
    from thor.evaluation.report import format_table, write_report
    from thor.evaluation.run import evaluate_frame
    from thor.evaluation.summary import summarize
    from thor.figures import depth_to_rgb, save_describe_figure, save_overlay
    from thor.frames import extract_instances
    from thor.library import DEMO_CONFIG, DEMO_QUICK_CONFIG, Library, build_library
    from thor.normalize import normalize_view
    from thor.preprocess import preprocess_cloud
    from thor.recognize import Recognizer, RecognizerParams
    from thor.synthetic.scenes import SceneParams, generate_scenes

    t_all = time.perf_counter()
    out: Path = args.output
    check_output_path(out, "demo folder")
    out.mkdir(parents=True, exist_ok=True)
    config = DEMO_QUICK_CONFIG if args.quick else DEMO_CONFIG
    seeds = [1000 + k for k in range(args.seeds if args.seeds is not None else (2 if args.quick else 3))]
    n_scenes = args.scenes if args.scenes is not None else (2 if args.quick else 8)
    print(
        f"thor demo{' --quick' if args.quick else ''}: 12 embedded procedural objects -> library -> "
        f"{len(seeds)} x {n_scenes} cluttered scenes x 2 cameras -> recognition -> report in {out}"
    )

    t = time.perf_counter()
    report = build_library(
        None, out / "library", replace(config, n_jobs=args.workers), overwrite=True, progress=_progress()
    )
    t_build = time.perf_counter() - t
    lib = Library.load(report.path)
    heldout = [m["heldout_accuracy"] for m in report.metrics.values() if m.get("heldout_accuracy") is not None]
    print(
        f"library: {len(lib.classes_)} classes, {len(report.metrics)} models, {sum(report.n_samples.values())} "
        f"training views, built in {t_build:.1f} s; held-out view accuracy per model: mean {np.mean(heldout):.3f}"
    )

    t = time.perf_counter()
    params = SceneParams(n_objects=(4, 6), region_m=(0.9, 0.6))  # the room 6 objects need on every seed tried
    datasets = []
    for seed in seeds:
        folder = out / "scenes" / f"seed-{seed}"
        generate_scenes(None, folder, n=n_scenes, seed=seed, params=params, overwrite=True)
        datasets.append(open_dataset(folder, "thor", classes=lib.classes_))
    t_scenes = time.perf_counter() - t
    n_frames = sum(len(d) for d in datasets)
    print(f"scenes: {n_frames} frames (640x480, sensor noise on, seeds {seeds} unseen in training) in {t_scenes:.1f} s")

    from tqdm.auto import tqdm

    runs: dict[bool, list[Any]] = {True: [], False: []}
    frame_ms: list[float] = []
    inst_ms: list[float] = []
    first: Any = None
    with Recognizer(lib, RecognizerParams(max_workers=args.workers)).start() as rec:
        for heur in (True, False):
            bar = tqdm(
                total=n_frames,
                desc=f"recognize ({'heuristics' if heur else 'no heuristics'})",
                unit="frame",
                leave=False,
                disable=not _progress(),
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
    order = {"occlusion": ["none", "low", "high"]}
    summary = summarize(runs[True], lib.classes_, value_order=order)
    plain = summarize(runs[False], lib.classes_, value_order=order)
    report_dir = out / "report"
    report_dir.mkdir(parents=True, exist_ok=True)
    figures: dict[str, str] = {}
    if first is not None and first.recognition is not None:
        f = first.frame
        save_overlay(depth_to_rgb(f.depth), f.labels, first.recognition, report_dir / "overlay.png")
        figures[f"Labels on frame {f.frame_id} (depth shown as grey)"] = "overlay.png"
        clouds = [
            r
            for r in extract_instances(f.depth, f.labels, f.intrinsics, params=f.frame_params()).values()
            if r.cloud is not None
        ]
        # The best-seen instance (every r in clouds has a cloud; the None test is for the type checker).
        inst = max(clouds, key=lambda r: 0 if r.cloud is None else r.cloud.points.shape[0]) if clouds else None
        if inst is not None and inst.cloud is not None:
            pre = preprocess_cloud(inst.cloud.points, rec.params.preprocess, inst.cloud.boundary)
            view = normalize_view(pre.points, boundary=pre.boundary)
            truth = f.instances[inst.instance_id].class_name
            save_describe_figure(
                view,
                report_dir / "describe.png",
                lib.params_,
                normalized=True,
                title=f"TOPS of instance {inst.instance_id} ({truth}) in frame {f.frame_id}",
            )
            figures[f"TOPS descriptor of instance {inst.instance_id} ({truth})"] = "describe.png"
    md = write_report(
        summary, runs[True], report_dir, title="thor demo: procedural objects in synthetic clutter", figures=figures
    )
    print(format_table(summary))
    print(
        f"without heuristics: mean per-class accuracy "
        f"{100 * plain.accuracy.mean:.1f} ± {100 * plain.accuracy.std:.1f} % "
        f"(with: {100 * summary.accuracy.mean:.1f} ± {100 * summary.accuracy.std:.1f} %, over {len(seeds)} seeds)"
    )
    print(
        f"timings: library {t_build:.1f} s; scenes {t_scenes:.1f} s; per frame {_ms_stats(frame_ms)}; "
        f"per instance {_ms_stats(inst_ms)} ({args.workers} worker{'s' if args.workers > 1 else ''})"
    )
    print(
        f"report: {md} (confusion.png, overlay.png, describe.png, instances.csv); "
        f"total {time.perf_counter() - t_all:.0f} s"
    )
    return 0


def _evaluate_segmented(args: argparse.Namespace, lib: Any, ds: Any, modes: Sequence[bool]) -> int:
    """``thor evaluate --segment``: every frame segmented from its depth, every ground-truth
    instance scored by the segment matching it (IoU >= 0.5), plus the segmentation report."""
    from thor.evaluation.report import format_table, write_report
    from thor.evaluation.segmentation import (
        evaluate_segmented,
        summarize_segmentation,
        write_segmentation_report,
    )
    from thor.evaluation.summary import summarize
    from thor.recognize import Recognizer, RecognizerParams

    order = {"occlusion": ["none", "low", "high"]}
    seg_params = _segment_params(args, 0.001)  # each frame's own depth unit replaces this one
    runs: dict[bool, Any] = {}
    with Recognizer(lib, RecognizerParams(max_workers=args.workers, size_check=not args.no_size_check)).start() as rec:
        for heur in modes:
            runs[heur] = evaluate_segmented(
                rec, ds, seg_params, use_heuristics=heur, fold_by=args.fold_by, limit=args.limit
            )
    outcomes = runs[modes[0]]
    records = [r for o in outcomes for r in o.records]
    if not records:
        raise CommandError(
            f"dataset {args.dataset}: {len(ds)} frames but no instance with ground truth of a library class"
        )
    summary = summarize(records, lib.classes_, value_order=order)
    attrs = {o.frame.frame_id: {i: g.attributes for i, g in o.frame.instances.items()} for o in outcomes}
    quality = summarize_segmentation([o.score for o in outcomes], attrs)
    path = write_report(
        summary, records, args.output, title=f"THOR evaluation of {args.dataset} with {lib.path}, segmented from depth"
    )
    seg_path = write_segmentation_report([o.score for o in outcomes], quality, args.output)
    if args.json:
        _print_json({"recognition": summary.to_dict(), "segmentation": quality})
        return 0
    print(format_table(summary))
    print(
        f"segmentation: {quality['matched']} of {quality['truth']} instances matched at IoU >= 0.5 "
        f"(precision {quality['precision']:.3f}, recall {quality['recall']:.3f}); "
        f"{quality['false_positives']} false-positive segments, {quality['over_segmented']} over-, "
        f"{quality['under_segmented']} under-segmented, {quality['merges']} merges; "
        f"boundary F {quality['boundary_f']:.3f}"
    )
    if len(modes) > 1:
        other = summarize([r for o in runs[modes[1]] for r in o.records], lib.classes_, value_order=order)
        print(
            f"without heuristics: mean per-class accuracy {100 * other.accuracy.mean:.1f} ± "
            f"{100 * other.accuracy.std:.1f} %"
        )
    print(f"report: {path}; segmentation: {seg_path}")
    return 0
