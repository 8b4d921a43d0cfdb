"""The ``thor-scene`` on-disk format: one frame of a synthetic scene with exact ground truth.

Written by :func:`thor.synthetic.generate_scenes` (through :func:`write_frame`, which
documents the files), read by :func:`read_frame` and by
:class:`thor.datasets.ThorSceneDataset`.  This module needs only the camera model and
Pillow, so reading scenes never imports the renderer.

Each file is written to a temporary name and moved into place (``os.replace``); the JSON
is written last, so a frame whose JSON exists is complete.

Visible fraction = pixels of the instance in the frame / pixels it covers when rendered
alone with the same camera (0 … 1; 0 when it is not in view).  Occlusion level
(:func:`occlusion_level`): *none* if the fraction is ≥ ``none_min_visible`` (0.95), *low*
if ≥ ``low_min_visible`` (0.5), else *high*.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from PIL import Image

from thor._files import brief, open_image, read_json
from thor._io import atomic_write, atomic_write_text
from thor.camera import CameraIntrinsics
from thor.errors import SceneError

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "InstanceInfo",
    "SceneFrame",
    "list_frames",
    "occlusion_level",
    "read_frame",
    "write_frame",
]

FORMAT_NAME = "thor-scene"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class InstanceInfo:
    """Ground truth of one instance in one frame."""

    id: int
    class_name: str
    visible_pixels: int
    unoccluded_pixels: int
    visible_fraction: float
    occlusion: str
    truncated: bool
    object_to_world: tuple[tuple[float, ...], ...]
    touching: tuple[int, ...] = ()
    source: str = ""

    def to_dict(self) -> dict[str, Any]:
        """The instance's entry in the frame's JSON."""
        return {
            "id": self.id,
            "class": self.class_name,
            "source": self.source,
            "object_to_world": [list(r) for r in self.object_to_world],
            "visible_pixels": self.visible_pixels,
            "unoccluded_pixels": self.unoccluded_pixels,
            "visible_fraction": self.visible_fraction,
            "occlusion": self.occlusion,
            "truncated": self.truncated,
            "touching": list(self.touching),
        }


@dataclass(frozen=True, eq=False)
class SceneFrame:
    """One camera's view of a scene: raw depth (H, W) uint16 in ``depth_unit`` metres,
    labels (H, W) uint8/uint16, intrinsics, camera-to-world pose (4×4), instances by id."""

    scene_id: str
    depth: NDArray[np.uint16] = field(repr=False)
    labels: NDArray[np.unsignedinteger] = field(repr=False)
    intrinsics: CameraIntrinsics
    camera_to_world: NDArray[np.float64] = field(repr=False)
    instances: dict[int, InstanceInfo]
    depth_unit: float = 0.001
    camera: str = ""
    scene_index: int = 0
    meta: dict[str, Any] = field(default_factory=dict, repr=False)

    @property
    def depth_m(self) -> NDArray[np.float64]:
        """Depth (H, W) in metres, NaN where invalid."""
        d = self.depth.astype(np.float64) * self.depth_unit
        d[self.depth == 0] = np.nan
        return d


def occlusion_level(visible_fraction: float, none_min: float = 0.95, low_min: float = 0.5) -> str:
    """``"none"`` if fraction ≥ ``none_min``, ``"low"`` if ≥ ``low_min``, else ``"high"``."""
    if visible_fraction >= none_min:
        return "none"
    if visible_fraction >= low_min:
        return "low"
    return "high"


def _save_png(arr: NDArray[Any], path: Path) -> None:
    atomic_write(path, lambda tmp: Image.fromarray(arr).save(tmp, format="PNG"))


def write_frame(frame: SceneFrame, out_dir: str | Path) -> Path:
    """Write ``frame`` as ``<id>_depth.png``, ``<id>_labels.png`` and ``<id>.json`` (last).

    ``<id>`` is ``<scene index:04d>_<camera name>``.  Returns the JSON path.

    - ``<id>_depth.png``: uint16 depth in units of ``depth_unit_m`` (1 mm), 0 = invalid;
      with sensor noise when the scene was generated with it.
    - ``<id>_labels.png``: instance ids, uint8 (uint16 when an id exceeds 255); 0 =
      background and table; ids are 1…K.  Labels come from the noiseless render, so a pixel
      can carry an id where the noisy depth is 0.
    - ``<id>.json``: ``{"format": "thor-scene", "version": 1, "scene_id", "scene_index",
      "camera", "depth_file", "labels_file", "depth_unit_m", "intrinsics" {fx, fy, cx, cy,
      width, height}, "camera_to_world" (4×4 row-major), "background_label": 0,
      "table" {"size_m": [x, y], "thickness_m"}, "noise" (parameters or null), "seed",
      "occlusion_thresholds" {"none_min_visible", "low_min_visible"}, "instances": [{"id",
      "class", "source", "object_to_world" (4×4), "visible_pixels", "unoccluded_pixels",
      "visible_fraction", "occlusion" ("none" | "low" | "high"), "truncated" (touches the
      image border when rendered alone), "touching" (ids whose convex footprints are within
      ``contact_tol_m``)}]}``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sid = frame.scene_id
    depth_name, labels_name = f"{sid}_depth.png", f"{sid}_labels.png"
    _save_png(np.ascontiguousarray(frame.depth, dtype=np.uint16), out / depth_name)
    _save_png(np.ascontiguousarray(frame.labels), out / labels_name)
    doc = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "scene_id": sid,
        "scene_index": frame.scene_index,
        "camera": frame.camera,
        "depth_file": depth_name,
        "labels_file": labels_name,
        "depth_unit_m": frame.depth_unit,
        "intrinsics": frame.intrinsics.to_dict(),
        "camera_to_world": np.asarray(frame.camera_to_world).tolist(),
        "background_label": 0,
        **frame.meta,
        "instances": [frame.instances[k].to_dict() for k in sorted(frame.instances)],
    }
    path = out / f"{sid}.json"
    return atomic_write_text(path, json.dumps(doc, indent=1, allow_nan=False) + "\n")


