"""Frames for ``thor recognize`` (one or many per process) and ``thor serve`` (a stream).

``thor serve LIB`` is for clients that are not Python -- a ROS node, a shell pipeline: it
loads the library and starts the workers once, then answers newline-delimited JSON requests
on stdin with one JSON line per recognized frame on stdout, flushed at once;
:func:`cmd_serve` states the request and result formats.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from thor._files import brief
from thor.cli.common import json_text, load_library, log, read_image, recognizer_params, segment_params
from thor.cli.options import DATASET_LAYOUTS, add_command, add_recognition_options, add_segment_options
from thor.cli.recording import RECORDING_KEYS, request_recording
from thor.errors import CommandError, LibraryChangedError, ThorError, UsageError

__all__ = [
    "FrameJob",
    "MAX_REQUEST_BYTES",
    "cmd_serve",
    "depth_job",
    "file_job",
    "folder_jobs",
    "read_intrinsics",
    "recognize_job",
    "recover_id",
    "register",
    "result_doc",
]

#: Longest request line read (bytes): a request names files, it does not carry images.
MAX_REQUEST_BYTES = 1 << 20

#: The keys a request may have (any other is an error, so a typo is not silently ignored).
REQUEST_KEYS = frozenset(
    {
        "id",
        "depth",
        "labels",
        "rgb",
        "folder",
        "kind",
        "intrinsics",
        "depth_unit",
        "background",
        "instance_ids",
        "use_heuristics",
    }
    | RECORDING_KEYS  # {"bag": ...}: thor.cli.recording
)


@dataclass(frozen=True, eq=False)
class FrameJob:
    """One frame to recognize: images, camera, how to read them, and what to call it;
    ``labels`` is ``None`` for a frame that is segmented from its depth first."""

    frame: str
    depth: NDArray[Any]
    labels: NDArray[Any] | None
    rgb: NDArray[Any] | None
    intrinsics: Any  # thor.camera.CameraIntrinsics (imported lazily)
    depth_unit: float
    background: tuple[int, ...]
    instance_ids: list[int] | None = None


def file_job(
    depth_path: Path,
    labels_path: Path,
    rgb_path: Path | None,
    intrinsics: Any,
    intrinsics_name: str,
    depth_unit: float,
    background: Sequence[int],
    instance_ids: list[int] | None = None,
) -> FrameJob:
    """Read and check one frame's files (one-line errors naming the file)."""
    depth = read_image(depth_path, "depth")
    labels = read_image(labels_path, "label")
    rgb = read_image(rgb_path, "colour") if rgb_path is not None else None
    if depth.ndim != 2:
        raise CommandError(f"depth image {depth_path}: expected one channel (H, W), got shape {depth.shape}")
    if labels.ndim != 2:
        raise CommandError(
            f"label image {labels_path}: expected one channel of instance ids (H, W), got shape {labels.shape}"
        )
    if labels.shape != depth.shape:
        raise CommandError(
            f"label image {labels_path} is {labels.shape[1]}x{labels.shape[0]} but depth image "
            f"{depth_path} is {depth.shape[1]}x{depth.shape[0]}; they must be the same size"
        )
    if rgb is not None and rgb.shape[:2] != depth.shape:
        raise CommandError(
            f"colour image {rgb_path} is {rgb.shape[1]}x{rgb.shape[0]} but depth image "
            f"{depth_path} is {depth.shape[1]}x{depth.shape[0]}; they must be the same size"
        )
    if rgb is not None and (rgb.ndim != 3 or rgb.shape[2] < 3):
        raise CommandError(f"colour image {rgb_path}: expected RGB (H, W, 3), got shape {rgb.shape}")
    if rgb is not None:
        rgb = np.ascontiguousarray(rgb[:, :, :3])
    if (intrinsics.height, intrinsics.width) != depth.shape:
        raise CommandError(
            f"intrinsics {intrinsics_name} are for {intrinsics.width}x{intrinsics.height} images but depth image "
            f"{depth_path} is {depth.shape[1]}x{depth.shape[0]}"
        )
    return FrameJob(str(depth_path), depth, labels, rgb, intrinsics, depth_unit, tuple(background), instance_ids)


