"""Benchmark: TOPS descriptor per 3k-point object, Rust core against a NumPy closed form.

Prints a table of per-object medians and p95s, measured side by side in one run.  For one-core
figures run:  taskset -c 0 env RAYON_NUM_THREADS=1 OMP_NUM_THREADS=1 python benches/bench_descriptor.py
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import numpy as np

from _common import elapsed, median_p95
from thor.descriptor import diagrams, persistence_images, tops_descriptor, tops_descriptors
from thor.params import TopsParams
from thor.testing.oracles import numpy_diagrams


def object_views(n_objects: int, n_points: int, seed: int) -> list[np.ndarray]:
    """Partial views (scaled units) of box- and can-like objects 5-18 cm in size: the
    camera-facing half of a cylinder or three faces of a box, with 1 mm noise."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n_objects):
        size = rng.uniform(0.05, 0.18, 3) * 2.5
        u = rng.random((n_points, 2))
        if k % 2:
            a = u[:, 0] * np.pi
            pts = np.column_stack([np.cos(a) * size[0] / 2, np.sin(a) * size[0] / 2, u[:, 1] * size[2]])
        else:
            face = rng.integers(0, 3, n_points)
            pts = np.zeros((n_points, 3))
            for f in range(3):
                m = face == f
                pts[m] = np.insert(u[m] * np.delete(size, f), f, 0.0, axis=1)
        out.append(pts + rng.normal(0, 0.0025, pts.shape))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", type=int, default=200, help="objects per stage (default 200)")
    ap.add_argument("--points", type=int, default=3000, help="points per object (default 3000)")
    ap.add_argument("--repeats", type=int, default=5, help="timed passes over the objects (default 5)")
    args = ap.parse_args()

    params = TopsParams()
    clouds = object_views(args.objects, args.points, seed=0)
    ns = max(len(diagrams(c)) for c in clouds)
    dgms = [diagrams(c) for c in clouds]
    stages: dict[str, Callable[[int], object]] = {
        "diagrams, Rust closed form": lambda k: diagrams(clouds[k], params),
        "diagrams, Rust union-find": lambda k: diagrams(clouds[k], params, method="union_find"),
        "diagrams, NumPy closed form": lambda k: numpy_diagrams(clouds[k], params),
        "persistence images (vectorized)": lambda k: persistence_images(dgms[k], params),
        f"full descriptor (Rust, {ns} slices)": lambda k: tops_descriptor(clouds[k], params, n_slices=ns),
    }
    times: dict[str, list[float]] = {s: [] for s in stages}
    for k in range(len(clouds)):  # warm-up
        for fn in stages.values():
            fn(k)
    # Each pass runs every stage over all objects in turn (stage-major, so each stage
    # runs warm, as it would in a pipeline); passes repeat, so noise hits all stages alike.
    for _ in range(args.repeats):
        for name, fn in stages.items():
            times[name].extend(elapsed(fn, k) for k in range(len(clouds)))
    batch = [elapsed(tops_descriptors, clouds, params, n_slices=ns) / len(clouds) for _ in range(args.repeats)]

    rust, _ = median_p95(times["diagrams, Rust closed form"], 1e6)
    print(f"TOPS descriptor per object: {args.objects} objects x {args.points} points, {args.repeats} passes")
    print(f"{'stage':<38}{'median µs':>12}{'p95 µs':>12}{'vs Rust CF':>12}")
    for name, ts in times.items():
        med, p95 = median_p95(ts, 1e6)
        print(f"{name:<38}{med:>12.1f}{p95:>12.1f}{med / rust:>11.1f}x")
    med, p95 = median_p95(batch, 1e6)
    print(f"{'batch descriptors, per object':<38}{med:>12.1f}{p95:>12.1f}")


if __name__ == "__main__":
    main()
