"""Benchmark: thor against a re-creation of the authors' reference code, per object, side by side.

    python benches/bench_reference.py LIB [--objects 20] [--repeats 3] [--seed 7]
    taskset -c 0 env OMP_NUM_THREADS=1 python3 benches/bench_reference.py LIB   # one core

Issue 13 asks for thor to be >= 30x faster per object than the authors' reference code
(github.com/smartslab/THOR, linked in the paper).  That code cannot be installed here (its
classifier is Keras/TensorFlow, its paths are the authors' disks), so this script carries a
re-creation of its **test-time per-object pipeline**, written from reading the reference, with
the same algorithmic structure (its Python loops included), the same library calls (Open3D,
OpenCV, SciPy, persim) and the same parameters, each stage timed separately.  No reference
code is copied; every function below is our own.  The inputs are rendered YCB object clouds
(``thor.synthetic.scenes``, sensor noise on, the UW-IS 1280x720 camera
``thor.datasets.UWIS_INTRINSICS`` on the 0.8 m rig ``UPPER_CAMERA``), extracted per instance
by ``thor.frames.extract_instances``; both implementations get the same (points, boundary
flags) of every cloud.  For each cloud and repeat the two stage chains run back to back, the
order alternating per repeat; the table gives medians and 95th percentiles over all
(cloud, repeat) samples.

What each reference stage mirrors (paths in smartslab/THOR; the MLP test script
``testing/testUWISOccludedMLP_Step1.py`` ``maintest1`` holds the per-object loop, and
``testing/testUWISOccluded.py`` is the same loop with the classifier inline):

- **preprocess** -- the block of ``maintest1`` after ``separateRedBlackPoints``: the cloud's
  non-boundary ("black") points into an Open3D cloud, ``voxel_down_sample(voxel_size=0.003)``,
  ``remove_radius_outlier(nb_points=220, radius=0.05)`` (the UW-IS parameters), the boundary
  ("red") points appended afterwards untouched, colours red/black carrying the flags, and the
  two camera points (0, 0, -0.1) and (0, 0, 0) appended as the last two points.
- **normalize** -- ``rotateToFlatForLayering`` (``OrientedBoundingBox.create_from_points`` of
  all but the camera points, rotate by R^T about the centre; then the XY and YZ
  fine-tuning of ``get2dboundingboxXYEfficient`` / ``...YZEfficient``: ``my_scatter_plot_xy`` /
  ``_yz``, a 224x224 image filled by a per-point Python loop over ``np.digitize`` bins
  spanning 1 m, ``cv2.erode`` with an 11x11 kernel, ``cv2.threshold(127, THRESH_BINARY_INV)``,
  ``cv2.findContours(RETR_TREE, CHAIN_APPROX_NONE)`` sorted by ``cv2.contourArea``,
  ``cv2.minAreaRect`` of the largest, rotation about z then x by its angle; camera below;
  the axis-aligned extent), ``scaleObjectPCD`` (deep copy, x2.5 about the origin),
  ``checkNeedToFlipMinusCam`` (0.01 bins, red points in the first/last two) and the pi flip
  about z, ``trZMinusCam`` / ``trYMinusCam`` / ``trXMinusCam``, ``orientCamBottom``, and the
  deep copy ``flatpcd``.
- **descriptor** -- the 45-degree rotation about y (``get_rotation_matrix_from_xyz([0,
  -pi/4, 0])``) and the three translations, ``roundinXYZ`` (x, y to 0.01, z to 0.1),
  ``getZs``, and per layer ``getLayer``, ``computePDBinningNo2DTranslation`` (x binned by
  ``np.digitize(right=True)`` on ``arange(0, 0.775, 0.025)``, a Python loop over the bins
  with two boolean masks each for max/min y), ``filterDgm`` (a Python loop, persistence <=
  0.75) and ``PersistenceImager.transform`` (persim; birth/pers range (0, 0.75), pixel
  0.025, sigma 0.00025, as the module-level ``pimgr``), then ``getFeatureNewPad`` (7 layers
  of 1,024, ones for missing layers, by repeated ``np.concatenate``).
- **faces** -- ``trXMinusCam(trYMinusCam(trZMinusCam(flatpcd)))``, ``estimate_normals()``
  (Open3D's default: 30 nearest neighbours), ``mygetCamPosViewingDirection``,
  ``orient_normals_towards_camera_location``, the normals written back,
  ``clusteringNoCurvature`` (a per-point Python loop: arccos of the dot with the six axis
  normals, argmin), the selected-face loop, ``getFacesToKeep``, the axis-aligned box of a new
  Open3D cloud, ``getSelectedFaceAreas``, ``compareArea3`` (20 %), ``chooseModel`` -- which,
  for all-different areas with the selected face in the middle, runs ``getSelectedFlow``:
  per kept face ``getCurvatureKDTreeFaceWGrad`` (SciPy ``KDTree``, a per-point Python loop of
  ``query_ball_point(r=0.05)``, the neighbours gathered by a list comprehension, ``np.cov``,
  ``np.linalg.eig``) then ``getGrad`` (Python loops over the unique rounded coordinates,
  ``np.gradient`` along each line) and the IQR of ``getGradRep`` -- and ``selectLayerForPred``.
- **classify** -- ``testing/testUWISOccludedMLP_Step2.py`` ``classifier_mlp_softmax`` (the
  same layer sizes as ``training/trainMLPLibrary.py``): Dense 1024*(l+1) -> 512 -> 256 -> 128
  -> 64 -> n_classes, each followed by BatchNormalization, ReLU (softmax last) and a Dropout
  that is the identity at test time, for each model type ``chooseModel`` picked, on
  ``nan_to_num(feature[:, :1024*(l+1)])``; then the confidence choice of
  ``choosebetPredsTwoModelsConfidence`` (``testing/testUWISOccludedMLP_Step3.py``).

Deliberate deviations (each keeps the reference's cost representative or errs in its favour):

- **Keras -> NumPy.**  The MLP is a NumPy float32 forward pass (``x @ W + b``, inference
  BatchNorm as a per-unit scale and shift, ReLU, softmax) with random weights of the
  reference's shapes, built before timing (as the reference loads its models before its
  loop), under ``threadpoolctl`` one BLAS thread -- a stand-in for Keras on one core that
  leaves out Keras' per-call ``model.predict`` overhead (favours the reference).  Its labels
  are meaningless; only its cost is measured.  ``n_classes`` is the library's class count
  (the reference's UW-IS models have 17), so both sides end in the same width.
- **Models run per object.**  The reference's Step 2 runs all 21 models (3 sets x 7 layer
  counts) over every instance of a video, batched, and Step 3 keeps the 1-2 that
  ``chooseModel``/``selectLayerForPred`` picked (``testUWISOccluded.py`` runs only those).
  Default: only the picked ones (favours the reference); ``--reference-models all`` runs all
  21 per object.
- **No extraction stage.**  The reference's per-object ``findContour`` / ``checkOccludeeContour``
  (a Python loop over the object's image contour), depth masking, PNG round trip and
  ``create_from_rgbd_image`` are frame extraction; both sides start here from the cloud and
  boundary flags ``thor.frames.extract_instances`` gives, so neither pays for extraction.
- **Guards instead of the reference's failures.**  Where the reference would raise (and log
  the instance as a "depth sensing error"): a persistence-diagram x past the last bin of
  ``arange(0, 0.775, 0.025)`` (objects longer than ~31 cm after scaling) is put in the last
  bin; a layer whose diagram is empty gets an empty (0, 2) diagram; a flipped cloud with more
  than 7 layers uses the 7-layer models (there are no others).  An empty silhouette or
  fewer than 4 points left by outlier removal make the cloud a reference failure, found in
  the untimed warm-up and dropped from both columns (and reported).  Clouds under 200
  points are not used.  ``cv2.erode`` is called without the reference's stray
  ``cv2.BORDER_REFLECT`` in the ``dst`` position.
- **Decision tail.**  ``choosebetPredsTwoModelsConfidence`` also consults per-class rule
  codes written for the reference's 17 UW-IS classes; here the two predictions are
  compared by confidence only (a few comparisons either way).

thor's chain is its public per-instance pipeline, as ``Recognizer._instance`` runs it:
``thor.preprocess.preprocess_cloud`` (``REAL_SENSOR``, or ``REFERENCE_REAL_SENSOR``'s
identical outlier parameters with ``--thor-preprocess reference``), ``thor.normalize.normalize_view``,
then ``Recognizer.recognize_view``, whose own per-stage timings (``descriptor``: flip,
``diagrams``, ``stack_diagrams``; ``faces``: ``analyze_faces`` and ``surface_flows``;
``classify``: ``Library.predict_proba`` of the selected groups with one BLAS thread) are
read back.  ``total`` is the wall time of each whole chain.
"""

