"""Benchmark: training views (640x480 depth + back-projection to a cloud) per second.

For each mesh, renders ``--views`` views spread over the default view sphere (π/36 steps,
2,376 views) with every strategy side by side, ``--repeat`` times, and prints the median
views/s:

- ``full-image``   : serial, all 307,200 rays cast per view (no region of interest)
- ``serial``       : serial, rays only inside the mesh's projected bounding box, Open3D's
                     own threads inside ``cast_rays`` (nthreads=0)
- ``serial-1t``    : the same with cast_rays on one thread
- ``threads-2``    : 2 Python threads over views sharing one scene (cast_rays 1 thread each)
- ``processes-2``  : 2 joblib/loky processes over views, one scene each (startup included)

Target (issue 4): >= 50 views/s, so 17 objects x 2,376 views in < 15 min.

    PYTHONPATH=python python benches/bench_render.py [--ycb ../shared/data/ycb]
"""

from __future__ import annotations

import argparse
import statistics
from collections.abc import Callable
from pathlib import Path

import numpy as np
import trimesh

from _common import YCB, elapsed
from thor.camera import pixels_to_points
from thor.synthetic.meshes import load_mesh
from thor.synthetic.procedural import make_object
from thor.synthetic.render import MeshRaycaster, RayGrid, cast_depth, iter_views, quantize_depth, render_views
from thor.synthetic.views import DEFAULT_INTRINSICS, ViewSphere, camera_pose_on_sphere, sphere_angles


def _full_image(mesh: trimesh.Trimesh, idx: list[int], sphere: ViewSphere) -> int:
    rc = MeshRaycaster(mesh)
    grid = RayGrid(DEFAULT_INTRINSICS)
    polar, az = sphere_angles(sphere)
    dist = sphere.distance_for(mesh, DEFAULT_INTRINSICS)
    n = 0
    for i in idx:
        pose = camera_pose_on_sphere(float(polar[i]), float(az[i]), dist, rc.centre)
        depth, _ = cast_depth(rc.scene, pose, grid)
        q = quantize_depth(depth).reshape(-1)
        pix = np.flatnonzero(q)
        n += len(pixels_to_points(pix, q[pix] * 0.001, DEFAULT_INTRINSICS))
    return n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ycb", type=Path, default=YCB)
    ap.add_argument("--meshes", nargs="+", default=["mustard_bottle", "power_drill", "mug"])
    ap.add_argument("--views", type=int, default=300)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()

    sphere = ViewSphere()
    n_all = sphere_angles(sphere)[0].shape[0]
    idx = list(np.linspace(0, n_all - 1, args.views).round().astype(int))
    meshes: dict[str, trimesh.Trimesh] = {}
    for name in args.meshes:
        path = args.ycb / f"{name}.ply"
        meshes[name] = load_mesh(path) if path.is_file() else make_object(name)

    strategies: dict[str, Callable[[trimesh.Trimesh], object]] = {
        "full-image": lambda m: _full_image(m, idx, sphere),
        "serial": lambda m: render_views(m, sphere, indices=idx),
        "serial-1t": lambda m: list(iter_views(m, sphere, indices=idx, nthreads=1)),
        "threads-2": lambda m: render_views(m, sphere, indices=idx, n_jobs=2, backend="threads"),
        "processes-2": lambda m: render_views(m, sphere, indices=idx, n_jobs=2, backend="processes"),
    }
    print(f"{len(idx)} views per run at 640x480, median of {args.repeat} runs (views/s)")
    header = f"{'mesh':16s} {'faces':>6s} {'pts/view':>8s} " + " ".join(f"{s:>12s}" for s in strategies)
    print(header)
    print("-" * len(header))
    best_rates: list[float] = []
    for name, mesh in meshes.items():
        rates: dict[str, list[float]] = {s: [] for s in strategies}
        for _ in range(args.repeat):
            for s, fn in strategies.items():  # side by side within each repeat
                rates[s].append(len(idx) / elapsed(fn, mesh))
        pts = np.mean([len(v.points) for v in render_views(mesh, sphere, indices=idx)])
        med = {s: statistics.median(r) for s, r in rates.items()}
        best_rates.append(max(med["serial"], med["threads-2"]))
        print(f"{name:16s} {len(mesh.faces):6d} {pts:8.0f} " + " ".join(f"{med[s]:12.1f}" for s in strategies))
    rate = min(best_rates)
    total = 17 * n_all / rate
    print(
        f"\n17 objects x {n_all} views at the slowest mesh's best rate ({rate:.0f} views/s): "
        f"{total / 60:.1f} min (target < 15 min)"
    )


if __name__ == "__main__":
    main()
