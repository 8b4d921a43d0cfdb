"""Results as a Rerun recording (``.rrd``; rerun-sdk, the ``rerun`` extra), per frame on the
source recording's timeline ``stamp`` (header stamps) and on ``frame`` (the frame's index).

Entities: ``camera`` (3-D, the OpenCV camera frame, metres) holds ``camera/instances`` (one
``Boxes3D`` per frame: each instance's axis-aligned box, labelled ``id: label p``) and
``camera/cloud`` (``Points3D``: the clouds the descriptor saw, coloured by instance id);
``camera/image`` is the pinhole (the frame's intrinsics) with ``depth``, ``rgb`` and
``segmentation`` (the label image, its ids annotated with the answers) below it.
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from thor._extras import requires
from thor._outputs import check_output_path
from thor.camera import CameraIntrinsics
from thor.outputs import publish_file

if TYPE_CHECKING:
    from thor.outputs.geometry import InstanceGeometry
    from thor.recognize import FrameRecognition, InstanceRecognition

__all__ = ["RerunWriter"]


def _caption(r: InstanceRecognition) -> str:
    if r.status == "ok":
        return f"{r.instance_id}: {r.label} {r.probability or 0.0:.2f}"
    return f"{r.instance_id}: {r.status}"


class RerunWriter:
    """Log frames with :meth:`log` into the Rerun recording ``path``; use as a context
    manager.  The file appears, complete, when the block ends without an error.  ``path``
    is checked for writability here, before any work."""

    def __init__(self, path: str | os.PathLike[str], *, application_id: str = "thor", name: str = "") -> None:
        self.path = check_output_path(path, "Rerun recording", kind="file")
        self.application_id, self.name = application_id, name
        self.frames = 0
        self._tmp: Path | None = None

    def __enter__(self) -> RerunWriter:
        with requires("rerun", "writing Rerun recordings (--rerun)"):
            import rerun as rr
        self.rr = rr
        self.path.absolute().parent.mkdir(parents=True, exist_ok=True)  # checked writable by check_output_path
        self._tmp = self.path.absolute().parent / f".{self.path.name}.{secrets.token_hex(4)}.tmp"
        self.rec = rr.RecordingStream(self.application_id)
        if self.name:
            self.rec.send_recording_name(self.name)
        self.rec.save(str(self._tmp))
        self.rec.log("camera", rr.ViewCoordinates.RDF, static=True)
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        assert self._tmp is not None
        try:
            self.rec.flush()
            self.rec.disconnect()
            if exc_type is None:
                publish_file(self._tmp, self.path)
        finally:
            self._tmp.unlink(missing_ok=True)

    def log(
        self,
        stamp_ns: int,
        index: int,
        depth: NDArray[Any],
        depth_unit: float,
        intrinsics: CameraIntrinsics,
        color: NDArray[np.uint8] | None,
        labels: NDArray[Any],
        result: FrameRecognition,
        geometry: dict[int, InstanceGeometry],
    ) -> None:
        """One frame: the images, the segmentation, each instance's box and cloud."""
        rr, rec = self.rr, self.rec
        rec.set_time("stamp", timestamp=np.datetime64(int(stamp_ns), "ns"))
        rec.set_time("frame", sequence=int(index))
        rec.log(
            "camera/image",
            rr.Pinhole(image_from_camera=intrinsics.matrix, resolution=[intrinsics.width, intrinsics.height]),
        )
        rec.log("camera/image/depth", rr.DepthImage(depth, meter=1.0 / depth_unit))
        if color is not None:
            rec.log("camera/image/rgb", rr.Image(color))
        captions = [(r.instance_id, _caption(r)) for r in result.instances]
        rec.log("camera/image/segmentation", rr.AnnotationContext(captions))
        rec.log("camera/image/segmentation", rr.SegmentationImage(np.asarray(labels).astype(np.uint16)))
        boxed = [(r, g) for r in result.instances if (g := geometry.get(r.instance_id)) is not None and g.center]
        rec.log(
            "camera/instances",
            rr.Boxes3D(
                centers=[g.center for _, g in boxed],
                half_sizes=[tuple(e / 2 for e in g.extents or (0, 0, 0)) for _, g in boxed],
                labels=[_caption(r) for r, _ in boxed],
                class_ids=[r.instance_id for r, _ in boxed],
            ),
        )
        clouds = [g for _, g in boxed if g.n_points]
        points = np.concatenate([g.points for g in clouds]) if clouds else np.zeros((0, 3), np.float32)
        ids = np.concatenate([np.full(g.n_points, g.instance_id) for g in clouds]) if clouds else np.zeros(0, int)
        rec.log("camera/cloud", rr.Points3D(points, class_ids=ids))
        self.frames += 1