from __future__ import annotations

import argparse
import copy
import math
import os
import platform
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from threadpoolctl import ThreadpoolController

from _common import median_p95, timed, ycb_meshes
from thor.datasets import UWIS_INTRINSICS
from thor.frames import ObjectCloud, extract_instances
from thor.library import Library
from thor.normalize import normalize_view
from thor.preprocess import REAL_SENSOR, REFERENCE_REAL_SENSOR, preprocess_cloud
from thor.recognize import Recognizer, RecognizerParams
from thor.synthetic.scene_format import read_frame
from thor.synthetic.scenes import UPPER_CAMERA, SceneParams, generate_scenes

try:
    import cv2
    import open3d as o3d
    from persim import PersistenceImager
    from scipy.spatial import KDTree
    from scipy.stats import iqr
except ImportError as exc:  # opencv is no thor dependency: the reference's normalization needs it
    raise SystemExit(
        f"bench_reference needs {exc.name}: pip install opencv-python-headless (open3d, persim, scipy come with thor)"
    ) from exc

STAGES = ("preprocess", "normalize", "descriptor", "faces", "classify")
Array = NDArray[np.float64]

# ----------------------------------------------------------------------------------------------
# The reference's constants (UW-IS test time).
VOXEL = 0.003
OUTLIER_NEIGHBOURS, OUTLIER_RADIUS = 220, 0.05
SCALE = 2.5
MAX_LAYERS = 7
PI_SIZE = 1024  # 32 x 32 persistence image per layer
AREA_PERCENT = 20
FLOW_RADIUS = 0.05
SILHOUETTE_PX = 224
AXIS_NORMALS = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [-1, 0, 0], [0, -1, 0], [0, 0, -1]], dtype=np.float64)
CAMERA_POINTS = np.array([[0.0, 0.0, -0.1], [0.0, 0.0, 0.0]])  # test-time camera: behind, at the origin
GROUP_NAMES = ("front", "side", "top")


