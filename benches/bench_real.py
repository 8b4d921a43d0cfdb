"""Benchmark: top-1 on real frames by occlusion flag, and real-vs-rendered twins (issue 24).

    python benches/bench_real.py LIB [LIB ...] [--real DIR ...] [--no-twins] [--seed 0]

For every library and every real dataset (default: ../shared/data/realscenes/ycbv-0050 and
ycbv-demo, read with thor.datasets.open_dataset; instances of classes outside the library
are left out): top-1 correct of all instances and split by the recognizer's own occlusion
flag (an instance with occlusion-boundary points, ``InstanceRecognition.occluded``), failed and
unknown counts, answers with p < 0.05, and the five largest confusions.

Twins (ycbv-0050 only: it has 6D poses): each annotated object is rendered at its pose
(the README's offsets d: ``X_cam = R (X_mesh - d) + t``) with all annotated objects
z-buffered and no table, through the library's training sensor (its ``TrainsetConfig.noise``,
a family drawn once per frame), then both frames go through the same recognizer.  Per class,
means over the frames of: points kept after preprocessing, normalized extents (mm), share of
boundary-flagged points, slice count, descriptor distance (||x_real - x_rend|| / ||x_rend||,
against the same between two noise draws of the rendering: the noise floor), and correct answers.
"""

from __future__ import annotations

import argparse
from collections import Counter, defaultdict
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from _common import SHARED_DATA, ycb_meshes
from thor.datasets import YCBV_CLASSES, DatasetFrame, open_dataset
from thor.evaluation.run import evaluate_frame
from thor.frames import extract_instances, process_instance
from thor.library import Library
from thor.preprocess import REAL_SENSOR
from thor.recognize import Recognizer, RecognizerParams
from thor.synthetic.scene_layout import Placement
from thor.synthetic.scenes import render_frame
from thor.synthetic.sensor import SensorFamily, SensorNoise

REAL = [SHARED_DATA / "realscenes" / "ycbv-0050", SHARED_DATA / "realscenes" / "ycbv-demo"]
#: ycbv-0050/README.md: YCB-Video model frame -> the ../ycb mesh frame (metres).
OFFSETS = {
    "cracker_box": (-0.0123, -0.0125, +0.1083),
    "tomato_soup_can": (-0.0089, +0.0824, +0.0594),
    "mustard_bottle": (-0.0140, -0.0211, +0.0806),
    "banana": (-0.0072, +0.0049, +0.0165),
    "power_drill": (-0.0370, +0.0316, +0.0233),
}


@dataclass(frozen=True)
class Answer:
    truth: str
    label: str | None
    probability: float | None
    occluded: bool | None
    status: str


def answers(rec: Recognizer, frames: list[DatasetFrame]) -> list[Answer]:
    """One Answer per ground-truth instance of ``frames``."""
    out = []
    for frame in frames:
        outcome = evaluate_frame(rec, frame)
        by_id = {r.instance_id: r for r in outcome.recognition.instances} if outcome.recognition else {}
        for r in outcome.records:
            ir = by_id.get(r.instance_id)
            out.append(Answer(r.truth, r.predicted, r.probability, ir.occluded if ir else None, r.status))
    return out


def print_real(name: str, got: list[Answer]) -> None:
    def top1(sel: list[Answer]) -> str:
        ok = sum(a.label == a.truth for a in sel)
        return f"{ok}/{len(sel)} = {100 * ok / max(1, len(sel)):5.1f} %"

    occ = [a for a in got if a.occluded]
    unocc = [a for a in got if a.occluded is False]
    low = sum(a.probability is not None and a.probability < 0.05 and a.label is not None for a in got)
    wrong = Counter((a.truth, a.label or a.status) for a in got if a.label != a.truth)
    print(
        f"  {name:<10} all {top1(got)}   occluded {top1(occ)}   unoccluded {top1(unocc)}   "
        f"failed {sum(a.status == 'failed' for a in got)}, unknown {sum(a.status == 'unknown' for a in got)}, "
        f"labels with p<0.05 {low}"
    )
    print("             confusions: " + ", ".join(f"{t} -> {p} x{n}" for (t, p), n in wrong.most_common(5)))


def poses(meta: Path) -> dict[str, NDArray[np.float64]]:
    """{class: 4x4 mesh-to-camera} of a ycbv ``-meta.mat`` (the README's offsets applied)."""
    from scipy.io import loadmat

    m = loadmat(str(meta), variable_names=["cls_indexes", "poses"])
    out = {}
    for k, c in enumerate(np.asarray(m["cls_indexes"]).reshape(-1)):
        name = YCBV_CLASSES[int(c) - 1]
        rt = np.asarray(m["poses"], dtype=np.float64)[:, :, k]
        pose = np.eye(4)
        pose[:3, :3] = rt[:, :3]
        pose[:3, 3] = rt[:, 3] - rt[:, :3] @ np.asarray(OFFSETS[name])
        out[name] = pose
    return out


def rendered_twin(frame: DatasetFrame, meta: Path, meshes: dict, noise: SensorNoise | None, seed: int) -> DatasetFrame:
    """``frame`` rendered from the meshes at its annotated poses (instance id = class index)."""
    placements = [Placement(n, meshes[n], p) for n, p in poses(meta).items()]
    rng = np.random.default_rng(seed)
    sf = render_frame(placements, np.eye(4), frame.intrinsics, table_m=None, depth_unit=1e-4, noise=noise, rng=rng)
    ids = np.array([0] + [YCBV_CLASSES.index(p.class_name) + 1 for p in placements], dtype=np.uint8)
    labels = ids[sf.labels]
    return DatasetFrame(
        frame.frame_id + "/rendered",
        sf.depth,
        1e-4,
        labels,
        frame.intrinsics,
        None,
        {i: g for i, g in frame.instances.items() if (labels == i).any()},
        {},
        (0,),
    )


