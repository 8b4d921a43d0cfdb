"""Which reader a dataset folder needs: :func:`detect_layout` and :func:`open_dataset`."""

from __future__ import annotations

from collections.abc import Sequence
from os import PathLike
from pathlib import Path

from thor.camera import CameraIntrinsics
from thor.datasets.base import Dataset
from thor.datasets.ocid import OcidDataset, ocid_sequences
from thor.datasets.thor_scenes import ThorSceneDataset, thor_doc, thor_jsons
from thor.datasets.uwis import UwisDataset, uwis_video_dirs
from thor.datasets.ycbv import YcbvDataset, is_ycbv_folder
from thor.errors import DatasetError, InvalidParameterError

__all__ = ["DATASET_KINDS", "detect_layout", "open_dataset"]

#: The layouts :func:`open_dataset` reads.
DATASET_KINDS = ("uwis", "ocid", "ycbv", "thor")

_LAYOUT_NEEDS = (
    "uwis: <video>/images/ folders with <id>_depth.png, <id>_labels.png, <id>_poses.yaml; "
    "ocid: seq*/ folders with depth/ and label/; "
    "ycbv: data/<video>/<NNNNNN>-meta.mat, or <name>-depth.png + <name>-labels.png with camera.json "
    "(and classes.json for ground truth); "
    "thor: <id>.json files of format 'thor-scene'"
)


def detect_layout(root: str | PathLike[str]) -> str:
    """The layout (one of :data:`DATASET_KINDS`) of the dataset folder ``root``."""
    r = Path(root)
    if not r.is_dir():
        raise DatasetError(f"dataset folder {r} does not exist or is not a folder")
    jsons = thor_jsons(r)
    if jsons:
        doc = thor_doc(jsons[0])
        if doc.get("format") == "thor-scene":
            return "thor"
    if uwis_video_dirs(r):
        return "uwis"
    if ocid_sequences(r):
        return "ocid"
    if is_ycbv_folder(r):
        return "ycbv"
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

    ``kind="auto"`` (the default) recognizes the four layouts of :data:`DATASET_KINDS`; pass
    ``kind`` to force one.  ``open_dataset("scenes/")`` reads ``thor scenes`` output.  Images are
    read one frame at a time, when the frame is asked for.

    ``classes``: the library's class names; ground truth outside them is an error naming the
    file, the name and the expected names, except UW-IS objects without a mesh, which are
    skipped.  ``class_map``: OCID's class map (default ``<root>/classes.csv``).
    ``intrinsics``: overrides the fixed UW-IS camera or OCID's fitted one (YCB-Video frames
    carry theirs; thor scenes store their own).  Ground truth lists only instances whose id
    appears in the label image; a label id with no ground truth, or of a class without a mesh,
    is in ``DatasetFrame.skipped`` with the reason.  Every problem with the files is a
    :class:`~thor.errors.DatasetError` whose one-line message names the file or folder and what
    was expected.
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
    if kind == "ycbv":
        return YcbvDataset(root, classes, intrinsics)
    if intrinsics is not None:
        raise InvalidParameterError(f"{root}: thor scenes store their own intrinsics; do not pass intrinsics=")
    return ThorSceneDataset(root, classes)