def _imager() -> PersistenceImager:
    pi = PersistenceImager()
    pi.birth_range = (0, 0.75)
    pi.pers_range = (0, 0.75)
    pi.kernel_params = {"sigma": 0.00025}
    pi.pixel_size = 0.025  # persim widens both ranges to (-0.025, 0.775): 32 x 32 pixels
    return pi


class ReferenceFailure(RuntimeError):
    """The reference pipeline could not finish this instance (it would log and skip it)."""


# ----------------------------------------------------------------------------------------------
# Open3D helpers: the reference keeps the two camera points as the cloud's last two points.
def _cloud(points: Array, colors: Array | None = None) -> Any:
    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(points)
    if colors is not None:
        pcd.colors = o3d.utility.Vector3dVector(colors)
    return pcd


def _object_points(pcd: Any) -> Array:
    return np.asarray(pcd.points)[:-2, :]


def _rot(angles: list[float]) -> Array:
    return np.asarray(o3d.geometry.get_rotation_matrix_from_xyz(angles))


def _shift_to_origin(pcd: Any) -> Any:
    """z, then y, then x minimum of the object points to 0, one translation each, as the reference."""
    for axis in (2, 1, 0):
        offset = [0.0, 0.0, 0.0]
        offset[axis] = -float(np.min(_object_points(pcd)[:, axis]))
        pcd.translate(offset)
    return pcd


# ----------------------------------------------------------------------------------------------
# preprocess
def ref_preprocess(points: Array, boundary: NDArray[np.bool_]) -> Any:
    """Voxel-downsample and outlier-filter the non-boundary points, re-append the boundary
    ("red") points and the two camera points; colours carry the boundary flags."""
    red = points[boundary]
    black = points[~boundary]
    down = _cloud(black).voxel_down_sample(voxel_size=VOXEL)
    kept, _ = down.remove_radius_outlier(nb_points=OUTLIER_NEIGHBOURS, radius=OUTLIER_RADIUS)
    kept_pts = np.asarray(kept.points)
    pts = np.concatenate((kept_pts, red, CAMERA_POINTS), axis=0)
    colors = np.zeros_like(pts)
    colors[len(kept_pts) : len(kept_pts) + len(red), 0] = 1.0
    if len(kept_pts) + len(red) < 4:
        raise ReferenceFailure("outlier removal left fewer than 4 points")
    return _cloud(pts, colors)


# ----------------------------------------------------------------------------------------------
# normalize
def _silhouette_rectangle(horizontal: Array, vertical: Array) -> tuple[float, float, float]:
    """(w, h, angle) of cv2.minAreaRect of the largest blob of the points' eroded 224 x 224
    scatter image spanning 1 m from 0.1 below each minimum."""
    n = SILHOUETTE_PX
    img = 255 * np.ones((n, n))
    h_edges = np.linspace(horizontal.min() - 0.1, horizontal.min() + 0.9, n)
    v_edges = np.linspace(vertical.min() - 0.1, vertical.min() + 0.9, n)
    cols = np.digitize(horizontal, h_edges)
    rows = n - np.digitize(vertical, v_edges)
    for i in range(len(horizontal)):  # one pixel per point, in Python, as the reference
        img[rows[i], cols[i]] = 0
    eroded = cv2.erode(img.astype(np.uint8), np.ones((11, 11), np.uint8))
    _, inverted = cv2.threshold(eroded, 127, 255, cv2.THRESH_BINARY_INV)
    contours, _ = cv2.findContours(inverted.copy(), cv2.RETR_TREE, cv2.CHAIN_APPROX_NONE)
    if not contours:
        raise ReferenceFailure("empty silhouette")
    largest = sorted(contours, key=cv2.contourArea)[-1]
    _, (w, h), angle = cv2.minAreaRect(largest)
    return float(w), float(h), float(angle)


