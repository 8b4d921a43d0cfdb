"""OCID (``kind="ocid"``).

Layout: sequence folders ``seq*`` anywhere under ``<root>`` (e.g. ``ARID20/table/top/seq08``,
``YCB10/floor/bottom/cuboid/seq04``), each with ``rgb/``, ``depth/`` (uint16 mm, 640×480),
``label/`` (indexed PNG; 0 = no data, 1 = floor or table, 2 = table in ``table`` sequences;
objects from 3 up, growing as objects are added) and ``pcd/`` (organized clouds, NaN =
invalid), files sharing a name (``<name>.png``, ``<name>.pcd``).  OCID ships no camera file:
the intrinsics of each sequence are fitted by least squares to its first organized cloud
(:func:`thor.datasets.pcd.fit_intrinsics`), unless ``intrinsics=`` is passed.  Background
ids are (0, 1), or (0, 1, 2) in ``table`` sequences.  OCID has no class names: they come from
a class map; attributes come from the path (both: :class:`OcidDataset`).
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Any

from thor._files import brief, read_text
from thor.camera import CameraIntrinsics
from thor.datasets.base import (
    Dataset,
    DatasetFrame,
    GroundTruth,
    check_intrinsics,
    present_ids,
    read_frame_images,
)
from thor.datasets.pcd import fit_intrinsics, read_pcd
from thor.errors import DatasetError

__all__ = ["OcidDataset", "ocid_sequences"]

_OCID_DATASETS = ("ARID20", "ARID10", "YCB10")
_OCID_LOCATIONS = ("floor", "table")
_OCID_VIEWS = {"top": "upper", "bottom": "lower"}
_OCID_DIRS = ("rgb", "depth", "label", "pcd")
_CLASS_MAP_FORMAT = (
    "a CSV with header 'sequence,label,class' and one row per instance (sequence = the seq "
    "folder relative to the dataset root, e.g. ARID20/table/top/seq08; label = instance id in "
    "its label PNGs; class = library class name)"
)


@dataclass(frozen=True)
class _OcidRecord:
    sequence: str  # relative to root, "/"-separated
    stem: str
    files: dict[str, Path]  # rgb (optional), depth, label


def _ocid_attributes(seq_dir: Path) -> dict[str, str]:
    """Attributes from the path components (the last match of each kind wins)."""
    attrs: dict[str, str] = {}
    parts = seq_dir.resolve().parts
    view_at = -1
    for i, part in enumerate(parts):
        if part in _OCID_DATASETS:
            attrs["dataset"] = part
        elif part in _OCID_LOCATIONS:
            attrs["location"] = part
        elif part in _OCID_VIEWS:
            attrs["camera"] = _OCID_VIEWS[part]
            view_at = i
    if 0 <= view_at < len(parts) - 2:  # e.g. ARID10/floor/bottom/box/seq03 -> subset "box"
        attrs["subset"] = parts[view_at + 1]
    attrs["sequence"] = seq_dir.name
    return attrs


def _read_class_map(path: Path) -> dict[str, dict[int, str]]:
    """Class map CSV -> {sequence: {label: class}}."""
    text = read_text(path, "OCID class map", error=DatasetError)
    lines = [(i + 1, ln) for i, ln in enumerate(text.splitlines()) if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise DatasetError(f"{path}: OCID class map is empty; expected {_CLASS_MAP_FORMAT}")
    reader = csv.reader([ln for _, ln in lines])
    header = [h.strip().lower() for h in next(reader)]
    if header != ["sequence", "label", "class"]:
        raise DatasetError(f"{path}:{lines[0][0]}: header {brief(header)}; expected {_CLASS_MAP_FORMAT}")
    out: dict[str, dict[int, str]] = {}
    for (lineno, _), row in zip(lines[1:], reader, strict=True):
        row = [c.strip() for c in row]
        if len(row) != 3 or not all(row):
            raise DatasetError(f"{path}:{lineno}: row {brief(row)} must have 3 non-empty fields sequence,label,class")
        seq, label_s, cls = row
        try:
            label = int(label_s)
        except ValueError as exc:
            raise DatasetError(f"{path}:{lineno}: label {label_s!r} is not an integer instance id") from exc
        seq = seq.strip("/").replace("\\", "/")
        prev = out.setdefault(seq, {}).get(label)
        if prev is not None and prev != cls:
            raise DatasetError(f"{path}:{lineno}: {seq} label {label} is both {prev!r} and {cls!r}")
        out[seq][label] = cls
    return out


class OcidDataset(Dataset):
    """OCID frames, classes from a class map, attributes from the path (layout: module docstring).

    Attributes: ``dataset`` (ARID20/ARID10/YCB10), ``location`` (floor/table), ``camera``
    (``top`` -> ``upper``, ``bottom`` -> ``lower``), ``subset`` (e.g. ``box``, ``curved``, when
    the path has one) and ``sequence`` (``seqNN``).

    The **class map** is a CSV file (default ``<root>/classes.csv``, else ``class_map=``) with
    the header ``sequence,label,class`` and one row per object instance::

        sequence,label,class
        ARID20/table/top/seq08,3,mug
        ARID20/table/top/seq08,4,bowl

    ``sequence`` is the sequence folder's path relative to ``<root>`` with ``/`` separators,
    ``label`` the instance id in that sequence's label PNGs, ``class`` the library's class
    name.  Blank lines and lines starting with ``#`` are ignored.  Every sequence needs at
    least one row; a label seen in a frame but missing from the map is skipped with that
    reason.
    """

    kind = "ocid"

    def __init__(
        self,
        root: Path,
        classes: Sequence[str] | None = None,
        class_map: str | PathLike[str] | None = None,
        intrinsics: CameraIntrinsics | None = None,
    ) -> None:
        super().__init__(root, classes)
        self._override = intrinsics
        self._intrinsics: dict[str, CameraIntrinsics] = {}
        self._pcds: dict[str, list[Path]] = {}
        self._seq_dirs: dict[str, Path] = {}
        for seq_dir in ocid_sequences(root):
            seq = seq_dir.relative_to(root).as_posix()
            self._seq_dirs[seq] = seq_dir
            stems: dict[str, dict[str, Path]] = {}
            for sub, suffix in (("rgb", ".png"), ("depth", ".png"), ("label", ".png")):
                d = seq_dir / sub
                if d.is_dir():
                    for p in d.iterdir():
                        if p.suffix.lower() == suffix and p.is_file() and not p.name.startswith("."):
                            stems.setdefault(p.stem, {})[sub] = p
            pcd_dir = seq_dir / "pcd"
            self._pcds[seq] = sorted(pcd_dir.glob("*.pcd")) if pcd_dir.is_dir() else []
            for stem in sorted(stems):
                files = stems[stem]
                for sub in ("depth", "label"):
                    if sub not in files:
                        have = ", ".join(sorted(f"{k}/{v.name}" for k, v in files.items()))
                        raise DatasetError(
                            f"{seq_dir / sub / (stem + '.png')} is missing (found {have}); each OCID "
                            "frame needs depth/<name>.png and label/<name>.png (rgb/ optional)"
                        )
                self._records[f"ocid/{seq}/{stem}"] = _OcidRecord(seq, stem, files)
        if not self._records:
            raise DatasetError(
                f"no OCID frames found under {root}: expected seq*/ folders with depth/<name>.png and label/<name>.png"
            )
        map_path = Path(class_map) if class_map is not None else root / "classes.csv"
        if not map_path.is_file():
            raise DatasetError(
                f"OCID class map {map_path} not found; OCID has no class names, so pass "
                f"class_map= (or put classes.csv in the dataset root): {_CLASS_MAP_FORMAT}"
            )
        self.class_map_path = map_path
        self._map = _read_class_map(map_path)
        used = {r.sequence for r in self._records.values()}
        unmapped = sorted(used - set(self._map))
        if unmapped:
            raise DatasetError(
                f"{map_path}: no rows for sequence(s) {unmapped[:3]}{' ...' if len(unmapped) > 3 else ''} "
                f"of {root}; sequence paths in the map must be relative to this root "
                f"(map has e.g. {sorted(self._map)[:2]})"
            )

    def attribute_names(self) -> list[str]:
        return ["camera", "dataset", "location", "sequence", "subset"]

    def sequence_intrinsics(self, sequence: str) -> CameraIntrinsics:
        """Intrinsics of ``sequence`` (root-relative path): the override, or a fit to its
        first organized cloud (cached)."""
        if self._override is not None:
            return self._override
        if sequence not in self._intrinsics:
            pcds = self._pcds.get(sequence, [])
            if not pcds:
                raise DatasetError(
                    f"{self._seq_dirs[sequence] / 'pcd'} has no .pcd files; OCID intrinsics are "
                    "fitted to an organized cloud of the sequence, so pass intrinsics= instead"
                )
            self._intrinsics[sequence] = fit_intrinsics(read_pcd(pcds[0]), source=str(pcds[0]))
        return self._intrinsics[sequence]

    def _read(self, frame_id: str, record: Any) -> DatasetFrame:
        rec: _OcidRecord = record
        f = rec.files
        depth, labels, color = read_frame_images(f["depth"], f["label"], f.get("rgb"))
        intr = self.sequence_intrinsics(rec.sequence)
        source = "given" if self._override is not None else f"fitted ({self._pcds[rec.sequence][0]})"
        check_intrinsics(f["depth"], depth.shape, intr, source)
        attrs = _ocid_attributes(self._seq_dirs[rec.sequence])
        background = (0, 1, 2) if attrs.get("location") == "table" else (0, 1)
        mapping = self._map[rec.sequence]
        instances: dict[int, GroundTruth] = {}
        skipped: dict[int, str] = {}
        for label in present_ids(labels, background):
            if label not in mapping:
                skipped[label] = f"label {label} of {rec.sequence} has no row in {self.class_map_path.name}"
                continue
            cls = self._check_class(mapping[label], self.class_map_path)
            instances[label] = GroundTruth(label, cls, {})
        return DatasetFrame(
            frame_id=frame_id,
            depth=depth,
            depth_unit=1e-3,
            labels=labels,
            intrinsics=intr,
            color=color,
            instances=instances,
            attributes=attrs,
            background_ids=background,
            skipped=skipped,
        )

    def _collect_classes(self) -> set[str]:
        return {
            self._check_class(cls, self.class_map_path)
            for seq in self._seq_dirs
            for cls in self._map.get(seq, {}).values()
        }


def ocid_sequences(root: Path) -> list[Path]:
    """``seq*`` folders under ``root`` holding at least one of rgb/, depth/, label/."""
    return sorted(
        d for d in root.rglob("seq*") if d.is_dir() and any((d / sub).is_dir() for sub in ("rgb", "depth", "label"))
    )