def twin_stats(rec: Recognizer, frame: DatasetFrame) -> dict[int, dict[str, object]]:
    """Per instance: points kept, extents (mm), boundary share, slices, descriptor, answer."""
    fp = frame.frame_params(depth_range=rec.params.frame.depth_range)
    out: dict[int, dict[str, object]] = {}
    for inst, res in extract_instances(frame.depth, frame.labels, frame.intrinsics, params=fp).items():
        if inst not in frame.instances:
            continue
        res = process_instance(res, rec.params.preprocess, keep_colors=False)
        if res.view is None:
            out[inst] = {"failed": res.reason}
            continue
        ev = rec.evidence(res.view, inst)
        ans = rec.decide(ev, inst)
        out[inst] = {
            "points": res.view.n_points,
            "extents": np.sort(res.view.extents / rec.library.params_.sigma_s)[::-1] * 1e3,
            "boundary": float(res.view.boundary.mean()),
            "slices": ev.n,
            "x": np.asarray(ev.x, dtype=np.float64).reshape(ev.n, -1),
            "correct": ans.label == frame.instances[inst].class_name,
        }
    return out


def descriptor_distance(a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    """||a - b|| / ||b|| over the slices, the shorter padded with zeros."""
    n = max(len(a), len(b))
    pa, pb = np.zeros((n, a.shape[1])), np.zeros((n, b.shape[1]))
    pa[: len(a)], pb[: len(b)] = a, b
    return float(np.linalg.norm(pa - pb) / max(np.linalg.norm(pb), 1e-12))


def training_noise(lib: Library, seed: int) -> SensorNoise | None:
    noise = lib.config_.trainset.noise
    return noise.sample(np.random.default_rng(seed)) if isinstance(noise, SensorFamily) else noise


def print_twins(lib: Library, path: Path, seed: int, params: RecognizerParams) -> None:
    ds = open_dataset(path, classes=lib.classes_)
    meshes = ycb_meshes(OFFSETS)
    rows: dict[str, list[tuple[dict, dict, float]]] = defaultdict(list)
    with Recognizer(lib, params) as rec:
        for k, frame in enumerate(ds):
            meta = path / f"{frame.frame_id.rsplit('/', 1)[1]}-meta.mat"
            real = twin_stats(rec, frame)
            twins = [
                twin_stats(rec, rendered_twin(frame, meta, meshes, training_noise(lib, seed + k), seed + 100 * k + j))
                for j in (0, 1)
            ]
            for inst, r in real.items():
                if inst in twins[0] and inst in twins[1] and "x" in r and "x" in twins[0][inst]:
                    floor = descriptor_distance(twins[1][inst]["x"], twins[0][inst]["x"])  # type: ignore[arg-type]
                    rows[frame.instances[inst].class_name].append((r, twins[0][inst], floor))
    print(f"\n  twins of {path.name} (real | rendered; mean over {len(ds)} frames)")
    head = f"  {'class':<17}{'points':>13}{'extents mm':>29}{'boundary %':>13}{'slices':>11}"
    print(head + f"{'desc dist (floor)':>19}{'correct':>10}")
    for cls, rs in sorted(rows.items()):

        def m(key: str, side: int, rs: list[tuple[dict, dict, float]] = rs) -> float:
            return float(np.mean([np.mean(x[side][key]) for x in rs]))

        ext = [np.mean([x[side]["extents"] for x in rs], axis=0) for side in (0, 1)]
        dist = np.mean([descriptor_distance(x[0]["x"], x[1]["x"]) for x in rs])
        floor = np.mean([x[2] for x in rs])
        correct = [sum(bool(x[side]["correct"]) for x in rs) for side in (0, 1)]
        print(
            f"  {cls:<17}{m('points', 0):6.0f} |{m('points', 1):5.0f}"
            f"  {'x'.join(f'{v:.0f}' for v in ext[0]):>12} | {'x'.join(f'{v:.0f}' for v in ext[1]):<12}"
            f"{100 * m('boundary', 0):6.1f} |{100 * m('boundary', 1):5.1f}"
            f"{m('slices', 0):5.1f} |{m('slices', 1):4.1f}{dist:10.3f} ({floor:.3f})"
            f"{correct[0]:5d} |{correct[1]:3d}"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("libraries", type=Path, nargs="+")
    ap.add_argument("--real", type=Path, nargs="*", default=None, help="real datasets (thor.datasets layouts)")
    ap.add_argument("--no-twins", action="store_true", help="skip the real-vs-rendered twins of ycbv-0050")
    ap.add_argument("--seed", type=int, default=0, help="seeds the twins' sensor noise")
    ap.add_argument(
        "--no-components", action="store_true", help="recognize without the main-pieces step (the paper's steps)"
    )
    args = ap.parse_args()
    real = [p for p in (args.real if args.real is not None else REAL) if p.is_dir()]
    params = RecognizerParams(
        preprocess=replace(REAL_SENSOR, component_radius=None) if args.no_components else REAL_SENSOR
    )
    for path in args.libraries:
        lib = Library.load(path)
        noise = type(lib.config_.trainset.noise).__name__
        print(f"\nlibrary {path}: {len(lib.classes_)} classes, trainset noise {noise}")
        for ds_path in real:
            ds = open_dataset(ds_path, classes=lib.classes_)
            with Recognizer(lib, params) as rec:
                print_real(ds_path.name, answers(rec, list(ds)))
        for ds_path in real:
            if not args.no_twins and any(ds_path.glob("*-meta.mat")):
                print_twins(lib, ds_path, args.seed, params)


if __name__ == "__main__":
    main()