def _needs_flip(pcd: Any) -> bool:
    """More boundary points in the first two 0.01 x bins than in the last two."""
    pts = _object_points(pcd)
    pts = pts - pts.min(axis=0)
    red = np.asarray(pcd.colors)[:-2, 0]
    bins = np.arange(0, pts[:, 0].max() + 0.015, 0.01)
    binned = bins[np.digitize(pts[:, 0].copy(), bins, right=True)]
    last = np.count_nonzero(red[binned == bins[-1]]) + np.count_nonzero(red[binned == bins[-2]])
    first = np.count_nonzero(red[binned == bins[0]]) + np.count_nonzero(red[binned == bins[1]])
    return bool(first > last)


def ref_normalize(pcd: Any) -> tuple[Any, Any, bool]:
    """OBB rotation, XY and YZ rectangle fine-tuning, camera below, scale, flip, shift.
    Returns the normalized cloud, its copy for the face analysis, and whether it was flipped."""
    obb = o3d.geometry.OrientedBoundingBox.create_from_points(o3d.utility.Vector3dVector(_object_points(pcd)))
    pcd.rotate(np.transpose(np.asarray(obb.R)))
    pts = _object_points(pcd)
    w, h, a = _silhouette_rectangle(pts[:, 0], pts[:, 1])
    pcd.rotate(_rot([0, 0, math.radians(a)]) if h < w else _rot([0, 0, -math.radians(90 - a)]))
    pts = _object_points(pcd)
    w, h, a = _silhouette_rectangle(pts[:, 1], pts[:, 2])
    pcd.rotate(_rot([math.radians(a), 0, 0]) if h < w else _rot([-math.radians(90 - a), 0, 0]))
    if np.asarray(pcd.points)[-1, 2] > 0:
        pcd.rotate(_rot([math.pi, 0, 0]))
    o3d.geometry.AxisAlignedBoundingBox.create_from_points(o3d.utility.Vector3dVector(_object_points(pcd))).get_extent()

    scaled = copy.deepcopy(pcd)
    scaled.scale(SCALE, center=[0, 0, 0])
    flipped = _needs_flip(scaled)
    if flipped:
        scaled.rotate(_rot([0, 0, math.pi]))
    view = _shift_to_origin(scaled)
    if np.asarray(view.points)[-1, 2] > 0:
        view.rotate(_rot([math.pi, 0, 0]))
    return view, copy.deepcopy(view), flipped


# ----------------------------------------------------------------------------------------------
# descriptor
_PD_BINS = np.arange(0, 0.775, 0.025)


def _layer_diagram(layer: Array) -> Array:
    """(birth, death) per occupied 0.025 x bin: (x, x + y extent), then the <= 0.75 filter."""
    idx = np.minimum(np.digitize(layer[:, 0].copy(), _PD_BINS, right=True), len(_PD_BINS) - 1)  # guard
    layer[:, 0] = _PD_BINS[idx]
    dgm = []
    for x in np.unique(layer[:, 0]):
        y_max = np.max(layer[layer[:, 0] == x][:, 1])
        y_min = np.min(layer[layer[:, 0] == x][:, 1])
        dgm.append((x, x + y_max - y_min, 0))
    arr = np.asarray(dgm)
    kept = []
    for i in range(len(arr)):  # filterDgm's loop
        if arr[i, 1] - arr[i, 0] <= 0.75:
            kept.append((arr[i, 0], arr[i, 1], 0))
    return np.asarray(kept, dtype=np.float64).reshape(-1, 3)


def ref_descriptor(view: Any, imager: PersistenceImager) -> tuple[NDArray[np.float64], int]:
    """Layer persistence images, padded to 7 x 1,024.  Returns the feature and the layer count."""
    view.rotate(_rot([0, -math.pi / 4, 0]))
    _shift_to_origin(view)
    pts = _object_points(view).copy()
    pts[:, 0] = np.round(pts[:, 0], 2)
    pts[:, 1] = np.round(pts[:, 1], 2)
    pts[:, 2] = np.round(pts[:, 2], 1)
    zs = dict(enumerate(sorted(np.unique(pts[:, 2]))))
    images = {}
    for key, z in zs.items():
        dgm = _layer_diagram(pts[np.where(pts[:, 2] == z)])
        images[key] = imager.transform([dgm[:, 0:2]])[0]
    feature = np.reshape(images[0], (1, PI_SIZE))
    for k in range(1, MAX_LAYERS):
        part = np.reshape(images[k], (1, PI_SIZE)) if k in images else np.ones((1, PI_SIZE))
        feature = np.concatenate((feature, part), axis=1)
    return feature, len(zs)