def depth_job(depth_path: Path, rgb_path: Path | None, intr: Any, intr_name: str, depth_unit: float) -> FrameJob:
    """A frame without labels: its depth (and colour), checked as :func:`file_job` checks them;
    ``labels`` is ``None`` until segmentation."""
    depth = read_image(depth_path, "depth")
    if depth.ndim != 2:
        raise CommandError(f"depth image {depth_path}: expected one channel (H, W), got shape {depth.shape}")
    if (intr.height, intr.width) != depth.shape:
        raise CommandError(
            f"intrinsics {intr_name} are for {intr.width}x{intr.height} images but depth image "
            f"{depth_path} is {depth.shape[1]}x{depth.shape[0]}"
        )
    rgb = None
    if rgb_path is not None:
        rgb = read_image(rgb_path, "colour")
        if rgb.ndim != 3 or rgb.shape[2] < 3 or rgb.shape[:2] != depth.shape:
            raise CommandError(
                f"colour image {rgb_path}: expected RGB of the depth image's size {depth.shape[1]}x{depth.shape[0]}, "
                f"got shape {rgb.shape}"
            )
        rgb = np.ascontiguousarray(rgb[:, :, :3])
    return FrameJob(str(depth_path), depth, None, rgb, intr, depth_unit, (0,))


def folder_jobs(folder: Path, kind: str) -> Iterator[FrameJob]:
    """Every frame of a dataset folder (any :func:`thor.datasets.open_dataset` layout), with
    the dataset's own camera, depth unit and background ids.  Every labelled instance is
    recognized: the folder's ground truth (a ``classes.json``, say) is not read for classes,
    so one naming classes the library lacks, or none at all, does not stop recognition."""
    from thor.datasets import open_dataset  # 0.1 s

    ds = open_dataset(folder, kind, classes=None)
    if len(ds) == 0:
        raise CommandError(f"folder {folder}: no frames found")
    for f in ds:
        yield FrameJob(f.frame_id, f.depth, f.labels, f.color, f.intrinsics, f.depth_unit, f.background_ids)


def read_intrinsics(path: Path) -> tuple[Any, float | None]:
    """A camera file's intrinsics and the depth unit it states (``None``: none stated)."""
    from thor.camera import CameraIntrinsics, read_depth_unit

    if not path.is_file():
        raise CommandError(f"intrinsics {path}: no such file (a JSON with fx, fy, cx, cy, width, height)")
    return CameraIntrinsics.read(path), read_depth_unit(path)


def segmented_job(
    rec: Any, job: FrameJob, seg_params: Any, use_heuristics: bool | None = None
) -> tuple[FrameJob, dict[str, Any]]:
    """Segment a depth-only job (``labels is None``) and recognize its segments, as ``thor
    recognize`` without ``--labels`` does: (the job with its labels, ``{"result":
    FrameRecognition, "doc": its JSON document with "segmentation"}``)."""
    seg, result = rec.recognize_depth(
        job.depth, job.intrinsics, seg_params, job.rgb, confident_merges=True, use_heuristics=use_heuristics
    )
    doc = {**asdict(result), "segmentation": seg.to_dict()}
    return replace(job, labels=seg.labels), {"result": result, "doc": doc}


def recognize_job(rec: Any, job: FrameJob, use_heuristics: bool | None = None) -> Any:
    """``rec.recognize_frame`` of a job with labels (a :class:`~thor.recognize.FrameRecognition`)."""
    from thor.frames import FrameParams  # SciPy

    if job.labels is None:
        raise UsageError(f"frame {job.frame} has no labels: segment it first (thor.segment)")

    fp = FrameParams(depth_unit=job.depth_unit, background_ids=job.background)
    return rec.recognize_frame(
        job.depth,
        job.labels,
        job.intrinsics,
        job.rgb,
        instance_ids=job.instance_ids,
        use_heuristics=use_heuristics,
        frame_params=fp,
    )


def result_doc(result: Any, frame: str, request_id: Any = None, with_id: bool = False) -> dict[str, Any]:
    """The JSON document of one frame's result: ``thor recognize``'s, with ``frame`` (and ``id``)."""
    doc: dict[str, Any] = {"id": request_id} if with_id else {}
    doc["frame"] = frame
    doc.update(asdict(result))
    return doc


