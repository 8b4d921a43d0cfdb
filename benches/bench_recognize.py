"""Benchmark: recognition latency per stage, per instance and per frame (1280x720, 6 instances).

    python benches/bench_recognize.py LIB [--frames 50] [--workers 1 2] [--frames-cache F.npz]

Frames are synthetic cluttered scenes of the library's own classes (``thor.scenes``,
sensor noise on, 6 objects in a 0.9 x 0.6 m region) seen by the UW-IS Occluded camera
(1280x720, ``thor.datasets.UWIS_INTRINSICS``) from its first camera pose.  The meshes
come from ../shared/data/ycb by class name.  ``--frames-cache`` keeps the generated frames
in one ``.npz`` so that two versions of the code can be compared back to back on the same
frames (generating them needs the ``train`` extra; reading them does not), and
``--labels-out`` writes every instance's label so that the two runs' answers can be diffed.

Rows: the frame's wall time (``frame total``), the serial extraction before any worker
starts (``extract``), the per-instance wall time (cloud -> label) and each stage.  With
one worker the instances run in this process, so ``CPU ms/instance`` (process CPU time
over the timed frames, less extraction, per instance) is also measured, and
``Mcycles/instance`` converts it at the CPU's nominal clock (``/proc/cpuinfo``): a
figure to scale to another core's clock.  For one-core figures run under
``taskset -c 0`` with ``--workers 1``; hardware cycle counters, where the machine has them,
come from ``perf stat -e cycles,task-clock`` around the same command.
"""

from __future__ import annotations

import argparse
import json
import re
import tempfile
import time
from pathlib import Path

import numpy as np

from _common import median_p95, timed, ycb_meshes
from thor.camera import CameraIntrinsics
from thor.datasets import UWIS_INTRINSICS
from thor.library import Library
from thor.recognize import Recognizer, RecognizerParams


def nominal_ghz() -> float | None:
    """The CPU's nominal clock (GHz) from /proc/cpuinfo's ``cpu MHz``, or None."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return None
    found = re.search(r"cpu MHz\s*:\s*([0-9.]+)", text)
    return float(found.group(1)) / 1e3 if found else None


def make_frames(lib: Library, n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray, list[str]]]:
    """``n`` frames (depth, labels, class name per instance id - 1) of the library's classes."""
    from thor.synthetic.scene_format import read_frame
    from thor.synthetic.scenes import SceneParams, generate_scenes

    meshes = ycb_meshes(lib.classes_)
    params = SceneParams(
        n_objects=(6, 6), region_m=(0.9, 0.6), intrinsics=UWIS_INTRINSICS, cameras=SceneParams().cameras[:1]
    )
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        gen_s, paths = timed(generate_scenes, meshes, tmp, n=n, seed=seed, params=params)
        for p in paths:
            f = read_frame(p)
            names = [f.instances[k].class_name for k in sorted(f.instances)]
            assert sorted(f.instances) == list(range(1, len(names) + 1)), "instance ids are 1..k"
            out.append((f.depth, f.labels, names))
    print(f"generated {n} frames in {gen_s:.0f} s")
    return out


def load_or_make(lib: Library, cache: Path | None, n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray, list[str]]]:
    if cache is not None and cache.exists():
        with np.load(cache) as z:
            k = int(z["n"])
            frames = [(z[f"depth{i}"], z[f"labels{i}"], [str(s) for s in z[f"names{i}"]]) for i in range(k)]
        print(f"read {len(frames)} frames from {cache}")
        return frames[:n]
    frames = make_frames(lib, n, seed)
    if cache is not None:
        arrays: dict[str, np.ndarray] = {"n": np.array(len(frames))}
        for i, (d, lab, names) in enumerate(frames):
            arrays[f"depth{i}"], arrays[f"labels{i}"], arrays[f"names{i}"] = d, lab, np.array(names)
        np.savez_compressed(cache, **arrays)  # type: ignore[arg-type]
    return frames


def run(
    lib: Library, frames: list, intr: CameraIntrinsics, workers: int, executor: str, ghz: float | None
) -> list[list[str | None]]:
    """Print the rows for ``workers``; returns each frame's labels (None: failed) in id order."""
    rec = Recognizer(lib, RecognizerParams(max_workers=workers, executor=executor))  # type: ignore[arg-type]
    rec.start()
    for depth, labels, _ in frames[:2]:  # warm-up (caches, the pool's first tasks)
        rec.recognize_frame(depth, labels, intr)
    per_frame, extract, per_inst, stages = [], [], [], {}
    correct = total = failed = 0
    answers: list[list[str | None]] = []
    cpu0 = time.process_time()
    for depth, labels, names in frames:
        r = rec.recognize_frame(depth, labels, intr)
        per_frame.append(r.total_ms)
        extract.append(r.timings_ms["extract"])
        answers.append([inst.label for inst in r.instances])
        for inst in r.instances:
            total += 1
            if inst.status == "failed":
                failed += 1
                continue
            per_inst.append(sum(inst.timings_ms.values()))
            for k, v in inst.timings_ms.items():
                stages.setdefault(k, []).append(v)
            correct += int(inst.label == names[inst.instance_id - 1])
    cpu_ms = (time.process_time() - cpu0) * 1e3
    rec.close()
    rows = [("frame total", per_frame), ("extract", extract), ("instance (cloud -> label)", per_inst)]
    rows += [(f"  {k}", v) for k, v in stages.items()]
    for name, v in rows:
        med, p95 = median_p95(v)
        print(f"{workers:>8}{name:>26}{med:>10.2f}{p95:>10.2f}")
    if workers == 1:
        per = (cpu_ms - sum(extract)) / max(total, 1)
        cycles = "" if ghz is None else f", {per * ghz:.1f} Mcycles/instance at {ghz:.2f} GHz nominal"
        print(f"{workers:>8}  CPU {per:.2f} ms/instance (mean){cycles}")
    print(f"{workers:>8}  accuracy {correct}/{total} = {correct / total:.3f} (failed {failed})")
    return answers


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("library", type=Path)
    ap.add_argument("--frames", type=int, default=50)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--executor", choices=["process", "thread"], default="process")
    ap.add_argument("--frames-cache", type=Path, default=None, help=".npz to keep/reuse the generated frames")
    ap.add_argument("--labels-out", type=Path, default=None, help="JSON file for every instance's label (A/B checks)")
    args = ap.parse_args()

    lib = Library.load(args.library)
    frames = load_or_make(lib, args.frames_cache, args.frames, args.seed)
    ghz = nominal_ghz()
    print(f"{len(frames)} frames 1280x720, library {args.library} ({len(lib.classes_)} classes, Ns={lib.n_slices_})")
    print(f"{'workers':>8}{'stage':>26}{'median ms':>10}{'p95 ms':>10}")
    labels = {w: run(lib, frames, UWIS_INTRINSICS, w, args.executor, ghz) for w in args.workers}
    if args.labels_out is not None:
        args.labels_out.write_text(json.dumps({str(w): v for w, v in labels.items()}))


if __name__ == "__main__":
    main()