# ----------------------------------------------------------------------------------------------
# faces
def _compare2(a: float, b: float) -> int:
    big, small = max(a, b), min(a, b)
    if big - small <= AREA_PERCENT * 0.01 * big:
        return 0
    return 1 if big == a else 2


def _area_code(a1: float, a2: float, a3: float) -> int:
    """compareArea3: 0 all similar; 11/12, 21/22, 31/32 one pair similar, the third smaller/larger; 4 all differ."""
    c12, c23, c31 = _compare2(a1, a2), _compare2(a2, a3), _compare2(a3, a1)
    if c12 == 0:
        if c23 == 0 and c31 == 0:
            return 0
        if (c23, c31) == (2, 1):
            return 12
        if (c23, c31) == (1, 2):
            return 11
        return 11 if a3 < min(a1, a2) else 12
    if c23 == 0:
        if (c12, c31) == (2, 1):
            return 21
        if (c12, c31) == (1, 2):
            return 22
        return 21 if a1 < min(a2, a3) else 22
    if c31 == 0:
        if (c12, c23) == (1, 2):
            return 31
        if (c12, c23) == (2, 1):
            return 32
        return 31 if a2 < min(a1, a3) else 32
    return 4


# For a face of normal axis f % 3: (slicing axis, axis along the line, axis of the denominator) twice.
_GRAD_LINES = {
    0: ((2, 1, 0), (1, 2, 0)),
    1: ((2, 0, 1), (0, 2, 1)),
    2: ((1, 0, 2), (0, 1, 2)),
}


def _flow_gradient(points: Array, values: Array, face: int) -> Array:
    """getGrad: along the lines of equal rounded coordinate, np.gradient of the curvature
    times the ratio of successive coordinate steps; the sum of the two directions."""
    rounded = np.round(copy.deepcopy(points), 2)
    total = np.zeros_like(values)
    for slicing, along, denom in _GRAD_LINES[face % 3]:
        grads = np.zeros_like(values)
        for c in np.unique(rounded[:, slicing]):
            idx = np.where(rounded[:, slicing] == c)
            if np.shape(idx[0])[0] > 1:
                u = np.squeeze(points[idx, along], axis=0)
                d = np.gradient(values[idx], u)
                step_n = np.diff(u)
                step_n = np.concatenate((step_n, np.array([step_n[-1]])), axis=0)
                step_d = np.diff(np.squeeze(points[idx, denom], axis=0))
                step_d = np.concatenate((step_d, np.array([step_d[-1]])), axis=0)
                grads[idx] = d * (step_n / step_d)
        total = total + grads
    return total


def _face_flow(points: Array, face: int) -> float:
    """getCurvatureKDTreeFaceWGrad + getGradRep: the IQR of |curvature gradient| over a face."""
    tree = KDTree(points)
    curvature = [0.0] * points.shape[0]
    for index, point in enumerate(points):
        neighbours = tree.query_ball_point(point, FLOW_RADIUS)
        m = np.nan_to_num(np.cov(np.array([points[i] for i in neighbours]).T))
        ev, _ = np.linalg.eig(m)
        s = ev[0] + ev[1] + ev[2]
        if s != 0:
            curvature[index] = float(np.real(ev[2] / s))
    grads = np.abs(_flow_gradient(points, np.asarray(curvature), face))
    _rep = (np.mean(grads), np.std(grads), np.nan_to_num(np.std(grads) / np.mean(grads)), iqr(grads))
    return float(_rep[3])


#: chooseModel for the codes that decide by themselves.
_MODELS_OF_CODE = {
    0: ["front"],
    11: ["front", "side"],
    31: ["front", "side"],
    12: ["side", "top"],
    32: ["side", "top"],
    21: ["top"],
    22: ["front"],
}


@dataclass
class FaceChoice:
    model_types: list[str]
    layer: int
    code: int
    used_flow: bool = False