# --------------------------------------------------------------------------- serve
def _field(req: dict[str, Any], key: str, kind: type | tuple[type, ...], what: str) -> Any:
    value = req.get(key)
    if value is not None and (not isinstance(value, kind) or isinstance(value, bool) and kind is not bool):
        raise CommandError(f"request key {key!r}: expected {what}, got {brief(value)}")
    return value


def _ids(req: dict[str, Any], key: str) -> list[int] | None:
    value = req.get(key)
    if value is None:
        return None
    if not isinstance(value, list) or not all(isinstance(v, int) and not isinstance(v, bool) for v in value):
        raise CommandError(f"request key {key!r}: expected a list of integer label ids, got {brief(value)}")
    return [int(v) for v in value]


def _parse_request(line: bytes) -> Any:
    """One request line as JSON; a line that is not, as a CommandError that names the
    character of the line where it stops (a request is one line, so no line numbers)."""
    try:
        text = line.decode("utf-8").strip()
    except UnicodeDecodeError as exc:
        raise CommandError(
            f"request is not UTF-8 text (byte {exc.start + 1} of the line); send one JSON object per line"
        ) from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        where = "at the end of the line" if exc.pos >= len(text) else f"at character {exc.pos + 1} of the line"
        near = text[max(0, exc.pos - 20) : exc.pos + 20]
        raise CommandError(
            f"request is not JSON: {exc.msg.lower()} {where} (near {near!r}); "
            'send one JSON object per line, e.g. {"depth": "d.png", "labels": "l.png"}'
        ) from None
    except ValueError as exc:  # an integer of more than 4300 digits (Python's int-to-str limit)
        raise CommandError(f"request is not JSON thor can read ({' '.join(str(exc).split())[:120]})") from None


def _unit(unit: float | None) -> float:
    """Metres per raw depth unit: the stated one, else millimetres."""
    return 0.001 if unit is None else float(unit)


class _Server:
    def __init__(self, args: argparse.Namespace, lib: Any, rec: Any) -> None:
        self.args = args
        self.lib = lib
        self.rec = rec
        self.default_intrinsics: tuple[Any, float | None] | None = (
            read_intrinsics(args.intrinsics) if args.intrinsics is not None else None
        )

    def jobs(self, req: dict[str, Any]) -> Iterator[FrameJob]:
        from thor.camera import CameraIntrinsics, check_depth_unit

        _check_keys(req)
        if req.get("bag") is not None:  # every frame of a robot recording, stamped
            foreign = sorted(k for k in ("folder", "kind", "depth", "labels", "rgb", "instance_ids") if k in req)
            if foreign:
                raise CommandError(f'request keys {foreign} do not apply to a "bag": it names its topics')
            for f in request_recording(
                req, self.args.background if _ids(req, "background") is None else req["background"]
            ):
                labels = f.labels if f.has_labels else None
                yield FrameJob(f.frame_id, f.depth, labels, f.color, f.intrinsics, f.depth_unit, f.background_ids)
            return
        folder = _field(req, "folder", str, "a folder path")
        depth = _field(req, "depth", str, "a depth image path")
        labels = _field(req, "labels", str, "a label image path")
        if (folder is None) == (depth is None and labels is None):
            raise CommandError(
                'a request needs "depth" (with "labels", or without to segment it first) or "folder" (a '
                "dataset), not both"
            )
        if folder is not None:
            kind = _field(req, "kind", str, "a dataset layout") or "auto"
            extra = sorted(k for k in ("rgb", "intrinsics", "depth_unit", "background", "instance_ids") if k in req)
            if extra:
                raise CommandError(f'request keys {extra} do not apply to a "folder": its frames carry their own')
            yield from folder_jobs(Path(folder), kind)
            return
        if depth is None:
            raise CommandError('a request with "labels" needs its "depth" image too')
        intr_doc = req.get("intrinsics")
        stated: float | None
        if intr_doc is None:
            if self.default_intrinsics is None:
                raise CommandError('request has no "intrinsics" and thor serve was started without --intrinsics')
            intr, stated = self.default_intrinsics
            intr_name = str(self.args.intrinsics)
        elif isinstance(intr_doc, str):
            intr, stated = read_intrinsics(Path(intr_doc))
            intr_name = intr_doc
        elif isinstance(intr_doc, dict):
            intr, stated, intr_name = CameraIntrinsics.read(intr_doc), None, "of the request"
        else:
            raise CommandError('request key "intrinsics": expected a camera file path or an object of fx, fy, cx, ...')
        unit = _field(req, "depth_unit", (int, float), "metres per raw depth unit")
        if unit is not None:
            unit = check_depth_unit(unit)  # 1e-6..10 m per unit; a 400-digit number included
        else:
            unit = self.args.depth_unit if self.args.depth_unit is not None else stated
        background = _ids(req, "background")
        rgb = _field(req, "rgb", str, "a colour image path")
        if labels is None:  # segmented from depth first, as thor recognize does without --labels
            if background is not None or "instance_ids" in req:
                raise CommandError('"background" and "instance_ids" need "labels"; without them the depth is segmented')
            yield depth_job(Path(depth), Path(rgb) if rgb is not None else None, intr, intr_name, _unit(unit))
            return
        yield file_job(
            Path(depth),
            Path(labels),
            Path(rgb) if rgb is not None else None,
            intr,
            intr_name,
            _unit(unit),
            self.args.background if background is None else background,
            _ids(req, "instance_ids"),
        )

    def answer(self, line: bytes, out: IO[str]) -> None:
        request_id: Any = None
        try:
            req = _parse_request(line)
            if not isinstance(req, dict):
                raise CommandError(f"request is a JSON {type(req).__name__}; expected an object")
            request_id = _request_id(req)
            heur = _field(req, "use_heuristics", bool, "true or false")
            for job in self.jobs(req):
                if job.labels is None:
                    _, done = segmented_job(self.rec, job, segment_params(self.args, job.depth_unit), heur)
                    doc = {"id": request_id, "frame": job.frame, **done["doc"]}
                else:
                    doc = result_doc(recognize_job(self.rec, job, heur), job.frame, request_id, with_id=True)
                out.write(json_text(doc) + "\n")
                out.flush()
        except LibraryChangedError as exc:  # answered, then the server stops: it answers from one library
            self.error(out, request_id, exc)
            raise
        except (ThorError, OSError) as exc:
            self.error(out, request_id, exc)
        except Exception as exc:  # a bug or an input no check caught: still one line, and the server goes on
            log.debug("request failed", exc_info=True)
            self.error(out, request_id, exc, f"unexpected {type(exc).__name__}: ")

    @staticmethod
    def error(out: IO[str], request_id: Any, exc: BaseException, prefix: str = "") -> None:
        message = prefix + " ".join(str(exc).split())
        doc = {"id": request_id, "error": message[:2000], "error_type": type(exc).__name__}
        out.write(json_text(doc) + "\n")
        out.flush()


