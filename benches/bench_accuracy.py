"""Benchmark: recognition accuracy on synthetic cluttered scenes (SPEC §6).

    python benches/bench_accuracy.py LIB [--seeds 0 1 2] [--scenes 20]

Scenes of the library's own classes (meshes from ../shared/data/ycb by class name, or the
embedded procedural objects with ``--procedural``), sensor noise on, both cameras, seeds
held out from anything the library saw.  Prints mean per-class accuracy overall and by
occlusion level (none/low/high), with and without heuristics, as mean ± std over seeds.
A failed instance counts as wrong.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from collections import defaultdict
from pathlib import Path

import numpy as np

from thor.library import Library
from thor.meshes import load_mesh
from thor.procedural import make_object
from thor.recognize import Recognizer, RecognizerParams
from thor.scenes import SceneParams, generate_scenes, read_frame

REPO = Path(__file__).resolve().parents[1]
YCB = Path(os.environ.get("THOR_SHARED_DATA", REPO.parent / "shared" / "data")) / "ycb"
LEVELS = ("none", "low", "high")


def mean_class_accuracy(rows: list[tuple[str, bool]]) -> float:
    """Mean over classes of the per-class accuracy (SPEC §6)."""
    per: dict[str, list[bool]] = defaultdict(list)
    for cls, ok in rows:
        per[cls].append(ok)
    return float(np.mean([np.mean(v) for v in per.values()])) if per else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("library", type=Path)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1000, 1001, 1002])
    ap.add_argument("--scenes", type=int, default=20, help="scenes per seed (each seen by both cameras)")
    ap.add_argument("--procedural", action="store_true", help="meshes from thor.procedural, not YCB")
    args = ap.parse_args()

    lib = Library.load(args.library)
    meshes = {n: (make_object(n) if args.procedural else load_mesh(YCB / f"{n}.ply")) for n in lib.classes_}
    params = SceneParams(n_objects=(4, 6), region_m=(0.9, 0.6))
    table: dict[tuple[str, str], list[float]] = defaultdict(list)
    counts: dict[str, int] = defaultdict(int)
    for seed in args.seeds:
        rows: dict[tuple[str, str], list[tuple[str, bool]]] = defaultdict(list)
        with tempfile.TemporaryDirectory() as tmp:
            frames = [read_frame(p) for p in generate_scenes(meshes, tmp, n=args.scenes, seed=seed, params=params)]
        for mode, heur in (("heuristics", True), ("no heuristics", False)):
            rec = Recognizer(lib, RecognizerParams(use_heuristics=heur))
            for f in frames:
                for r in rec.recognize_frame(f.depth, f.labels, f.intrinsics).instances:
                    info = f.instances[r.instance_id]
                    ok = r.status == "ok" and r.label == info.class_name
                    rows[(mode, "all")].append((info.class_name, ok))
                    rows[(mode, info.occlusion)].append((info.class_name, ok))
                    if heur:
                        counts[info.occlusion] += 1
        for key, v in rows.items():
            table[key].append(mean_class_accuracy(v))
    n_frames = len(args.seeds) * args.scenes * len(params.cameras)
    print(f"library {args.library}: {len(lib.classes_)} classes; {n_frames} frames over seeds {args.seeds}; "
          f"instances by occlusion: {dict(counts)}")
    print(f"{'mode':<16}" + "".join(f"{lvl:>16}" for lvl in ("all", *LEVELS)))
    for mode in ("heuristics", "no heuristics"):
        cells = []
        for lvl in ("all", *LEVELS):
            v = table.get((mode, lvl), [])
            cells.append(f"{100 * np.mean(v):6.1f} ± {100 * np.std(v):4.1f}" if v else "—")
        print(f"{mode:<16}" + "".join(f"{c:>16}" for c in cells))


if __name__ == "__main__":
    main()