def ref_faces(flat: Any, flipped: bool, n_layers: int) -> FaceChoice:
    """Normals, face clustering, selected face, face areas, area code, model choice (and
    curvature flow when the areas alone cannot decide), and the layer count for the models."""
    pcd = _shift_to_origin(flat)
    pcd.estimate_normals()
    pts_all = np.asarray(pcd.points)
    cam, cam_behind = pts_all[-1, :], pts_all[-2, :]
    view_dir = (cam - cam_behind) / np.linalg.norm(cam - cam_behind)
    pcd.orient_normals_towards_camera_location(cam)
    normals = np.asarray(pcd.normals)
    point_normals = normals[:-2, :]
    normals[-2, :] = view_dir
    normals[-1, :] = view_dir
    pcd.normals = o3d.utility.Vector3dVector(normals)
    pts = np.asarray(pcd.points)[:-2, :]

    labels_list = []
    for i in range(len(point_normals)):  # clusteringNoCurvature's per-point loop
        angles = np.arccos(np.clip(np.dot(AXIS_NORMALS, point_normals[i, :]), -1.0, 1.0))
        labels_list.append(np.argmin(angles))
    labels = np.asarray(labels_list)
    present, _ = np.unique(labels, return_counts=True)
    faces: dict[int, Array] = {}
    counts = []
    for f in range(6):
        faces[f] = pts[np.where(labels == f)] if f in present else np.array([])
        counts.append(np.shape(faces[f])[0] if f in present else 0)

    selected, best = 9, math.pi
    for f in range(6):
        ang = math.pi - math.acos(float(np.sum(AXIS_NORMALS[f] * view_dir)))
        if ang < best:
            best, selected = ang, f
    keep = [selected]
    dropped = [selected - 3 if selected > 2 else selected + 3]
    for f in range(3):
        if f not in keep and f not in dropped:
            if counts[f] > counts[f + 3]:
                keep.append(f)
                dropped.append(f + 3)
            else:
                dropped.append(f)
                keep.append(f + 3)

    extent = np.asarray(_cloud(pts).get_axis_aligned_bounding_box().get_extent())
    face_span = {0: (1, 2), 1: (0, 2), 2: (1, 0)}
    areas = [float(extent[face_span[f % 3][0]] * extent[face_span[f % 3][1]]) for f in keep]
    code = _area_code(*areas)

    used_flow = False
    if code == 4:
        if areas[0] == max(areas):
            types = ["front", "side"]
        elif areas[0] == min(areas):
            types = ["side", "top"]
        else:
            used_flow = True
            with np.errstate(all="ignore"):
                flows = [_face_flow(faces[f], f) if len(faces[f]) > 0 else 9999.0 for f in keep]
            types = ["side", "top"] if flows[0] == min(flows) else ["front", "side"]
    else:
        types = _MODELS_OF_CODE[code]
    layer = n_layers - 1 if flipped else MAX_LAYERS - 1
    return FaceChoice(types, min(layer, MAX_LAYERS - 1), code, used_flow)  # guard: no model past 7 layers


# ----------------------------------------------------------------------------------------------
# classify
@dataclass
class Mlp:
    """classifier_mlp_softmax at inference: Dense + BatchNorm (scale, shift) + ReLU, softmax last."""

    weights: list[NDArray[np.float32]]
    biases: list[NDArray[np.float32]]
    bn_scale: list[NDArray[np.float32]]
    bn_shift: list[NDArray[np.float32]]

    @classmethod
    def random(cls, n_in: int, n_classes: int, rng: np.random.Generator) -> Mlp:
        sizes = [n_in, 512, 256, 128, 64, n_classes]
        ws, bs, sc, sh = [], [], [], []
        for a, b in zip(sizes[:-1], sizes[1:], strict=True):
            ws.append((rng.standard_normal((a, b)) * math.sqrt(2.0 / a)).astype(np.float32))
            bs.append((0.01 * rng.standard_normal(b)).astype(np.float32))
            gamma, beta = 1 + 0.1 * rng.standard_normal(b), 0.1 * rng.standard_normal(b)
            mean, var = 0.1 * rng.standard_normal(b), rng.uniform(0.5, 2.0, b)
            s = gamma / np.sqrt(var + 1e-3)  # Keras' BatchNormalization epsilon
            sc.append(s.astype(np.float32))
            sh.append((beta - mean * s).astype(np.float32))
        return cls(ws, bs, sc, sh)

    def predict(self, x: NDArray[np.float32]) -> NDArray[np.float32]:
        h = x
        last = len(self.weights) - 1
        for i, (w, b, s, t) in enumerate(zip(self.weights, self.biases, self.bn_scale, self.bn_shift, strict=True)):
            h = (h @ w + b) * s + t
            if i < last:
                h = np.maximum(h, 0, out=h)
        h = h - h.max(axis=1, keepdims=True)
        e = np.exp(h)
        return e / e.sum(axis=1, keepdims=True)


class ReferenceModels:
    """The reference's 3 x 7 models (front/side/top x 1..7 layers), built on first use, before timing."""

    def __init__(self, n_classes: int, seed: int) -> None:
        self.n_classes, self.seed = n_classes, seed
        self._models: dict[tuple[str, int], Mlp] = {}

    def get(self, group: str, layer: int) -> Mlp:
        key = (group, layer)
        if key not in self._models:
            rng = np.random.default_rng([self.seed, GROUP_NAMES.index(group), layer])
            self._models[key] = Mlp.random(PI_SIZE * (layer + 1), self.n_classes, rng)
        return self._models[key]


_BLAS = ThreadpoolController()


