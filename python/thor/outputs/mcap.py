"""Results as an MCAP recording on the source recording's clock (rosbags, the ``ros`` extra).

One message per frame on each of two topics, logged and stamped at the depth message's
header stamp, with its ``frame_id`` (the camera frame):

- ``/thor/detections``, ``vision_msgs/msg/Detection3DArray`` (ROS 2 Humble's definitions,
  registered with rosbags, so the schema and its RIHS01 hash are the package's): one
  ``Detection3D`` per instance with a cloud; ``id`` the label id; ``bbox`` the cloud's
  axis-aligned box in the camera frame; ``results`` the top-k (class, probability) with the
  centroid as pose -- for ``unknown`` one hypothesis ``"unknown"`` scored by the novelty,
  for ``failed`` one ``"failed"`` scored 0.
- ``/thor/results``, ``std_msgs/msg/String``: a JSON document (:data:`FORMAT`) of every
  instance -- status, label, probability, novelty, top-k, reason, mask pixels and box,
  centroid, box centre and extents (metres) -- with the stamp, frame_id and source.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

import numpy as np

from thor._extras import requires
from thor._outputs import check_output_path
from thor.outputs import publish_file

if TYPE_CHECKING:
    from thor.outputs.geometry import InstanceGeometry
    from thor.recognize import FrameRecognition, InstanceRecognition

__all__ = ["DETECTIONS_TOPIC", "FORMAT", "RESULTS_TOPIC", "VISION_MSGS", "ResultsWriter", "typestore"]

DETECTIONS_TOPIC = "/thor/detections"
RESULTS_TOPIC = "/thor/results"
#: ``format`` and ``version`` of the JSON documents on :data:`RESULTS_TOPIC`.
FORMAT = {"format": "thor-results", "version": 1}

#: vision_msgs 4.x (ROS 2 Humble and later) message definitions, comments left out.
VISION_MSGS = {
    "vision_msgs/msg/ObjectHypothesis": "string class_id\nfloat64 score\n",
    "vision_msgs/msg/ObjectHypothesisWithPose": (
        "vision_msgs/ObjectHypothesis hypothesis\ngeometry_msgs/PoseWithCovariance pose\n"
    ),
    "vision_msgs/msg/BoundingBox3D": "geometry_msgs/Pose center\ngeometry_msgs/Vector3 size\n",
    "vision_msgs/msg/Detection3D": (
        "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n"
        "vision_msgs/BoundingBox3D bbox\nstring id\n"
    ),
    "vision_msgs/msg/Detection3DArray": "std_msgs/Header header\nvision_msgs/Detection3D[] detections\n",
}


def typestore() -> Any:
    """rosbags' ROS 2 Humble store with :data:`VISION_MSGS` registered."""
    with requires("ros", "writing results recordings (thor.outputs.mcap)"):
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    store = get_typestore(Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    for name, text in VISION_MSGS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def _instance_doc(r: InstanceRecognition, g: InstanceGeometry | None) -> dict[str, Any]:
    doc: dict[str, Any] = {
        "instance_id": r.instance_id,
        "status": r.status,
        "label": r.label,
        "probability": r.probability,
        "novelty": r.novelty,
        "novelty_kind": r.novelty_kind,
        "top_k": [[c, p] for c, p in r.top_k],
        "reason": r.reason,
        "stage": r.stage,
    }
    doc.update(g.to_dict() if g is not None else {"pixels": None, "box": None, "n_points": 0})
    return doc


class ResultsWriter:
    """Write one frame's results per :meth:`write` into the MCAP file ``path`` (the module
    docstring says what); use as a context manager.  The file appears, complete, when the
    block ends without an error; on an error nothing is left at ``path``.  ``path`` is
    checked for writability here, before any work (:class:`~thor.errors.OutputPathError`)."""

    def __init__(self, path: str | os.PathLike[str], *, source: str = "") -> None:
        self.path = check_output_path(path, "results recording", kind="file")
        self.source = source
        self.frames = 0
        self._dir: Path | None = None
        self._writer: Any = None

    def __enter__(self) -> ResultsWriter:
        with requires("ros", "writing results recordings (thor.outputs.mcap)"):
            from rosbags.rosbag2 import StoragePlugin, Writer
        self.ts = typestore()
        parent = self.path.absolute().parent
        parent.mkdir(parents=True, exist_ok=True)  # checked writable by check_output_path
        self._dir = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=parent))
        self._writer = Writer(self._dir / "bag", version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._det = self._writer.add_connection(DETECTIONS_TOPIC, "vision_msgs/msg/Detection3DArray", typestore=self.ts)
        self._json = self._writer.add_connection(RESULTS_TOPIC, "std_msgs/msg/String", typestore=self.ts)
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        assert self._dir is not None
        try:
            if exc_type is None:
                self._writer.close()
                (mcap,) = (self._dir / "bag").glob("*.mcap")
                publish_file(mcap, self.path)
            else:
                self._writer.abort()
        finally:
            shutil.rmtree(self._dir, ignore_errors=True)

    def _header(self, stamp_ns: int, frame_id: str) -> Any:
        t = self.ts.types
        stamp = t["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
        return t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    def _detection(self, header: Any, r: InstanceRecognition, g: InstanceGeometry) -> Any:
        t = self.ts.types
        assert g.centroid is not None and g.center is not None and g.extents is not None
        orientation = t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)

        def pose(p: tuple[float, float, float]) -> Any:
            return t["geometry_msgs/msg/Pose"](
                position=t["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]), orientation=orientation
            )

        if r.status == "ok":
            scored = list(r.top_k) or [(r.label or "", r.probability or 0.0)]
        elif r.status == "unknown":
            scored = [("unknown", r.novelty if r.novelty is not None else 0.0)]
        else:
            scored = [("failed", 0.0)]
        results = [
            t["vision_msgs/msg/ObjectHypothesisWithPose"](
                hypothesis=t["vision_msgs/msg/ObjectHypothesis"](class_id=str(c), score=float(p)),
                pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose(g.centroid), covariance=np.zeros(36)),
            )
            for c, p in scored
        ]
        size = t["geometry_msgs/msg/Vector3"](x=g.extents[0], y=g.extents[1], z=g.extents[2])
        bbox = t["vision_msgs/msg/BoundingBox3D"](center=pose(g.center), size=size)
        return t["vision_msgs/msg/Detection3D"](header=header, results=results, bbox=bbox, id=str(r.instance_id))

    def write(
        self,
        stamp_ns: int,
        frame_id: str,
        result: FrameRecognition,
        geometry: dict[int, InstanceGeometry],
        extra: dict[str, Any] | None = None,
    ) -> None:
        """One frame: its results ``result``, the instances' ``geometry``
        (:func:`thor.outputs.geometry.frame_geometry`), at header stamp ``stamp_ns`` (ns) in
        camera frame ``frame_id``; ``extra`` is merged into the JSON document."""
        header = self._header(stamp_ns, frame_id)
        dets = [
            self._detection(header, r, g)
            for r in result.instances
            if (g := geometry.get(r.instance_id)) is not None and g.centroid is not None
        ]
        array = self.ts.types["vision_msgs/msg/Detection3DArray"](header=header, detections=dets)
        self._writer.write(self._det, stamp_ns, self.ts.serialize_cdr(array, "vision_msgs/msg/Detection3DArray"))
        doc = {
            **FORMAT,
            "stamp": {"sec": stamp_ns // 1_000_000_000, "nanosec": stamp_ns % 1_000_000_000},
            "stamp_ns": stamp_ns,
            "frame_id": frame_id,
            "source": self.source,
            "total_ms": result.total_ms,
            "instances": [_instance_doc(r, geometry.get(r.instance_id)) for r in result.instances],
            **(extra or {}),
        }
        text = self.ts.types["std_msgs/msg/String"](data=json.dumps(doc, allow_nan=False))
        self._writer.write(self._json, stamp_ns, self.ts.serialize_cdr(text, "std_msgs/msg/String"))
        self.frames += 1
