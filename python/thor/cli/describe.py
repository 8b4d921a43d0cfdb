"""``thor describe``: the TOPS descriptor of one point cloud, with its figure."""

from __future__ import annotations

import argparse
import io
from pathlib import Path
from typing import Any

import numpy as np

from thor._extras import check_extra
from thor._io import atomic_write_bytes
from thor._outputs import check_output_path
from thor.cli.common import load_library, print_json, read_cloud
from thor.cli.options import add_command, figure_path, positive_float
from thor.params import TopsParams
from thor.preprocess import PreprocessParams

__all__ = ["cmd_describe", "register"]


def cmd_describe(args: argparse.Namespace) -> int:
    check_extra("report", "thor describe (the TOPS figure)")
    from thor.descriptor import diagrams, tops_descriptor  # SciPy
    from thor.figures import save_describe_figure  # matplotlib
    from thor.frames import InstanceResult, ObjectCloud, process_instance

    out = args.output if args.output is not None else Path(f"{args.cloud.stem}_tops.png")
    vector = args.save_vector
    if vector is not None and not str(vector).endswith(".npy"):
        vector = Path(f"{vector}.npy")  # the name numpy.save writes
    inputs = [args.cloud, args.library]
    check_output_path(out, "figure", kind="file", inputs=inputs, others={"descriptor file": vector})
    if vector is not None:
        check_output_path(vector, "descriptor file", kind="file", inputs=inputs)
    params = load_library(args.library).params_ if args.library is not None else TopsParams()
    pts = read_cloud(args.cloud) * args.unit
    pre = PreprocessParams(
        voxel_size=args.voxel if args.voxel > 0 else None,
        outlier_radius=None,
        outlier_min_neighbours=1,
        sigma_s=params.sigma_s,
    )
    # the instance-view chain recognition uses, on a cloud without a frame
    res = process_instance(InstanceResult(0, cloud=ObjectCloud.from_points(pts)), pre, name=str(args.cloud))
    if res.view is None:
        assert res.error is not None  # a result without a view carries its error
        raise res.error
    view = res.view
    dgms = diagrams(view.points, params)
    vec = tops_descriptor(view.points, params)
    save_describe_figure(view, out, params, title=f"TOPS of {args.cloud.name}", normalized=True)
    if vector is not None:
        buf = io.BytesIO()
        np.save(buf, vec)
        atomic_write_bytes(vector, buf.getvalue())
    doc: dict[str, Any] = {
        "cloud": str(args.cloud),
        "n_points": int(pts.shape[0]),
        "n_points_after_voxel": int(view.points.shape[0]),
        "extents_scaled": [float(e) for e in view.extents],
        "n_slices": len(dgms),
        "pairs_per_slice": [int(d.shape[0]) for d in dgms],
        "descriptor_length": int(vec.shape[0]),
        "figure": str(out),
    }
    if args.json:
        doc["diagrams"] = [d.tolist() for d in dgms]
        print_json(doc)
        return 0
    e = doc["extents_scaled"]
    print(
        f"{args.cloud}: {doc['n_points']} points, {doc['n_points_after_voxel']} after the voxel grid; "
        f"normalized extents {e[0]:.3f} x {e[1]:.3f} x {e[2]:.3f} (scaled units, sigma_s {params.sigma_s})"
    )
    print(
        f"{doc['n_slices']} slices of {params.sigma1} (scaled units); persistence pairs per slice: "
        f"{doc['pairs_per_slice']}; descriptor {doc['descriptor_length']} values"
    )
    print(f"figure: {out}")
    return 0


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``describe`` to the subcommands."""
    p = add_command(
        sub,
        "describe",
        help="TOPS descriptor of a point cloud, with a figure",
        description="View-normalize an object's point cloud (camera frame) and compute its TOPS "
        "descriptor; write a figure of the slices, their persistence diagrams and images.",
    )
    p.add_argument("cloud", type=Path, help="point cloud: .npy, .txt/.xyz/.csv (x y z), .ply or .pcd")
    p.add_argument("-o", "--output", type=figure_path, default=None, help="figure PNG [<cloud>_tops.png]")
    p.add_argument("--unit", type=positive_float, default=1.0, help="metres per cloud unit (0.001 for mm)")
    p.add_argument("--voxel", type=float, default=0.003, help="voxel grid before scaling (m; 0: none)")
    p.add_argument("--library", type=Path, default=None, help="take the TOPS parameters from this library")
    p.add_argument("--save-vector", type=Path, default=None, help="save the descriptor as .npy")
    p.add_argument("--json", action="store_true", help="print the summary and diagrams as JSON")
    p.set_defaults(handler=cmd_describe)
