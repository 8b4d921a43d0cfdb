"""The argument parser of ``thor``: subcommands, their options with units, checked types."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from thor.cli.commands import (
    cmd_build_library,
    cmd_calibrate,
    cmd_demo,
    cmd_describe,
    cmd_evaluate,
    cmd_inspect,
    cmd_recognize,
    cmd_scenes,
    cmd_segment,
)
from thor.cli.serve import cmd_serve

__all__ = ["build_parser"]


# --------------------------------------------------------------------------- parser
def _checked(convert: Callable[[str], Any], ok: Callable[[Any], bool], what: str) -> Callable[[str], Any]:
    """An argparse ``type``: ``convert`` the text, then require ``ok`` (``what`` says how)."""

    def parse(text: str) -> Any:
        try:
            v = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{text!r} is not {'an integer' if convert is int else 'a number'}"
            ) from None
        if not ok(v):
            raise argparse.ArgumentTypeError(f"{v} must be {what}")
        return v

    return parse


_positive_int = _checked(int, lambda v: v >= 1, ">= 1")
_positive_float = _checked(float, lambda v: bool(np.isfinite(v) and v > 0), "a positive number")
_probability = _checked(float, lambda v: 0 <= v <= 1, "a probability in [0, 1]")
_seed = _checked(int, lambda v: 0 <= v < 2**63, "a seed in [0, 2^63)")
_non_negative_int = _checked(int, lambda v: v >= 0, ">= 0")
_coverage = _checked(float, lambda v: 0 < v <= 1, "a fraction in (0, 1]")


def _novelty_threshold(text: str) -> float | str:
    """``--max-novelty``: a novelty in [0, 1], or ``calibrated`` (the library's stored threshold)."""
    if text == "calibrated":
        return text
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text[:40]!r} is not a number in [0, 1] or 'calibrated'") from None
    if not 0 <= v <= 1:
        raise argparse.ArgumentTypeError(f"{v} must be a novelty in [0, 1] or 'calibrated'")
    return v


def _layer_sizes(text: str) -> tuple[int, ...]:
    """``--hidden``: comma-separated positive layer sizes, e.g. ``512,256``."""
    parts = text.split(",")
    if not all(p.strip().isdigit() and 1 <= int(p) <= 100_000 for p in parts):
        raise argparse.ArgumentTypeError(
            f"{text[:40]!r} is not a list of layer sizes: give comma-separated integers in 1..100000, e.g. 512,256"
        )
    return tuple(int(p) for p in parts)


