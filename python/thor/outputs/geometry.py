"""What a results recording says of each instance besides its answer: the mask (pixel count
and box) and the 3-D geometry of the cloud the descriptor saw -- the instance's valid depth
pixels back-projected (:func:`thor.frames.extract_instances`), voxel-downsampled and cleaned
of outliers (:func:`thor.preprocess.preprocess_cloud`), in metres in the camera frame (OpenCV:
x right, y down, z forward).  An instance whose cloud cannot be made has no 3-D fields.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from thor.camera import CameraIntrinsics
from thor.errors import ThorValueError
from thor.frames import FrameParams, extract_instances
from thor.preprocess import PreprocessParams, preprocess_cloud

if TYPE_CHECKING:
    from thor.recognize import FrameRecognition

__all__ = ["InstanceGeometry", "frame_geometry"]

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, eq=False)
class InstanceGeometry:
    """One instance's mask and cloud summary.

    ``pixels``: labelled pixels; ``box``: their ``(u_min, v_min, u_max, v_max)`` (inclusive
    pixel columns and rows); ``n_points``: points of the cloud; ``centroid``: their mean;
    ``center`` / ``extents``: the axis-aligned box of the cloud in the camera frame (its
    middle and its size along x, y, z), metres; ``points``: the cloud (n, 3) metres."""

    instance_id: int
    pixels: int
    box: tuple[int, int, int, int] | None
    n_points: int = 0
    centroid: Vec3 | None = None
    center: Vec3 | None = None
    extents: Vec3 | None = None
    points: NDArray[np.float32] = field(default_factory=lambda: np.zeros((0, 3), np.float32), repr=False)

    def to_dict(self) -> dict[str, Any]:
        """The JSON fields (the cloud itself is left out)."""
        return {
            "pixels": self.pixels,
            "box": None if self.box is None else list(self.box),
            "n_points": self.n_points,
            "centroid": None if self.centroid is None else list(self.centroid),
            "center": None if self.center is None else list(self.center),
            "extents": None if self.extents is None else list(self.extents),
        }


def _vec(v: NDArray[Any]) -> Vec3:
    return (float(v[0]), float(v[1]), float(v[2]))


def _mask_box(labels: NDArray[Any], inst: int) -> tuple[int, tuple[int, int, int, int] | None]:
    rows, cols = np.nonzero(labels == inst)
    if rows.size == 0:
        return 0, None
    return int(rows.size), (int(cols.min()), int(rows.min()), int(cols.max()), int(rows.max()))


def frame_geometry(
    depth: NDArray[Any],
    labels: NDArray[Any],
    intrinsics: CameraIntrinsics,
    result: FrameRecognition,
    frame_params: FrameParams,
    preprocess: PreprocessParams,
) -> dict[int, InstanceGeometry]:
    """:class:`InstanceGeometry` of every instance of ``result`` (id -> geometry), from the
    frame it was recognized on and the recognizer's frame and preprocessing parameters."""
    ids = [r.instance_id for r in result.instances]
    if not ids:
        return {}
    present = set(np.unique(labels).tolist())
    extracted = extract_instances(
        depth, labels, intrinsics, params=frame_params, instance_ids=[i for i in ids if i in present]
    )
    out: dict[int, InstanceGeometry] = {}
    for inst in ids:
        pixels, box = _mask_box(labels, inst)
        res = extracted.get(inst)
        if res is None or res.cloud is None:
            out[inst] = InstanceGeometry(inst, pixels, box)
            continue
        try:
            pc = preprocess_cloud(res.cloud.points, preprocess, res.cloud.boundary, name=f"instance {inst}")
            pts = pc.points / pc.sigma_s
        except ThorValueError:  # no cloud survives preprocessing: the instance failed there too
            out[inst] = InstanceGeometry(inst, pixels, box)
            continue
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        out[inst] = InstanceGeometry(
            inst,
            pixels,
            box,
            n_points=int(pts.shape[0]),
            centroid=_vec(pts.mean(axis=0)),
            center=_vec((lo + hi) / 2),
            extents=_vec(hi - lo),
            points=pts.astype(np.float32),
        )
    return out
