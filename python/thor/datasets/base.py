"""What every dataset reader shares: the frame types, the checked image readers and the
:class:`Dataset` base class (a lazy, ordered sequence of frames).

Every problem with the files is a :class:`~thor.errors.DatasetError` whose one-line
message names the file or folder and what was expected.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterator, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray
from PIL import Image

from thor._files import open_image
from thor.camera import CameraIntrinsics
from thor.errors import DatasetError

if TYPE_CHECKING:
    from thor.frames import FrameParams

__all__ = [
    "Dataset",
    "DatasetFrame",
    "GroundTruth",
    "check_intrinsics",
    "one_line",
    "present_ids",
    "read_color_image",
    "read_depth_image",
    "read_frame_images",
    "read_label_image",
]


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
def one_line(exc: BaseException) -> str:
    """``exc``'s message on one line (whitespace runs, newlines included, become one space)."""
    return " ".join(str(exc).split())


def _open_image(path: Path, what: str) -> AbstractContextManager[Image.Image]:
    """thor._files' checked image reader (size checked from the header before decoding)."""
    return open_image(path, f"{what} image", error=DatasetError)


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
                f"{path}: depth values span {arr.min()}..{arr.max()}, outside uint16; expected a 16-bit depth PNG"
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
    """Colour image -> (H, W, 3) uint8; a grey (one-channel) image is refused: it is not the
    colour the recognizer's face rules read (omit the colour image instead)."""
    with _open_image(path, "colour") as im:
        if im.mode not in ("RGB", "RGBA", "P"):
            grey = im.mode in ("L", "LA", "I", "I;16", "F", "1")
            raise DatasetError(
                f"{path}: colour image has mode {im.mode}"
                + (" (grey: one channel)" if grey else "")
                + "; expected an 8-bit RGB(A) or palette PNG -- give the colour image, or none"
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


def read_frame_images(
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


def check_intrinsics(path: Path, shape: tuple[int, ...], intr: CameraIntrinsics, what: str) -> None:
    """Raise :class:`~thor.errors.DatasetError` unless the image at ``path`` (``shape``, H x W
    first) has the size of the ``what`` intrinsics ``intr``."""
    if tuple(shape[:2]) != intr.shape:
        raise DatasetError(
            f"{path}: image is {shape[1]}x{shape[0]} but the {what} intrinsics are "
            f"{intr.width}x{intr.height}; pass intrinsics= for images of another size "
            "(CameraIntrinsics.scaled for resized ones)"
        )


def present_ids(labels: NDArray[np.integer[Any]], background: tuple[int, ...]) -> list[int]:
    """The instance ids in the label map ``labels``, ascending, without the ``background`` ids."""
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
                f"{where}: class {name!r}{alias} is not one of the library's classes {sorted(lib)}; to score "
                "it as an unknown object evaluate with --open-set (Python: open_dataset(..., classes=None))"
            )
        return name
