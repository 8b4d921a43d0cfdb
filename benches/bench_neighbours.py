"""Benchmark: the grid kernels of thor-kernels against the NumPy/SciPy code they replaced.

Clouds are rendered views of procedural objects (``thor.synthetic``: 640x480 camera at
0.6 m and more, 4k-41k raw points), the sizes radius outlier removal and the face analysis
see.  Per cloud, oracle and kernel run back to back, interleaved over ``--repeats``
passes; the table gives the median over clouds of each cloud's median (ms), and the
ratio.  ``--stages`` times the pipeline stages instead (``preprocess_cloud`` with
``REAL_SENSOR``; ``analyze_faces`` + ``surface_flows`` on the normalized view) using only
public functions, so the same script gives the "before" figures on a checkout without the
kernels.  One-core figures:

    taskset -c 0 env OMP_NUM_THREADS=1 python benches/bench_neighbours.py [--stages]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np

from thor.synthetic.procedural import make_object
from thor.synthetic.render import iter_views

OBJECTS = ("cracker_box", "plate", "pitcher", "bowl")


def raw_clouds(n_views: int, seed: int) -> list[np.ndarray]:
    """``n_views`` raw rendered clouds (camera frame, metres) spread over OBJECTS."""
    rng = np.random.default_rng(seed)
    per = -(-n_views // len(OBJECTS))
    out = []
    for name in OBJECTS:
        idx = sorted(int(i) for i in rng.choice(2376, per, replace=False))
        out += [np.ascontiguousarray(v.points) for v in iter_views(make_object(name), indices=idx)]
    return out[:n_views]


def interleaved(pairs: list[tuple[Callable[[], object], ...]], repeats: int) -> np.ndarray:
    """(clouds, variants) per-cloud median seconds, the variants run back to back."""
    times = np.zeros((repeats, len(pairs), len(pairs[0])))
    for r in range(repeats):
        for c, fns in enumerate(pairs):
            for v, fn in enumerate(fns):
                t = time.perf_counter()
                fn()
                times[r, c, v] = time.perf_counter() - t
    return np.median(times, axis=0)


def kernels(clouds: list[np.ndarray], repeats: int) -> None:
    from thor import _tops
    from thor.testing.oracles import (
        numpy_voxel_downsample,
        scipy_nearest_within,
        scipy_offset_moments,
        scipy_pair_sums,
        scipy_radius_counts,
        scipy_radius_pairs,
    )

    voxel, r_out, r_face = 0.003, 0.015, 0.025
    vox = [numpy_voxel_downsample(c, voxel, np.zeros(c.shape[0], dtype=bool))[0] for c in clouds]
    scaled = [v * 2.5 for v in vox]
    print(
        f"{len(clouds)} clouds: raw points median {np.median([c.shape[0] for c in clouds]):.0f} "
        f"({min(c.shape[0] for c in clouds)}-{max(c.shape[0] for c in clouds)}), after 3 mm voxels median "
        f"{np.median([v.shape[0] for v in vox]):.0f} ({min(v.shape[0] for v in vox)}-{max(v.shape[0] for v in vox)})"
    )
    rows: dict[str, list[tuple[Callable[[], object], ...]]] = {
        "voxel_downsample (raw, 3 mm)": [],
        "radius_counts (1.5 cm)": [],
    }
    rows["nearest_within (5 % lost -> kept)"] = []
    rows["radius_graph + moments (scaled, 2.5 cm)"] = []
    rows["neighbour sums, 14 columns"] = []
    for c, v, s in zip(clouds, vox, scaled, strict=True):
        flags = np.zeros(c.shape[0], dtype=bool)
        rows["voxel_downsample (raw, 3 mm)"].append(
            (
                lambda c=c, f=flags: numpy_voxel_downsample(c, voxel, f),
                lambda c=c, f=flags: _tops.voxel_downsample(c, voxel, f),
            )
        )
        rows["radius_counts (1.5 cm)"].append(
            (lambda v=v: scipy_radius_counts(v, r_out), lambda v=v: _tops.radius_counts(v, r_out))
        )
        lost = np.zeros(v.shape[0], dtype=bool)
        lost[::20] = True
        t, q = v[~lost], v[lost] + 0.001
        rows["nearest_within (5 % lost -> kept)"].append(
            (lambda t=t, q=q: scipy_nearest_within(t, q, r_out), lambda t=t, q=q: _tops.nearest_within(t, q, r_out))
        )
        rows["radius_graph + moments (scaled, 2.5 cm)"].append(
            (lambda s=s: scipy_offset_moments(s, r_face), lambda s=s: _tops.radius_graph(s, r_face))
        )
        pairs = scipy_radius_pairs(s, r_face)
        off, idx, _, _ = _tops.radius_graph(s, r_face)
        w = np.random.default_rng(0).standard_normal((s.shape[0], 14))
        rows["neighbour sums, 14 columns"].append(
            (lambda p=pairs, w=w: scipy_pair_sums(p, w), lambda o=off, i=idx, w=w: _tops.csr_sums(o, i, w))
        )
    print(f"{'kernel':<42}{'oracle ms':>10}{'Rust ms':>10}{'ratio':>8}")
    for name, fns in rows.items():
        med = interleaved(fns, repeats)
        o, k = np.median(med[:, 0]) * 1e3, np.median(med[:, 1]) * 1e3
        print(f"{name:<42}{o:>10.3f}{k:>10.3f}{o / k:>8.1f}")


def stages(clouds: list[np.ndarray], repeats: int) -> None:
    from thor.curvature import surface_flows
    from thor.faces import analyze_faces
    from thor.normalize import normalize_view
    from thor.preprocess import REAL_SENSOR, preprocess_cloud

    pre = [preprocess_cloud(c, REAL_SENSOR) for c in clouds]
    views = [normalize_view(p.points, camera_position=(0, 0, 0), camera_direction=(0, 0, 1)) for p in pre]
    fns = [
        (lambda c=c: preprocess_cloud(c, REAL_SENSOR), lambda v=v: surface_flows(v, analyze_faces(v)))
        for c, v in zip(clouds, views, strict=True)
    ]
    med = interleaved(fns, repeats) * 1e3
    print(
        f"{len(clouds)} clouds, {np.median([p.points.shape[0] for p in pre]):.0f} points after preprocessing (median)"
    )
    print(f"{'stage':<40}{'median ms':>10}{'p95 ms':>10}")
    for k, name in enumerate(("preprocess_cloud (REAL_SENSOR)", "analyze_faces + surface_flows")):
        print(f"{name:<40}{np.median(med[:, k]):>10.2f}{np.percentile(med[:, k], 95):>10.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--views", type=int, default=24, help="clouds (default 24)")
    ap.add_argument("--repeats", type=int, default=15, help="interleaved passes (default 15)")
    ap.add_argument("--stages", action="store_true", help="time the pipeline stages instead of the kernels")
    args = ap.parse_args()
    clouds = raw_clouds(args.views, seed=0)
    (stages if args.stages else kernels)(clouds, args.repeats)


if __name__ == "__main__":
    main()
