"""UW-IS Occluded (``kind="uwis"``).

Layout: ``<root>/<video>/images/<id>_rgb.png``, ``<id>_depth.png`` (uint16, mm),
``<id>_labels.png`` (8-bit instance ids, 0 = background) and ``<id>_poses.yaml``
(``object name: {label: <instance id>, pose: ...}``).  ``<root>`` may also be one video
folder (the one holding ``images/``).  The video number is the trailing integer of the
folder name (zero padding allowed).  The camera is fixed (:data:`UWIS_INTRINSICS`,
1280×720); an image of another size is an error naming the file unless ``intrinsics=`` is
passed.  UW-IS object names map to the library's YCB names through :data:`UWIS_TO_YCB`;
the objects without a mesh (:data:`UWIS_NO_MESH`) are skipped (``DatasetFrame.skipped``)
unless ``classes`` holds them.  Attributes: :class:`UwisDataset`.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from thor._files import brief, read_yaml
from thor.camera import CameraIntrinsics
from thor.datasets.base import (
    Dataset,
    DatasetFrame,
    GroundTruth,
    check_intrinsics,
    present_ids,
    read_frame_images,
)
from thor.errors import DatasetError

__all__ = [
    "UWIS_CLASSES",
    "UWIS_INTRINSICS",
    "UWIS_LOUNGE_FIRST_VIDEO",
    "UWIS_NO_MESH",
    "UWIS_OCCLUSION_LEVELS",
    "UWIS_TO_YCB",
    "UWIS_VIDEOS",
    "UwisDataset",
    "uwis_video_attributes",
    "uwis_video_dirs",
]

#: UW-IS Occluded's fixed camera (the RealSense D435 of paper Sec. V-B; values as in the authors'
#: reference code), pixels; 1280×720.
UWIS_INTRINSICS = CameraIntrinsics(fx=920.458618, fy=921.807800, cx=626.486084, cy=358.848206, width=1280, height=720)
#: Videos 1…166 are the warehouse, 167 and up the lounge.
UWIS_LOUNGE_FIRST_VIDEO = 167
#: The 17 UW-IS class names of the reference (UW-IS spelling).
UWIS_CLASSES = (
    "potted_meat_can", "screw_driver", "padlock", "mug", "tomato_soup", "mustard_bottle",
    "bowl", "foam_brick", "scissors", "bleach_cleanser", "tennis_ball", "spoon",
    "pitcher_base", "clamp", "plate", "hammer", "gelatin_box",
)  # fmt: skip
#: UW-IS names that differ from the YCB file names the library uses; others are identical.
UWIS_TO_YCB: dict[str, str] = {
    "screw_driver": "phillips_screwdriver",
    "tomato_soup": "tomato_soup_can",
    "clamp": "large_clamp",
}
#: UW-IS objects without a mesh: skipped (paper Sec. VI-A1 uses only objects with scanned meshes).
UWIS_NO_MESH = ("ice_cream", "hot_sauce", "chips_can")
#: Separation level -> occlusion attribute.
UWIS_OCCLUSION_LEVELS = {1: "none", 2: "low", 3: "high"}


def _uwis_table() -> dict[int, tuple[int, int, str]]:
    # The evaluation videos (not listed in the paper; the authors' reference code groups them by
    # occlusion level x category): (separation level, lighting) rows x category columns -> videos.
    rows = {
        (1, 1): ((41, 42, 176, 177), (32, 33, 167, 168), (50, 51, 185, 186)),
        (2, 1): ((44, 45, 179, 180), (35, 36, 170, 171), (53, 54, 188, 189)),
        (3, 1): ((46, 48, 182, 183), (38, 39, 173, 174), (56, 57, 191, 192)),
        (1, 2): ((68, 69, 203, 204), (77, 78, 212, 213), (59, 60, 194, 195)),
        (2, 2): ((71, 72, 206, 207), (80, 81, 215, 216), (62, 63, 197, 198)),
        (3, 2): ((74, 75, 209, 210), (83, 84, 218, 219), (65, 66, 200, 201)),
    }
    table: dict[int, tuple[int, int, str]] = {}
    for (level, light), cols in rows.items():
        for category, videos in zip(("kitchen", "food", "tools"), cols, strict=True):
            for v in videos:
                table[v] = (level, light, category)
    return table


#: Video number -> (separation level 1/2/3, lighting 1/2, category), as tabulated in ``_uwis_table``.
UWIS_VIDEOS: dict[int, tuple[int, int, str]] = _uwis_table()


def uwis_video_attributes(video: int) -> dict[str, str]:
    """Frame attributes of UW-IS video ``video``: ``environment`` and ``sequence`` always;
    ``occlusion``, ``lighting``, ``category`` for the videos of :data:`UWIS_VIDEOS`."""
    attrs = {
        "environment": "warehouse" if video < UWIS_LOUNGE_FIRST_VIDEO else "lounge",
        "sequence": str(video),
    }
    if video in UWIS_VIDEOS:
        level, light, category = UWIS_VIDEOS[video]
        attrs.update(occlusion=UWIS_OCCLUSION_LEVELS[level], lighting=str(light), category=category)
    return attrs


_UWIS_FILE = re.compile(r"^(?P<id>.+)_(?P<part>rgb|depth|labels)\.png$|^(?P<yid>.+)_poses\.yaml$")


@dataclass(frozen=True)
class _UwisRecord:
    video: int
    files: dict[str, Path]  # part -> path; parts rgb (optional), depth, labels, poses


class UwisDataset(Dataset):
    """UW-IS Occluded (layout: the module docstring).

    Attributes: ``environment`` (videos 1-166 ``warehouse``, 167+ ``lounge``), ``sequence`` (the
    video number), and for the videos of :data:`UWIS_VIDEOS` (the reference's evaluation table)
    ``occlusion`` (``none``/``low``/``high``), ``lighting`` (``1``/``2``) and ``category``
    (``kitchen``/``food``/``tools``); each instance carries the video's ``occlusion`` too.
    """

    kind = "uwis"

    def __init__(
        self,
        root: Path,
        classes: Sequence[str] | None = None,
        intrinsics: CameraIntrinsics | None = None,
    ) -> None:
        super().__init__(root, classes)
        self.intrinsics = UWIS_INTRINSICS if intrinsics is None else intrinsics
        for video_dir in uwis_video_dirs(root):
            m = re.search(r"(\d+)$", video_dir.name)
            if m is None:
                raise DatasetError(
                    f"{video_dir}: UW-IS video folder name has no trailing video number (expected e.g. 41 or 0041)"
                )
            video = int(m.group(1))
            images = video_dir / "images"
            stems: dict[str, dict[str, Path]] = {}
            for p in sorted(images.iterdir()):
                fm = _UWIS_FILE.match(p.name)
                if fm is None or not p.is_file():
                    continue
                stem, part = (fm["id"], fm["part"]) if fm["id"] is not None else (fm["yid"], "poses")
                stems.setdefault(stem, {})[part] = p
            for stem, files in stems.items():
                for part, suffix in (("depth", "_depth.png"), ("labels", "_labels.png"), ("poses", "_poses.yaml")):
                    if part not in files:
                        have = ", ".join(sorted(f.name for f in files.values()))
                        raise DatasetError(
                            f"{images / (stem + suffix)} is missing (found {have}); each UW-IS "
                            "frame needs <id>_depth.png, <id>_labels.png and <id>_poses.yaml "
                            "(<id>_rgb.png optional)"
                        )
                self._records[f"uwis/{video_dir.name}/{stem}"] = _UwisRecord(video, files)
        if not self._records:
            raise DatasetError(
                f"no UW-IS frames found under {root}: expected <video>/images/<id>_depth.png, "
                "<id>_labels.png and <id>_poses.yaml"
            )

    def attribute_names(self) -> list[str]:
        return ["category", "environment", "lighting", "occlusion", "sequence"]

    def _poses(self, path: Path) -> dict[str, int]:
        """``<id>_poses.yaml`` -> {UW-IS object name: label id}."""
        doc = read_yaml(path, "UW-IS poses file", error=DatasetError)
        if not isinstance(doc, dict) or not doc:
            raise DatasetError(
                f"{path}: expected a YAML mapping object name -> {{label: <instance id>, pose: ...}}, "
                f"got {type(doc).__name__}"
            )
        out: dict[str, int] = {}
        seen: dict[int, str] = {}
        for name, entry in doc.items():
            label = entry.get("label") if isinstance(entry, dict) else None
            if isinstance(label, bool) or not isinstance(label, int):
                raise DatasetError(
                    f"{path}: object {brief(name)} has no integer 'label' (got {brief(entry)}); expected "
                    "name -> {label: <instance id in the labels PNG>, pose: ...}"
                )
            if label in seen:
                raise DatasetError(f"{path}: objects {brief(seen[label])} and {brief(name)} share label {label}")
            seen[label] = str(name)
            out[str(name)] = label
        return out

    def _resolve(self, name: str, where: Path) -> tuple[str | None, str | None]:
        """UW-IS name -> (library class, None) or (None, skip reason)."""
        mapped = UWIS_TO_YCB.get(name, name)
        lib = self._library_classes
        if name in UWIS_NO_MESH and (lib is None or mapped not in lib):
            return None, f"class {name} has no mesh"
        return self._check_class(mapped, where, name), None

    def _read(self, frame_id: str, record: Any) -> DatasetFrame:
        rec: _UwisRecord = record
        f = rec.files
        depth, labels, color = read_frame_images(f["depth"], f["labels"], f.get("rgb"))
        check_intrinsics(f["depth"], depth.shape, self.intrinsics, "UW-IS")
        poses = self._poses(f["poses"])
        attrs = uwis_video_attributes(rec.video)
        inst_attrs = {"occlusion": attrs["occlusion"]} if "occlusion" in attrs else {}
        background = (0,)
        present = set(present_ids(labels, background))
        instances: dict[int, GroundTruth] = {}
        skipped: dict[int, str] = {}
        for name, label in poses.items():
            if label not in present:
                continue
            cls, reason = self._resolve(name, f["poses"])
            if cls is None:
                skipped[label] = str(reason)
            else:
                instances[label] = GroundTruth(label, cls, dict(inst_attrs))
        for label in sorted(present - set(poses.values())):
            skipped[label] = f"label {label} has no entry in {f['poses'].name}"
        return DatasetFrame(
            frame_id=frame_id,
            depth=depth,
            depth_unit=1e-3,
            labels=labels,
            intrinsics=self.intrinsics,
            color=color,
            instances=instances,
            attributes=attrs,
            background_ids=background,
            skipped=skipped,
        )

    def _collect_classes(self) -> set[str]:
        out: set[str] = set()
        for rec in self._records.values():
            for name in self._poses(rec.files["poses"]):
                cls, _ = self._resolve(name, rec.files["poses"])
                if cls is not None:
                    out.add(cls)
        return out


def uwis_video_dirs(root: Path) -> list[Path]:
    """Video folders (holding ``images/``) of a UW-IS root, or the root if it is one."""
    if (root / "images").is_dir():
        return [root]

    def number(d: Path) -> tuple[int, str]:
        m = re.search(r"(\d+)$", d.name)
        return (int(m.group(1)) if m else -1, d.name)

    return sorted((d for d in root.iterdir() if d.is_dir() and (d / "images").is_dir()), key=number)
