"""Benchmark: a 1280x720 RGB-D frame with 6 YCB objects -> 6 view-normalized clouds.

The frame is ray-cast once with Open3D (UW-IS intrinsics, objects at 0.6-0.9 m in
front of a background wall, overlapping so that some are occluded); then every stage is
timed side by side in one run, repeated ``--repeat`` times, and the table gives the
median and p95 per stage.  Run on one core:

    OMP_NUM_THREADS=1 taskset -c 0 python benches/bench_frames.py

Targets (issue 3): frame <= 30 ms excluding radius outlier removal (reported separately),
<= 3 ms normalization per 3k-point object.

The two "extract:" rows time the NumPy implementation that the Rust frame kernel replaced
(:func:`thor.testing.oracles.numpy_extract_instances`) and :func:`thor.frames.extract_instances`
back to back on the same frame in every repeat (their order alternating), after checking
once that both give the same clouds bit for bit.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np
import open3d as o3d
from numpy.typing import NDArray

from _common import YCB, median_p95, timed
from thor.datasets import UWIS_INTRINSICS
from thor.frames import FrameParams, InstanceResult, extract_instances, process_frame
from thor.normalize import normalize_view
from thor.preprocess import REAL_SENSOR, PreprocessParams, preprocess_cloud, remove_radius_outliers
from thor.testing.oracles import numpy_extract_instances

OBJECTS = ("mustard_bottle", "cracker_box", "mug", "power_drill", "bleach_cleanser", "banana")


def render_frame(ycb: Path, seed: int = 0) -> tuple[NDArray[np.uint16], NDArray[np.uint16]]:
    """Ray-cast depth (uint16 mm) and labels (1..6, 0 = wall) for 6 YCB objects."""
    rng = np.random.default_rng(seed)
    scene = o3d.t.geometry.RaycastingScene()
    ids = []
    xs = [-0.16, 0.0, 0.16]
    for k, name in enumerate(OBJECTS):
        mesh = o3d.io.read_triangle_mesh(str(ycb / f"{name}.ply"))
        mesh.translate(-mesh.get_center())
        rot = o3d.geometry.get_rotation_matrix_from_xyz(rng.uniform(-np.pi, np.pi, 3))
        mesh.rotate(rot, center=(0.0, 0.0, 0.0))
        row, col = divmod(k, 3)
        mesh.translate((xs[col] + rng.uniform(-0.02, 0.02), -0.08 + 0.16 * row, 0.65 + 0.1 * row))
        ids.append(scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh)))
    wall = o3d.geometry.TriangleMesh.create_box(3.0, 3.0, 0.01).translate((-1.5, -1.5, 1.2))
    wall_id = scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(wall))
    cam = UWIS_INTRINSICS
    rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
        o3d.core.Tensor(cam.matrix), o3d.core.Tensor(np.eye(4)), cam.width, cam.height
    )
    hit = scene.cast_rays(rays)
    t = hit["t_hit"].numpy()
    direction_z = rays.numpy()[..., 5]
    depth = np.where(np.isfinite(t), t * direction_z, 0.0)
    geom = hit["geometry_ids"].numpy().astype(np.int64)
    lut = {gid: k + 1 for k, gid in enumerate(ids)}
    lut[wall_id] = 0
    labels = np.zeros(geom.shape, dtype=np.uint16)
    for gid, lab in lut.items():  # one vectorized compare per object
        labels[geom == gid] = lab
    return np.round(depth * 1000.0).astype(np.uint16), labels


def same_clouds(got: dict[int, InstanceResult], want: dict[int, InstanceResult]) -> None:
    """Exit if the two extractions differ in any instance, point bit, flag or pixel."""
    ok = list(got) == list(want)
    for inst in want if ok else []:
        g, w = got[inst].cloud, want[inst].cloud
        ok = ok and (g is None) == (w is None)
        if ok and g is not None and w is not None:
            ok = (
                g.points.tobytes() == w.points.tobytes()
                and np.array_equal(g.boundary, w.boundary)
                and np.array_equal(g.pixels, w.pixels)
            )
    if not ok:
        raise SystemExit("bench_frames: the Rust kernel and the NumPy oracle disagree on this frame")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ycb", type=Path, default=Path(os.environ.get("THOR_YCB", YCB)))
    parser.add_argument("--repeat", type=int, default=50)
    args = parser.parse_args()

    depth, labels = render_frame(args.ycb)
    params = FrameParams(depth_unit=0.001, depth_range=(0.26, 2.5))
    no_outliers = PreprocessParams(
        voxel_size=REAL_SENSOR.voxel_size,
        outlier_radius=None,
        outlier_min_neighbours=1,
        sigma_s=REAL_SENSOR.sigma_s,
    )
    assert REAL_SENSOR.outlier_radius is not None
    rows: dict[str, list[float]] = {
        k: []
        for k in (
            "extract (back-projection + boundary)",
            "extract: NumPy oracle (thor.testing.oracles)",
            "extract: Rust kernel (thor.frames)",
            "voxel 3 mm + scale",
            "normalize (6 objects)",
            "frame total, no outlier removal",
            "normalize (6 objects), pca='points'",
            "frame total, no outlier removal, pca='points'",
            "radius outlier removal (6 objects)",
            "normalize per 3k-point object",
            "normalize per 3k-point object, pca='points'",
            "process_frame() API, no outlier removal",
            "process_frame() API, REAL_SENSOR",
        )
    }
    rng = np.random.default_rng(1)
    counts: list[tuple[int, int, int, int]] = []
    same_clouds(
        extract_instances(depth, labels, UWIS_INTRINSICS, params=params),
        numpy_extract_instances(depth, labels, UWIS_INTRINSICS, params=params),
    )
    for rep in range(args.repeat + 3):
        t_ext, res = timed(extract_instances, depth, labels, UWIS_INTRINSICS, params=params)
        clouds = [r.cloud for r in res.values() if r.cloud is not None]
        t_vox, pre = timed(lambda clouds=clouds: [preprocess_cloud(c.points, no_outliers, c.boundary) for c in clouds])
        t_norm, views = timed(lambda pre=pre: [normalize_view(p.points, boundary=p.boundary) for p in pre])
        t_norm_pts, _ = timed(
            lambda pre=pre: [normalize_view(p.points, boundary=p.boundary, pca="points") for p in pre]
        )
        t_ror, _ = timed(
            lambda pre=pre: [
                remove_radius_outliers(
                    p.points / p.sigma_s,
                    REAL_SENSOR.outlier_radius,
                    REAL_SENSOR.outlier_min_neighbours,
                    p.boundary,
                )
                for p in pre
            ]
        )
        # 3k-point objects: 3000 random points of each object's cloud, scaled by σs.
        subsets = [c.points[rng.choice(c.points.shape[0], 3000, replace=False)] * REAL_SENSOR.sigma_s for c in clouds]
        t_3k, _ = timed(lambda subsets=subsets: [normalize_view(s) for s in subsets])
        t_3k_pts, _ = timed(lambda subsets=subsets: [normalize_view(s, pca="points") for s in subsets])
        t_api, api = timed(process_frame, depth, labels, UWIS_INTRINSICS, params=params, preprocess=no_outliers)
        t_api_real, api_real = timed(
            process_frame, depth, labels, UWIS_INTRINSICS, params=params, preprocess=REAL_SENSOR
        )
        assert all(r.ok for r in api.values()) and all(r.ok for r in api_real.values())
        if rep < 3:  # warm-up
            continue
        if not counts:
            counts = [
                (c.instance_id, c.points.shape[0], int(c.boundary.sum()), p.points.shape[0])
                for c, p in zip(clouds, pre, strict=True)
            ]
            assert len(views) == 6, "expected 6 normalized clouds"
        rows["extract (back-projection + boundary)"].append(t_ext)
        pair = [("oracle", numpy_extract_instances), ("rust", extract_instances)]
        for name, fn in pair if rep % 2 else pair[::-1]:  # back to back, alternating order
            t_one, _ = timed(fn, depth, labels, UWIS_INTRINSICS, params=params)
            key = (
                "extract: NumPy oracle (thor.testing.oracles)"
                if name == "oracle"
                else "extract: Rust kernel (thor.frames)"
            )
            rows[key].append(t_one)
        rows["voxel 3 mm + scale"].append(t_vox)
        rows["normalize (6 objects)"].append(t_norm)
        rows["frame total, no outlier removal"].append(t_ext + t_vox + t_norm)
        rows["normalize (6 objects), pca='points'"].append(t_norm_pts)
        rows["frame total, no outlier removal, pca='points'"].append(t_ext + t_vox + t_norm_pts)
        rows["radius outlier removal (6 objects)"].append(t_ror)
        rows["normalize per 3k-point object"].append(t_3k / len(subsets))
        rows["normalize per 3k-point object, pca='points'"].append(t_3k_pts / len(subsets))
        rows["process_frame() API, no outlier removal"].append(t_api)
        rows["process_frame() API, REAL_SENSOR"].append(t_api_real)

    print(
        f"frame {UWIS_INTRINSICS.width}x{UWIS_INTRINSICS.height}, {len(counts)} objects, {args.repeat} runs, "
        f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}, "
        f"cpus={sorted(os.sched_getaffinity(0))}"
    )
    print("objects (id, pixels with depth, boundary pixels, points after 3 mm voxels):")
    for c in counts:
        print(f"  {c}")
    print(f"{'stage':48s} {'median ms':>10s} {'p95 ms':>10s}")
    for name, values in rows.items():
        med, p95 = median_p95(values, 1e3)  # seconds -> ms
        print(f"{name:48s} {med:10.2f} {p95:10.2f}")


if __name__ == "__main__":
    main()
