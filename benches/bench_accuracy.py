"""Benchmark: recognition accuracy on synthetic clutter of two scene configurations and on real frames.

    python benches/bench_accuracy.py LIB [--seeds 1000 1001 1002] [--scenes 20] [--objects 4 6]
        [--region 0.9 0.6] [--configs robot handheld] [--real DIR ...] [--report DIR]

Synthetic scenes of the library's own classes (meshes from ../shared/data/ycb by class name,
or the embedded procedural objects with ``--procedural``), seeds held out from anything the
library saw, in two independent configurations, so that a method tuned to one generator shows
up as a gap between them:

- ``robot``: the generator's defaults -- two robot cameras (0.45 m and 0.80 m above the
  table), 640x480 at f = 525 px, the default structured-light noise model.
- ``handheld``: three other camera heights and pitches (0.30 m / 20°, 0.60 m / 38°, 1.10 m /
  60°), 1280x720 at f = 920 px (UW-IS's camera), a noisier sensor (2 mm base noise, a
  steeper depth term, 3x the holes, more edge dropout).

Printed per configuration, with and without heuristics and without the size check
(``RecognizerParams.size_check``; a library without view extents has none), as mean ± std over seeds
(thor.evaluation): mean per-class accuracy overall, by occlusion level (none/low/high), by
visible-fraction band (>= 0.9, 0.7-0.9, 0.5-0.7, < 0.5) and by camera, and the five largest
confusions.  Then one row per real dataset (``--real``; default: the YCB-Video frames in
../shared/data/realscenes when present): top-1 correct of all labelled instances and mean
per-class accuracy.  A failed instance counts as wrong.  ``--report`` writes
thor.evaluation's report folder of the first configuration's heuristics run.
"""

from __future__ import annotations

import argparse
import math
import tempfile
from collections import Counter
from dataclasses import replace
from pathlib import Path

from _common import SHARED_DATA, ycb_meshes
from thor.datasets import UWIS_INTRINSICS, open_dataset
from thor.evaluation.records import InstanceRecord, records_from_recognition
from thor.evaluation.report import write_report
from thor.evaluation.run import evaluate_dataset
from thor.evaluation.summary import EvaluationSummary, summarize
from thor.library import Library
from thor.recognize import Recognizer, RecognizerParams
from thor.synthetic.procedural import make_object
from thor.synthetic.scene_format import read_frame
from thor.synthetic.scenes import CameraRig, SceneParams, generate_scenes
from thor.synthetic.sensor import SensorNoise
from thor.synthetic.views import DEFAULT_INTRINSICS

LEVELS = ("none", "low", "high")
BANDS = (">=0.9", "0.7-0.9", "0.5-0.7", "<0.5")
#: Recognizer settings compared on the same frames (mode name -> RecognizerParams fields).
MODES: dict[str, dict[str, bool]] = {
    "heuristics": {"use_heuristics": True},
    "no heuristics": {"use_heuristics": False},
    "no size check": {"use_heuristics": True, "size_check": False},
}

CONFIGS = {
    "robot": SceneParams(intrinsics=DEFAULT_INTRINSICS),
    "handheld": SceneParams(
        cameras=(
            CameraRig("low", height_m=0.30, pitch=math.radians(20.0)),
            CameraRig("mid", height_m=0.60, pitch=math.radians(38.0)),
            CameraRig("high", height_m=1.10, pitch=math.radians(60.0)),
        ),
        intrinsics=UWIS_INTRINSICS,
        noise=SensorNoise(
            sigma_base_m=0.002, sigma_quad_per_m=0.003, edge_dropout=0.8, edge_width_px=2, hole_fraction=0.03
        ),
    ),
}


def band(visible: float) -> str:
    """The visible-fraction band of an instance."""
    return BANDS[0] if visible >= 0.9 else BANDS[1] if visible >= 0.7 else BANDS[2] if visible >= 0.5 else BANDS[3]


def synthetic_records(
    lib: Library, meshes: dict[str, object], params: SceneParams, args: argparse.Namespace
) -> dict[str, list[InstanceRecord]]:
    """Records of every instance of ``args.scenes`` scenes per seed, for each mode."""
    records: dict[str, list[InstanceRecord]] = {m: [] for m in MODES}
    for seed in args.seeds:
        with tempfile.TemporaryDirectory() as tmp:
            paths = generate_scenes(meshes, tmp, n=args.scenes, seed=seed, params=params)  # type: ignore[arg-type]
            frames = [read_frame(p) for p in paths]
        for mode, fields in MODES.items():
            with Recognizer(lib, RecognizerParams(max_workers=args.workers, **fields)) as rec:  # type: ignore[arg-type]
                for f in frames:
                    result = rec.recognize_frame(f.depth, f.labels, f.intrinsics)
                    records[mode] += records_from_recognition(
                        f"{f.scene_id}/{f.camera}",
                        result,
                        {i: g.class_name for i, g in f.instances.items()},
                        attributes={"camera": f.camera},
                        instance_attributes={
                            i: {"occlusion": g.occlusion, "visible": band(g.visible_fraction)}
                            for i, g in f.instances.items()
                        },
                        fold=str(seed),
                    )
    return records


