"""``thor demo``: prints what :func:`thor.demo.run` does and measures, a line per stage."""

from __future__ import annotations

import argparse
import statistics
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from thor._extras import check_extra
from thor.cli.common import given, progress
from thor.cli.options import add_command, config_default, positive_int, worker_count
from thor.demo import DemoLibrary, DemoParams, DemoScenes, Stage, run

__all__ = ["cmd_demo", "register"]


def _ms_stats(values: Sequence[float]) -> str:
    if not values:
        return "n/a"
    return f"median {statistics.median(values):.1f} ms, p95 {float(np.percentile(values, 95)):.1f} ms"


def _print_stage(stage: Stage) -> None:
    """The line of each stage of :func:`thor.demo.run`, as soon as it is done."""
    if isinstance(stage, DemoParams):
        print(
            f"thor demo{' --quick' if stage.quick else ''}: 12 embedded procedural objects -> library -> "
            f"{len(stage.seeds)} x {stage.scenes_per_seed} cluttered scenes x 2 cameras -> recognition -> "
            f"report in {stage.output}"
        )
    elif isinstance(stage, DemoLibrary):
        print(
            f"library: {stage.n_classes} classes, {stage.n_models} models, {stage.n_views} "
            f"training views, built in {stage.seconds:.1f} s; held-out view accuracy per model: mean "
            f"{stage.heldout_accuracy:.3f}"
        )
    elif isinstance(stage, DemoScenes):
        print(
            f"scenes: {stage.n_frames} frames (640x480, sensor noise on, seeds {list(stage.seeds)} unseen in "
            f"training) in {stage.seconds:.1f} s"
        )


def cmd_demo(args: argparse.Namespace) -> int:
    check_extra("train", "thor demo")
    check_extra("report", "thor demo")
    from thor.evaluation.report import format_table

    params = DemoParams(
        quick=args.quick, **given(output=args.output, n_seeds=args.seeds, n_scenes=args.scenes, workers=args.workers)
    )
    result = run(params, progress=progress(), on_stage=_print_stage)
    summary, plain, workers = result.summary, result.plain, params.workers
    print(format_table(summary))
    print(
        f"without heuristics: mean per-class accuracy "
        f"{100 * plain.accuracy.mean:.1f} ± {100 * plain.accuracy.std:.1f} % "
        f"(with: {100 * summary.accuracy.mean:.1f} ± {100 * summary.accuracy.std:.1f} %, "
        f"over {len(params.seeds)} seeds)"
    )
    print(
        f"timings: library {result.library.seconds:.1f} s; scenes {result.scenes.seconds:.1f} s; "
        f"per frame {_ms_stats(result.frame_ms)}; per instance {_ms_stats(result.instance_ms)} "
        f"({workers} worker{'s' if workers > 1 else ''})"
    )
    print(
        f"report: {result.report} (confusion.png, overlay.png, describe.png, instances.csv); "
        f"total {result.seconds:.0f} s"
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
    config_default(
        p.add_argument("-o", "--output", type=Path, help="output folder (library/, scenes/, report/)"),
        lambda: DemoParams().output,
    )
    p.add_argument("--quick", action="store_true", help="coarse library and few scenes (times: README, Measured times)")
    config_default(
        p.add_argument("--seeds", type=positive_int, help="scene seeds (folds)"),
        lambda: f"{len(DemoParams().seeds)}; --quick {len(DemoParams(quick=True).seeds)}",
    )
    config_default(
        p.add_argument("--scenes", type=positive_int, help="scenes per seed, each seen by 2 cameras"),
        lambda: f"{DemoParams().scenes_per_seed}; --quick {DemoParams(quick=True).scenes_per_seed}",
    )
    config_default(
        p.add_argument(
            "--workers", type=worker_count, help="worker processes (library build and recognition; at most the CPUs)"
        ),
        lambda: DemoParams().workers,
    )
    p.set_defaults(handler=cmd_demo)
