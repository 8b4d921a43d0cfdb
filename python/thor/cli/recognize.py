"""``thor recognize``: the instances of one frame, several, or a dataset folder, as JSON."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from thor._outputs import check_output_path
from thor.cli.common import json_text, load_library, log, recognizer_params, segment_params
from thor.cli.options import DATASET_LAYOUTS, add_command, add_recognition_options, add_segment_options
from thor.cli.recording import add_recording_options, cmd_recognize_recording, refuse_without_bag
from thor.cli.serve import (
    depth_job,
    file_job,
    folder_jobs,
    read_intrinsics,
    recognize_job,
    result_doc,
    segmented_job,
)
from thor.errors import CommandError, UsageError

__all__ = ["cmd_recognize", "register"]


def _recognize_jobs(args: argparse.Namespace, lib: Any) -> list[Any]:
    """The frames of ``thor recognize``: ``--folder``, or the ``--depth/--labels`` pairs."""
    if args.folder is not None:
        if args.depth or args.labels or args.rgb or args.intrinsics is not None:
            raise UsageError(
                "--folder reads each frame's own images and camera; do not add --depth/--labels/--rgb/--intrinsics"
            )
        if not args.folder.is_dir():
            raise CommandError(f"folder {args.folder}: no such folder")
        return list(folder_jobs(args.folder, args.kind))
    if args.labels and len(args.depth) != len(args.labels):
        raise UsageError(
            f"{len(args.depth)} --depth but {len(args.labels)} --labels; give them in pairs, or no --labels "
            "to segment the depth first"
        )
    if not args.depth:
        raise UsageError("give --depth (with --labels, or without to segment it first), or --folder")
    if args.rgb and len(args.rgb) != len(args.depth):
        raise UsageError(f"{len(args.rgb)} --rgb for {len(args.depth)} frames; give one per frame or none")
    if args.intrinsics is None:
        raise UsageError("--intrinsics is required with --depth/--labels")
    intr, stated = read_intrinsics(args.intrinsics)
    depth_unit = args.depth_unit
    if depth_unit is None:  # a camera file that states its depth scale is believed
        depth_unit = 0.001 if stated is None else stated
    log.info("depth unit %g m per raw unit", depth_unit)
    rgbs = args.rgb or [None] * len(args.depth)
    if not args.labels:  # segmented from depth (thor.segment): the label image is made per frame
        return [depth_job(d, c, intr, str(args.intrinsics), depth_unit) for d, c in zip(args.depth, rgbs, strict=True)]
    return [
        file_job(d, lab, c, intr, str(args.intrinsics), depth_unit, args.background)
        for d, lab, c in zip(args.depth, args.labels, rgbs, strict=True)
    ]


def cmd_recognize(args: argparse.Namespace) -> int:
    from thor.recognize import Recognizer  # scikit-learn

    if args.bag is not None:  # a robot recording (thor.cli.recording)
        return cmd_recognize_recording(args)
    refuse_without_bag(args)
    if args.overlay is not None:
        inputs = [args.library, args.folder, args.intrinsics, *args.depth, *args.labels, *args.rgb]
        check_output_path(args.overlay, "overlay", kind="file", inputs=inputs)
    lib = load_library(args.library)
    jobs = _recognize_jobs(args, lib)
    if args.overlay is not None and len(jobs) != 1:
        raise UsageError(f"--overlay draws one frame; {len(jobs)} frames were given")
    params = recognizer_params(args)
    with Recognizer(lib, params) as rec:
        for job in jobs:
            if job.labels is None:
                job, out = segmented_job(rec, job, segment_params(args, job.depth_unit))
                result, doc = out["result"], out["doc"]
            else:
                result = recognize_job(rec, job)
                doc = result_doc(result, job.frame)
            if len(jobs) == 1:  # one frame: one JSON document, as before
                doc.pop("frame", None)
                sys.stdout.write(json_text(doc, indent=1) + "\n")
            else:  # several: JSON Lines, one frame per line, as soon as each is done
                sys.stdout.write(json_text({"frame": job.frame, **doc}) + "\n")
                sys.stdout.flush()
    if args.overlay is not None:
        from thor.figures import depth_to_rgb, save_overlay  # thor.recognize: scikit-learn

        base = job.rgb if job.rgb is not None else depth_to_rgb(job.depth)
        save_overlay(base, job.labels, result, args.overlay)
        log.info("overlay written to %s", args.overlay)
    return 0


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``recognize`` to the subcommands."""
    p = add_command(
        sub,
        "recognize",
        help="recognize the instances of RGB-D frames (JSON to stdout)",
        description="Recognize every instance of one frame, of several (repeat --depth/--labels), or of "
        "every frame of a dataset folder (--folder) or of a robot recording (--bag).  Prints JSON: per "
        "instance status, label, probability, top-k, groups, slice count, per-stage times (ms); per frame "
        "the total.  One frame: one JSON document; several: one JSON line per frame, with its 'frame' "
        "(depth path, frame id, or a recording's header stamp).",
    )
    p.add_argument("library", type=Path, help="library folder")
    p.add_argument(
        "--depth",
        type=Path,
        action="append",
        default=[],
        help="depth image (PNG uint16 or .npy), raw units (see --depth-unit); repeat for several frames",
    )
    p.add_argument(
        "--labels",
        type=Path,
        action="append",
        default=[],
        help="instance label image (PNG or .npy), same size as depth; one per --depth, or none: the "
        "depth is segmented first (thor segment)",
    )
    p.add_argument(
        "--intrinsics",
        type=Path,
        default=None,
        help="camera file: JSON with fx, fy, cx, cy (pixels), width, height, Open3D's JSON, or a ROS "
        "CameraInfo YAML (K, width, height); required with --depth",
    )
    p.add_argument(
        "--rgb", type=Path, action="append", default=[], help="colour image, same size (one per --depth, or none)"
    )
    p.add_argument(
        "--folder", type=Path, default=None, help="recognize every frame of this dataset folder (see thor evaluate)"
    )
    p.add_argument("--kind", choices=DATASET_LAYOUTS, default="auto", help="--folder layout")
    add_recognition_options(p, workers=None)
    add_segment_options(p)
    p.add_argument("--overlay", type=Path, default=None, help="write a PNG with the labels drawn on the image")
    add_recording_options(p, evaluate=False)
    p.set_defaults(handler=cmd_recognize)
