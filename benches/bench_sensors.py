"""Benchmark: leave one sensor out -- a fixed sensor model against a sensor family in training.

    python benches/bench_sensors.py [--step 30] [--seeds 2000 2001] [--scenes 4] [--workers 1]
        [--train A B C D]

Builds libraries of the embedded procedural objects with ``DEMO_QUICK_CONFIG`` (view step
``--step`` degrees), each trained and recognized as one row of ``TRAIN`` says: (A) the fixed
``SensorNoise`` (the Kinect v1 fit) and the paper's preprocessing steps (no main-pieces step),
as before issue 24; (B) the default ``SensorFamily`` (a sensor drawn per view, correlated noise
included) and the main-pieces step in training and recognition; (C) the fixed sensor with the
main-pieces step; (D, the reverse check) trained through ``HELD_OUT`` only.  All are evaluated
on the same held-out clutter (seeds never used in training) rendered with (i) the default
sensor and (ii) ``HELD_OUT``, a heavier sensor outside every range of the family (flying
pixels, σ above the family's top, coarser disparity steps, more dropout and holes).  Printed:
build time per library, then mean ± std over seeds of mean per-class accuracy overall and by
occlusion level (thor.evaluation.summarize; heuristics and size check on; a failed or unknown
instance is wrong).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from thor.evaluation.records import InstanceRecord, records_from_recognition
from thor.evaluation.summary import summarize
from thor.library import Library, build_library
from thor.library.config import DEMO_QUICK_CONFIG, LibraryConfig
from thor.preprocess import REAL_SENSOR, PreprocessParams
from thor.recognize import Recognizer, RecognizerParams
from thor.synthetic.procedural import default_objects
from thor.synthetic.scene_format import read_frame
from thor.synthetic.scenes import SceneParams, generate_scenes
from thor.synthetic.sensor import SensorFamily, SensorNoise

LEVELS = ("none", "low", "high")
#: The test sensor no training view saw: every ranged field above the default family's top.
HELD_OUT = SensorNoise(
    sigma_base_m=0.004,
    sigma_quad_per_m=0.006,
    edge_dropout=0.9,
    edge_width_px=3,
    hole_fraction=0.05,
    flying_pixels=0.7,
    disparity_step_per_m=0.005,
)
NO_PIECES = replace(REAL_SENSOR, component_radius=None)
#: name -> (training sensor, main-pieces step in training, recognizer preprocessing)
TRAIN: dict[str, tuple[SensorNoise | SensorFamily, bool, PreprocessParams]] = {
    "A fixed, paper steps": (SensorNoise(), False, NO_PIECES),
    "B family + pieces": (SensorFamily(), True, REAL_SENSOR),
    "C fixed + pieces": (SensorNoise(), True, REAL_SENSOR),
    "D held-out sensor": (HELD_OUT, False, NO_PIECES),
}
TEST = {"i default sensor": SensorNoise(), "ii held-out sensor": HELD_OUT}


def records(
    lib: Library, meshes: dict[str, object], noise: SensorNoise, pre: PreprocessParams, args: argparse.Namespace
) -> list[InstanceRecord]:
    """Records of every instance of ``args.scenes`` scenes per seed rendered through ``noise``."""
    params = SceneParams(noise=noise, n_objects=(3, 5))
    out: list[InstanceRecord] = []
    with Recognizer(lib, RecognizerParams(max_workers=args.workers, preprocess=pre)) as rec:
        for seed in args.seeds:
            with tempfile.TemporaryDirectory() as tmp:
                frames = [read_frame(p) for p in generate_scenes(meshes, tmp, n=args.scenes, seed=seed, params=params)]  # type: ignore[arg-type]
            for f in frames:
                out += records_from_recognition(
                    f"{f.scene_id}/{f.camera}",
                    rec.recognize_frame(f.depth, f.labels, f.intrinsics),
                    {i: g.class_name for i, g in f.instances.items()},
                    instance_attributes={i: {"occlusion": g.occlusion} for i, g in f.instances.items()},
                    fold=str(seed),
                )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--step", type=float, default=30.0, help="view step of the training sphere (degrees)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[2000, 2001])
    ap.add_argument("--scenes", type=int, default=4, help="scenes per seed (each seen by every camera)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--train", nargs="+", choices=[k[0] for k in TRAIN], default=["A", "B"], help="rows of TRAIN")
    args = ap.parse_args()
    meshes = default_objects()
    print(f"{len(meshes)} procedural classes, view step {args.step}°, seeds {args.seeds}, {args.scenes} scenes each")
    rows = []
    with tempfile.TemporaryDirectory() as root:
        for train_name, (noise, pieces, pre) in TRAIN.items():
            if train_name[0] not in args.train:
                continue
            ts = replace(DEMO_QUICK_CONFIG.trainset, view_step_deg=args.step, noise=noise, component_filter=pieces)
            config: LibraryConfig = replace(DEMO_QUICK_CONFIG, trainset=ts, n_jobs=args.workers)
            t0 = time.perf_counter()
            build_library(meshes, Path(root) / train_name[0], config, progress=False)
            print(f"build {train_name}: {time.perf_counter() - t0:.1f} s", flush=True)
            lib = Library.load(Path(root) / train_name[0])
            for test_name, test_noise in TEST.items():
                s = summarize(
                    records(lib, meshes, test_noise, pre, args), lib.classes_, value_order={"occlusion": list(LEVELS)}
                )
                by = {v.value: v for v in s.breakdowns["occlusion"]}
                cells = [s.accuracy, *(by[c].accuracy if c in by else None for c in LEVELS)]
                counts = "/".join(str(by[c].n) if c in by else "0" for c in LEVELS)
                rows.append((train_name, test_name, cells, s, counts))
                print(f"  evaluated on {test_name}: {s.n_instances} instances", flush=True)
    print(
        f"\n{'train':<22}{'test':<20}"
        + "".join(f"{c:>14}" for c in ("all", *LEVELS))
        + "   n none/low/high, failed, unknown"
    )
    for train_name, test_name, cells, s, counts in rows:
        text = "".join(
            f"{100 * c.mean:5.1f} ± {100 * c.std:4.1f}".rjust(14) if c is not None else "—".rjust(14) for c in cells
        )
        print(f"{train_name:<22}{test_name:<20}{text}   {counts}, {s.n_failed}, {s.n_unknown}")


if __name__ == "__main__":
    main()
