"""Benchmark: library builds and evaluations on local processes vs a Dask LocalCluster, and a
scaling model for bigger builds on bigger clusters (issue 18).

    python benches/bench_cluster.py build -o /tmp/cluster     # 17 UW-IS YCB objects, 20° views:
                                                             #   local (2 processes) vs local:2
    python benches/bench_cluster.py scale /tmp/cluster/cluster.json   # projected wall times
    python benches/bench_cluster.py evaluate LIB -o /tmp/cluster      # 144 frames, local vs local:2

``build`` runs the two builds back to back from empty caches, prints wall time per stage and
the peak RSS of the building process and of every worker process, checks that the two
libraries are the same file for file, and saves both build reports (JSON) for ``scale``.

``scale`` projects a build from one measured report: every rendering task's seconds per view
and every model task's seconds are scaled to the target (views by the view-sphere count,
samples by objects x views, each model's fit by its training samples x its network's
multiply-adds), the tasks are list-scheduled longest first on W workers, and the building
process's own serial work (joining and caching samples, streaming the training matrices,
writing the library; scaled by samples) is added.  Rendering chunks are ``2 W`` per object,
as the build makes them.  The floor is the longest model fit: 3 x Ns models are all the
parallelism training has.
"""

from __future__ import annotations

import argparse
import hashlib
import heapq
import json
import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from _common import median_p95, ycb_meshes
from thor.datasets import UWIS_CLASSES, UWIS_TO_YCB
from thor.library import LibraryConfig, build_library
from thor.library.config import TrainsetConfig

#: The 17 UW-IS Occluded classes with scanned YCB meshes, as YCB file names.
UWIS_YCB = tuple(UWIS_TO_YCB.get(c, c) for c in UWIS_CLASSES)


def _config(step: float) -> LibraryConfig:
    return LibraryConfig(trainset=TrainsetConfig(view_step_deg=step), n_jobs=2)


def _files(lib: Path) -> dict[str, str]:
    return json.loads((lib / "manifest.json").read_text())["files"]


def _print_build(title: str, r: dict[str, Any]) -> None:
    print(f"\n{title}")
    print(f"{'stage':<24}{'wall s':>10}")
    for k, v in r["stage_seconds"].items():
        print(f"{k:<24}{v:>10.1f}")
    client = max(r["stage_peak_rss_mib"].values())
    workers = r["worker_peak_rss_mib"]
    print(f"building process peak RSS {client:.0f} MiB; cache writes {r['cache_write_seconds']:.1f} s")
    for w, mib in workers.items():
        print(f"  worker {w}: peak RSS {mib:.0f} MiB")
    kinds: dict[str, list[float]] = {}
    for t in r["tasks"]:
        kinds.setdefault(t["kind"], []).append(t["seconds"])
    for k, v in kinds.items():
        med, p95 = median_p95(v)
        print(f"  {len(v)} {k} tasks: sum {sum(v):.1f} s, median {med:.2f} s, p95 {p95:.2f} s, max {max(v):.1f} s")


def cmd_build(args: argparse.Namespace) -> None:
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    meshes = ycb_meshes(UWIS_YCB[: args.objects])
    config = _config(args.step)
    reports = {}
    for name, scheduler in (("local", None), ("cluster", f"local:{args.workers}")):
        lib = out / f"lib-{name}"
        with tempfile.TemporaryDirectory(prefix=f"bench-cluster-{name}-") as cache:
            t = time.perf_counter()
            report = build_library(
                meshes, lib, config, cache_dir=cache, overwrite=True, progress=not args.quiet, scheduler=scheduler
            )
            wall = time.perf_counter() - t
        doc = report.to_dict()
        doc["wall_seconds"] = wall
        doc["n_objects"] = len(meshes)
        doc["view_step_deg"] = args.step
        doc["config"] = config.to_dict()
        (out / f"{name}.json").write_text(json.dumps(doc, indent=1, default=float))
        reports[name] = doc
        _print_build(f"{name} ({scheduler or f'{config.n_jobs} local processes'}): {wall:.1f} s wall", doc)
    same = _files(out / "lib-local") == _files(out / "lib-cluster")
    digest = hashlib.sha256(json.dumps(_files(out / "lib-local"), sort_keys=True).encode()).hexdigest()[:12]
    print(f"\nlibraries identical file by file: {same} (files digest {digest})")
    lw, cw = reports["local"]["wall_seconds"], reports["cluster"]["wall_seconds"]
    print(f"wall local / cluster = {lw:.1f} / {cw:.1f} s = {lw / cw:.2f}x")


