"""Readers for RGB-D evaluation datasets, all yielding one frame type (SPEC §6-§7).

``open_dataset(path)`` detects the layout of a downloaded dataset and returns a
:class:`Dataset`: a lazy sequence of :class:`DatasetFrame` (raw depth, instance labels,
intrinsics, optional colour, the ground-truth class of every instance, and the
breakdown attributes of SPEC §6).  Images are read one frame at a time, when the frame
is asked for.  Every problem with the files is a :class:`~thor.errors.DatasetError`
whose one-line message names the file or folder and what was expected.

Pointing the reader at a download
---------------------------------
Pass the folder you unpacked, nothing else::

    from thor.datasets import open_dataset
    ds = open_dataset("~/data/UW-IS-Occluded", classes=library.classes_)  # or kind="uwis"
    ds = open_dataset("~/data/OCID-dataset", class_map="ocid_classes.csv")
    ds = open_dataset("scenes/")                                          # thor.scenes output
    for frame in ds:            # DatasetFrame, read lazily
        ...

``classes`` (the library's class names) makes a ground-truth class that the library does
not know an error, naming the file, the name and the expected names.  ``kind="auto"``
(the default) recognizes the three layouts below; pass ``kind`` to force one.

The three layouts
-----------------
**UW-IS Occluded** (``kind="uwis"``): ``<root>/<video>/images/<id>_rgb.png``,
``<id>_depth.png`` (uint16, mm), ``<id>_labels.png`` (8-bit instance ids, 0 = background)
and ``<id>_poses.yaml`` (``object name: {label: <instance id>, pose: ...}``).  ``<root>``
may also be one video folder (the one holding ``images/``).  The video number is the
trailing integer of the folder name (zero padding allowed).  The camera is fixed
(:data:`UWIS_INTRINSICS`, 1280×720); an image of another size is an error naming the
file unless ``intrinsics=`` is passed.  UW-IS object names map to the library's YCB
names through :data:`UWIS_TO_YCB`; the objects without a mesh (:data:`UWIS_NO_MESH`) are
skipped (``DatasetFrame.skipped``) unless ``classes`` holds them.  Attributes:
``environment`` (videos 1-166 ``warehouse``, 167+ ``lounge``), ``sequence`` (the video
number), and for the videos of :data:`UWIS_VIDEOS` (the reference's evaluation table)
``occlusion`` (``none``/``low``/``high``), ``lighting`` (``1``/``2``) and ``category``
(``kitchen``/``food``/``tools``); each instance carries the video's ``occlusion`` too.

**OCID** (``kind="ocid"``): sequence folders ``seq*`` anywhere under ``<root>`` (e.g.
``ARID20/table/top/seq08``, ``YCB10/floor/bottom/cuboid/seq04``), each with ``rgb/``,
``depth/`` (uint16 mm, 640×480), ``label/`` (indexed PNG; 0 = no data, 1 = floor or table,
2 = table in ``table`` sequences; objects from 3 up, growing as objects are added) and
``pcd/`` (organized clouds, NaN = invalid), files sharing a name (``<name>.png``,
``<name>.pcd``).  OCID ships no camera file: the intrinsics of each sequence are fitted by
least squares to its first organized cloud (:func:`fit_intrinsics`, :func:`read_pcd`;
ASCII, binary and binary_compressed PCD), unless ``intrinsics=`` is passed.  Attributes
come from the path: ``dataset`` (ARID20/ARID10/YCB10), ``location`` (floor/table),
``camera`` (``top`` -> ``upper``, ``bottom`` -> ``lower``), ``subset`` (e.g. ``box``,
``curved``, when the path has one) and ``sequence`` (``seqNN``).  Background ids are
(0, 1), or (0, 1, 2) in ``table`` sequences.

OCID has no class names; they come from a **class map**, a CSV file (default
``<root>/classes.csv``, else ``class_map=``) with the header ``sequence,label,class`` and
one row per object instance::

    sequence,label,class
    ARID20/table/top/seq08,3,mug
    ARID20/table/top/seq08,4,bowl

``sequence`` is the sequence folder's path relative to ``<root>`` with ``/`` separators,
``label`` the instance id in that sequence's label PNGs, ``class`` the library's class
name.  Blank lines and lines starting with ``#`` are ignored.  Every sequence needs at
least one row; a label seen in a frame but missing from the map is skipped with that
reason.

**thor scenes** (``kind="thor"``): a folder written by :mod:`thor.scenes`
(``<id>.json``, ``<id>_depth.png``, ``<id>_labels.png``; a frame exists once its JSON
does).  Attributes: ``camera`` and ``seed`` (when stored) per frame, ``occlusion``
(``none``/``low``/``high``) and ``truncated`` (``yes``/``no``) per instance.

Ground truth lists only instances whose id appears in the label image; a label id with
no ground truth, or of a class without a mesh, is in ``DatasetFrame.skipped`` with the
reason.
"""

