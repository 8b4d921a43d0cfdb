"""thor's own scene folders (``kind="thor"``): a folder written by ``thor scenes``
(``<id>.json``, ``<id>_depth.png``, ``<id>_labels.png``; a frame exists once its JSON
does).  Attributes: ``camera`` and ``seed`` (when stored) per frame, ``occlusion``
(``none``/``low``/``high``) and ``truncated`` (``yes``/``no``) per instance.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from thor._files import read_json
from thor.datasets.base import Dataset, DatasetFrame, GroundTruth, one_line, present_ids
from thor.errors import DatasetError

__all__ = ["ThorSceneDataset", "thor_doc", "thor_jsons"]


class ThorSceneDataset(Dataset):
    """A folder of :mod:`thor.scenes` frames (see the module docstring)."""

    kind = "thor"

    def __init__(self, root: Path, classes: Sequence[str] | None = None) -> None:
        super().__init__(root, classes)
        for p in thor_jsons(root):
            self._records[f"thor/{root.name}/{p.stem}"] = p  # unique across folders, as ycbv/<video>/<id>
        if not self._records:
            raise DatasetError(
                f"no thor scene frames found in {root}: expected <id>.json files written by "
                "thor.scenes (with <id>_depth.png and <id>_labels.png)"
            )

    def attribute_names(self) -> list[str]:
        return ["camera", "occlusion", "seed", "truncated"]

    def _read(self, frame_id: str, record: Any) -> DatasetFrame:
        from thor.errors import SceneError
        from thor.synthetic.scene_format import background_label, read_frame

        path: Path = record
        try:
            sf = read_frame(path)
        except SceneError as exc:
            raise DatasetError(str(exc)) from exc
        background = (background_label(thor_doc(path), path),)
        present = set(present_ids(sf.labels, background))
        instances: dict[int, GroundTruth] = {}
        for k in sorted(present & set(sf.instances)):
            info = sf.instances[k]
            cls = self._check_class(info.class_name, path)
            instances[k] = GroundTruth(
                k, cls, {"occlusion": info.occlusion, "truncated": "yes" if info.truncated else "no"}
            )
        attrs = {"camera": sf.camera}
        if "seed" in sf.meta:
            attrs["seed"] = str(sf.meta["seed"])
        return DatasetFrame(
            frame_id=frame_id,
            depth=sf.depth,
            depth_unit=sf.depth_unit,
            labels=sf.labels,
            intrinsics=sf.intrinsics,
            color=None,
            instances=instances,
            attributes=attrs,
            background_ids=background,
            skipped={},
        )

    def _collect_classes(self) -> set[str]:
        out: set[str] = set()
        for path in self._records.values():
            doc = thor_doc(path)
            try:
                names = [str(d["class"]) for d in doc["instances"]]
            except (KeyError, TypeError) as exc:
                raise DatasetError(f"{path}: malformed 'instances' ({one_line(exc)})") from exc
            out.update(self._check_class(n, path) for n in names)
        return out


def thor_doc(path: Path) -> dict[str, Any]:
    """The JSON object in the scene metadata file ``path`` (:class:`~thor.errors.DatasetError` otherwise)."""
    doc = read_json(path, "scene metadata", error=DatasetError)
    if not isinstance(doc, dict):
        raise DatasetError(f"{path}: scene metadata is a {type(doc).__name__}, expected a JSON object")
    return doc


def thor_jsons(root: Path) -> list[Path]:
    """The ``*.json`` files directly in ``root`` (hidden ones left out), sorted: a thor scene folder's frames."""
    return sorted(q for q in root.glob("*.json") if not q.name.startswith(".") and q.is_file())
