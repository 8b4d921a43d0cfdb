"""Benchmark: segmentation of 1280x720 depth frames from depth alone (thor.segment), per step.

Renders ``--scenes`` synthetic tabletop scenes once (YCB meshes when ``../shared/data/ycb`` is
there, else the embedded procedural objects; both cameras; sensor noise on; UW-IS 1280x720
intrinsics), then times :func:`thor.segment.segment_depth` on every frame ``--repeat`` times
and prints the median and p95 of the whole call and of each step, and the segmentation
quality against the exact masks.  Target (issue 17): <= 15 ms per frame on one core:

    taskset -c 0 env OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benches/bench_segment.py

``--library LIB --data DIR [DIR ...]`` instead scores datasets (any ``thor evaluate`` layout):
segmentation quality per dataset and by occlusion level, and recognition accuracy (mean
per-class and instance top-1) from depth alone -- without split-mask merging, with the
geometric rule, with the geometric rule and the confidence check -- next to the accuracy with
the dataset's own masks on the same frames.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from typing import Any

from _common import YCB, median_p95, ycb_meshes
from thor.datasets import UWIS_INTRINSICS, open_dataset
from thor.evaluation.segmentation import score_segmentation, summarize_segmentation
from thor.segment import SegmentParams, segment_depth
from thor.synthetic.procedural import default_objects
from thor.synthetic.scenes import SceneParams, generate_scenes

YCB_OBJECTS = (
    "mustard_bottle",
    "cracker_box",
    "mug",
    "power_drill",
    "bleach_cleanser",
    "banana",
    "tomato_soup_can",
    "pitcher_base",
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=4, help="scenes (each seen by 2 cameras)")
    ap.add_argument("--repeat", type=int, default=10, help="timed calls per frame")
    ap.add_argument("--seed", type=int, default=17)
    ap.add_argument("--frames", type=Path, default=None, help="segment this scene folder instead of rendering")
    ap.add_argument("--library", type=Path, default=None, help="score recognition from depth alone with this library")
    ap.add_argument("--data", type=Path, nargs="+", default=[], help="datasets to score (with --library)")
    args = ap.parse_args()
    if args.library is not None:
        accuracy(args.library, args.data)
        return

    with tempfile.TemporaryDirectory() as tmp:
        folder = args.frames
        if folder is None:
            meshes = ycb_meshes(YCB_OBJECTS) if YCB.is_dir() else dict(default_objects())
            params = SceneParams(n_objects=(4, 6), region_m=(0.6, 0.45), intrinsics=UWIS_INTRINSICS)
            folder = Path(tmp) / "scenes"
            generate_scenes(meshes, folder, n=args.scenes, seed=args.seed, params=params)
        frames = list(open_dataset(folder, "thor"))
    total: list[float] = []
    cpu: list[float] = []
    steps: dict[str, list[float]] = {}
    scores = []
    for f in frames:
        p = SegmentParams(depth_unit=f.depth_unit)
        seg = segment_depth(f.depth, f.intrinsics, p)  # warm-up, and the one that is scored
        scores.append(score_segmentation(f.frame_id, seg.labels, f.labels, f.background_ids, merges=len(seg.merges)))
        for _ in range(args.repeat):
            t = time.thread_time()
            seg = segment_depth(f.depth, f.intrinsics, p)
            cpu.append((time.thread_time() - t) * 1e3)
            total.append(sum(seg.timings_ms.values()))
            for k, v in seg.timings_ms.items():
                steps.setdefault(k, []).append(v)
    h, w = frames[0].depth.shape
    print(f"{len(frames)} frames {w}x{h}, {args.repeat} calls each")
    print(f"{'step':<10}{'median ms':>12}{'p95 ms':>10}")
    for k, vals in steps.items():
        med, p95 = median_p95(vals)
        print(f"{k:<10}{med:>12.2f}{p95:>10.2f}")
    med, p95 = median_p95(total)
    print(f"{'total':<10}{med:>12.2f}{p95:>10.2f}")
    med, p95 = median_p95(cpu)
    print(f"{'total CPU':<10}{med:>12.2f}{p95:>10.2f}   (thread CPU time: what the call costs a core, not waits)")
    attrs = {f.frame_id: {i: g.attributes for i, g in f.instances.items()} for f in frames}
    q = summarize_segmentation(scores, attrs)
    print(
        f"quality: P {q['precision']:.3f} R {q['recall']:.3f} at IoU 0.5 ({q['matched']}/{q['truth']}, "
        f"{q['false_positives']} FP), over {q['over_segmented']}, under {q['under_segmented']}, "
        f"merges {q['merges']}, boundary F {q['boundary_f']:.3f}"
    )
    by = q.get("recall_by", {}).get("occlusion", {})
    print(
        "recall by occlusion: "
        + ", ".join(f"{k} {v['recall']:.2f} ({v['matched']}/{v['truth']})" for k, v in by.items())
    )


def _quality(q: dict[str, Any]) -> str:
    by = q.get("recall_by", {}).get("occlusion", {})
    occ = ", ".join(f"{k} {v['recall']:.2f} ({v['matched']}/{v['truth']})" for k, v in by.items())
    return (
        f"P {q['precision']:.3f} R {q['recall']:.3f} ({q['matched']}/{q['truth']}, {q['false_positives']} FP), "
        f"over {q['over_segmented']}, under {q['under_segmented']}, merges {q['merges']}, "
        f"boundary F {q['boundary_f']:.3f}" + (f"; recall by occlusion: {occ}" if occ else "")
    )


def _accuracy(records: list[Any], classes: list[str]) -> str:
    from thor.evaluation.summary import summarize

    s = summarize(records, classes)
    top1 = sum(r.status == "ok" and r.predicted == r.truth for r in records)
    return f"mean per-class {100 * s.accuracy.mean:.1f} %, top-1 {top1}/{len(records)}"


def accuracy(library: Path, datasets: list[Path]) -> None:
    """Segmentation quality and recognition accuracy from depth alone vs the dataset's masks."""
    from thor.evaluation.run import evaluate_dataset
    from thor.evaluation.segmentation import evaluate_segmented
    from thor.library import Library
    from thor.recognize import Recognizer, RecognizerParams

    lib = Library.load(library)
    with Recognizer(lib, RecognizerParams(max_workers=1)) as rec:
        for folder in datasets:
            ds = open_dataset(folder, classes=lib.classes_)
            truth = evaluate_dataset(rec, ds, progress=False)
            print(f"{folder} ({len(ds)} frames): with the dataset's masks: {_accuracy(truth, lib.classes_)}")
            variants: list[tuple[str, SegmentParams, bool]] = [
                ("no merging", SegmentParams(merge=False), False),
                ("geometric merges", SegmentParams(merge=True), False),
                ("geometric + confidence merges", SegmentParams(merge=True), True),
            ]
            for name, params, confident in variants:
                outs = evaluate_segmented(_Confident(rec, confident), ds, params)  # type: ignore[arg-type]
                attrs = {o.frame.frame_id: {i: g.attributes for i, g in o.frame.instances.items()} for o in outs}
                q = summarize_segmentation([o.score for o in outs], attrs)
                records = [r for o in outs for r in o.records]
                print(f"  from depth, {name}: {_accuracy(records, lib.classes_)}; segmentation {_quality(q)}")


class _Confident:
    """A recognizer whose ``recognize_depth`` uses the confidence check or not."""

    def __init__(self, rec: Any, confident: bool) -> None:
        self.rec, self.confident = rec, confident

    def recognize_depth(self, *args: Any, **kwargs: Any) -> Any:
        return self.rec.recognize_depth(*args, confident_merges=self.confident, **kwargs)


if __name__ == "__main__":
    main()