def _lpt(durations: list[float], workers: int) -> float:
    """Makespan of list scheduling, longest task first, on ``workers`` identical workers."""
    loads = [0.0] * workers
    heapq.heapify(loads)
    for d in sorted(durations, reverse=True):
        heapq.heappush(loads, heapq.heappop(loads) + d)
    return max(loads)


def _macs(n_features: int, hidden: list[int], n_classes: int) -> int:
    layers = [n_features, *hidden, n_classes]
    return sum(a * b for a, b in zip(layers[:-1], layers[1:], strict=True))


def project(r: dict[str, Any], n_objects: int, step: float, workers: int) -> dict[str, float]:
    """Projected wall seconds (and parts) of a build of ``n_objects`` at ``step`` on ``workers``."""
    cfg = LibraryConfig.from_dict(r["config"])
    views_then = cfg.trainset.n_views
    views_now = replace(cfg.trainset, view_step_deg=step).n_views
    objects_then = r["n_objects"]
    samples_ratio = (n_objects * views_now) / (objects_then * views_then)
    # rendering: seconds per view of each object, from the measured chunk tasks
    per_view = [t["seconds"] / _chunk_views(t["label"]) for t in r["tasks"] if t["kind"] == "samples"]
    per_object_view = float(np.mean(per_view))
    chunks = 2 * workers
    render = [per_object_view * views_now / chunks] * (chunks * n_objects)
    # training: each (group, n) model scaled by its samples and multiply-adds
    hidden = list(cfg.classifier.hidden_layers)
    pixels = cfg.trainset.tops.pi_size
    models = []
    for t in r["tasks"]:
        if t["kind"] != "model":
            continue
        n = int(t["label"].split("/")[1])
        feats = int(0.66 * n * pixels) if cfg.classifier.remove_constant else n * pixels
        macs_ratio = _macs(feats, hidden, n_objects) / _macs(feats, hidden, objects_then)
        models.append(t["seconds"] * samples_ratio * macs_ratio)
    stages = r["stage_seconds"]
    overhead = stages["total"] - sum(v for k, v in stages.items() if k != "total")  # cluster start-up, gaps
    serial = (
        overhead
        + stages["load meshes"] * n_objects / objects_then
        + (r["cache_write_seconds"] + stages["training matrices"]) * samples_ratio
        + stages["write library"] * n_objects / objects_then
    )
    render_wall, train_wall = _lpt(render, workers), _lpt(models, workers)
    total = serial + render_wall + train_wall
    work = sum(render) + sum(models)
    return {
        "serial_s": serial,
        "render_s": render_wall,
        "train_s": train_wall,
        "longest_model_s": max(models),
        "total_s": total,
        "serial_fraction": serial / (serial + work),
    }


def _chunk_views(label: str) -> int:
    a, b = label.rsplit("views ", 1)[1].split("-")
    return int(b) - int(a) + 1


