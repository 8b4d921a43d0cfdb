"""``thor scenes``: synthetic cluttered scenes with ground truth (:mod:`thor.synthetic.scenes`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from thor._extras import check_extra
from thor._outputs import check_output_path
from thor.cli.common import mesh_source, print_json
from thor.cli.options import add_command, add_mesh_source, positive_float, positive_int, seed

__all__ = ["cmd_scenes", "register"]


def cmd_scenes(args: argparse.Namespace) -> int:
    check_extra("train", "thor scenes")
    from thor.synthetic.meshes import load_mesh_set  # trimesh, Open3D
    from thor.synthetic.procedural import default_objects
    from thor.synthetic.scenes import SceneParams, generate_scenes

    source = mesh_source(args)
    check_output_path(args.output, "scene folder", inputs=[source])
    # An explicit --objects is done as asked or refused; the default adapts to small mesh sets.
    region = tuple(args.region)
    SceneParams(region_m=region)  # a region off the table fails before the meshes load
    meshes = dict(default_objects()) if source is None else dict(load_mesh_set(source))
    objects = tuple(args.objects) if args.objects is not None else (min(4, len(meshes)), min(6, len(meshes)))
    params = SceneParams(n_objects=objects, region_m=region)
    paths = generate_scenes(meshes, args.output, n=args.n, seed=args.seed, params=params, overwrite=args.overwrite)
    if args.json:
        print_json([str(p) for p in paths])
    else:
        print(f"{len(paths)} frames ({args.n} scenes x {len(params.cameras)} cameras) written to {args.output}")
    return 0


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``scenes`` to the subcommands."""
    p = add_command(
        sub,
        "scenes",
        help="generate synthetic cluttered scenes with ground truth",
        description="Place meshes in stable poses on a table, render depth and instance labels from a "
        "lower (0.45 m) and an upper (0.80 m) camera with sensor noise, and write them with "
        "per-instance visible fraction and occlusion level (thor.scenes format).",
    )
    add_mesh_source(p)
    p.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    p.add_argument("-n", type=positive_int, default=10, help="number of scenes")
    p.add_argument("--seed", type=seed, default=0, help="random seed (scene i depends only on seed and i)")
    p.add_argument(
        "--objects",
        type=positive_int,
        nargs=2,
        default=None,
        metavar=("MIN", "MAX"),
        help="objects per scene, at most one per class [4 6, capped at the number of classes]",
    )
    p.add_argument(
        "--region", type=positive_float, nargs=2, default=(0.9, 0.6), metavar=("W", "D"), help="table region (m)"
    )
    p.add_argument(
        "--overwrite", action="store_true", help="replace an existing folder of thor-scene frames at --output"
    )
    p.add_argument("--json", action="store_true", help="print the written frame paths as JSON")
    p.set_defaults(handler=cmd_scenes)
