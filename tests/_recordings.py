"""Robot recordings written with rosbags' own writers (ROS 1 bag, ROS 2 sqlite3 and MCAP
bags) from RGB-D frames, for test_rosbag and benches/bench_rosbag.py.  The messages are the
standard sensor_msgs types of rosbags' stores; compressedDepth payloads come from
:func:`thor.datasets.ros_messages.encode_compressed_depth` (the image_transport layout)."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from thor.camera import CameraIntrinsics
from thor.datasets.ros_messages import encode_compressed_depth

#: Depth encodings written: raw Image encodings, and compressedDepth of 16UC1 / 32FC1.
ENCODINGS = ("16UC1", "mono16", "32FC1", "compressedDepth-16UC1", "compressedDepth-32FC1")
KINDS = ("ros1", "sqlite3", "mcap")
T0_NS = 1_700_000_000_000_000_000
PERIOD_NS = 33_333_333
DEPTH, INFO, COLOR, LABELS = (
    "/camera/depth/image_raw",
    "/camera/depth/camera_info",
    "/camera/color/image_raw",
    "/gt/labels",
)
CAMERA_FRAME = "camera_depth_optical_frame"


@dataclass(frozen=True)
class SourceFrame:
    """One RGB-D frame to record: depth raw (uint16) with its unit (m per unit)."""

    depth: NDArray[np.uint16]
    depth_unit: float
    labels: NDArray[Any]
    color: NDArray[np.uint8] | None
    intrinsics: CameraIntrinsics


def typestore(kind: str) -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC if kind == "ros1" else Stores.ROS2_HUMBLE)


def header(ts: Any, stamp: int, frame_id: str, kind: str) -> Any:
    Time = ts.types["builtin_interfaces/msg/Time"]
    Header = ts.types["std_msgs/msg/Header"]
    t = Time(sec=stamp // 1_000_000_000, nanosec=stamp % 1_000_000_000)
    return Header(seq=0, stamp=t, frame_id=frame_id) if kind == "ros1" else Header(stamp=t, frame_id=frame_id)


def image(ts: Any, arr: NDArray[Any], encoding: str, hdr: Any, bigendian: bool = False) -> Any:
    a = np.ascontiguousarray(arr)
    if bigendian:
        a = a.astype(a.dtype.newbyteorder(">"))
    data = np.frombuffer(a.tobytes(), dtype=np.uint8)
    h, w = a.shape[:2]
    return ts.types["sensor_msgs/msg/Image"](
        header=hdr, height=h, width=w, encoding=encoding, is_bigendian=int(bigendian), step=data.size // h, data=data
    )


def compressed(ts: Any, fmt: str, payload: bytes, hdr: Any) -> Any:
    return ts.types["sensor_msgs/msg/CompressedImage"](
        header=hdr, format=fmt, data=np.frombuffer(payload, dtype=np.uint8)
    )


def camera_info(ts: Any, intr: CameraIntrinsics, hdr: Any, kind: str) -> Any:
    Info = ts.types["sensor_msgs/msg/CameraInfo"]
    Roi = ts.types["sensor_msgs/msg/RegionOfInterest"]
    k = intr.matrix.reshape(-1)
    p = np.concatenate([intr.matrix, np.zeros((3, 1))], axis=1).reshape(-1)
    fields = {"d": np.zeros(5), "k": k, "r": np.eye(3).reshape(-1), "p": p}
    if kind == "ros1":
        fields = {name.upper(): v for name, v in fields.items()}
    roi = Roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return Info(
        header=hdr,
        height=intr.height,
        width=intr.width,
        distortion_model="plumb_bob",
        binning_x=0,
        binning_y=0,
        roi=roi,
        **fields,
    )


def depth_message(ts: Any, frame: SourceFrame, encoding: str, hdr: Any) -> tuple[str, Any]:
    """(message type, message) of ``frame``'s depth in ``encoding`` (metres for 32FC1)."""
    metres = (frame.depth.astype(np.float64) * frame.depth_unit).astype(np.float32)
    metres[frame.depth == 0] = np.nan
    if encoding in ("16UC1", "mono16"):
        return "sensor_msgs/msg/Image", image(ts, frame.depth, encoding, hdr)
    if encoding == "32FC1":
        return "sensor_msgs/msg/Image", image(ts, metres, encoding, hdr)
    src = frame.depth if encoding == "compressedDepth-16UC1" else metres
    fmt, payload = encode_compressed_depth(src)
    return "sensor_msgs/msg/CompressedImage", compressed(ts, fmt, payload, hdr)


class _Writer:
    """One writer API over rosbags' ROS 1 and ROS 2 writers."""

    def __init__(self, path: Path, kind: str) -> None:
        from rosbags.rosbag1 import Writer as Writer1
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2

        self.kind, self.ts = kind, typestore(kind)
        if kind == "ros1":
            self.w: Any = Writer1(path)
        else:
            plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
            self.w = Writer2(path, version=9, storage_plugin=plugin)
        self.conns: dict[str, Any] = {}

    def __enter__(self) -> _Writer:
        self.w.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.w.close()

    def write(self, topic: str, msgtype: str, t: int, msg: Any) -> None:
        if topic not in self.conns:
            self.conns[topic] = self.w.add_connection(topic, msgtype, typestore=self.ts)
        ser = self.ts.serialize_ros1 if self.kind == "ros1" else self.ts.serialize_cdr
        self.w.write(self.conns[topic], t, bytes(ser(msg, msgtype)))


def recording_path(root: Path, kind: str, name: str = "rec") -> Path:
    """Where :func:`write_recording` puts a ``kind`` recording: a .bag file or a bag folder."""
    return root / (f"{name}.bag" if kind == "ros1" else name)


def write_recording(
    path: Path,
    frames: Sequence[SourceFrame] | Iterable[SourceFrame],
    *,
    kind: str,
    encoding: str = "16UC1",
    color: bool = True,
    labels: bool = True,
    info: bool = True,
    color_offset_ns: int = 0,
    labels_offset_ns: int = 0,
    period_ns: int = PERIOD_NS,
) -> Path:
    """Record ``frames`` at ``period_ns`` from :data:`T0_NS`: depth, CameraInfo (before each
    depth), colour (rgb8) and labels (16UC1 or mono8) with their stamp offsets; returns the
    recording (for ROS 2, the bag folder; its storage file is inside)."""
    with _Writer(path, kind) as w:
        for k, f in enumerate(frames):
            t = T0_NS + k * period_ns
            hdr = header(w.ts, t, CAMERA_FRAME, kind)
            if info:
                w.write(INFO, "sensor_msgs/msg/CameraInfo", t, camera_info(w.ts, f.intrinsics, hdr, kind))
            msgtype, msg = depth_message(w.ts, f, encoding, hdr)
            w.write(DEPTH, msgtype, t, msg)
            if color and f.color is not None:
                tc = t + color_offset_ns
                w.write(COLOR, "sensor_msgs/msg/Image", tc, image(w.ts, f.color, "rgb8", header(w.ts, tc, "c", kind)))
            if labels:
                tl = t + labels_offset_ns
                lab = f.labels.astype(np.uint16)
                w.write(LABELS, "sensor_msgs/msg/Image", tl, image(w.ts, lab, "16UC1", header(w.ts, tl, "l", kind)))
    return path


def storage_file(path: Path) -> Path:
    """A ROS 2 bag folder's storage file (the .db3 or .mcap itself)."""
    (file,) = [p for p in path.iterdir() if p.suffix in (".db3", ".mcap")]
    return file