from __future__ import annotations

import csv
import io
import json
import re
from abc import ABC, abstractmethod
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml
from numpy.typing import NDArray
from PIL import Image

from thor.camera import CameraIntrinsics
from thor.errors import DatasetError, InvalidParameterError

if TYPE_CHECKING:
    from thor.frames import FrameParams

__all__ = [
    "DATASET_KINDS",
    "Dataset",
    "DatasetFrame",
    "GroundTruth",
    "OcidDataset",
    "ThorSceneDataset",
    "UWIS_CLASSES",
    "UWIS_INTRINSICS",
    "UWIS_LOUNGE_FIRST_VIDEO",
    "UWIS_NO_MESH",
    "UWIS_OCCLUSION_LEVELS",
    "UWIS_TO_YCB",
    "UWIS_VIDEOS",
    "UwisDataset",
    "detect_layout",
    "fit_intrinsics",
    "open_dataset",
    "read_color_image",
    "read_depth_image",
    "read_label_image",
    "read_pcd",
    "uwis_video_attributes",
]

#: The layouts :func:`open_dataset` reads.
DATASET_KINDS = ("uwis", "ocid", "thor")

# --------------------------------------------------------------------------- UW-IS facts
#: UW-IS Occluded's fixed camera (SPEC §7), pixels; 1280×720.
UWIS_INTRINSICS = CameraIntrinsics(
    fx=920.458618, fy=921.807800, cx=626.486084, cy=358.848206, width=1280, height=720
)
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
#: UW-IS objects without a mesh: skipped (SPEC §7).
UWIS_NO_MESH = ("ice_cream", "hot_sauce", "chips_can")
#: Separation level -> occlusion attribute.
UWIS_OCCLUSION_LEVELS = {1: "none", 2: "low", 3: "high"}


def _uwis_table() -> dict[int, tuple[int, int, str]]:
    # SPEC §7's table: (separation level, lighting) rows x category columns -> videos.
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
        for category, videos in zip(("kitchen", "food", "tools"), cols):
            for v in videos:
                table[v] = (level, light, category)
    return table


#: Video number -> (separation level 1/2/3, lighting 1/2, category), as in SPEC §7.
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


# --------------------------------------------------------------------------- frame types
@dataclass(frozen=True)
class GroundTruth:
    """Ground truth of one instance: its label id, the library's class name (after alias
    mapping) and per-instance breakdown attributes (e.g. ``{"occlusion": "high"}``)."""

    instance_id: int
    class_name: str
    attributes: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class DatasetFrame:
    """One RGB-D frame with ground truth.

    ``depth`` (H, W) raw as stored (uint16), ``depth_unit`` metres per raw unit;
    ``labels`` (H, W) integer instance ids; ``color`` (H, W, 3) uint8 or ``None``;
    ``instances`` the ids of ``labels`` with ground truth and a known class;
    ``skipped`` ids of ``labels`` left out, with the reason; ``background_ids`` label
    values that are not objects; ``attributes`` frame-level breakdown attributes.
    """

    frame_id: str
    depth: NDArray[np.uint16] = field(repr=False)
    depth_unit: float
    labels: NDArray[np.integer[Any]] = field(repr=False)
    intrinsics: CameraIntrinsics
    color: NDArray[np.uint8] | None = field(repr=False)
    instances: dict[int, GroundTruth]
    attributes: dict[str, str]
    background_ids: tuple[int, ...]
    skipped: dict[int, str] = field(default_factory=dict)

    def frame_params(self, **overrides: Any) -> FrameParams:
        """:class:`thor.frames.FrameParams` with this frame's depth unit and background
        ids (other fields from ``overrides`` or their defaults)."""
        from thor.frames import FrameParams

        kwargs: dict[str, Any] = {"depth_unit": self.depth_unit, "background_ids": self.background_ids}
        kwargs.update(overrides)
        return FrameParams(**kwargs)


