"""``thor demo``: the embedded objects -> a library -> synthetic clutter -> recognition -> a report."""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from thor._extras import check_extra
from thor._io import check_output_path
from thor.cli.common import progress
from thor.cli.options import add_command, positive_int

__all__ = ["cmd_demo", "register"]


def _ms_stats(values: Sequence[float]) -> str:
    if not values:
        return "n/a"
    return f"median {statistics.median(values):.1f} ms, p95 {float(np.percentile(values, 95)):.1f} ms"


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
        None, out / "library", replace(config, n_jobs=args.workers), overwrite=True, progress=progress()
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
                disable=not progress(),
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


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``demo`` to the subcommands."""
    p = add_command(
        sub,
        "demo",
        help="build a library from the embedded objects, recognize synthetic clutter, report",
        description="Build a library from the 12 embedded procedural objects, generate cluttered "
        "scenes (unseen seeds, both camera heights, sensor noise), recognize them with and "
        "without heuristics, print per-class accuracy and timings, write a report folder.",
    )
    p.add_argument(
        "-o", "--output", type=Path, default=Path("thor-demo"), help="output folder (library/, scenes/, report/)"
    )
    p.add_argument("--quick", action="store_true", help="coarse library and few scenes: under a minute")
    p.add_argument("--seeds", type=positive_int, default=None, help="scene seeds (folds) [3; --quick 2]")
    p.add_argument(
        "--scenes", type=positive_int, default=None, help="scenes per seed, each seen by 2 cameras [8; --quick 2]"
    )
    p.add_argument("--workers", type=positive_int, default=2, help="worker processes (library build and recognition)")
    p.set_defaults(handler=cmd_demo)