def cmd_scale(args: argparse.Namespace) -> None:
    r = json.loads(Path(args.report).read_text())
    print(
        f"measured: {r['n_objects']} objects at {r['view_step_deg']}°, {len(r['tasks'])} tasks, "
        f"{r['wall_seconds']:.0f} s wall on {len(r['worker_peak_rss_mib'])} workers"
    )
    head = ["objects", "step", "workers", "serial", "render", "train", "total", "serial %"]
    print("".join(f"{h:>{w}}" for h, w in zip(head, (8, 6, 9, 10, 10, 10, 10, 10), strict=True)))
    for n_objects in args.objects:
        for workers in args.workers:
            p = project(r, n_objects, args.step, workers)
            print(
                f"{n_objects:>8}{args.step:>6.0f}{workers:>9}{p['serial_s'] / 60:>9.1f}m{p['render_s'] / 60:>9.1f}m"
                f"{p['train_s'] / 60:>9.1f}m{p['total_s'] / 3600:>9.2f}h{100 * p['serial_fraction']:>9.2f}%"
            )
        print(f"{'':>8} longest model fit: {project(r, n_objects, args.step, 1)['longest_model_s'] / 60:.1f} min")
    # the model's own check: project the measured build itself
    self_check = project(r, r["n_objects"], r["view_step_deg"], len(r["worker_peak_rss_mib"]))
    print(
        f"projection of the measured build itself: {self_check['total_s']:.0f} s (measured {r['wall_seconds']:.0f} s)"
    )


def cmd_evaluate(args: argparse.Namespace) -> None:
    from thor.datasets import open_dataset
    from thor.evaluation.run import evaluate_dataset
    from thor.library import Library
    from thor.parallel.cluster import connect
    from thor.recognize import Recognizer, RecognizerParams
    from thor.synthetic.scenes import SceneParams, generate_scenes

    lib = Library.load(args.library)
    out = Path(args.output)
    scenes = out / "scenes"
    if not scenes.exists():
        meshes = ycb_meshes(lib.classes_)
        generate_scenes(
            meshes, scenes, args.frames // 2, seed=args.seed, params=SceneParams(n_objects=(4, 6), region_m=(0.9, 0.6))
        )
    ds = open_dataset(scenes, "thor", classes=lib.classes_)
    print(f"{len(ds)} frames of {scenes}")
    rows = []
    for rnd in range(args.rounds):
        with Recognizer(lib, RecognizerParams(max_workers=args.workers)).start() as rec:
            t = time.perf_counter()
            local = evaluate_dataset(rec, ds, progress=False)
            rows.append(("local", rnd, time.perf_counter() - t))
        t0 = time.perf_counter()
        with connect(f"local:{args.workers}", progress=False) as client:
            startup = time.perf_counter() - t0
            rec1 = Recognizer(lib, RecognizerParams(max_workers=1))
            t = time.perf_counter()
            remote = evaluate_dataset(rec1, ds, progress=False, scheduler=client)
            rows.append(("cluster", rnd, time.perf_counter() - t))
        same = [replace(x, time_ms=None) for x in local] == [replace(x, time_ms=None) for x in remote]
        print(f"round {rnd}: {len(local)} records, identical: {same}; cluster start-up {startup:.1f} s")
    print(f"{'run':<10}{'round':>6}{'wall s':>10}{'ms/frame':>10}")
    for name, rnd, wall in rows:
        print(f"{name:<10}{rnd:>6}{wall:>10.1f}{1000 * wall / len(ds):>10.1f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("build")
    b.add_argument("-o", "--output", required=True)
    b.add_argument("--objects", type=int, default=17)
    b.add_argument("--step", type=float, default=20.0)
    b.add_argument("--workers", type=int, default=2)
    b.add_argument("--quiet", action="store_true")
    b.set_defaults(func=cmd_build)
    s = sub.add_parser("scale")
    s.add_argument("report")
    s.add_argument("--objects", type=int, nargs="+", default=[17, 78])
    s.add_argument("--step", type=float, default=5.0)
    s.add_argument("--workers", type=int, nargs="+", default=[8, 32, 128])
    s.set_defaults(func=cmd_scale)
    e = sub.add_parser("evaluate")
    e.add_argument("library")
    e.add_argument("-o", "--output", required=True)
    e.add_argument("--frames", type=int, default=144)
    e.add_argument("--seed", type=int, default=7000)
    e.add_argument("--workers", type=int, default=2)
    e.add_argument("--rounds", type=int, default=2)
    e.set_defaults(func=cmd_evaluate)
    args = ap.parse_args()
    os.environ.setdefault("PYTHONWARNINGS", "ignore")
    args.func(args)


if __name__ == "__main__":
    main()
