"""Readers for RGB-D evaluation datasets, all yielding one frame type (datasets of paper Sec. V).

:func:`open_dataset` takes the folder you unpacked, detects its layout and returns a lazy
:class:`Dataset` of :class:`DatasetFrame` (raw depth, instance labels, intrinsics, optional
colour, each instance's ground-truth class, the breakdown attributes of paper Tables II-VIII)::

    ds = open_dataset("~/data/UW-IS-Occluded", classes=library.classes_)  # or kind="uwis"
    ds = open_dataset("~/data/OCID-dataset", class_map="ocid_classes.csv")
    for frame in ds:            # DatasetFrame, read lazily
        ...

Layouts, one module each: :mod:`~thor.datasets.uwis`, :mod:`~thor.datasets.ocid` (with
:mod:`~thor.datasets.pcd`), :mod:`~thor.datasets.ycbv`, :mod:`~thor.datasets.thor_scenes`
(``thor scenes`` output); :mod:`~thor.datasets.base` holds the frame types they share.
Robot recordings (ROS 1/2 bags, MCAP; the ``ros`` extra): :func:`open_recording`
(:mod:`~thor.datasets.rosbag`) yields their frames with the message timestamps.
"""

from thor.datasets.base import (
    Dataset,
    DatasetFrame,
    GroundTruth,
    read_color_image,
    read_depth_image,
    read_label_image,
)
from thor.datasets.layout import DATASET_KINDS, detect_layout, open_dataset
from thor.datasets.ocid import OcidDataset
from thor.datasets.pcd import fit_intrinsics, read_pcd
from thor.datasets.rosbag import RecordingDataset, RecordingFrame, open_recording
from thor.datasets.thor_scenes import ThorSceneDataset
from thor.datasets.uwis import (
    UWIS_CLASSES,
    UWIS_INTRINSICS,
    UWIS_LOUNGE_FIRST_VIDEO,
    UWIS_NO_MESH,
    UWIS_OCCLUSION_LEVELS,
    UWIS_TO_YCB,
    UWIS_VIDEOS,
    UwisDataset,
    uwis_video_attributes,
)
from thor.datasets.ycbv import YCBV_CLASSES, YcbvDataset

__all__ = [
    "DATASET_KINDS",
    "Dataset",
    "DatasetFrame",
    "GroundTruth",
    "OcidDataset",
    "RecordingDataset",
    "RecordingFrame",
    "ThorSceneDataset",
    "UWIS_CLASSES",
    "UWIS_INTRINSICS",
    "UWIS_LOUNGE_FIRST_VIDEO",
    "UWIS_NO_MESH",
    "UWIS_OCCLUSION_LEVELS",
    "UWIS_TO_YCB",
    "UWIS_VIDEOS",
    "UwisDataset",
    "YCBV_CLASSES",
    "YcbvDataset",
    "detect_layout",
    "fit_intrinsics",
    "open_dataset",
    "open_recording",
    "read_color_image",
    "read_depth_image",
    "read_label_image",
    "read_pcd",
    "uwis_video_attributes",
]
