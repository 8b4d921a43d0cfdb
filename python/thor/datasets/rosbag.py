"""Robot recordings as datasets: ROS 1 ``.bag``, ROS 2 bags (sqlite3 ``.db3`` or MCAP, the
folder or the file) and MCAP files, read with rosbags (the ``ros`` extra).

``open_recording(path, depth_topic=...)`` returns a :class:`RecordingDataset`: its frames
(:class:`RecordingFrame`, a :class:`~thor.datasets.DatasetFrame` with the depth message's
header ``stamp_ns``, ``log_time_ns`` and ``camera_frame``) come one per depth message,
streamed: memory does not grow with the recording (pairing: :mod:`thor.datasets.ros_pairing`;
decoding: :mod:`thor.datasets.ros_messages`).  Colour and labels are paired by nearest
header stamp within ``tolerance_ms`` (default 20 ms); intrinsics come from the latest
``CameraInfo`` (the sibling ``camera_info`` topic unless given) or ``intrinsics=``.  Ground
truth: ``class_of`` maps label ids to class names (``None``: not an object, skipped).
Every problem is a :class:`~thor.errors.RecordingError` naming the file and the fix.
"""

from __future__ import annotations

import logging
import math
import struct
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from thor._extras import requires
from thor.camera import CameraIntrinsics
from thor.datasets.base import Dataset, DatasetFrame, GroundTruth, one_line, present_ids
from thor.datasets.ros_messages import (
    CAMERA_INFO,
    COMPRESSED,
    IMAGE,
    decode_color,
    decode_depth,
    decode_labels,
    intrinsics_from_info,
    stamp_ns,
)
from thor.datasets.ros_pairing import NearestPairing, Paired
from thor.errors import InvalidParameterError, RecordingError

if TYPE_CHECKING:
    from rosbags.highlevel import AnyReader
    from rosbags.interfaces import Connection

__all__ = ["DEFAULT_TOLERANCE_MS", "RecordingDataset", "RecordingFrame", "open_recording"]

log = logging.getLogger(__name__)

#: Default pairing tolerance of colour / labels to depth, by header stamp (ms): a third of a
#: 30 Hz frame period less a margin, so a neighbouring frame is never taken.
DEFAULT_TOLERANCE_MS = 20.0
#: Partners logged further than this from their depth message are not waited for (ns).
_LAG_NS = 1_000_000_000
_IMAGES = (IMAGE, COMPRESSED)


@dataclass(frozen=True, eq=False)
class RecordingFrame(DatasetFrame):
    """A :class:`~thor.datasets.DatasetFrame` read from a recording: ``stamp_ns`` (the depth
    message's header stamp, ns), ``log_time_ns`` (when it was recorded), ``camera_frame``
    (its header ``frame_id``), ``index`` (its place among the depth messages read) and
    ``has_labels`` (False without a label topic: ``labels`` is then all background)."""

    stamp_ns: int = 0
    log_time_ns: int = 0
    camera_frame: str = ""
    index: int = 0
    has_labels: bool = True


def _stamp_id(stamp: int) -> str:
    return f"{stamp // 1_000_000_000}.{stamp % 1_000_000_000:09d}"


def _repair_hint(path: Path) -> str:
    if path.suffix == ".bag":
        return f"rosbag reindex {path}"
    if path.suffix == ".mcap" or (path.is_dir() and any(path.glob("*.mcap"))):
        return "mcap recover FILE -o fixed.mcap"
    return f"ros2 bag reindex {path}"


@contextmanager
def _reading(path: Path) -> Iterator[None]:
    """rosbags' errors (and a truncated file's decoding errors) as one :class:`RecordingError`."""
    import apsw  # rosbags' SQLite binding
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Reader1Error
    from rosbags.rosbag2 import ReaderError as Reader2Error
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError

    try:
        yield
    except RecordingError:
        raise
    except (
        AnyReaderError,
        Reader1Error,
        Reader2Error,
        SerdeError,
        TypesysError,
        apsw.Error,
        struct.error,
        EOFError,
    ) as exc:
        raise RecordingError(
            f"{path}: cannot be read as a ROS recording ({type(exc).__name__}: {one_line(exc)[:300]}); a "
            f"truncated recording (interrupted while recording or copying) must be repaired ({_repair_hint(path)}) "
            "or copied again"
        ) from exc