def print_config(name: str, summaries: dict[str, EvaluationSummary], records: dict[str, list[InstanceRecord]]) -> None:
    heur = summaries["heuristics"]
    cams = [v.value for v in heur.breakdowns["camera"]]
    counts = {v.value: v.n for v in heur.breakdowns["occlusion"]}
    print(f"\n[{name}] {heur.n_instances} instances; by occlusion {counts}; failed {heur.n_failed}")
    cols = [("", "all"), *(("occlusion", c) for c in LEVELS), *(("visible", b) for b in BANDS)]
    cols += [("camera", c) for c in cams]
    print(f"{'mode':<14}" + "".join(f"{c:>14}" for _, c in cols))
    for mode, s in summaries.items():
        cells = [
            s.accuracy if not key else next((v.accuracy for v in s.breakdowns.get(key, []) if v.value == c), None)
            for key, c in cols
        ]
        print(
            f"{mode:<14}"
            + "".join(
                f"{100 * c.mean:5.1f} ± {100 * c.std:4.1f}".rjust(14) if c is not None else "—".rjust(14) for c in cells
            )
        )
    for mode, recs in records.items():
        wrong = Counter((r.truth, r.predicted or r.status) for r in recs if not r.correct)
        print(
            f"largest confusions, {mode} (truth -> answer, of {sum(wrong.values())} wrong): "
            + ", ".join(f"{t} -> {p} ×{n}" for (t, p), n in wrong.most_common(5))
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("library", type=Path)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1000, 1001, 1002])
    ap.add_argument("--scenes", type=int, default=20, help="scenes per seed (each seen by every camera)")
    ap.add_argument("--objects", type=int, nargs=2, default=(4, 6), help="objects per scene (min max)")
    ap.add_argument(
        "--region", type=float, nargs=2, default=(0.9, 0.6), help="table region (m): smaller = more occlusion"
    )
    ap.add_argument("--configs", nargs="*", choices=sorted(CONFIGS), default=list(CONFIGS), help="scene configurations")
    ap.add_argument("--real", type=Path, nargs="*", default=None, help="real datasets (thor.datasets layouts)")
    ap.add_argument("--procedural", action="store_true", help="meshes from thor.synthetic.procedural, not YCB")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--report", type=Path, default=None, help="write the report folder of the heuristics run here")
    args = ap.parse_args()

    lib = Library.load(args.library)
    print(
        f"library {args.library}: {len(lib.classes_)} classes; seeds {args.seeds}, {args.scenes} scenes each, "
        f"objects {args.objects}, region {args.region} m"
    )
    first: tuple[EvaluationSummary, list[InstanceRecord]] | None = None
    if args.configs:
        meshes = {n: make_object(n) for n in lib.classes_} if args.procedural else ycb_meshes(lib.classes_)
        order = {"occlusion": list(LEVELS), "visible": list(BANDS)}
        for name in args.configs:
            params = CONFIGS[name]
            params = replace(params, n_objects=tuple(args.objects), region_m=tuple(args.region))
            records = synthetic_records(lib, meshes, params, args)  # type: ignore[arg-type]
            summaries = {m: summarize(r, lib.classes_, value_order=order) for m, r in records.items()}
            print_config(name, summaries, records)
            if first is None:
                first = (summaries["heuristics"], records["heuristics"])

    real = args.real
    if real is None:
        demo = SHARED_DATA / "realscenes" / "ycbv-demo"
        real = [demo] if demo.is_dir() else []
    for path in real:
        ds = open_dataset(path, classes=lib.classes_)
        row = []
        for mode, fields in MODES.items():
            with Recognizer(lib, RecognizerParams(**fields)) as rec:  # type: ignore[arg-type]
                recs = evaluate_dataset(rec, ds, progress=False)
            s = summarize(recs, lib.classes_)
            row.append(
                f"{mode}: top-1 {s.n_correct}/{s.n_instances} = {100 * s.n_correct / max(1, s.n_instances):.1f} %, "
                f"mean per class {100 * s.accuracy.mean:.1f} %"
            )
        print(f"\n[real: {path}] " + "; ".join(row))

    if args.report is not None and first is not None:
        path = write_report(first[0], first[1], args.report, title=f"THOR on synthetic clutter ({args.library.name})")
        print(f"report: {path}")


if __name__ == "__main__":
    main()