def _check_keys(req: dict[str, Any]) -> None:
    """Refuse a request key that is not one of :data:`REQUEST_KEYS`, and a ``kind`` that is not
    a dataset layout or comes without a ``folder`` (a one-frame request has no layout)."""
    unknown = sorted(set(req) - REQUEST_KEYS)
    if unknown:
        raise CommandError(f"unknown request keys {unknown}; a request has {sorted(REQUEST_KEYS)}")
    kind = req.get("kind")
    if kind is not None and ("folder" not in req or kind not in DATASET_LAYOUTS):
        raise CommandError(
            f'request key "kind" = {brief(kind)}: a dataset layout of a "folder" request, one of '
            f"{list(DATASET_LAYOUTS)}; a one-frame request (depth, labels) has none"
        )


def _request_id(req: dict[str, Any]) -> Any:
    """The request's ``id``, to be echoed; refused (:class:`CommandError`, answered with id
    ``null``) when it is not strict JSON -- NaN, Infinity, or a number beyond a double
    (``1e400`` parses as Infinity) -- which strict parsers reject in the answer."""
    rid = req.get("id")
    try:
        json_text(rid)
    except CommandError:
        raise CommandError(
            f'request "id" {brief(rid)} is not standard JSON (NaN, Infinity or a number beyond a double): '
            "give a string or a finite number"
        ) from None
    return rid