def ref_classify(feature: NDArray[np.float64], choice: FaceChoice, models: ReferenceModels, all_models: bool) -> int:
    """The picked models on the first 1,024 (l+1) features; the more confident prediction wins."""
    picked = [(g, choice.layer) for g in choice.model_types]
    runs = [(g, k) for g in GROUP_NAMES for k in range(MAX_LAYERS)] if all_models else picked
    preds: dict[tuple[str, int], tuple[int, float]] = {}
    with _BLAS.limit(limits=1, user_api="blas"):
        for g, k in runs:
            x = np.nan_to_num(feature[:, : PI_SIZE * (k + 1)]).astype(np.float32)
            probs = models.get(g, k).predict(x)
            preds[(g, k)] = (int(np.argmax(probs)), float(np.max(probs)))
    return max((preds[key] for key in picked), key=lambda p: p[1])[0]


# ----------------------------------------------------------------------------------------------
# the two chains
@dataclass
class StageTimes:
    ms: dict[str, list[float]] = field(default_factory=lambda: {s: [] for s in (*STAGES, "total")})

    def add(self, sample: dict[str, float]) -> None:
        for k, v in sample.items():
            self.ms[k].append(v)


@contextmanager
def _stage(sample: dict[str, float], name: str) -> Iterator[None]:
    t = time.perf_counter()
    yield
    sample[name] = (time.perf_counter() - t) * 1e3


@dataclass
class RefStats:
    flow: int = 0
    passes: int = 0


def reference_chain(
    cloud: ObjectCloud, imager: PersistenceImager, models: ReferenceModels, all_models: bool, stats: RefStats
) -> dict[str, float]:
    s: dict[str, float] = {}
    t0 = time.perf_counter()
    with _stage(s, "preprocess"):
        pcd = ref_preprocess(cloud.points, cloud.boundary)
    with _stage(s, "normalize"):
        view, flat, flipped = ref_normalize(pcd)
    with _stage(s, "descriptor"):
        feature, n_layers = ref_descriptor(view, imager)
    with _stage(s, "faces"):
        choice = ref_faces(flat, flipped, n_layers)
    with _stage(s, "classify"):
        ref_classify(feature, choice, models, all_models)
    s["total"] = (time.perf_counter() - t0) * 1e3
    stats.flow += choice.used_flow
    stats.passes += 3 * MAX_LAYERS if all_models else len(choice.model_types)
    return s


@dataclass
class ThorStats:
    flow: int = 0
    passes: int = 0
    failed: list[str] = field(default_factory=list)


def thor_chain(cloud: ObjectCloud, rec: Recognizer, stats: ThorStats) -> dict[str, float]:
    s: dict[str, float] = {}
    t0 = time.perf_counter()
    with _stage(s, "preprocess"):
        pre = preprocess_cloud(cloud.points, rec.params.preprocess, cloud.boundary)
    with _stage(s, "normalize"):
        view = normalize_view(pre.points, boundary=pre.boundary)
    r = rec.recognize_view(view, cloud.instance_id)
    s["total"] = (time.perf_counter() - t0) * 1e3
    for k in ("descriptor", "faces", "classify"):
        s[k] = r.timings_ms[k]
    if r.status == "failed":
        stats.failed.append(str(r.reason))
    stats.passes += len(r.groups)
    return s


# ----------------------------------------------------------------------------------------------
def make_clouds(lib: Library, n_objects: int, seed: int) -> tuple[list[ObjectCloud], float]:
    """At least ``n_objects`` instance clouds of rendered six-object 1280x720 scenes (0.8 m camera, sensor noise)."""
    meshes = ycb_meshes(lib.classes_)
    params = SceneParams(n_objects=(6, 6), region_m=(0.9, 0.6), intrinsics=UWIS_INTRINSICS, cameras=(UPPER_CAMERA,))
    clouds: list[ObjectCloud] = []
    gen_s, batch = 0.0, 0
    while len(clouds) < n_objects:
        n_frames = max(1, math.ceil((n_objects - len(clouds)) / 6) + 1)
        with tempfile.TemporaryDirectory() as tmp:
            dt, paths = timed(generate_scenes, meshes, tmp, n=n_frames, seed=seed + 1000 * batch, params=params)
            frames = [read_frame(p) for p in paths]
        gen_s += dt
        batch += 1
        for f in frames:
            for res in extract_instances(f.depth, f.labels, f.intrinsics).values():
                if res.cloud is not None and len(res.cloud.points) >= 200:
                    clouds.append(res.cloud)
    return clouds[:n_objects], gen_s


