"""``thor evaluate``: a library on a dataset (given masks, or segmented from depth), the
report folder (:mod:`thor.evaluation`)."""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from thor._extras import check_extra
from thor._outputs import check_output_path
from thor.cli.common import load_library, print_json, progress, segment_params
from thor.cli.options import (
    DATASET_LAYOUTS,
    add_command,
    add_scheduler,
    add_segment_options,
    novelty_threshold,
    positive_int,
    probability,
    worker_count,
)
from thor.cli.recording import (
    add_recording_options,
    check_recording_options,
    open_bag,
    read_class_map,
    refuse_without_bag,
)
from thor.errors import CommandError, UsageError

if TYPE_CHECKING:
    from thor.evaluation.summary import EvaluationSummary

__all__ = ["cmd_evaluate", "register"]

#: The order of the occlusion levels in the report's breakdowns.
ORDER = {"occlusion": ["none", "low", "high"]}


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
    from thor.evaluation.run import evaluate_dataset  # scikit-learn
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
                    progress=progress(),
                    desc=f"recognize ({label})",
                    scheduler=scheduler,
                )
            out[heur] = records
    return out


def _check_options(args: argparse.Namespace) -> None:
    """What ``thor evaluate`` refuses before it reads anything."""
    if not args.open_set and (args.max_novelty is not None or args.reject_below is not None):
        raise UsageError("--max-novelty and --reject-below need --open-set")
    if args.open_set and args.segment:
        raise UsageError("--open-set cannot be combined with --segment")
    if args.scheduler is not None and args.segment:
        raise UsageError("--scheduler cannot be combined with --segment (segmented evaluation runs locally)")
    if (args.dataset is None) == (args.bag is None):
        raise UsageError("give a DATASET folder or --bag REC (a robot recording), not both or neither")
    if args.bag is not None:  # thor.cli.recording
        if args.labels_topic is None or args.classes is None:
            raise UsageError("--bag needs --labels-topic (instance masks) and --classes (their classes)")
        check_recording_options(args, "evaluate")
        args.dataset = args.bag
    else:
        refuse_without_bag(args)
    check_extra("report", "thor evaluate (the report's figures)")
    if args.scheduler is not None:
        check_extra("cluster", "thor evaluate --scheduler")
    from thor.evaluation.report import REPORT_FILES

    check_output_path(
        args.output, "report folder", inputs=[args.library, args.dataset, args.class_map], own=REPORT_FILES
    )


def _open_dataset(args: argparse.Namespace, lib: Any) -> Any:
    """The dataset; with ``--open-set`` it keeps the ground truth of classes the library does
    not know (the unknowns)."""
    from thor.datasets import open_dataset  # with thor.evaluation: 0.2 s

    classes = None if args.open_set else lib.classes_
    if args.bag is not None:
        ds = open_bag(args, classes=classes, class_of=read_class_map(args.classes))
    else:
        ds = open_dataset(args.dataset, args.kind, classes=classes, class_map=args.class_map)
    if len(ds) == 0:
        raise CommandError(f"dataset {args.dataset}: no frames found")
    if args.fold_by is not None and args.fold_by not in ds.attribute_names():
        raise CommandError(
            f"dataset {args.dataset}: no attribute {args.fold_by!r} to fold by; it has {ds.attribute_names()}"
        )
    return ds


def _print_without_heuristics(other: EvaluationSummary) -> None:
    print(
        f"without heuristics: mean per-class accuracy {100 * other.accuracy.mean:.1f} ± "
        f"{100 * other.accuracy.std:.1f} %"
    )


def cmd_evaluate(args: argparse.Namespace) -> int:
    from thor.evaluation.openset import format_open_set, summarize_open_set, write_open_set
    from thor.evaluation.report import calibration_summary, format_table, write_report
    from thor.evaluation.summary import summarize

    _check_options(args)
    lib = load_library(args.library)
    ds = _open_dataset(args, lib)
    modes = [True, False] if args.both else [not args.no_heuristics]
    if args.segment:
        return _evaluate_segmented(args, lib, ds, modes)
    open_set = {"max_novelty": args.max_novelty, "reject_below": args.reject_below} if args.open_set else None
    with contextlib.ExitStack() as stack:
        client = None
        if args.scheduler is not None:
            from thor.parallel.cluster import connect  # the 'cluster' extra

            client = stack.enter_context(connect(args.scheduler, progress=progress()))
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
        if not any(runs.values()):
            raise CommandError(f"dataset {args.dataset}: {len(ds)} frames but no instance with ground truth")
        open_summary = summarize_open_set(runs[modes[0]], lib.classes_)
        known = set(lib.classes_)
        runs = {h: [r for r in recs if r.truth in known] for h, recs in runs.items()}
    summaries = {h: summarize(r, lib.classes_, value_order=ORDER) for h, r in runs.items() if r}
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
        print_json(doc)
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
        _print_without_heuristics(summaries[not main_mode])
    print(f"report: {path}")
    return 0


