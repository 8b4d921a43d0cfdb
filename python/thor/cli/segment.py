"""``thor segment``: a depth frame's tabletop instances as a label PNG (:mod:`thor.segment`)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image

from thor._io import atomic_write
from thor._outputs import check_output_path
from thor.cli.common import print_json, segment_params
from thor.cli.options import add_command, add_depth_unit, add_segment_options
from thor.cli.serve import depth_job, read_intrinsics
from thor.errors import CommandError, UsageError

__all__ = ["cmd_segment", "register"]


def cmd_segment(args: argparse.Namespace) -> int:
    from thor.segment import segment_depth  # SciPy

    if args.output.suffix.lower() != ".png":
        raise UsageError(f"-o {args.output}: the label image is written as a 16-bit PNG; give a .png path")
    inputs = [args.depth, args.intrinsics, args.rgb]
    check_output_path(args.output, "label image", kind="file", inputs=inputs, others={"overlay": args.overlay})
    if args.overlay is not None:
        check_output_path(args.overlay, "overlay", kind="file", inputs=inputs)
    intr, stated = read_intrinsics(args.intrinsics)
    depth_unit = args.depth_unit if args.depth_unit is not None else (0.001 if stated is None else stated)
    job = depth_job(args.depth, args.rgb, intr, str(args.intrinsics), depth_unit)
    seg = segment_depth(job.depth, intr, segment_params(args, depth_unit))
    if seg.n_instances > np.iinfo(np.uint16).max:
        raise CommandError(f"depth image {args.depth}: {seg.n_instances} segments do not fit a 16-bit label PNG")
    labels16 = seg.labels.astype(np.uint16)
    atomic_write(args.output, lambda tmp: Image.fromarray(labels16).save(tmp, format="PNG"))
    if args.overlay is not None:
        from thor.figures import depth_to_rgb, overlay_labels  # thor.recognize: scikit-learn
        from thor.recognize import InstanceRecognition

        base = job.rgb if job.rgb is not None else depth_to_rgb(job.depth)
        marks = [InstanceRecognition(i, "ok", label=f"segment {i}") for i in range(1, seg.n_instances + 1)]
        arr = overlay_labels(base, seg.labels, marks)
        atomic_write(args.overlay, lambda tmp: Image.fromarray(arr).save(tmp, format="PNG"))
    doc = {"depth": str(args.depth), "labels": str(args.output), **seg.to_dict()}
    if args.json:
        print_json(doc)
        return 0
    merged = "; ".join(f"{list(m.parts)} -> {m.into} (behind {m.occluder})" for m in seg.merges)
    print(
        f"{args.depth}: {seg.n_instances} instances written to {args.output} in {sum(seg.timings_ms.values()):.1f} ms; "
        f"plane {', '.join(f'{c:.3f}' for c in seg.plane.coefficients())} (camera {seg.plane.offset:.3f} m above it)"
        + (f"; merged {merged}" if merged else "")
    )
    return 0


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``segment`` to the subcommands."""
    p = add_command(
        sub,
        "segment",
        help="segment a depth frame into tabletop object instances (label PNG)",
        description="Find the support plane (RANSAC), keep what stands on it, cluster it into instances on "
        "the image grid (depth jumps and concave creases separate objects), optionally merge parts of one object "
        "split by an occluder, and write the instance label image (uint16 PNG, 0 = background).  No learned model.",
    )
    p.add_argument("--depth", type=Path, required=True, help="depth image (PNG uint16 or .npy), raw units")
    p.add_argument("--intrinsics", type=Path, required=True, help="camera file (as for thor recognize)")
    p.add_argument("-o", "--output", type=Path, required=True, help="label image to write (.png)")
    p.add_argument("--rgb", type=Path, default=None, help="colour image for --overlay (default: the depth in grey)")
    p.add_argument("--overlay", type=Path, default=None, help="write a PNG with the segments drawn on the image")
    add_depth_unit(p)
    add_segment_options(p)
    p.add_argument("--json", action="store_true", help="print the plane, merges and timings as JSON")
    p.set_defaults(handler=cmd_segment)