class RecordingDataset(Dataset):
    """The frames of one recording (see the module docstring); iterate it for
    :class:`RecordingFrame` in depth-message order (each iteration reads the file anew).

    ``depth_topic``: ``sensor_msgs/Image`` (16UC1/mono16 raw units, 32FC1 metres) or
    ``CompressedImage`` (compressedDepth PNG).  ``info_topic``: ``CameraInfo``; default: the
    depth topic's sibling ``camera_info``, else the only one.  ``intrinsics`` overrides
    CameraInfo.  ``depth_unit``: metres per raw 16-bit unit (default 0.001, REP 118).
    ``start`` / ``end``: seconds from the recording's first message; ``every``: every N-th
    depth message of that window.  A depth message without a label message within the
    tolerance is skipped (logged); one without colour has ``color`` None.  ``classes``: the
    library's classes (ground truth outside them is an error); ``class_of``: label id ->
    class name or ``None`` (ids it does not name are skipped, with the reason).
    """

    kind = "rosbag"

    def __init__(
        self,
        path: str | Path,
        *,
        depth_topic: str,
        info_topic: str | None = None,
        color_topic: str | None = None,
        labels_topic: str | None = None,
        intrinsics: CameraIntrinsics | None = None,
        depth_unit: float | None = None,
        classes: Sequence[str] | None = None,
        class_of: Mapping[int, str | None] | None = None,
        background_ids: Sequence[int] = (0,),
        start: float | None = None,
        end: float | None = None,
        every: int = 1,
        tolerance_ms: float = DEFAULT_TOLERANCE_MS,
    ) -> None:
        with requires("ros", "reading robot recordings (thor.datasets.rosbag)"):
            import rosbags  # noqa: F401
        super().__init__(Path(path), classes)
        _check_window(start, end, every, tolerance_ms)
        if not self.root.exists():
            raise RecordingError(f"recording {self.root}: no such file or folder")
        if self.root.is_dir() and not (self.root / "metadata.yaml").is_file():
            raise RecordingError(
                f"recording {self.root}: a folder without metadata.yaml is not a ROS 2 bag; pass the bag folder, "
                "its .db3 / .mcap file, or a ROS 1 .bag file"
            )
        self.depth_topic, self.color_topic, self.labels_topic = depth_topic, color_topic, labels_topic
        self.intrinsics = intrinsics
        self.depth_unit = 0.001 if depth_unit is None else float(depth_unit)
        self.class_of = None if class_of is None else {int(k): v for k, v in class_of.items()}
        self.background_ids = tuple(int(b) for b in background_ids)
        self.every, self.tolerance_ns = int(every), round(tolerance_ms * 1e6)
        self._window = (start, end)
        self._count: int | None = None
        #: counts of the last complete iteration: frames, no_labels (skipped), no_color, and
        #: max_buffered (the most messages held at once while pairing)
        self.stats: dict[str, int] = {}
        with self._open() as reader:
            self.topics = {t: (i.msgtype or "?", i.msgcount) for t, i in reader.topics.items()}
            self._check_topic(depth_topic, "depth", "--depth-topic", _IMAGES)
            for topic, what, flag in (
                (color_topic, "colour", "--color-topic"),
                (labels_topic, "labels", "--labels-topic"),
            ):
                if topic is not None:
                    self._check_topic(topic, what, flag, _IMAGES)
            self.info_topic = None if intrinsics is not None else self._info_topic(info_topic)
            self._first_info = None if self.info_topic is None else self._read_first(reader, self.info_topic)
            self._start_ns = reader.start_time
            if self.topics[depth_topic][1] == 0:
                raise RecordingError(f"{self.root}: depth topic {depth_topic!r} has no messages")

    # -- checks at open ----------------------------------------------------------------
    def _topic_list(self, wanted: tuple[str, ...] | None = None) -> str:
        items = [
            f"{t} ({ty}, {n} msgs)" for t, (ty, n) in sorted(self.topics.items()) if wanted is None or ty in wanted
        ]
        return ", ".join(items[:20]) + (", ..." if len(items) > 20 else "") if items else "none"

    def _check_topic(self, topic: str, what: str, flag: str, types: tuple[str, ...]) -> None:
        if topic not in self.topics:
            raise RecordingError(
                f"{self.root}: no {what} topic {topic!r}; the recording has {self._topic_list()}; "
                f"pass {flag} one of them"
            )
        msgtype = self.topics[topic][0]
        if msgtype not in types:
            raise RecordingError(
                f"{self.root}: {what} topic {topic!r} carries {msgtype}; expected {' or '.join(types)} "
                f"(topics of that kind: {self._topic_list(types)})"
            )

    def _info_topic(self, given: str | None) -> str:
        if given is not None:
            self._check_topic(given, "CameraInfo", "--info-topic", (CAMERA_INFO,))
            if self.topics[given][1] == 0:
                raise RecordingError(f"{self.root}: CameraInfo topic {given!r} has no messages; pass --intrinsics")
            return given
        infos = sorted(t for t, (ty, n) in self.topics.items() if ty == CAMERA_INFO and n > 0)
        parts = self.depth_topic.rstrip("/").split("/")
        for k in range(len(parts) - 1, 0, -1):  # /cam/depth/image_raw[/compressedDepth] -> /cam/depth/camera_info
            sibling = "/".join(parts[:k]) + "/camera_info"
            if sibling in infos:
                return sibling
        if len(infos) == 1:
            return infos[0]
        if not infos:
            raise RecordingError(
                f"{self.root}: no CameraInfo messages on the recording, so no intrinsics for {self.depth_topic!r}; "
                "pass --intrinsics cam.json (fx, fy, cx, cy, width, height)"
            )
        raise RecordingError(
            f"{self.root}: several CameraInfo topics ({', '.join(infos)}) and none beside {self.depth_topic!r}; "
            "pass --info-topic one of them"
        )

    # -- reading -----------------------------------------------------------------------
    @contextmanager
    def _open(self) -> Iterator[AnyReader]:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        with _reading(self.root):
            # the store is used only for a bag that embeds no message definitions
            with AnyReader([self.root], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
                yield reader

    def _connections(self, reader: AnyReader, *topics: str | None) -> list[Connection]:
        return [c for c in reader.connections if c.topic in topics]

    def _read_first(self, reader: AnyReader, topic: str) -> Any:
        for conn, _, raw in reader.messages(self._connections(reader, topic)):
            return reader.deserialize(raw, conn.msgtype)
        raise RecordingError(f"{self.root}: CameraInfo topic {topic!r} has no messages; pass --intrinsics")

    def _bounds(self) -> tuple[int | None, int | None]:
        start, end = self._window
        lo = None if start is None else self._start_ns + round(start * 1e9)
        hi = None if end is None else self._start_ns + round(end * 1e9)
        return lo, hi

    def __len__(self) -> int:
        """Depth messages selected (window and ``every``); frames without a label message
        within the tolerance are skipped when iterating, so iteration may yield fewer."""
        if self._count is None:
            lo, hi = self._bounds()
            if lo is None and hi is None:
                n = self.topics[self.depth_topic][1]
            else:  # one pass over the depth topic's index and bytes, nothing decoded
                with self._open() as reader:
                    n = sum(1 for _ in reader.messages(self._connections(reader, self.depth_topic), start=lo, stop=hi))
            self._count = -(-n // self.every)
        return self._count

    def __iter__(self) -> Iterator[RecordingFrame]:
        lo, hi = self._bounds()
        partners = [t for t in (self.color_topic, self.labels_topic) if t is not None]
        pairing = NearestPairing(partners, self.tolerance_ns, max(_LAG_NS, 2 * self.tolerance_ns))
        stats = {"frames": 0, "no_labels": 0, "no_color": 0, "max_buffered": 0}
        info, seen, last_id = self._first_info, 0, ""
        with self._open() as reader:
            topics = (self.depth_topic, self.info_topic, *partners)
            pad = pairing.lag
            stream = reader.messages(
                self._connections(reader, *topics),
                start=None if lo is None else lo - pad,
                stop=None if hi is None else hi + pad,
            )
            for conn, t, raw in stream:
                if conn.topic == self.depth_topic:
                    if (lo is not None and t < lo) or (hi is not None and t >= hi):
                        continue
                    seen += 1
                    if (seen - 1) % self.every:
                        continue
                    msg: Any = reader.deserialize(raw, conn.msgtype)
                    done = pairing.add_primary(stamp_ns(msg.header), t, (msg, conn.msgtype, info, seen - 1))
                elif conn.topic == self.info_topic:
                    info = reader.deserialize(raw, conn.msgtype)
                    continue
                else:
                    msg = reader.deserialize(raw, conn.msgtype)
                    done = pairing.add_partner(conn.topic, stamp_ns(msg.header), t, (msg, conn.msgtype))
                stats["max_buffered"] = max(stats["max_buffered"], pairing.buffered())
                for p in done:
                    frame = self._frame(p, stats, last_id)
                    if frame is not None:
                        last_id = frame.frame_id
                        yield frame
            for p in pairing.finish():
                frame = self._frame(p, stats, last_id)
                if frame is not None:
                    last_id = frame.frame_id
                    yield frame
        self.stats = stats
        self._report(stats)

    def _report(self, stats: dict[str, int]) -> None:
        tol = self.tolerance_ns / 1e6
        if stats["no_labels"]:
            log.warning(
                "%s: %d depth frames had no %s message within %g ms and were skipped",
                self.root,
                stats["no_labels"],
                self.labels_topic,
                tol,
            )
        if stats["no_color"]:
            log.warning(
                "%s: %d depth frames had no %s message within %g ms (no colour)",
                self.root,
                stats["no_color"],
                self.color_topic,
                tol,
            )

    def _intrinsics(self, info: Any, where: str) -> CameraIntrinsics:
        if self.intrinsics is not None:
            return self.intrinsics
        cached = getattr(self, "_info_cache", None)
        if cached is not None and cached[0] is info:
            return cached[1]  # type: ignore[no-any-return]
        intr = intrinsics_from_info(info, where)
        d = getattr(info, "d", getattr(info, "D", ()))
        if len(d) and np.any(np.asarray(d, dtype=np.float64) != 0) and cached is None:
            log.warning("%s: CameraInfo has distortion %s; the depth image is taken as rectified", where, list(d)[:5])
        self._info_cache = (info, intr)
        return intr

    def _frame(self, p: Paired, stats: dict[str, int], last_id: str) -> RecordingFrame | None:
        msg, msgtype, info, index = p.value
        where = f"{self.root} {self.depth_topic} at {_stamp_id(p.stamp)}"
        depth, unit = decode_depth(msg, msgtype, where)
        intr = self._intrinsics(info, f"{self.root} {self.info_topic}")
        if depth.shape != intr.shape:
            raise RecordingError(
                f"{where}: depth image is {depth.shape[1]}x{depth.shape[0]} but the intrinsics are for "
                f"{intr.width}x{intr.height}; pass the depth topic's own CameraInfo (--info-topic) or --intrinsics"
            )
        color = labels = None
        if self.labels_topic is not None:
            got = p.partners[self.labels_topic]
            if got is None:
                stats["no_labels"] += 1
                return None
            labels = decode_labels(got[0], got[1], f"{self.root} {self.labels_topic}")
            _same_size(labels.shape, depth.shape, f"{self.root} {self.labels_topic}", "labels")
        if self.color_topic is not None:
            got = p.partners[self.color_topic]
            if got is None:
                stats["no_color"] += 1
            else:
                color = decode_color(got[0], got[1], f"{self.root} {self.color_topic}")
                _same_size(color.shape, depth.shape, f"{self.root} {self.color_topic}", "colour")
        stats["frames"] += 1
        fid = _stamp_id(p.stamp)
        if last_id.partition("#")[0] == fid:
            fid = f"{fid}#{index}"  # two depth messages with one stamp keep distinct ids
        instances, skipped = self._truth(labels, fid)
        return RecordingFrame(
            frame_id=fid,
            depth=depth,
            depth_unit=self.depth_unit if unit is None else unit,
            labels=np.zeros(depth.shape, np.uint8) if labels is None else labels,
            intrinsics=intr,
            color=color,
            instances=instances,
            attributes={},
            background_ids=self.background_ids,
            skipped=skipped,
            stamp_ns=p.stamp,
            log_time_ns=p.log,
            camera_frame=str(msg.header.frame_id),
            index=index,
            has_labels=labels is not None,
        )

    def _truth(self, labels: Any, fid: str) -> tuple[dict[int, GroundTruth], dict[int, str]]:
        if labels is None or self.class_of is None:
            return {}, {}
        instances: dict[int, GroundTruth] = {}
        skipped: dict[int, str] = {}
        for i in present_ids(labels, self.background_ids):
            name = self.class_of.get(i)
            if i not in self.class_of:
                skipped[i] = "label id not in the class map"
            elif name is None:
                skipped[i] = "null in the class map (not an object of the library)"
            else:
                where = Path(f"{self.root} {self.labels_topic} at {fid} (id {i})")
                instances[i] = GroundTruth(i, self._check_class(name, where))
        return instances, skipped

    # -- the Dataset interface -----------------------------------------------------------
    def frame_ids(self) -> list[str]:
        """Frame ids (header stamps ``sec.nanosec``) in order; reads the recording once."""
        return [f.frame_id for f in self]

    def frame(self, frame_id: str) -> RecordingFrame:
        """The frame ``frame_id``, found by reading the recording up to it."""
        for f in self:
            if f.frame_id == frame_id:
                return f
        raise RecordingError(f"{self.root}: no frame {frame_id!r} (frame ids are header stamps sec.nanosec)")

    def _read(self, frame_id: str, record: Any) -> DatasetFrame:
        return self.frame(frame_id)

    def attribute_names(self) -> list[str]:
        """A recording's frames carry no breakdown attributes."""
        return []

    def _collect_classes(self) -> set[str]:
        return {v for v in (self.class_of or {}).values() if v is not None}

    def __repr__(self) -> str:
        return f"RecordingDataset(root={str(self.root)!r}, depth_topic={self.depth_topic!r})"


def _same_size(shape: tuple[int, ...], depth: tuple[int, ...], where: str, what: str) -> None:
    if tuple(shape[:2]) != tuple(depth):
        raise RecordingError(
            f"{where}: {what} image is {shape[1]}x{shape[0]} but depth is {depth[1]}x{depth[0]}; "
            f"pass the {what} topic registered to the depth camera"
        )


def _check_window(start: float | None, end: float | None, every: int, tolerance_ms: float) -> None:
    for name, v in (("start", start), ("end", end)):
        if v is not None and not (math.isfinite(v) and v >= 0):
            raise InvalidParameterError(f"{name}={v}: seconds from the recording's start, >= 0")
    if start is not None and end is not None and end <= start:
        raise InvalidParameterError(f"end={end} must be after start={start} (seconds)")
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise InvalidParameterError(f"every={every!r}: an integer >= 1")
    if not (math.isfinite(tolerance_ms) and tolerance_ms >= 0):
        raise InvalidParameterError(f"tolerance_ms={tolerance_ms}: milliseconds, >= 0")


def open_recording(path: str | Path, *, depth_topic: str, **options: Any) -> RecordingDataset:
    """A :class:`RecordingDataset` of ``path`` (options as its constructor's)."""
    return RecordingDataset(path, depth_topic=depth_topic, **options)