# --------------------------------------------------------------------------- image helpers
def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def _open_image(path: Path, what: str) -> Image.Image:
    try:
        im = Image.open(path)
        im.load()
    except (OSError, ValueError) as exc:  # PIL.UnidentifiedImageError is an OSError
        raise DatasetError(f"{path}: cannot read the {what} image ({_one_line(exc)})") from exc
    return im


def read_depth_image(path: Path) -> NDArray[np.uint16]:
    """Depth PNG -> (H, W) uint16 raw units."""
    with _open_image(path, "depth") as im:
        arr = np.asarray(im)
    if arr.ndim != 2 or not np.issubdtype(arr.dtype, np.integer) or arr.dtype.itemsize < 2:
        raise DatasetError(
            f"{path}: depth image has dtype {arr.dtype} and shape {arr.shape}; expected a "
            "single-channel 16-bit PNG (uint16, millimetres)"
        )
    if arr.dtype != np.uint16:  # e.g. Pillow mode "I" (int32) holding 16-bit values
        if arr.size and (arr.min() < 0 or arr.max() > np.iinfo(np.uint16).max):
            raise DatasetError(
                f"{path}: depth values span {arr.min()}..{arr.max()}, outside uint16; expected "
                "a 16-bit depth PNG"
            )
        arr = arr.astype(np.uint16)
    return arr


def read_label_image(path: Path) -> NDArray[np.integer[Any]]:
    """Label PNG -> (H, W) integer instance ids (palette indices for indexed PNGs)."""
    with _open_image(path, "labels") as im:
        mode = im.mode
        arr = np.asarray(im)
    if arr.ndim != 2 or arr.dtype == np.bool_ or not np.issubdtype(arr.dtype, np.integer):
        raise DatasetError(
            f"{path}: labels image (mode {mode}) has dtype {arr.dtype} and shape {arr.shape}; "
            "expected a single-channel integer image of instance ids (8/16-bit or indexed PNG)"
        )
    return arr


def read_color_image(path: Path) -> NDArray[np.uint8]:
    """Colour image -> (H, W, 3) uint8."""
    with _open_image(path, "colour") as im:
        if im.mode not in ("RGB", "RGBA", "P", "L"):
            raise DatasetError(
                f"{path}: colour image has mode {im.mode}; expected an 8-bit RGB(A), "
                "palette or grey PNG"
            )
        return np.asarray(im.convert("RGB"))


def _check_shapes(images: Sequence[tuple[Path, tuple[int, ...]]]) -> None:
    """All images (path, shape) must share (H, W) with the first one."""
    ref_path, ref_shape = images[0]
    for path, shape in images[1:]:
        if tuple(shape[:2]) != tuple(ref_shape[:2]):
            raise DatasetError(
                f"image sizes differ: {ref_path} is {ref_shape[:2]} but {path} is {shape[:2]} "
                "(H, W); a frame's rgb, depth and labels must have one size"
            )


def _read_frame_images(
    depth_path: Path, labels_path: Path, rgb_path: Path | None
) -> tuple[NDArray[np.uint16], NDArray[np.integer[Any]], NDArray[np.uint8] | None]:
    """A frame's depth, labels and optional colour images, checked to share one size."""
    depth = read_depth_image(depth_path)
    labels = read_label_image(labels_path)
    shapes = [(depth_path, depth.shape), (labels_path, labels.shape)]
    color = None
    if rgb_path is not None:
        color = read_color_image(rgb_path)
        shapes.append((rgb_path, color.shape))
    _check_shapes(shapes)
    return depth, labels, color


def _check_intrinsics(path: Path, shape: tuple[int, ...], intr: CameraIntrinsics, what: str) -> None:
    if tuple(shape[:2]) != intr.shape:
        raise DatasetError(
            f"{path}: image is {shape[1]}x{shape[0]} but the {what} intrinsics are "
            f"{intr.width}x{intr.height}; pass intrinsics= for images of another size "
            "(CameraIntrinsics.scaled for resized ones)"
        )


def _present_ids(labels: NDArray[np.integer[Any]], background: tuple[int, ...]) -> list[int]:
    ids = np.unique(labels).tolist()
    return [int(i) for i in ids if int(i) not in background]


def _ids_sample(ids: Sequence[str]) -> str:
    return ", ".join(repr(i) for i in list(ids)[:3]) + (", ..." if len(ids) > 3 else "")


