"""Benchmark: open set with real YCB objects -- a YCB-Video library without ``--exclude`` of its
21 classes, on synthetic clutter of all 21 meshes and on the real YCB-Video frames.

    python benches/bench_openset_ycb.py [--work DIR] [--library LIB] [--scenes 24] [--cal-scenes 12]

Without ``--library`` it builds the library (``--step`` degree views, the default training
set: sensor model, 3 mm voxels, outlier removal; Mahalanobis statistics included) from the
YCB meshes of ``../shared/data/ycb`` minus ``--exclude`` classes drawn with
``numpy.random.default_rng(--seed)`` from the YCB classes the real frames show (so the real
frames have unknowns besides their 2 non-YCB objects), and calibrates it on ``--cal-scenes``
scenes per calibration seed (9000, 9001) of its own meshes.  ``--library`` takes a built,
calibrated library instead (its excluded classes are what it lacks).

Then (``known`` = a class of the library; everything else is an unknown, failed instances
are left out of the scores):

- synthetic clutter: ``--scenes`` scenes of all 21 YCB-Video meshes (4-6 objects on 0.9 x 0.6
  m, both robot cameras, sensor noise, seed 5000, never used for building or calibrating);
- the real frames of ``../shared/data/realscenes/ycbv-demo`` (the 2 non-YCB instances and
  the excluded classes are the unknowns).

Printed per score (higher = more likely unknown): AUROC known vs unknown, the accuracy on
accepted known instances at 95 % of known accepted against no rejection, the unknowns still
accepted there; the stored operating point (``max_novelty="calibrated"``); ECE of the known
answers before/after the temperature.  Measurements are recorded in
:mod:`thor.library.calibration`.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from _common import SHARED_DATA, ycb_meshes
from bench_openset import at_coverage, auroc
from thor.calibrate import CalibrationParams, calibrate_library
from thor.datasets import YCBV_CLASSES, open_dataset
from thor.library import Library, LibraryConfig, build_library
from thor.library.calibration import reliability_bins
from thor.library.config import TrainsetConfig
from thor.recognize import Recognizer, RecognizerParams
from thor.synthetic.scenes import SceneParams, generate_scenes

REAL = SHARED_DATA / "realscenes" / "ycbv-demo"
SCENES = SceneParams(n_objects=(4, 6), region_m=(0.9, 0.6))


def _real_classes() -> list[str]:
    table = json.loads((REAL / "classes.json").read_text())
    frames = [v for k, v in table.items() if not k.startswith("_")]
    return sorted({c for frame in frames for c in frame.values() if c in YCBV_CLASSES})


def _library(args: argparse.Namespace) -> Library:
    if args.library is not None:
        return Library.load(args.library)
    lib_dir = args.work / "lib"
    if not (lib_dir / "manifest.json").is_file():
        rng = np.random.default_rng(args.seed)
        excluded = sorted(rng.choice(_real_classes(), size=args.exclude, replace=False).tolist())
        known = [c for c in YCBV_CLASSES if c not in excluded]
        meshes = ycb_meshes(known)
        t = time.perf_counter()
        config = LibraryConfig(trainset=TrainsetConfig(view_step_deg=args.step))
        build_library(meshes, lib_dir, config, cache_dir=args.work / "cache", overwrite=True, progress=False)
        print(f"library of {len(known)} classes without {excluded} built in {time.perf_counter() - t:.0f} s")
        t = time.perf_counter()
        calibrate_library(lib_dir, meshes, CalibrationParams(n_scenes=args.cal_scenes))
        print(f"calibrated in {time.perf_counter() - t:.0f} s")
    return Library.load(lib_dir)


def _rows(lib: Library, frames: Any) -> list[dict[str, Any]]:
    """One row per recognized instance: its known flag, answers and scores.  Instances the
    dataset skips (the real frames' objects that are not YCB objects) are unknowns too."""
    comb = Recognizer(lib, RecognizerParams(max_workers=1, max_novelty="calibrated"))
    sup = Recognizer(lib, RecognizerParams(max_workers=1, novelty="support", max_novelty="calibrated"))
    raw = Recognizer(lib, RecognizerParams(max_workers=1, calibrated=False))
    rows = []
    for frame in frames:
        ids = sorted(set(frame.instances) | set(frame.skipped))
        if not ids:
            continue
        fp = frame.frame_params(
            depth_range=raw.params.frame.depth_range, occlusion_margin=raw.params.frame.occlusion_margin
        )
        a, b, c = (
            r.recognize_frame(frame.depth, frame.labels, frame.intrinsics, instance_ids=ids, frame_params=fp).instances
            for r in (comb, sup, raw)
        )
        for x, y, z in zip(a, b, c, strict=True):
            if x.status == "failed" or not x.top_k:
                continue
            g = frame.instances.get(x.instance_id)
            truth = None if g is None else g.class_name
            rows.append(
                {
                    "known": truth in lib.classes_,
                    "correct": x.top_k[0][0] == truth,
                    "raw_correct": z.top_k[0][0] == truth,
                    "p": x.probability,
                    "raw_p": z.probability,
                    "combined": x.novelty,
                    "support": y.novelty,
                    "raw_support": z.novelty,
                    "distance": x.distance,
                    "combined_ok": x.status == "ok",
                    "support_ok": y.status == "ok",
                }
            )
    return rows


def _report(title: str, rows: list[dict[str, Any]]) -> None:
    k = np.array([r["known"] for r in rows])
    c = np.array([r["correct"] for r in rows])
    print(
        f"\n{title}: {len(rows)} instances, {int(k.sum())} known ({int(c[k].sum())} right), {int((~k).sum())} unknown"
    )
    if not (k.any() and (~k).any()):
        print("  (needs known and unknown instances)")
        return
    scores = {
        "1 - p (raw)": np.array([1 - r["raw_p"] for r in rows]),
        "support (raw)": np.array([r["raw_support"] for r in rows]),
        "support": np.array([r["support"] for r in rows]),
        "combined": np.array([r["combined"] for r in rows]),
    }
    if rows[0]["distance"] is not None:
        scores["distance"] = np.array([r["distance"] for r in rows])
    for name, s in scores.items():
        a95, u95 = at_coverage(s, c, k, 0.95)
        print(
            f"  {name:>14}: AUROC {auroc(s[k], s[~k]):.3f}; accuracy at 95 % of known accepted {a95:.3f} "
            f"(no rejection {c[k].mean():.3f}), unknowns accepted {u95:.3f}"
        )
    for kind in ("support", "combined"):
        ok = np.array([r[f"{kind}_ok"] for r in rows])
        print(
            f"  stored {kind} threshold: known accepted {int(ok[k].sum())}/{int(k.sum())} "
            f"({int((ok & c)[k].sum())} right), unknowns accepted {int(ok[~k].sum())}/{int((~k).sum())}"
        )
    known = [r for r in rows if r["known"]]
    before = reliability_bins([r["raw_p"] for r in known], [r["raw_correct"] for r in known]).ece
    after = reliability_bins([r["p"] for r in known], [r["correct"] for r in known]).ece
    print(f"  ECE of the known answers: {before:.3f} uncalibrated, {after:.3f} calibrated")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", type=Path, default=Path("/tmp/thor-bench-openset-ycb"))
    ap.add_argument("--library", type=Path, default=None)
    ap.add_argument("--exclude", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--step", type=float, default=20.0)
    ap.add_argument("--cal-scenes", type=int, default=12)
    ap.add_argument("--scenes", type=int, default=24)
    args = ap.parse_args()
    if not REAL.is_dir():
        raise SystemExit(f"real frames not found at {REAL}; set THOR_SHARED_DATA to the folder holding realscenes/")
    args.work.mkdir(parents=True, exist_ok=True)
    lib = _library(args)
    missing = [c for c in YCBV_CLASSES if c not in lib.classes_]
    print(f"library {lib.path}: {len(lib.classes_)} classes, unknown YCB-Video classes {missing}")
    if lib.calibration_ is None:
        raise SystemExit(f"{lib.path} is not calibrated; run: thor calibrate {lib.path}")
    scenes = args.work / f"scenes-{args.scenes}"
    if not scenes.is_dir():
        generate_scenes(ycb_meshes(YCBV_CLASSES), scenes, n=args.scenes, seed=5000, params=SCENES)
    _report(f"synthetic clutter ({scenes})", _rows(lib, open_dataset(scenes, "thor", classes=None)))
    _report(f"real frames ({REAL})", _rows(lib, open_dataset(REAL, classes=None)))


if __name__ == "__main__":
    main()