def _evaluate_segmented(args: argparse.Namespace, lib: Any, ds: Any, modes: Sequence[bool]) -> int:
    """``thor evaluate --segment``: every frame segmented from its depth, every ground-truth
    instance scored by the segment matching it (IoU >= 0.5), plus the segmentation report."""
    from thor.evaluation.report import format_table, write_report
    from thor.evaluation.segmentation import (  # scikit-learn
        evaluate_segmented,
        summarize_segmentation,
        write_segmentation_report,
    )
    from thor.evaluation.summary import summarize
    from thor.recognize import Recognizer, RecognizerParams

    seg_params = segment_params(args, 0.001)  # each frame's own depth unit replaces this one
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
    summary = summarize(records, lib.classes_, value_order=ORDER)
    attrs = {o.frame.frame_id: {i: g.attributes for i, g in o.frame.instances.items()} for o in outcomes}
    quality = summarize_segmentation([o.score for o in outcomes], attrs)
    path = write_report(
        summary, records, args.output, title=f"THOR evaluation of {args.dataset} with {lib.path}, segmented from depth"
    )
    seg_path = write_segmentation_report([o.score for o in outcomes], quality, args.output)
    if args.json:
        print_json({"recognition": summary.to_dict(), "segmentation": quality})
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
        _print_without_heuristics(
            summarize([r for o in runs[modes[1]] for r in o.records], lib.classes_, value_order=ORDER)
        )
    print(f"report: {path}; segmentation: {seg_path}")
    return 0


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``evaluate`` to the subcommands."""
    p = add_command(
        sub,
        "evaluate",
        help="evaluate a library on a dataset; write a report",
        description="Recognize every frame of a dataset (UW-IS Occluded, OCID, YCB-Video or thor scenes; see "
        "thor.datasets; or a robot recording with --bag) and report mean per-class accuracy with breakdowns by every "
        "attribute, mean ± std over folds, a confusion matrix, per-instance CSV.  Failed "
        "instances count as wrong.",
    )
    p.add_argument("library", type=Path, help="library folder")
    p.add_argument("dataset", type=Path, nargs="?", default=None, help="dataset folder (or --bag)")
    p.add_argument("--kind", choices=DATASET_LAYOUTS, default="auto", help="dataset layout")
    p.add_argument("--class-map", type=Path, default=None, help="OCID class map CSV (sequence,label,class)")
    p.add_argument("-o", "--output", type=Path, default=Path("thor-evaluation"), help="report folder")
    p.add_argument("--fold-by", default=None, help="frame attribute whose values are folds for mean ± std (e.g. seed)")
    p.add_argument("--no-heuristics", action="store_true", help="use all three model groups")
    p.add_argument(
        "--no-size-check", action="store_true", help="keep classes no training view fits in size (see RecognizerParams)"
    )
    p.add_argument("--both", action="store_true", help="run with and without heuristics (report: with)")
    p.add_argument(
        "--segment",
        action="store_true",
        help="segment each frame from its depth instead of using its masks; score instances by the segment "
        "matching them (IoU >= 0.5) and write the segmentation report (segmentation.csv/.json)",
    )
    add_segment_options(p)
    p.add_argument(
        "--open-set",
        action="store_true",
        help="keep ground truth of classes the library does not know (unknowns: right when answered 'unknown'); "
        "report accept/reject counts and a confusion matrix with an 'unknown' row (openset.json); the accuracy "
        "report covers the known instances",
    )
    p.add_argument(
        "--max-novelty",
        type=novelty_threshold,
        default=None,
        help="with --open-set: answer 'unknown' above this novelty (0-1, see RecognizerParams.max_novelty), or "
        "'calibrated': the threshold `thor calibrate` stored in the library",
    )
    p.add_argument(
        "--reject-below",
        type=probability,
        default=None,
        help="with --open-set: answer 'unknown' below this probability (0-1)",
    )
    p.add_argument("--limit", type=positive_int, default=None, help="only the first N frames")
    p.add_argument("--workers", type=worker_count, default=2, help="worker processes over instances (at most the CPUs)")
    add_scheduler(p, "the frames (the records are the same as a local run's)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_recording_options(p, evaluate=True)
    p.set_defaults(handler=cmd_evaluate)
