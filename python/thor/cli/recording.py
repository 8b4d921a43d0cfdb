"""Robot recordings on the command line: ``thor recognize --bag``, ``thor evaluate --bag`` and
``{"bag": ...}`` requests of ``thor serve`` (:mod:`thor.datasets.rosbag`; the ``ros`` extra).

``thor recognize LIB --bag REC --depth-topic T`` prints one JSON line per frame (``frame``
is the header stamp ``sec.nanosec``, with ``stamp_ns`` and ``camera_frame``), segmenting
each frame unless ``--labels-topic`` is given; ``--out results.mcap`` and ``--rerun out.rrd``
write the results on the recording's clock (:mod:`thor.outputs`).  ``thor evaluate`` reads
ground truth from ``--labels-topic`` and ``--classes``: a JSON object mapping label ids to
class names, ``null`` for ids that are not objects (``{"1": "mug", "2": null}``).
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

from thor._extras import check_extra
from thor._files import brief, read_json
from thor._outputs import check_output_path
from thor._validate import finite_float
from thor.cli.common import json_text, load_library, log, progress, recognizer_params, segment_params
from thor.cli.options import non_negative_float, positive_float, positive_int
from thor.errors import CommandError, InputFileError, UsageError

__all__ = [
    "RECORDING_KEYS",
    "TOLERANCE_MS",
    "add_recording_options",
    "check_recording_options",
    "cmd_recognize_recording",
    "open_bag",
    "read_class_map",
    "refuse_without_bag",
    "request_recording",
]

#: ``--tolerance-ms``'s default: :data:`thor.datasets.rosbag.DEFAULT_TOLERANCE_MS` (not imported
#: while parsing: thor.datasets takes 0.1 s; a test checks they agree).
TOLERANCE_MS = 20.0
#: The ``--bag`` options that mean nothing without it (``--every`` defaults to 1).
RECORDING_OPTIONS = frozenset(
    {"depth_topic", "info_topic", "color_topic", "labels_topic", "start", "end", "every", "classes", "out", "rerun"}
)
#: ``thor serve`` request keys of a recording (with ``intrinsics``, ``depth_unit``, ``background``).
RECORDING_KEYS = frozenset(
    {"bag", "depth_topic", "info_topic", "color_topic", "labels_topic", "start", "end", "every", "tolerance_ms"}
)


def add_recording_options(p: argparse.ArgumentParser, *, evaluate: bool) -> None:
    """The ``--bag`` options; ``evaluate``: with ``--classes``, ``--intrinsics`` and
    ``--depth-unit`` (``recognize`` has its own), else with ``--out`` and ``--rerun``."""
    g = p.add_argument_group("robot recordings (ROS 1 .bag, ROS 2 bag folder, .db3 or .mcap; the 'ros' extra)")
    g.add_argument("--bag", type=Path, default=None, metavar="REC", help="read the frames of this recording")
    g.add_argument(
        "--depth-topic",
        default=None,
        metavar="TOPIC",
        help="sensor_msgs/Image (16UC1, mono16, 32FC1) or compressedDepth",
    )
    g.add_argument(
        "--info-topic",
        default=None,
        metavar="TOPIC",
        help="sensor_msgs/CameraInfo [the depth topic's sibling camera_info, or the only one]",
    )
    g.add_argument(
        "--color-topic", default=None, metavar="TOPIC", help="colour Image or CompressedImage, registered to depth"
    )
    g.add_argument(
        "--labels-topic",
        default=None,
        metavar="TOPIC",
        help="instance label images (ids)"
        + ("; required with --bag" if evaluate else "; without it every frame is segmented from depth"),
    )
    g.add_argument(
        "--start", type=non_negative_float, default=None, metavar="S", help="seconds from the recording's start"
    )
    g.add_argument(
        "--end", type=non_negative_float, default=None, metavar="S", help="seconds from the recording's start"
    )
    g.add_argument("--every", type=positive_int, default=1, metavar="N", help="every N-th depth message")
    g.add_argument(
        "--tolerance-ms",
        type=non_negative_float,
        default=TOLERANCE_MS,
        metavar="MS",
        help="pair colour and labels with depth by nearest header stamp within this (ms)",
    )
    if evaluate:
        g.add_argument(
            "--classes",
            type=Path,
            default=None,
            help='JSON mapping label ids to class names, null = not an object: {"1": "mug", "2": null}',
        )
        g.add_argument("--intrinsics", type=Path, default=None, help="camera file instead of the CameraInfo topic")
        g.add_argument(
            "--depth-unit", type=positive_float, default=None, help="metres per raw 16-bit depth unit [0.001]"
        )
    else:
        g.add_argument(
            "--out", type=Path, default=None, help="write the results to this .mcap (on the recording's clock)"
        )
        g.add_argument(
            "--rerun",
            type=Path,
            default=None,
            metavar="OUT.rrd",
            help="write a Rerun recording (.rrd; the 'rerun' extra)",
        )


def refuse_without_bag(args: argparse.Namespace) -> None:
    """The recording options given without ``--bag`` are a usage error."""
    given = [f"--{k.replace('_', '-')}" for k in sorted(RECORDING_OPTIONS) if getattr(args, k, None) not in (None, 1)]
    if given:
        raise UsageError(f"{', '.join(given)} apply to a recording: add --bag REC")


def check_recording_options(args: argparse.Namespace, command: str) -> None:
    """What ``--bag`` refuses before any work: topics, the extras, the output paths."""
    if args.depth_topic is None:
        raise UsageError("--bag needs --depth-topic (the recording's depth image topic)")
    if args.start is not None and args.end is not None and args.end <= args.start:
        raise UsageError(f"--end {args.end} must be after --start {args.start}")
    check_extra("ros", f"thor {command} --bag")
    for option, suffix in (("out", ".mcap"), ("rerun", ".rrd")):
        path = getattr(args, option, None)
        if path is not None and path.suffix.lower() != suffix:
            raise UsageError(f"--{option} {path}: expected a {suffix} file name")
    if getattr(args, "rerun", None) is not None:
        check_extra("rerun", f"thor {command} --rerun")


def _camera(args: argparse.Namespace) -> tuple[Any, float | None]:
    """``--intrinsics`` (and the depth unit it states) or ``(None, None)``: the CameraInfo topic."""
    if args.intrinsics is None:
        return None, args.depth_unit
    from thor.camera import CameraIntrinsics, read_depth_unit

    if not args.intrinsics.is_file():
        raise CommandError(f"intrinsics {args.intrinsics}: no such file")
    unit = args.depth_unit if args.depth_unit is not None else read_depth_unit(args.intrinsics)
    return CameraIntrinsics.read(args.intrinsics), unit


def read_class_map(path: Path) -> dict[int, str | None]:
    """``--classes``: label id -> class name or ``None``."""
    doc = read_json(path, "class map")
    if not isinstance(doc, dict):
        raise InputFileError(f'{path}: the class map must be a JSON object {{"<label id>": "<class>" or null}}')
    out: dict[int, str | None] = {}
    for key, value in doc.items():
        if key.startswith("_"):  # "_about" and other comments
            continue
        if not key.strip().isdigit() or not (value is None or isinstance(value, str)):
            raise InputFileError(
                f"{path}: entry {key[:40]!r}: {brief(value, 40)}; expected a label id mapped to a class name or null"
            )
        out[int(key)] = value
    return out


def open_bag(args: argparse.Namespace, *, classes: Any = None, class_of: Any = None) -> Any:
    """The :class:`~thor.datasets.RecordingDataset` of the ``--bag`` options."""
    from thor.datasets.rosbag import RecordingDataset

    intrinsics, unit = _camera(args)
    return RecordingDataset(
        args.bag,
        depth_topic=args.depth_topic,
        info_topic=args.info_topic,
        color_topic=args.color_topic,
        labels_topic=args.labels_topic,
        intrinsics=intrinsics,
        depth_unit=unit,
        classes=classes,
        class_of=class_of,
        background_ids=getattr(args, "background", (0,)),
        start=args.start,
        end=args.end,
        every=args.every,
        tolerance_ms=args.tolerance_ms,
    )


def _recognize(rec: Any, frame: Any, args: argparse.Namespace) -> tuple[Any, Any, Any, dict[str, Any]]:
    """One frame: (labels, result, frame params, JSON document); segmented without labels."""
    from thor.frames import FrameParams

    if frame.has_labels:
        fp = FrameParams(depth_unit=frame.depth_unit, background_ids=frame.background_ids)
        result = rec.recognize_frame(frame.depth, frame.labels, frame.intrinsics, frame.color, frame_params=fp)
        return frame.labels, result, fp, asdict(result)
    sp = segment_params(args, frame.depth_unit)
    seg, result = rec.recognize_depth(frame.depth, frame.intrinsics, sp, frame.color, confident_merges=True)
    fp = FrameParams(
        depth_unit=sp.depth_unit, depth_range=sp.depth_range, occlusion_margin=rec.params.frame.occlusion_margin
    )
    return seg.labels, result, fp, {**asdict(result), "segmentation": seg.to_dict()}


def cmd_recognize_recording(args: argparse.Namespace) -> int:
    """``thor recognize --bag``: one JSON line per frame, and the ``--out`` / ``--rerun`` files."""
    from tqdm.auto import tqdm

    from thor.outputs.geometry import frame_geometry
    from thor.outputs.mcap import ResultsWriter
    from thor.outputs.rrd import RerunWriter
    from thor.recognize import Recognizer  # scikit-learn

    if args.depth or args.labels or args.rgb or args.folder is not None or args.overlay is not None:
        raise UsageError("--bag reads the frames of a recording; do not add --depth/--labels/--rgb/--folder/--overlay")
    check_recording_options(args, "recognize")
    inputs = [args.bag, args.library, getattr(args, "intrinsics", None)]
    for flag, path in (("--out", args.out), ("--rerun", args.rerun)):  # never onto an input or each other
        if path is not None:
            other = {"--rerun": args.rerun} if flag == "--out" else {"--out": args.out}
            check_output_path(path, f"{flag} file", kind="file", inputs=inputs, others=other)
    results = ResultsWriter(args.out, source=str(args.bag)) if args.out is not None else None
    rerun = RerunWriter(args.rerun, name=args.bag.name) if args.rerun is not None else None
    lib = load_library(args.library)
    ds = open_bag(args)
    with contextlib.ExitStack() as stack:
        rec = stack.enter_context(Recognizer(lib, recognizer_params(args)))
        for w in (results, rerun):
            if w is not None:
                stack.enter_context(w)
        bar = stack.enter_context(tqdm(total=len(ds), desc="recognize", unit="frame", disable=not progress()))
        for frame in ds:
            labels, result, fp, doc = _recognize(rec, frame, args)
            head = {"frame": frame.frame_id, "stamp_ns": frame.stamp_ns, "camera_frame": frame.camera_frame}
            sys.stdout.write(json_text({**head, **doc}) + "\n")
            sys.stdout.flush()
            if results is not None or rerun is not None:
                geometry = frame_geometry(frame.depth, labels, frame.intrinsics, result, fp, rec.params.preprocess)
                if results is not None:
                    results.write(frame.stamp_ns, frame.camera_frame, result, geometry, {"frame": frame.frame_id})
                if rerun is not None:
                    rerun.log(
                        frame.stamp_ns,
                        frame.index,
                        frame.depth,
                        frame.depth_unit,
                        frame.intrinsics,
                        frame.color,
                        labels,
                        result,
                        geometry,
                    )
            bar.update(1)
    log.info("%s: %d frames recognized", args.bag, ds.stats.get("frames", 0))
    for path in (args.out, args.rerun):
        if path is not None:
            log.info("written %s", path)
    return 0


# --------------------------------------------------------------------------- serve
def _text(req: dict[str, Any], key: str) -> Any:
    value = req.get(key)
    if value is not None and not isinstance(value, str):
        raise CommandError(f"request key {key!r}: expected a string, got {brief(value)}")
    return value


def _number(req: dict[str, Any], key: str, integer: bool = False) -> Any:
    value = req.get(key)
    kinds = (int,) if integer else (int, float)
    if value is not None and (isinstance(value, bool) or not isinstance(value, kinds) or finite_float(value) is None):
        raise CommandError(f"request key {key!r}: expected a finite number, got {brief(value)}")
    return value


def request_recording(req: dict[str, Any], background: Any) -> Any:
    """The :class:`~thor.datasets.RecordingDataset` of a ``{"bag": ...}`` request of
    ``thor serve``; its ``intrinsics`` (a camera file or object) override the CameraInfo topic."""
    from thor.camera import CameraIntrinsics, check_depth_unit
    from thor.datasets.rosbag import DEFAULT_TOLERANCE_MS, RecordingDataset

    check_extra("ros", 'thor serve {"bag": ...}')
    if _text(req, "depth_topic") is None:
        raise CommandError('a "bag" request needs "depth_topic"')
    intr_doc = req.get("intrinsics")
    if intr_doc is not None and not isinstance(intr_doc, (str, dict)):
        raise CommandError('request key "intrinsics": expected a camera file path or an object of fx, fy, cx, ...')
    unit = _number(req, "depth_unit")
    every = _number(req, "every", integer=True)
    tolerance = _number(req, "tolerance_ms")
    return RecordingDataset(
        Path(_text(req, "bag")),
        depth_topic=req["depth_topic"],
        info_topic=_text(req, "info_topic"),
        color_topic=_text(req, "color_topic"),
        labels_topic=_text(req, "labels_topic"),
        intrinsics=None if intr_doc is None else CameraIntrinsics.read(intr_doc),
        depth_unit=None if unit is None else check_depth_unit(unit),
        background_ids=background,
        start=_number(req, "start"),
        end=_number(req, "end"),
        every=1 if every is None else every,
        tolerance_ms=DEFAULT_TOLERANCE_MS if tolerance is None else float(tolerance),
    )