def _versions() -> str:
    from importlib.metadata import PackageNotFoundError, version

    def v(dist: str, mod: Any) -> str:
        try:
            return version(dist)
        except PackageNotFoundError:
            return str(getattr(mod, "__version__", "?"))

    import persim
    import scipy

    return (
        f"Python {platform.python_version()}, NumPy {np.__version__}, Open3D {v('open3d-cpu', o3d)}, "
        f"OpenCV {cv2.__version__}, SciPy {scipy.__version__}, persim {v('persim', persim)}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("library", type=Path, help="a thor library folder (e.g. one built on the YCB classes)")
    ap.add_argument("--objects", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument(
        "--reference-models",
        choices=["picked", "all"],
        default="picked",
        help="reference classify: the 1-2 picked models (default) or all 21 per object, as its Step 2 does",
    )
    ap.add_argument(
        "--thor-preprocess",
        choices=["real", "reference"],
        default="real",
        help="thor's REAL_SENSOR outlier parameters (default) or the reference's (220 within 5 cm)",
    )
    args = ap.parse_args()

    lib = Library.load(args.library)
    pre = REAL_SENSOR if args.thor_preprocess == "real" else REFERENCE_REAL_SENSOR
    rec = Recognizer(lib, RecognizerParams(preprocess=pre, max_workers=1))
    clouds, gen_s = make_clouds(lib, args.objects, args.seed)
    sizes = [len(c.points) for c in clouds]
    affinity = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(_versions())
    print(
        f"cores used: {affinity} (of {os.cpu_count()}), OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}, "
        f"BLAS 1 thread in classify; {sys.platform}"
    )
    print(
        f"{len(clouds)} object clouds ({min(sizes)}-{max(sizes)} points, median {int(np.median(sizes))}) from "
        f"1280x720 scenes, 0.8 m camera, sensor noise ({gen_s:.0f} s to render); library {args.library} "
        f"({len(lib.classes_)} classes); thor preprocess {args.thor_preprocess}; "
        f"reference models {args.reference_models}"
    )

    imager = _imager()
    models = ReferenceModels(len(lib.classes_), args.seed)
    all_models = args.reference_models == "all"
    # Warm-up, untimed: builds the reference models, loads thor's, and drops clouds the reference cannot do.
    usable: list[ObjectCloud] = []
    ref_failed: list[str] = []
    for c in clouds:
        try:
            reference_chain(c, imager, models, all_models, RefStats())
        except (ReferenceFailure, ValueError, IndexError, np.linalg.LinAlgError) as exc:
            ref_failed.append(f"instance {c.instance_id}: {type(exc).__name__}: {exc}")
            continue
        try:
            thor_chain(c, rec, ThorStats())
        except Exception as exc:  # thor's stage functions raise typed errors for hopeless clouds
            ref_failed.append(f"instance {c.instance_id} (thor): {type(exc).__name__}: {exc}")
            continue
        usable.append(c)

    ref, thor = StageTimes(), StageTimes()
    rstats, tstats = RefStats(), ThorStats()
    per_object_ratio: list[float] = []
    runs: list[tuple[str, Callable[[ObjectCloud], dict[str, float]]]] = [
        ("reference", lambda c: reference_chain(c, imager, models, all_models, rstats)),
        ("thor", lambda c: thor_chain(c, rec, tstats)),
    ]
    for r in range(args.repeats):
        order = runs if r % 2 == 0 else runs[::-1]
        for c in usable:
            out = {name: fn(c) for name, fn in order}
            ref.add(out["reference"])
            thor.add(out["thor"])
            per_object_ratio.append(out["reference"]["total"] / out["thor"]["total"])
    n = len(usable) * args.repeats
    print(
        f"timed: {len(usable)} clouds x {args.repeats} repeats, interleaved (order alternating per repeat); "
        f"reference failed on {len(ref_failed)} cloud(s), dropped from both"
    )
    for m in ref_failed:
        print(f"  reference failure: {m}")
    print(
        f"curvature-flow path: reference {rstats.flow}/{n}; MLP passes per object: reference "
        f"{rstats.passes / n:.2f}, thor {tstats.passes / n:.2f}; thor failed {len(tstats.failed)}/{n}"
    )
    print()
    print("| stage | reference median ms | thor median ms | ratio | reference p95 ms | thor p95 ms | p95 ratio |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for stage in (*STAGES, "total"):
        rm, rp = median_p95(ref.ms[stage])
        tm, tp = median_p95(thor.ms[stage])
        name = f"**{stage}**" if stage == "total" else stage
        print(f"| {name} | {rm:.2f} | {tm:.2f} | {rm / tm:.1f} | {rp:.2f} | {tp:.2f} | {rp / tp:.1f} |")
    pm, pp = median_p95(per_object_ratio)
    rm, tm = median_p95(ref.ms["total"])[0], median_p95(thor.ms["total"])[0]
    print()
    print(
        f"ratio of median totals: {rm / tm:.1f}x; per-object ratio (same cloud, same repeat): median "
        f"{pm:.1f}x, 5th percentile {float(np.percentile(per_object_ratio, 5)):.1f}x"
    )
    rec.close()


if __name__ == "__main__":
    main()