def _scheduler(text: str) -> str:
    """``--scheduler``: ``local:N`` or a Dask scheduler address (see :func:`thor.parallel.cluster.parse_scheduler`)."""
    from thor.errors import ClusterError
    from thor.parallel.cluster import parse_scheduler

    try:
        parse_scheduler(text)
    except ClusterError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _add_scheduler(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument(
        "--scheduler",
        type=_scheduler,
        default=None,
        metavar="ADDRESS",
        help=f"run {what} on a Dask cluster: local:N (a LocalCluster of N worker processes) or a scheduler "
        "address such as tcp://HOST:8786 (needs the 'cluster' extra on every machine)",
    )


#: What ``describe -o`` can write (the figure is saved by Matplotlib's Agg backend).
FIGURE_SUFFIXES = (".png", ".pdf", ".svg", ".jpg", ".jpeg")


def _figure_path(text: str) -> Path:
    path = Path(text)
    if path.suffix.lower() not in FIGURE_SUFFIXES:
        raise argparse.ArgumentTypeError(
            f"{text[:80]!r} has suffix {path.suffix!r}; a figure is written as {', '.join(FIGURE_SUFFIXES)}"
        )
    return path


def _add_mesh_source(p: argparse.ArgumentParser) -> None:
    """MESHES or --procedural, exactly one (checked by :func:`_mesh_source`)."""
    p.add_argument("meshes", type=Path, nargs="?", help="mesh folder or file (omit with --procedural)")
    p.add_argument("--procedural", action="store_true", help="use the 12 embedded procedural objects")


def _add_recognition_options(p: argparse.ArgumentParser, workers: int) -> None:
    """The options ``recognize`` and ``serve`` share."""
    p.add_argument(
        "--depth-unit",
        type=_positive_float,
        default=None,
        help="metres per raw depth unit (default: 1/depth_scale of the intrinsics JSON, else 0.001: mm)",
    )
    p.add_argument("--background", type=int, nargs="+", default=[0], help="label values that are not objects")
    p.add_argument("--no-heuristics", action="store_true", help="use all three model groups (no face/curvature rules)")
    p.add_argument(
        "--no-size-check", action="store_true", help="keep classes no training view fits in size (see RecognizerParams)"
    )
    p.add_argument("--reject-below", type=_probability, default=None, help="answer 'unknown' below this probability")
    p.add_argument(
        "--max-novelty",
        type=_novelty_threshold,
        default=None,
        help="answer 'unknown' above this novelty (0-1, see RecognizerParams.novelty), or 'calibrated': the "
        "threshold `thor calibrate` stored (keeps 95 %% of known calibration instances)",
    )
    p.add_argument("--top-k", type=_positive_int, default=3, help="(class, probability) pairs per instance")
    p.add_argument("--workers", type=_positive_int, default=workers, help="worker processes over instances")


def _add_segment_options(p: argparse.ArgumentParser) -> None:
    """The segmentation options (``thor segment``, ``recognize`` without ``--labels``,
    ``evaluate --segment``); the rest of :class:`thor.segment.SegmentParams` keeps its defaults."""
    g = p.add_argument_group("segmentation from depth (thor.segment)")
    g.add_argument("--min-pixels", type=_positive_int, default=150, help="smallest instance (pixels)")
    g.add_argument("--max-pixels", type=_positive_int, default=None, help="largest instance (pixels) [no limit]")
    g.add_argument(
        "--plane-threshold", type=_positive_float, default=0.01, help="RANSAC inlier distance to the support plane (m)"
    )
    g.add_argument("--min-height", type=float, default=0.008, help="lowest object point above the plane (m)")
    g.add_argument("--max-height", type=_positive_float, default=0.5, help="highest object point above the plane (m)")
    g.add_argument(
        "--merge",
        action="store_true",
        help="merge segments split by an occluder (recognize/evaluate: only when the union is recognized more "
        "confidently than both parts); off by default: measured neutral with that check, harmful without",
    )
    g.add_argument("--seed", type=_seed, default=0, help="RANSAC random state")


def build_parser() -> argparse.ArgumentParser:
    from thor import __version__

    fmt = argparse.ArgumentDefaultsHelpFormatter
    ap = argparse.ArgumentParser(
        prog="thor",
        description="THOR: topological (TOPS) recognition of occluded objects in cluttered RGB-D frames.",
        epilog="Exit codes: 0 ok, 1 failure (one line on stderr), 2 usage.  Units: metres, degrees, milliseconds.",
    )
    ap.add_argument("--version", action="version", version=f"thor {__version__}")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "-v", "--verbose", action="count", default=0, help="log progress (-v) or details (-vv) to stderr"
    )
    sub = ap.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser(
        "demo",
        parents=[common],
        formatter_class=fmt,
        help="build a library from the embedded objects, recognize synthetic clutter, report",
        description="Build a library from the 12 embedded procedural objects, generate cluttered "
        "scenes (unseen seeds, both camera heights, sensor noise), recognize them with and "
        "without heuristics, print per-class accuracy and timings, write a report folder.",
    )
    p.add_argument(
        "-o", "--output", type=Path, default=Path("thor-demo"), help="output folder (library/, scenes/, report/)"
    )
    p.add_argument("--quick", action="store_true", help="coarse library and few scenes: under a minute")
    p.add_argument("--seeds", type=_positive_int, default=None, help="scene seeds (folds) [3; --quick 2]")
    p.add_argument(
        "--scenes", type=_positive_int, default=None, help="scenes per seed, each seen by 2 cameras [8; --quick 2]"
    )
    p.add_argument("--workers", type=_positive_int, default=2, help="worker processes (library build and recognition)")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser(
        "build-library",
        parents=[common],
        formatter_class=fmt,
        help="render training views of meshes and train the classifier library",
        description="Render views of every mesh (OBJ/PLY/STL/GLB in metres; class = file or folder "
        "name), compute TOPS descriptors and train one classifier per view group and slice "
        "count.  The library folder appears atomically and is verified on load.",
    )
    _add_mesh_source(p)
    p.add_argument("-o", "--output", type=Path, required=True, help="library folder to create")
    p.add_argument("--view-step", type=_positive_float, default=5.0, help="view-sphere step (degrees; the paper's 5)")
    p.add_argument(
        "--paper",
        action="store_true",
        help="training views as the paper makes them (ideal depth, one distance, 4 mm voxels, no outlier "
        "removal) instead of through the sensor model and the test-time preprocessing",
    )
    p.add_argument(
        "--occluded-copies",
        type=_non_negative_int,
        default=None,
        help="occluded copies of every training view (an occluder edge at a random angle keeping 40-90 %% of "
        "the view, boundary-flagged) [TrainsetConfig's default; 0 with --paper]",
    )
    p.add_argument("--classifier", choices=["mlp", "svm"], default="mlp", help="classifier kind")
    p.add_argument(
        "--hidden", type=_layer_sizes, default=None, help="MLP hidden layer sizes, comma separated [512,256,128,64]"
    )
    p.add_argument("--epochs", type=_positive_int, default=40, help="MLP maximum epochs")
    p.add_argument("--jobs", type=_positive_int, default=2, help="local worker processes for rendering and training")
    p.add_argument(
        "--cache",
        "--cache-dir",
        type=Path,
        default=None,
        help="per-object sample cache (resumes interrupted builds; with a remote --scheduler, a path every worker "
        "can read)",
    )
    _add_scheduler(p, "the rendering and training tasks (the library is the same file for file)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing thor library at --output")
    p.add_argument("--json", action="store_true", help="print the build report as JSON")
    p.set_defaults(func=cmd_build_library)

    p = sub.add_parser(
        "inspect",
        parents=[common],
        formatter_class=fmt,
        help="show a library's classes, parameters and per-model metrics",
        description="Verify and load a library; print its classes, TOPS parameters, training "
        "configuration and held-out accuracy per model.",
    )
    p.add_argument("library", type=Path, help="library folder")
    p.add_argument("--json", action="store_true", help="print as JSON")
    p.set_defaults(func=cmd_inspect)

    p = sub.add_parser(
        "recognize",
        parents=[common],
        formatter_class=fmt,
        help="recognize the instances of RGB-D frames (JSON to stdout)",
        description="Recognize every instance of one frame, of several (repeat --depth/--labels), or of "
        "every frame of a dataset folder (--folder).  Prints JSON: per instance status, label, "
        "probability, top-k, groups, slice count, per-stage times (ms); per frame the total.  One frame: "
        "one JSON document; several: one JSON line per frame, with its 'frame' (depth path or frame id).",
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
    p.add_argument("--kind", choices=["auto", "uwis", "ocid", "ycbv", "thor"], default="auto", help="--folder layout")
    _add_recognition_options(p, workers=1)
    _add_segment_options(p)
    p.add_argument("--overlay", type=Path, default=None, help="write a PNG with the labels drawn on the image")
    p.set_defaults(func=cmd_recognize)

    p = sub.add_parser(
        "segment",
        parents=[common],
        formatter_class=fmt,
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
    p.add_argument(
        "--depth-unit",
        type=_positive_float,
        default=None,
        help="metres per raw depth unit (default: 1/depth_scale of the intrinsics JSON, else 0.001: mm)",
    )
    _add_segment_options(p)
    p.add_argument("--json", action="store_true", help="print the plane, merges and timings as JSON")
    p.set_defaults(func=cmd_segment)

    p = sub.add_parser(
        "serve",
        parents=[common],
        formatter_class=fmt,
        help="keep a library and warm workers; answer JSON-line requests on stdin",
        description="Load a library and start the workers once, then read one JSON request per line on "
        'stdin ({"depth": ..., "labels": ..., "intrinsics": ...} or {"folder": ...}; see thor.cli.serve) '
        "and write one JSON result per frame per line on stdout (thor recognize's JSON with 'id' and "
        "'frame').  A bad request gets a one-line {\"error\": ...} result; end of input ends the server.",
    )
    p.add_argument("library", type=Path, help="library folder")
    p.add_argument(
        "--intrinsics",
        type=Path,
        default=None,
        help="camera file (JSON or ROS CameraInfo YAML) for requests naming none",
    )
    _add_recognition_options(p, workers=2)
    p.set_defaults(func=cmd_serve)

    p = sub.add_parser(
        "evaluate",
        parents=[common],
        formatter_class=fmt,
        help="evaluate a library on a dataset; write a report",
        description="Recognize every frame of a dataset (UW-IS Occluded, OCID, YCB-Video or thor scenes; see "
        "thor.datasets) and report mean per-class accuracy with breakdowns by every "
        "attribute, mean ± std over folds, a confusion matrix, per-instance CSV.  Failed "
        "instances count as wrong.",
    )
    p.add_argument("library", type=Path, help="library folder")
    p.add_argument("dataset", type=Path, help="dataset folder")
    p.add_argument("--kind", choices=["auto", "uwis", "ocid", "ycbv", "thor"], default="auto", help="dataset layout")
    p.add_argument("--class-map", type=Path, default=None, help="OCID class map CSV (sequence,label,class)")
    p.add_argument("-o", "--output", type=Path, default=Path("thor-evaluation"), help="report folder")
    p.add_argument("--fold-by", default=None, help="frame attribute whose values are folds for mean ± std (e.g. seed)")
    p.add_argument("--no-heuristics", action="store_true", help="use all three model groups")
    p.add_argument(
        "--no-size-check", action="store_true", help="keep classes no training view fits in size (see RecognizerParams)"
    )
    p.add_argument("--both", action="store_true", help="run with and without heuristics (report: with)")
    p.add_argument(
        "--segment",
        action="store_true",
        help="segment each frame from its depth instead of using its masks; score instances by the segment "
        "matching them (IoU >= 0.5) and write the segmentation report (segmentation.csv/.json)",
    )
    _add_segment_options(p)
    p.add_argument(
        "--open-set",
        action="store_true",
        help="keep ground truth of classes the library does not know (unknowns: right when answered 'unknown'); "
        "report accept/reject counts and a confusion matrix with an 'unknown' row (openset.json); the accuracy "
        "report covers the known instances",
    )
    p.add_argument(
        "--max-novelty",
        type=_novelty_threshold,
        default=None,
        help="with --open-set: answer 'unknown' above this novelty (0-1, see RecognizerParams.max_novelty), or "
        "'calibrated': the threshold `thor calibrate` stored in the library",
    )
    p.add_argument(
        "--reject-below",
        type=_probability,
        default=None,
        help="with --open-set: answer 'unknown' below this probability (0-1)",
    )
    p.add_argument("--limit", type=_positive_int, default=None, help="only the first N frames")
    p.add_argument("--workers", type=_positive_int, default=2, help="worker processes over instances")
    _add_scheduler(p, "the frames (the records are the same as a local run's)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser(
        "calibrate",
        parents=[common],
        formatter_class=fmt,
        help="calibrate a library on held-out scenes (temperatures, open-set thresholds)",
        description="Render held-out scenes of the library's own meshes (seeds never used for testing), fit the "
        "temperature scaling of the model groups and the novelty thresholds that keep --coverage of the known "
        "instances, and store them in the library's manifest (thor.library.calibration).  Prints the ECE (15 "
        "bins) before and after, the temperatures and the thresholds; writes a reliability diagram.",
    )
    p.add_argument("library", type=Path, help="library folder (rewritten in place, atomically)")
    p.add_argument(
        "--meshes",
        type=Path,
        default=None,
        help="mesh folder or file of the library's classes [the embedded procedural objects]",
    )
    p.add_argument("--scenes", type=_positive_int, default=12, help="scenes per seed (each seen by both cameras)")
    p.add_argument(
        "--seed", type=_seed, nargs="+", default=[9000, 9001], help="scene seeds (never those of a test set)"
    )
    p.add_argument("--per-group", action="store_true", help="one temperature per model group (default: shared)")
    p.add_argument("--coverage", type=_coverage, default=0.95, help="fraction of known instances the thresholds accept")
    p.add_argument(
        "--figure",
        type=_figure_path,
        default=None,
        help="reliability diagram before/after [<library>-reliability.png beside the library; needs matplotlib]",
    )
    p.add_argument("--json", action="store_true", help="print the stored calibration as JSON")
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser(
        "scenes",
        parents=[common],
        formatter_class=fmt,
        help="generate synthetic cluttered scenes with ground truth",
        description="Place meshes in stable poses on a table, render depth and instance labels from a "
        "lower (0.45 m) and an upper (0.80 m) camera with sensor noise, and write them with "
        "per-instance visible fraction and occlusion level (thor.scenes format).",
    )
    _add_mesh_source(p)
    p.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    p.add_argument("-n", type=_positive_int, default=10, help="number of scenes")
    p.add_argument("--seed", type=_seed, default=0, help="random seed (scene i depends only on seed and i)")
    p.add_argument(
        "--objects",
        type=_positive_int,
        nargs=2,
        default=None,
        metavar=("MIN", "MAX"),
        help="objects per scene, at most one per class [4 6, capped at the number of classes]",
    )
    p.add_argument(
        "--region", type=_positive_float, nargs=2, default=(0.9, 0.6), metavar=("W", "D"), help="table region (m)"
    )
    p.add_argument(
        "--overwrite", action="store_true", help="replace an existing folder of thor-scene frames at --output"
    )
    p.add_argument("--json", action="store_true", help="print the written frame paths as JSON")
    p.set_defaults(func=cmd_scenes)

    p = sub.add_parser(
        "describe",
        parents=[common],
        formatter_class=fmt,
        help="TOPS descriptor of a point cloud, with a figure",
        description="View-normalize an object's point cloud (camera frame) and compute its TOPS "
        "descriptor; write a figure of the slices, their persistence diagrams and images.",
    )
    p.add_argument("cloud", type=Path, help="point cloud: .npy, .txt/.xyz/.csv (x y z), .ply or .pcd")
    p.add_argument("-o", "--output", type=_figure_path, default=None, help="figure PNG [<cloud>_tops.png]")
    p.add_argument("--unit", type=_positive_float, default=1.0, help="metres per cloud unit (0.001 for mm)")
    p.add_argument("--voxel", type=float, default=0.003, help="voxel grid before scaling (m; 0: none)")
    p.add_argument("--library", type=Path, default=None, help="take the TOPS parameters from this library")
    p.add_argument("--save-vector", type=Path, default=None, help="save the descriptor as .npy")
    p.add_argument("--json", action="store_true", help="print the summary and diagrams as JSON")
    p.set_defaults(func=cmd_describe)
    return ap