# --------------------------------------------------------------------------- base class
class Dataset(ABC):
    """A dataset: frame ids in a fixed order, frames read lazily on request.

    ``kind`` is the layout name, ``root`` the folder given to :func:`open_dataset`.
    Subclasses build ``self._records`` (frame id -> what ``_read`` needs) at construction.
    """

    kind: str = ""

    def __init__(self, root: Path, classes: Sequence[str] | None) -> None:
        self.root = root
        self._library_classes: tuple[str, ...] | None = None if classes is None else tuple(classes)
        self._records: dict[str, Any] = {}
        self._gt_classes: list[str] | None = None

    # -- public API -------------------------------------------------------------------
    def frame_ids(self) -> list[str]:
        """Frame ids in reading order (unique, e.g. ``"uwis/0041/000123"``)."""
        return list(self._records)

    def __len__(self) -> int:
        return len(self._records)

    def __iter__(self) -> Iterator[DatasetFrame]:
        for fid in self._records:
            yield self.frame(fid)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(root={str(self.root)!r}, frames={len(self)})"

    def frame(self, frame_id: str) -> DatasetFrame:
        """Read frame ``frame_id`` (its images are read now)."""
        if frame_id not in self._records:
            raise DatasetError(
                f"{self.root}: no frame {frame_id!r} in this {self.kind} dataset "
                f"({len(self)} frames, ids like {_ids_sample(self.frame_ids())})"
            )
        return self._read(frame_id, self._records[frame_id])

    @abstractmethod
    def attribute_names(self) -> list[str]:
        """Names of the breakdown attributes (frame-level and per-instance) this layout
        can give; a frame may lack some (e.g. UW-IS videos outside the table)."""

    def classes(self) -> list[str]:
        """Sorted class names in the ground truth files (library names, after alias
        mapping; classes skipped for lack of a mesh are not listed).  Reads every
        ground-truth file once (not the images)."""
        if self._gt_classes is None:
            self._gt_classes = sorted(self._collect_classes())
        return list(self._gt_classes)

    # -- for subclasses ---------------------------------------------------------------
    @abstractmethod
    def _read(self, frame_id: str, record: Any) -> DatasetFrame: ...

    @abstractmethod
    def _collect_classes(self) -> set[str]: ...

    def _check_class(self, name: str, where: Path, original: str | None = None) -> str:
        """``name`` if the library knows it (or no library classes were given)."""
        lib = self._library_classes
        if lib is not None and name not in lib:
            alias = f" (dataset name {original!r})" if original is not None and original != name else ""
            raise DatasetError(
                f"{where}: class {name!r}{alias} is not one of the library's classes "
                f"{sorted(lib)}"
            )
        return name


# --------------------------------------------------------------------------- UW-IS
_UWIS_FILE = re.compile(r"^(?P<id>.+)_(?P<part>rgb|depth|labels)\.png$|^(?P<yid>.+)_poses\.yaml$")


@dataclass(frozen=True)
class _UwisRecord:
    video: int
    files: dict[str, Path]  # part -> path; parts rgb (optional), depth, labels, poses


class UwisDataset(Dataset):
    """UW-IS Occluded (see the module docstring)."""

    kind = "uwis"

    def __init__(
        self,
        root: Path,
        classes: Sequence[str] | None = None,
        intrinsics: CameraIntrinsics | None = None,
    ) -> None:
        super().__init__(root, classes)
        self.intrinsics = UWIS_INTRINSICS if intrinsics is None else intrinsics
        for video_dir in _uwis_video_dirs(root):
            m = re.search(r"(\d+)$", video_dir.name)
            if m is None:
                raise DatasetError(
                    f"{video_dir}: UW-IS video folder name has no trailing video number "
                    "(expected e.g. 41 or 0041)"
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
        try:
            doc = yaml.safe_load(path.read_text())
        except yaml.YAMLError as exc:
            raise DatasetError(f"{path}: not valid YAML ({_one_line(exc)})") from exc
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
                    f"{path}: object {name!r} has no integer 'label' (got {entry!r:.80}); expected "
                    "name -> {label: <instance id in the labels PNG>, pose: ...}"
                )
            if label in seen:
                raise DatasetError(f"{path}: objects {seen[label]!r} and {name!r} share label {label}")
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
        depth, labels, color = _read_frame_images(f["depth"], f["labels"], f.get("rgb"))
        _check_intrinsics(f["depth"], depth.shape, self.intrinsics, "UW-IS")
        poses = self._poses(f["poses"])
        attrs = uwis_video_attributes(rec.video)
        inst_attrs = {"occlusion": attrs["occlusion"]} if "occlusion" in attrs else {}
        background = (0,)
        present = set(_present_ids(labels, background))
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