def recover_id(head: bytes) -> tuple[bool, Any]:
    """``(True, id)`` when the first bytes ``head`` of an over-long request line open a JSON
    object whose top-level ``"id"`` member is complete (and strict JSON) before any member
    that is cut off; ``(False, None)`` otherwise."""
    text = head.decode("utf-8", errors="ignore")  # the cut may split a character
    decoder = json.JSONDecoder()

    def skip(i: int, expected: str = "") -> int:  # past blanks (and then the one ``expected`` char)
        while i < len(text) and text[i] in " \t\n\r":
            i += 1
        if expected and not text.startswith(expected, i):
            raise ValueError(f"expected {expected!r}")
        return i + len(expected)

    try:
        i = skip(0, "{")
        while True:
            key, i = decoder.raw_decode(text, skip(i))
            value, i = decoder.raw_decode(text, skip(skip(i, ":")))
            if key == "id":  # complete only if a delimiter follows: "id": 12 may be cut from 1234
                end = skip(i)
                return (True, _request_id({"id": value})) if text[end : end + 1] in (",", "}") else (False, None)
            i = skip(i, ",")
    except (ValueError, CommandError):  # a member cut off, not JSON, or an id that is not strict
        return False, None


def cmd_serve(args: argparse.Namespace) -> int:
    """Answer requests until end of input (exit 0).  A request is a JSON object, all keys but
    one frame source optional::

        {"id": <any JSON, echoed>,
         "depth": "d.png", "labels": "l.png", "rgb": "c.png"     -- one frame (no "labels":
                                                                  segmented first), or
         "folder": "frames/", "kind": "auto"                      -- every frame of a dataset folder, or
         "bag": "rec.mcap", "depth_topic": "/cam/depth/image_raw" -- every frame of a recording (and
           "info_topic", "color_topic", "labels_topic", "start", "end", "every", "tolerance_ms":
           thor recognize --bag's options; segmented without "labels_topic"; "frame" is the stamp)
         "intrinsics": "cam.json" or {"fx": ..., ...},           -- default: serve's --intrinsics
         "depth_unit": 0.001,                                     -- metres per raw unit
         "background": [0], "instance_ids": [3, 5], "use_heuristics": true}

    A result line is ``thor recognize``'s JSON (``instances``, ``total_ms``, ``timings_ms``)
    with ``"id"`` and ``"frame"`` (the depth path, or the dataset's frame id) added.  A request
    that cannot be served -- bad JSON, an unknown key, a missing file, mismatched images --
    gets one line ``{"id": ..., "error": "<one line>", "error_type": "<class>"}`` and the
    server reads on; an over-long request is answered with its ``id`` when that comes first,
    and an ``id`` that is not strict JSON (NaN, Infinity) is refused (``"id": null``).  Every
    line is strict JSON.  A frame without ``"labels"`` is segmented from its depth first
    (serve's segmentation options, as ``thor recognize``) and its line adds ``"segmentation"``.
    The server answers from the library it loaded: when a worker must be restarted and the
    library's folder no longer holds that library, the request gets a ``LibraryChangedError``
    line and the server stops (exit 1); restart it on the new library.  Requests are answered
    in order.  Depth units follow ``thor recognize``:
    the request's ``depth_unit``, else serve's ``--depth-unit``, else the camera file's
    ``depth_scale``, else 0.001 (millimetres).
    """
    from thor.recognize import Recognizer  # scikit-learn

    t0 = time.perf_counter()
    lib = load_library(args.library)
    params = recognizer_params(args)
    stdin = sys.stdin.buffer
    with Recognizer(lib, params).start() as rec:
        server = _Server(args, lib, rec)
        log.info("ready in %.2f s (%d workers, library %s)", time.perf_counter() - t0, args.workers, lib.path)
        while True:
            line = stdin.readline(MAX_REQUEST_BYTES + 1)
            if not line:
                return 0
            if len(line) > MAX_REQUEST_BYTES:
                found, request_id = recover_id(line[:MAX_REQUEST_BYTES])
                while line and not line.endswith(b"\n"):  # drop the rest of the over-long line
                    line = stdin.readline(MAX_REQUEST_BYTES)
                lost = "" if found else '; its "id" is not in its first bytes (put "id" first to have it echoed)'
                message = f"request longer than {MAX_REQUEST_BYTES} bytes; a request names files{lost}"
                server.error(sys.stdout, request_id, CommandError(message))
                continue
            if line.strip():
                server.answer(line, sys.stdout)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``serve`` to the subcommands."""
    p = add_command(
        sub,
        "serve",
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
    add_recognition_options(p, workers=2)
    add_segment_options(p)
    p.set_defaults(handler=cmd_serve)