def read_frame(path: str | Path) -> SceneFrame:
    """Read a frame back from its JSON path (or the PNG paths' common ``<id>``).

    Raises :class:`SceneError` naming the file for missing files, bad metadata, or images
    that disagree with the metadata.
    """
    p = Path(path)
    if p.suffix != ".json":
        p = p.with_name(p.name.replace("_depth.png", "").replace("_labels.png", "") + ".json")
    if not p.is_file():
        raise SceneError(f"scene metadata {p} does not exist")
    doc = read_json(p, "scene metadata", error=SceneError)
    if not isinstance(doc, dict) or doc.get("format") != FORMAT_NAME:
        raise SceneError(f"{p} is not a {FORMAT_NAME} file (missing or wrong 'format' key)")
    if doc.get("version") != FORMAT_VERSION:
        raise SceneError(f"{p} has format version {doc.get('version')!r}; this reader handles {FORMAT_VERSION}")
    if not isinstance(doc.get("instances"), list):
        raise SceneError(f"scene metadata {p}: 'instances' must be a list of instance entries")
    try:
        intr = CameraIntrinsics.from_dict(doc["intrinsics"])
        pose = np.asarray(doc["camera_to_world"], dtype=np.float64)
        unit = float(doc["depth_unit_m"])
        depth_path = p.parent / doc["depth_file"]
        labels_path = p.parent / doc["labels_file"]
        inst_docs = doc["instances"]
        scene_id = str(doc["scene_id"])
        scene_index = int(doc.get("scene_index", 0))
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise SceneError(f"scene metadata {p} is malformed: {type(exc).__name__}: {brief(str(exc))}") from exc
    if pose.shape != (4, 4):
        raise SceneError(f"{p}: camera_to_world has shape {pose.shape}, expected (4, 4)")
    images: list[NDArray[Any]] = []
    for ip in (depth_path, labels_path):
        if not ip.is_file():
            raise SceneError(f"scene image {ip} (named in {p}) does not exist")
        with open_image(ip, "scene image", error=SceneError) as image:
            images.append(np.asarray(image))
    depth, labels = images
    for ip, im in ((depth_path, depth), (labels_path, labels)):
        if im.shape != intr.shape:
            raise SceneError(f"{ip}: image shape {im.shape} differs from the intrinsics {intr.shape}")
    if depth.dtype != np.uint16:
        raise SceneError(f"{depth_path}: depth dtype {depth.dtype}, expected uint16")
    instances: dict[int, InstanceInfo] = {}
    for d in inst_docs:
        try:
            info = InstanceInfo(
                id=int(d["id"]),
                class_name=str(d["class"]),
                visible_pixels=int(d["visible_pixels"]),
                unoccluded_pixels=int(d["unoccluded_pixels"]),
                visible_fraction=float(d["visible_fraction"]),
                occlusion=str(d["occlusion"]),
                truncated=bool(d["truncated"]),
                object_to_world=tuple(tuple(float(x) for x in r) for r in d["object_to_world"]),
                touching=tuple(int(x) for x in d.get("touching", ())),
                source=str(d.get("source", "")),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise SceneError(f"{p}: malformed instance entry {brief(d)}: {exc}") from exc
        instances[info.id] = info
    present = set(np.unique(labels).tolist()) - {background_label(doc, p)}
    unknown = present - set(instances)
    if unknown:
        raise SceneError(f"{labels_path}: label ids {sorted(unknown)} are not instances in {p}")
    meta = {k: doc[k] for k in ("table", "noise", "occlusion_thresholds", "contact_tol_m", "seed") if k in doc}
    return SceneFrame(
        scene_id=scene_id,
        depth=depth,
        labels=labels,
        intrinsics=intr,
        camera_to_world=pose,
        instances=instances,
        depth_unit=unit,
        camera=str(doc.get("camera", "")),
        scene_index=scene_index,
        meta=meta,
    )


def background_label(doc: dict[str, Any], path: Path) -> int:
    """The ``background_label`` of a frame's metadata (0 when absent), checked to be an integer."""
    value = doc.get("background_label", 0)
    if isinstance(value, bool) or not isinstance(value, int):
        raise SceneError(f"scene metadata {path}: background_label = {brief(value)}: must be an integer label id")
    return value


def list_frames(out_dir: str | Path) -> list[Path]:
    """JSON paths of the complete frames in ``out_dir``, sorted by name."""
    d = Path(out_dir)
    if not d.is_dir():
        raise SceneError(f"scene folder {d} does not exist")
    return sorted(q for q in d.glob("*.json") if not q.name.startswith("."))