def _uwis_video_dirs(root: Path) -> list[Path]:
    """Video folders (holding ``images/``) of a UW-IS root, or the root if it is one."""
    if (root / "images").is_dir():
        return [root]

    def number(d: Path) -> tuple[int, str]:
        m = re.search(r"(\d+)$", d.name)
        return (int(m.group(1)) if m else -1, d.name)

    return sorted((d for d in root.iterdir() if d.is_dir() and (d / "images").is_dir()), key=number)


# --------------------------------------------------------------------------- PCD
_PCD_TYPES = {("F", 4): "<f4", ("F", 8): "<f8", ("I", 1): "i1", ("I", 2): "<i2", ("I", 4): "<i4",
              ("I", 8): "<i8", ("U", 1): "u1", ("U", 2): "<u2", ("U", 4): "<u4", ("U", 8): "<u8"}  # fmt: skip


def _lzf_decompress(data: bytes, out_len: int) -> bytes:
    """Decompress LZF (liblzf's format, as in PCD ``binary_compressed``)."""
    out = bytearray(out_len)
    ip = op = 0
    n = len(data)
    while ip < n:
        ctrl = data[ip]
        ip += 1
        if ctrl < 32:  # literal run of ctrl + 1 bytes
            length = ctrl + 1
            if ip + length > n or op + length > out_len:
                raise ValueError(f"LZF literal run overflows at input byte {ip}")
            out[op : op + length] = data[ip : ip + length]
            ip += length
            op += length
            continue
        length = ctrl >> 5
        if length == 7:
            if ip >= n:
                raise ValueError("LZF stream truncated in a back-reference length")
            length += data[ip]
            ip += 1
        length += 2
        if ip >= n:
            raise ValueError("LZF stream truncated in a back-reference offset")
        ref = op - ((ctrl & 0x1F) << 8) - 1 - data[ip]
        ip += 1
        if ref < 0 or op + length > out_len:
            raise ValueError(f"LZF back-reference out of range at input byte {ip}")
        dist = op - ref
        chunk = bytes(out[ref:op]) if dist < length else bytes(out[ref : ref + length])
        if dist < length:  # overlapping copy repeats the last `dist` bytes
            chunk = (chunk * (length // dist + 1))[:length]
        out[op : op + length] = chunk
        op += length
    if op != out_len:
        raise ValueError(f"LZF stream decodes to {op} bytes, header says {out_len}")
    return bytes(out)


def read_pcd(path: str | PathLike[str]) -> NDArray[np.float64]:
    """Read the x, y, z fields of an organized PCD file (ASCII, binary or
    binary_compressed) as an (HEIGHT, WIDTH, 3) float64 array in the file's units,
    NaN where invalid."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise DatasetError(f"{p}: cannot read the PCD file ({_one_line(exc)})") from exc
    header: dict[str, list[str]] = {}
    pos = 0
    while True:
        end = raw.find(b"\n", pos)
        if end < 0:
            raise DatasetError(f"{p}: PCD header has no DATA line (expected a PCD v0.7 file)")
        line = raw[pos:end].decode("ascii", errors="replace").strip()
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        header[key.upper()] = values
        if key.upper() == "DATA":
            break
    try:
        fields = header["FIELDS"]
        sizes = [int(s) for s in header["SIZE"]]
        types = [t.upper() for t in header["TYPE"]]
        counts = [int(c) for c in header.get("COUNT", ["1"] * len(fields))]
        width, height = int(header["WIDTH"][0]), int(header["HEIGHT"][0])
        data_kind = header["DATA"][0].lower()
    except (KeyError, IndexError, ValueError) as exc:
        raise DatasetError(
            f"{p}: PCD header lacks or mangles {_one_line(exc)}; expected FIELDS, SIZE, TYPE, "
            "COUNT, WIDTH, HEIGHT, DATA"
        ) from exc
    if not (len(fields) == len(sizes) == len(types) == len(counts)):
        raise DatasetError(f"{p}: PCD header FIELDS/SIZE/TYPE/COUNT have different lengths")
    missing = [f for f in ("x", "y", "z") if f not in fields]
    if missing:
        raise DatasetError(f"{p}: PCD has fields {fields}, lacks {missing}; expected x y z")
    if height <= 1:
        raise DatasetError(f"{p}: PCD is not organized (HEIGHT {height}); expected a WIDTH x HEIGHT grid")
    n = width * height
    if "POINTS" in header and int(header["POINTS"][0]) != n:
        raise DatasetError(f"{p}: PCD POINTS {header['POINTS'][0]} != WIDTH*HEIGHT {n}")
    dtypes = []
    for t, s in zip(types, sizes):
        if (t, s) not in _PCD_TYPES:
            raise DatasetError(f"{p}: PCD field TYPE {t} SIZE {s} is not a PCD type")
        dtypes.append(np.dtype(_PCD_TYPES[(t, s)]))
    body = raw[pos:]
    cols: dict[str, NDArray[np.float64]] = {}
    if data_kind == "ascii":
        try:
            table = np.loadtxt(io.StringIO(body.decode("ascii")), dtype=np.float64, ndmin=2)
        except ValueError as exc:
            raise DatasetError(f"{p}: PCD ascii data does not parse ({_one_line(exc)})") from exc
        if table.shape != (n, sum(counts)):
            raise DatasetError(
                f"{p}: PCD ascii data is {table.shape[0]}x{table.shape[1]} values, expected "
                f"{n} points x {sum(counts)} values"
            )
        offsets = np.cumsum([0, *counts])
        for i, f in enumerate(fields):
            if f in ("x", "y", "z"):
                cols[f] = table[:, offsets[i]]
    elif data_kind == "binary":
        point = np.dtype([(f"f{i}", dt, (c,)) for i, (dt, c) in enumerate(zip(dtypes, counts))])
        if len(body) < n * point.itemsize:
            raise DatasetError(
                f"{p}: PCD binary data holds {len(body)} bytes, expected {n} points x "
                f"{point.itemsize} bytes"
            )
        rec = np.frombuffer(body, dtype=point, count=n)
        for i, f in enumerate(fields):
            if f in ("x", "y", "z"):
                cols[f] = rec[f"f{i}"][:, 0].astype(np.float64)
    elif data_kind == "binary_compressed":
        if len(body) < 8:
            raise DatasetError(f"{p}: PCD binary_compressed data lacks its size header")
        csize, usize = (int(v) for v in np.frombuffer(body[:8], dtype="<u4"))
        expected = n * sum(dt.itemsize * c for dt, c in zip(dtypes, counts))
        if usize != expected or len(body) < 8 + csize:
            raise DatasetError(
                f"{p}: PCD binary_compressed sizes (compressed {csize}, uncompressed {usize}) do "
                f"not match the header ({expected} bytes) or the file ({len(body) - 8} bytes)"
            )
        try:
            data = _lzf_decompress(body[8 : 8 + csize], usize)
        except ValueError as exc:
            raise DatasetError(f"{p}: PCD binary_compressed data is corrupt ({exc})") from exc
        off = 0
        for f, dt, c in zip(fields, dtypes, counts):
            if f in ("x", "y", "z"):  # field-major: all points of one field, then the next
                cols[f] = np.frombuffer(data, dtype=dt, count=n * c, offset=off)[::c].astype(np.float64)
            off += n * c * dt.itemsize
    else:
        raise DatasetError(f"{p}: PCD DATA {data_kind!r}; expected ascii, binary or binary_compressed")
    return np.stack([cols["x"], cols["y"], cols["z"]], axis=1).reshape(height, width, 3)


#: Largest RMS reprojection residual (pixels) accepted by :func:`fit_intrinsics`.
MAX_FIT_RMS_PX = 0.5


def fit_intrinsics(
    xyz: NDArray[np.floating[Any]], *, source: str = "organized cloud", max_rms_px: float = MAX_FIT_RMS_PX
) -> CameraIntrinsics:
    """Pinhole intrinsics of an organized cloud ``xyz`` (H, W, 3), camera frame (OpenCV
    axes), NaN = invalid: least squares of ``u = fx x/z + cx`` and ``v = fy y/z + cy``
    over the valid pixels (``u`` column, ``v`` row).  Raises :class:`DatasetError` naming
    ``source`` if too few pixels are valid, a focal length is not positive, or the RMS
    residual exceeds ``max_rms_px`` pixels (not a pinhole projection)."""
    arr = np.asarray(xyz, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise DatasetError(f"{source}: organized cloud has shape {arr.shape}; expected (H, W, 3)")
    h, w = arr.shape[:2]
    x, y, z = arr[..., 0], arr[..., 1], arr[..., 2]
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(x) & np.isfinite(y) & np.isfinite(z) & (z > 0)
    rows, cols = np.nonzero(valid)
    if len(rows) < 3 or np.ptp(rows) == 0 or np.ptp(cols) == 0:
        raise DatasetError(
            f"{source}: {len(rows)} valid points do not span two rows and two columns; cannot "
            "fit intrinsics (pass intrinsics= explicitly)"
        )
    zs = z[valid]
    fits = []
    for coord, pix in ((x[valid] / zs, cols), (y[valid] / zs, rows)):
        a = coord - coord.mean()
        b = pix.astype(np.float64) - pix.mean()
        denom = float(a @ a)
        if denom == 0.0:
            raise DatasetError(f"{source}: all valid points lie on one ray plane; cannot fit intrinsics")
        f = float(a @ b) / denom
        c = float(pix.mean() - f * coord.mean())
        rms = float(np.sqrt(np.mean((f * coord + c - pix) ** 2)))
        fits.append((f, c, rms))
    (fx, cx, rx), (fy, cy, ry) = fits
    if not (fx > 0 and fy > 0):
        raise DatasetError(
            f"{source}: fitted focal lengths fx={fx:.3f}, fy={fy:.3f} are not positive; expected "
            "a cloud in the camera frame with x right, y down, z forward"
        )
    if max(rx, ry) > max_rms_px:
        raise DatasetError(
            f"{source}: pinhole fit residual {max(rx, ry):.3f} px exceeds {max_rms_px} px; the "
            "cloud is not an organized pinhole projection (pass intrinsics= explicitly)"
        )
    return CameraIntrinsics(fx=fx, fy=fy, cx=cx, cy=cy, width=w, height=h)


# --------------------------------------------------------------------------- OCID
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
    try:
        text = path.read_text()
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read the OCID class map ({_one_line(exc)})") from exc
    lines = [(i + 1, ln) for i, ln in enumerate(text.splitlines()) if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise DatasetError(f"{path}: OCID class map is empty; expected {_CLASS_MAP_FORMAT}")
    reader = csv.reader([ln for _, ln in lines])
    header = [h.strip().lower() for h in next(reader)]
    if header != ["sequence", "label", "class"]:
        raise DatasetError(f"{path}:{lines[0][0]}: header {header}; expected {_CLASS_MAP_FORMAT}")
    out: dict[str, dict[int, str]] = {}
    for (lineno, _), row in zip(lines[1:], reader):
        row = [c.strip() for c in row]
        if len(row) != 3 or not all(row):
            raise DatasetError(f"{path}:{lineno}: row {row} must have 3 non-empty fields sequence,label,class")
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
    """OCID (see the module docstring)."""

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
        for seq_dir in _ocid_sequences(root):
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
                f"no OCID frames found under {root}: expected seq*/ folders with "
                "depth/<name>.png and label/<name>.png"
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
        depth, labels, color = _read_frame_images(f["depth"], f["label"], f.get("rgb"))
        intr = self.sequence_intrinsics(rec.sequence)
        source = "given" if self._override is not None else f"fitted ({self._pcds[rec.sequence][0]})"
        _check_intrinsics(f["depth"], depth.shape, intr, source)
        attrs = _ocid_attributes(self._seq_dirs[rec.sequence])
        background = (0, 1, 2) if attrs.get("location") == "table" else (0, 1)
        mapping = self._map[rec.sequence]
        instances: dict[int, GroundTruth] = {}
        skipped: dict[int, str] = {}
        for label in _present_ids(labels, background):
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


def _ocid_sequences(root: Path) -> list[Path]:
    """``seq*`` folders under ``root`` holding at least one of rgb/, depth/, label/."""
    return sorted(
        d
        for d in root.rglob("seq*")
        if d.is_dir() and any((d / sub).is_dir() for sub in ("rgb", "depth", "label"))
    )


# --------------------------------------------------------------------------- thor scenes
class ThorSceneDataset(Dataset):
    """A folder of :mod:`thor.scenes` frames (see the module docstring)."""

    kind = "thor"

    def __init__(self, root: Path, classes: Sequence[str] | None = None) -> None:
        super().__init__(root, classes)
        for p in _thor_jsons(root):
            self._records[f"thor/{p.stem}"] = p
        if not self._records:
            raise DatasetError(
                f"no thor scene frames found in {root}: expected <id>.json files written by "
                "thor.scenes (with <id>_depth.png and <id>_labels.png)"
            )

    def attribute_names(self) -> list[str]:
        return ["camera", "occlusion", "seed", "truncated"]

    def _read(self, frame_id: str, record: Any) -> DatasetFrame:
        from thor.errors import SceneError
        from thor.scenes import read_frame

        path: Path = record
        try:
            sf = read_frame(path)
        except SceneError as exc:
            raise DatasetError(str(exc)) from exc
        background = (int(_thor_doc(path).get("background_label", 0)),)
        present = set(_present_ids(sf.labels, background))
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
            doc = _thor_doc(path)
            try:
                names = [str(d["class"]) for d in doc["instances"]]
            except (KeyError, TypeError) as exc:
                raise DatasetError(f"{path}: malformed 'instances' ({_one_line(exc)})") from exc
            out.update(self._check_class(n, path) for n in names)
        return out


def _thor_doc(path: Path) -> dict[str, Any]:
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{path}: cannot read scene metadata ({_one_line(exc)})") from exc
    if not isinstance(doc, dict):
        raise DatasetError(f"{path}: scene metadata is a {type(doc).__name__}, expected a JSON object")
    return doc


def _thor_jsons(root: Path) -> list[Path]:
    return sorted(q for q in root.glob("*.json") if not q.name.startswith(".") and q.is_file())


# --------------------------------------------------------------------------- detection
_LAYOUT_NEEDS = (
    "uwis: <video>/images/ folders with <id>_depth.png, <id>_labels.png, <id>_poses.yaml; "
    "ocid: seq*/ folders with depth/ and label/; "
    "thor: <id>.json files of format 'thor-scene'"
)


def detect_layout(root: str | PathLike[str]) -> str:
    """The layout (one of :data:`DATASET_KINDS`) of the dataset folder ``root``."""
    r = Path(root)
    if not r.is_dir():
        raise DatasetError(f"dataset folder {r} does not exist or is not a folder")
    jsons = _thor_jsons(r)
    if jsons:
        doc = _thor_doc(jsons[0])
        if doc.get("format") == "thor-scene":
            return "thor"
    if _uwis_video_dirs(r):
        return "uwis"
    if _ocid_sequences(r):
        return "ocid"
    raise DatasetError(f"{r}: dataset layout not recognized; looked for {_LAYOUT_NEEDS}")


def open_dataset(
    path: str | PathLike[str],
    kind: str = "auto",
    *,
    classes: Sequence[str] | None = None,
    class_map: str | PathLike[str] | None = None,
    intrinsics: CameraIntrinsics | None = None,
) -> Dataset:
    """Open the dataset folder ``path`` of layout ``kind`` (``"auto"`` detects it).

    ``classes``: the library's class names (ground truth outside them is an error, except
    UW-IS objects without a mesh, which are skipped).  ``class_map``: OCID's class map
    (default ``<root>/classes.csv``).  ``intrinsics``: overrides the fixed UW-IS camera
    or OCID's fitted one (thor scenes store their own).
    """
    root = Path(path).expanduser()
    if not root.exists():
        raise DatasetError(f"dataset path {root} does not exist")
    if not root.is_dir():
        raise DatasetError(f"dataset path {root} is a file; expected the dataset's folder")
    if kind == "auto":
        kind = detect_layout(root)
    if kind not in DATASET_KINDS:
        raise InvalidParameterError(f"kind={kind!r} must be 'auto' or one of {list(DATASET_KINDS)}")
    if class_map is not None and kind != "ocid":
        raise InvalidParameterError(f"class_map is for OCID only; {root} is read as {kind!r}")
    if kind == "uwis":
        return UwisDataset(root, classes, intrinsics)
    if kind == "ocid":
        return OcidDataset(root, classes, class_map, intrinsics)
    if intrinsics is not None:
        raise InvalidParameterError(f"{root}: thor scenes store their own intrinsics; do not pass intrinsics=")
    return ThorSceneDataset(root, classes)
