"""YCB-Video (``kind="ycbv"``): real RGB-D frames of the YCB objects, in two layouts.

**The dataset's own layout**: ``<root>/data/<video>/<NNNNNN>-color.png``, ``-depth.png``
(uint16, metres = value / ``factor_depth``), ``-label.png`` (8-bit: each pixel's *class*
index 1..21 of :data:`YCBV_CLASSES`, 0 = background; every class occurs at most once per
frame, so the class index is also the instance id) and ``-meta.mat`` (MATLAB file with
``cls_indexes``, ``factor_depth`` and the 3×3 ``intrinsic_matrix``).  ``<root>`` may be the
dataset folder, its ``data/`` folder or one video folder.  Attributes: ``sequence`` (the
video folder's name).  Class names are the YCB mesh names without their number
(``002_master_chef_can`` -> ``master_chef_can``).

**Frames with an instance label map and a class table** (e.g. a few frames labelled by
hand): see :class:`YcbvDataset`.  The depth unit comes from each frame's ``factor_depth``
(or ``depth_scale``): YCB-Video stores 10,000 units per metre, not millimetres.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from thor._files import read_json
from thor.camera import MAX_CAMERA_FILE_BYTES, CameraIntrinsics, depth_unit_from_scale
from thor.datasets.base import (
    Dataset,
    DatasetFrame,
    GroundTruth,
    check_intrinsics,
    one_line,
    present_ids,
    read_frame_images,
)
from thor.errors import DatasetError, IntrinsicsError

__all__ = ["YCBV_CLASSES", "YcbvDataset", "is_ycbv_folder"]

#: YCB-Video's 21 classes in the order of its label indices 1..21 (its ``classes.txt``),
#: named as the YCB meshes are (without the number prefix).
YCBV_CLASSES = (
    "master_chef_can", "cracker_box", "sugar_box", "tomato_soup_can", "mustard_bottle",
    "tuna_fish_can", "pudding_box", "gelatin_box", "potted_meat_can", "banana", "pitcher_base",
    "bleach_cleanser", "bowl", "mug", "power_drill", "wood_block", "scissors", "large_marker",
    "large_clamp", "extra_large_clamp", "foam_brick",
)  # fmt: skip

_META = re.compile(r"^(?P<id>\d+)-meta\.mat$")
#: What a -meta.mat may hold before it is read: its file (the dataset's hold poses and a
#: 640x480x3 vertex map, a few MB compressed), and each of the variables thor reads.
_MAX_META_BYTES = 64 * 2**20
_MAX_META_ELEMENTS = 1000
_META_VARS = ("cls_indexes", "factor_depth", "intrinsic_matrix")
_TABLE_DEPTH = re.compile(r"^(?P<id>.+)-depth\.png$")


@dataclass(frozen=True)
class _Record:
    sequence: str
    depth: Path
    labels: Path
    color: Path | None
    meta: Path | None  # the dataset's own layout; None for a class-table folder
    name: str  # the frame's key in classes.json


def is_ycbv_folder(root: Path) -> bool:
    """Whether ``root`` looks like either YCB-Video layout (cheap: names only)."""
    if _is_table_folder(root):
        return True
    return bool(_video_dirs(root))


def _is_table_folder(root: Path) -> bool:
    """``<name>-labels.png`` frames with a ``classes.json`` (ground truth) or, for
    recognition without ground truth, a ``camera.json``."""
    has_table = (root / "classes.json").is_file() or (root / "camera.json").is_file()
    return has_table and any(root.glob("*-labels.png"))


def _video_dirs(root: Path) -> list[Path]:
    """Folders holding ``NNNNNN-meta.mat`` files: ``root`` itself, ``root/*`` or ``root/data/*``."""
    for base in (root, root / "data"):
        if base.is_dir():
            if any(_META.match(p.name) for p in base.glob("*-meta.mat")):
                return [base]
            dirs = sorted(d for d in base.iterdir() if d.is_dir() and any(d.glob("*-meta.mat")))
            if dirs:
                return dirs
    return []


def _depth_unit(scale: object, where: str, key: str) -> float:
    """Metres per raw unit from a depth scale (raw units per metre), as a DatasetError."""
    try:
        return depth_unit_from_scale(scale, where, key)
    except IntrinsicsError as exc:
        raise DatasetError(str(exc)) from None


def _intrinsics_of(k: np.ndarray[Any, np.dtype[np.float64]], shape: tuple[int, ...], where: Path) -> CameraIntrinsics:
    try:
        return CameraIntrinsics.from_matrix(k, width=shape[1], height=shape[0])
    except IntrinsicsError as exc:
        raise DatasetError(f"{where}: {exc}") from None


class YcbvDataset(Dataset):
    """YCB-Video frames, in either layout of the module docstring.

    Frames with an instance label map and a class table: ``<root>/<name>-color.png``
    (optional), ``<name>-depth.png``, ``<name>-labels.png`` (instance ids, 0 = background),
    ``<root>/camera.json`` (``fx, fy, cx, cy, width, height`` and ``depth_scale``, raw depth
    units per metre) and ``<root>/classes.json`` (``{"<name>": {"<instance id>": "<class>" or
    null}}``; ``null`` marks an object that is not a YCB object, which is skipped with that
    reason, as is an id the table does not list).  Without ``classes.json`` the frames have no
    ground truth (every instance is skipped with that reason): they can be recognized
    (``thor recognize --folder``), not scored.  Attributes: ``sequence`` (the folder's name).
    """

    kind = "ycbv"

    def __init__(
        self,
        root: Path,
        classes: Sequence[str] | None = None,
        intrinsics: CameraIntrinsics | None = None,
    ) -> None:
        super().__init__(root, classes)
        self._intrinsics_override = intrinsics
        self._table: dict[str, dict[str, str | None]] | None = None
        self._table_camera: tuple[CameraIntrinsics, float] | None = None
        if _is_table_folder(root):
            self._scan_table_folder(root)
        else:
            for video in _video_dirs(root):
                for meta in sorted(video.glob("*-meta.mat")):
                    m = _META.match(meta.name)
                    if m is None:
                        continue
                    fid = m.group("id")
                    color = video / f"{fid}-color.png"
                    self._records[f"ycbv/{video.name}/{fid}"] = _Record(
                        video.name,
                        video / f"{fid}-depth.png",
                        video / f"{fid}-label.png",
                        color if color.is_file() else None,
                        meta,
                        fid,
                    )
        if not self._records:
            raise DatasetError(
                f"no YCB-Video frames found under {root}: expected data/<video>/<NNNNNN>-meta.mat with "
                "-color/-depth/-label.png, or <name>-depth.png + <name>-labels.png with classes.json and camera.json"
            )

    # -- the class-table layout -----------------------------------------------------------
    def _scan_table_folder(self, root: Path) -> None:
        path = root / "classes.json"
        # Without a class table the frames have no ground truth: they can be recognized, not scored.
        doc = read_json(path, "YCB-Video class table", error=DatasetError) if path.is_file() else {}
        if not isinstance(doc, dict):
            raise DatasetError(f"{path}: expected a JSON object frame name -> {{instance id: class}}")
        table: dict[str, dict[str, str | None]] = {}
        for name, entry in doc.items():
            if str(name).startswith("_"):  # comments such as "_about"
                continue
            if not isinstance(entry, dict) or not all(v is None or isinstance(v, str) for v in entry.values()):
                raise DatasetError(f"{path}: entry {str(name)[:40]!r} must map instance ids to a class name or null")
            table[str(name)] = {str(k): v for k, v in entry.items()}
        self._table = table
        for depth in sorted(root.glob("*-depth.png")):
            m = _TABLE_DEPTH.match(depth.name)
            if m is None:
                continue
            name = m.group("id")
            labels = root / f"{name}-labels.png"
            if not labels.is_file():
                raise DatasetError(f"{labels} is missing; each frame needs <name>-depth.png and <name>-labels.png")
            if name not in table and path.is_file():
                raise DatasetError(f"{path}: no entry for frame {name!r} (frames: {sorted(table)})")
            color = root / f"{name}-color.png"
            self._records[f"ycbv/{root.name}/{name}"] = _Record(
                root.name, depth, labels, color if color.is_file() else None, None, name
            )

    def _camera(self) -> tuple[CameraIntrinsics, float]:
        """The class-table folder's camera.json: (intrinsics, metres per raw unit)."""
        if self._table_camera is None:
            path = self.root / "camera.json"
            if not path.is_file():
                raise DatasetError(f"{path} is missing: give fx, fy, cx, cy, width, height and depth_scale")
            doc = read_json(path, "camera file", error=DatasetError, limit=MAX_CAMERA_FILE_BYTES - 1)
            if not isinstance(doc, dict) or "depth_scale" not in doc:
                raise DatasetError(f"{path}: needs depth_scale (raw depth units per metre) next to fx, fy, cx, cy")
            try:
                intr = self._intrinsics_override or CameraIntrinsics.read(doc)
            except IntrinsicsError as exc:
                raise DatasetError(f"{path}: {exc}") from None
            self._table_camera = (intr, _depth_unit(doc["depth_scale"], str(path), "depth_scale"))
        return self._table_camera

    # -- the dataset's own layout ---------------------------------------------------------
    def _meta(self, path: Path) -> tuple[list[int], float, np.ndarray[Any, np.dtype[np.float64]]]:
        """(class indices, metres per raw unit, the 3x3 camera matrix K) of a ``-meta.mat`` file."""
        from scipy.io import loadmat, whosmat

        try:
            size = path.stat().st_size
            if size > _MAX_META_BYTES:
                raise DatasetError(
                    f"{path}: {size} bytes, more than the {_MAX_META_BYTES} a YCB-Video meta file can be"
                )
            # Shapes from the variable headers first; then only the three variables needed.
            shapes = {name: shape for name, shape, _ in whosmat(str(path))}
            big = {n: sh for n, sh in shapes.items() if n in _META_VARS and int(np.prod(sh)) > _MAX_META_ELEMENTS}
            if big:
                raise DatasetError(f"{path}: meta variables {big} exceed {_MAX_META_ELEMENTS} elements")
            meta = loadmat(str(path), variable_names=list(_META_VARS))
        except (OSError, ValueError, TypeError, NotImplementedError, EOFError) as exc:
            raise DatasetError(f"{path}: cannot read the YCB-Video meta file ({one_line(exc)})") from None
        try:
            cls = [int(c) for c in np.asarray(meta["cls_indexes"]).reshape(-1)]
            factor = float(np.asarray(meta["factor_depth"]).reshape(-1)[0])
            k = np.asarray(meta["intrinsic_matrix"], dtype=np.float64)
        except (KeyError, IndexError, TypeError, ValueError) as exc:
            raise DatasetError(
                f"{path}: needs cls_indexes, factor_depth and a 3x3 intrinsic_matrix ({one_line(exc)})"
            ) from None
        if k.shape != (3, 3) or not np.isfinite(k).all():
            raise DatasetError(f"{path}: intrinsic_matrix has shape {k.shape}; expected a finite 3x3 matrix")
        bad = [c for c in cls if not 1 <= c <= len(YCBV_CLASSES)]
        if bad:
            raise DatasetError(f"{path}: cls_indexes {bad} are outside 1..{len(YCBV_CLASSES)}")
        return cls, _depth_unit(factor, str(path), "factor_depth"), k

    def attribute_names(self) -> list[str]:
        return ["sequence"]

    def _read(self, frame_id: str, record: Any) -> DatasetFrame:
        rec: _Record = record
        depth, labels, color = read_frame_images(rec.depth, rec.labels, rec.color)
        background = (0,)
        present = present_ids(labels, background)
        instances: dict[int, GroundTruth] = {}
        skipped: dict[int, str] = {}
        if rec.meta is None:
            intr, unit = self._camera()
            assert self._table is not None
            entry = self._table.get(rec.name)
            for label in present:
                cls = "" if entry is None else entry.get(str(label), "")
                if entry is None:
                    skipped[label] = f"no classes.json in {self.root}: no ground-truth class"
                elif cls is None:
                    skipped[label] = "not a YCB object (null in classes.json)"
                elif not cls:
                    skipped[label] = f"label {label} has no entry in classes.json"
                else:
                    instances[label] = GroundTruth(label, self._check_class(cls, self.root / "classes.json"))
        else:
            cls_indexes, unit, k = self._meta(rec.meta)
            intr = self._intrinsics_override or _intrinsics_of(k, depth.shape, rec.meta)
            for label in present:
                if label not in cls_indexes:
                    skipped[label] = f"label {label} is not in cls_indexes of {rec.meta.name}"
                elif 1 <= label <= len(YCBV_CLASSES):
                    instances[label] = GroundTruth(label, self._check_class(YCBV_CLASSES[label - 1], rec.meta))
        check_intrinsics(rec.depth, depth.shape, intr, "YCB-Video")
        return DatasetFrame(
            frame_id=frame_id,
            depth=depth,
            depth_unit=unit,
            labels=labels,
            intrinsics=intr,
            color=color,
            instances=instances,
            attributes={"sequence": rec.sequence},
            background_ids=background,
            skipped=skipped,
        )

    def _collect_classes(self) -> set[str]:
        out: set[str] = set()
        if self._table is not None:
            for entry in self._table.values():
                out.update(self._check_class(c, self.root / "classes.json") for c in entry.values() if c)
            return out
        for rec in self._records.values():
            assert rec.meta is not None
            cls, _, _ = self._meta(rec.meta)
            out.update(self._check_class(YCBV_CLASSES[c - 1], rec.meta) for c in cls)
        return out
