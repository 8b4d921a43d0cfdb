"""RGB-D frame -> per-instance object clouds with occlusion-boundary flags (paper Sec. VI-A4, IV-D3).

:func:`extract_instances` back-projects every instance of a label map and flags its
occlusion-boundary points; :func:`process_instance` is the one instance-view chain
(:mod:`thor.preprocess`, then :func:`thor.normalize.normalize_view`); :func:`process_frame`
runs both.  Each returns one :class:`InstanceResult` per instance id: an instance that fails
gets its typed error and stage and never stops the others; frame-level problems (images of
different shapes, bad parameters) raise :class:`FrameError` / :class:`InvalidParameterError`.

**Occlusion boundary** (paper Sec. IV-D3: "neighboring pixels"; 4-neighbours as in the
authors' reference code): a pixel of instance k is on it if a 4-neighbour belongs to another
instance whose valid depth is smaller by more than ``occlusion_margin`` metres, or if it lies
on the image border.  Background labels never occlude; a neighbour without valid depth says
nothing.  Extraction is one compiled pass, bit-identical to a NumPy oracle (docs/decisions.md,
"Frame extraction in one compiled pass").
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from thor import _tops
from thor._arrays import Float64Array
from thor._validate import check_number
from thor.camera import CameraIntrinsics, check_depth_range, check_depth_unit
from thor.errors import FrameError, InvalidCloudError, InvalidParameterError, ThorValueError
from thor.normalize import NormalizedView, normalize_view
from thor.preprocess import REAL_SENSOR, PreprocessedCloud, PreprocessParams, preprocess_cloud

__all__ = [
    "FrameParams",
    "MAX_INSTANCES_PER_FRAME",
    "ObjectCloud",
    "InstanceResult",
    "extract_instances",
    "occlusion_boundary",
    "process_frame",
    "process_instance",
]

Stage = Literal["extract", "preprocess", "normalize"]


@dataclass(frozen=True)
class FrameParams:
    """How to read a frame.

    - ``depth_unit``: metres per raw depth unit (1e-3 for mm PNGs, ``1/depth_scale``).
    - ``depth_range``: valid depths ``(min, max)`` in metres, inclusive; ``None`` keeps
      every positive depth.
    - ``background_ids``: label values that are not object instances.
    - ``occlusion_margin``: metres by which a neighbour must be nearer to occlude.
    """

    depth_unit: float = 0.001
    depth_range: tuple[float, float] | None = (0.26, 2.5)
    background_ids: tuple[int, ...] = (0,)
    occlusion_margin: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "depth_unit", check_depth_unit(self.depth_unit))
        if self.depth_range is not None:
            object.__setattr__(self, "depth_range", check_depth_range(self.depth_range))
        check_number("FrameParams", "occlusion_margin", self.occlusion_margin, lo=0, unit="metres")
        object.__setattr__(self, "background_ids", tuple(int(b) for b in self.background_ids))

    @property
    def range_m(self) -> tuple[float, float]:
        """``depth_range`` with ``None`` as ``(0, inf)``."""
        return check_depth_range(self.depth_range)


@dataclass(frozen=True)
class ObjectCloud:
    """One instance's cloud in the camera frame.

    ``points`` (n, 3) metres (OpenCV camera frame), ``boundary`` (n,) bool, ``pixels``
    (n,) flat row-major pixel indices (increasing), ``colors`` (n, 3) in [0, 1] or
    ``None``; ``n_pixels`` counts the instance's labelled pixels, valid depth or not.
    """

    instance_id: int
    points: Float64Array
    boundary: NDArray[np.bool_]
    pixels: NDArray[np.intp]
    colors: Float64Array | None
    n_pixels: int

    @classmethod
    def from_points(cls, points: ArrayLike, instance_id: int = 0) -> ObjectCloud:
        """A cloud that comes without a frame (a point-cloud file): ``points`` (n, 3) metres,
        no boundary flags, no colours, pixel indices ``0 .. n-1``.  The points are checked
        where they are used (:func:`thor.preprocess.preprocess_cloud`)."""
        pts = np.asarray(points, dtype=np.float64)
        n = int(pts.shape[0]) if pts.ndim >= 1 else 0
        return cls(instance_id, pts, np.zeros(n, dtype=bool), np.arange(n, dtype=np.intp), None, n)


@dataclass(frozen=True)
class InstanceResult:
    """The outcome for one instance: what was computed, or the typed error and its stage.

    ``ok`` is True when the last requested stage succeeded.  ``reason`` is the error
    message (naming the instance id and the cause) or ``None``.  ``timings_ms``: wall time
    (ms) of each finished stage of :func:`process_instance`.
    """

    instance_id: int
    cloud: ObjectCloud | None = None
    processed: PreprocessedCloud | None = None
    view: NormalizedView | None = None
    error: ThorValueError | None = field(default=None, compare=False)
    stage: Stage | None = None
    timings_ms: dict[str, float] = field(default_factory=dict, compare=False)

    @property
    def ok(self) -> bool:
        """True if no stage failed."""
        return self.error is None

    @property
    def reason(self) -> str | None:
        """The failure message, or ``None``."""
        return None if self.error is None else str(self.error)


def check_frame(
    depth: NDArray[Any], labels: NDArray[Any], intrinsics: CameraIntrinsics, color: NDArray[Any] | None
) -> None:
    """Raise :class:`FrameError` unless depth, labels, intrinsics and colour form one frame."""
    if depth.ndim != 2:
        raise FrameError(f"depth image must be 2-D (H, W), got shape {depth.shape}")
    if labels.shape != depth.shape:
        raise FrameError(
            f"label map shape {labels.shape} differs from depth image shape {depth.shape}; "
            "both must come from the same (registered) frame"
        )
    if depth.shape != intrinsics.shape:
        raise FrameError(
            f"depth image shape {depth.shape} differs from the intrinsics' (height, width) "
            f"{intrinsics.shape}; pass the intrinsics of this image (CameraIntrinsics.scaled)"
        )
    if not (np.issubdtype(depth.dtype, np.integer) or np.issubdtype(depth.dtype, np.floating)):
        raise FrameError(f"depth image dtype {depth.dtype} is neither integer nor float")
    if not np.issubdtype(labels.dtype, np.integer):
        raise FrameError(f"label map dtype {labels.dtype} must be an integer type")
    if color is not None:
        if color.shape != (*depth.shape, 3):
            raise FrameError(
                f"colour image shape {color.shape} must be {(*depth.shape, 3)} (H, W, RGB) to match the depth image"
            )
        if not (color.dtype == np.uint8 or np.issubdtype(color.dtype, np.floating)):
            raise FrameError(f"colour image dtype {color.dtype} must be uint8 or float in [0, 1]")


def frame_arrays(
    depth: NDArray[Any], labels: NDArray[Any], intrinsics: CameraIntrinsics, color: NDArray[Any] | None
) -> tuple[NDArray[Any], NDArray[Any], NDArray[Any] | None]:
    """``(depth, labels, color)`` as arrays, checked by :func:`check_frame` (raises :class:`FrameError`)."""
    depth = np.asarray(depth)
    labels = np.asarray(labels)
    color = None if color is None else np.asarray(color)
    check_frame(depth, labels, intrinsics, color)
    return depth, labels, color


#: The most instances one frame may hold (a cluttered table has tens; a label map of
#: thousands is a depth or colour image given as labels, or noise, and took a server 18-48 s).
MAX_INSTANCES_PER_FRAME = 256


def _check_instance_count(n: int, present: list[int]) -> None:
    if n > MAX_INSTANCES_PER_FRAME:
        raise FrameError(
            f"the frame has {n} instances to recognize (label ids {present[:3]} ... {present[-2:]} present), more "
            f"than the {MAX_INSTANCES_PER_FRAME} a frame may hold; check that the label image is a label map "
            "(or raise the segmentation's min_pixels), or pass instance_ids to pick the instances"
        )


def requested_instances(instance_ids: Iterable[int] | None, params: FrameParams) -> list[int] | None:
    """Sorted unique ``instance_ids`` (None stays None); raises InvalidParameterError on a
    background id and :class:`FrameError` for more than :data:`MAX_INSTANCES_PER_FRAME`."""
    if instance_ids is None:
        return None
    wanted = sorted({int(i) for i in instance_ids})
    _check_instance_count(len(wanted), wanted)
    bad = [i for i in wanted if i in params.background_ids]
    if bad:
        raise InvalidParameterError(
            f"instance ids {bad} are background ids {params.background_ids}; drop them "
            "from instance_ids or change FrameParams.background_ids"
        )
    return wanted


def empty_instance_result(inst: int) -> InstanceResult:
    """The :class:`InvalidCloudError` result of a requested id no pixel of the label map has."""
    err = InvalidCloudError(f"instance {inst}: no pixel of the label map has this id (empty instance)")
    return InstanceResult(inst, error=err, stage="extract")


def no_depth_result(inst: int, n_pixels: int, params: FrameParams) -> InstanceResult:
    """The :class:`InvalidCloudError` result of an instance none of whose ``n_pixels`` has a valid depth."""
    lo, hi = params.range_m
    err = InvalidCloudError(
        f"instance {inst}: none of its {n_pixels} pixels has a valid depth in "
        f"[{lo}, {hi}] m (depth_unit {params.depth_unit} m); check depth_unit and "
        "depth_range"
    )
    return InstanceResult(inst, error=err, stage="extract")


#: Depth dtypes the kernel reads in place; any other integer or float depth is converted to
#: float64 first -- the reference's own first step (``raw.astype(np.float64)``), so the
#: result is the same bit for bit.
_KERNEL_DEPTH = (np.dtype(np.uint16), np.dtype(np.float32), np.dtype(np.float64))
#: Label dtypes the kernel reads in place; int8/int16 become int64 (same values, same order).
_KERNEL_LABELS = tuple(np.dtype(t) for t in (np.uint8, np.uint16, np.uint32, np.uint64, np.int32, np.int64))
#: Colour dtypes the kernel reads in place; float16 / longdouble colours become float64 (the
#: reference's ``astype(np.float64)`` of the same values).
_KERNEL_COLOR = (np.dtype(np.uint8), np.dtype(np.float32), np.dtype(np.float64))


def _kernel_inputs(
    depth: NDArray[Any], labels: NDArray[Any], params: FrameParams
) -> tuple[NDArray[Any], NDArray[Any], NDArray[Any]]:
    """Depth, labels (C-contiguous, native byte order, a dtype the kernel reads) and the
    background ids that a label of that dtype can hold, as an array of it (an id outside the
    dtype's range matches no pixel)."""
    d_type = depth.dtype.newbyteorder("=")
    depth = np.require(depth, dtype=d_type if d_type in _KERNEL_DEPTH else np.float64, requirements=("C", "A"))
    l_type = labels.dtype.newbyteorder("=")
    labels = np.require(labels, dtype=l_type if l_type in _KERNEL_LABELS else np.int64, requirements=("C", "A"))
    info = np.iinfo(labels.dtype)
    background = np.array([b for b in params.background_ids if info.min <= b <= info.max], dtype=labels.dtype)
    return depth, labels, background


def occlusion_boundary(
    labels: NDArray[Any], depth: NDArray[Any], params: FrameParams = FrameParams()
) -> NDArray[np.bool_]:
    """(H, W) bool: instance pixels on an occlusion boundary (paper Sec. IV-D3; module docstring).

    ``depth`` is raw (converted with ``params``), same shape as ``labels``; ``labels``
    integer, ``depth`` integer or float.
    """
    labels = np.asarray(labels)
    depth = np.asarray(depth)
    if labels.shape != depth.shape or labels.ndim != 2:
        raise FrameError(f"label map shape {labels.shape} and depth image shape {depth.shape} must be equal and 2-D")
    if not (np.issubdtype(depth.dtype, np.integer) or np.issubdtype(depth.dtype, np.floating)):
        raise FrameError(f"depth image dtype {depth.dtype} is neither integer nor float")
    if not np.issubdtype(labels.dtype, np.integer):
        raise FrameError(f"label map dtype {labels.dtype} must be an integer type")
    d, lab, background = _kernel_inputs(depth, labels, params)
    lo, hi = params.range_m
    return _tops.occlusion_boundary(
        d,
        lab,
        background,
        depth_unit=params.depth_unit,
        depth_min=lo,
        depth_max=hi,
        occlusion_margin=params.occlusion_margin,
    )


def extract_instances(
    depth: NDArray[Any],
    labels: NDArray[Any],
    intrinsics: CameraIntrinsics,
    color: NDArray[Any] | None = None,
    *,
    params: FrameParams = FrameParams(),
    instance_ids: Iterable[int] | None = None,
) -> dict[int, InstanceResult]:
    """Back-project every instance of a frame (paper Sec. VI-A4) with boundary flags (paper Sec. IV-D3).

    ``depth`` (H, W) raw (uint16 or float; metres = raw x ``params.depth_unit``),
    ``labels`` (H, W) integer instance ids, ``color`` (H, W, 3) uint8 or float in [0, 1].
    ``instance_ids``: the ids to return (default: every non-background id present, in
    increasing order); a requested id without pixels or without valid depth gets an
    :class:`InvalidCloudError` result.  Returns ``{id: InstanceResult}`` in id order.
    More than :data:`MAX_INSTANCES_PER_FRAME` instances are a :class:`FrameError`.
    """
    depth, labels, color = frame_arrays(depth, labels, intrinsics, color)
    wanted = requested_instances(instance_ids, params)
    d, lab, background = _kernel_inputs(depth, labels, params)
    rgb = None
    if color is not None:
        c_type = color.dtype.newbyteorder("=")
        rgb = np.require(color, dtype=c_type if c_type in _KERNEL_COLOR else np.float64, requirements=("C", "A"))
    lo, hi = params.range_m
    ids, n_pixels, clouds = _tops.extract_instances(
        d,
        lab,
        background,
        rgb,
        fx=intrinsics.fx,
        fy=intrinsics.fy,
        cx=intrinsics.cx,
        cy=intrinsics.cy,
        depth_unit=params.depth_unit,
        depth_min=lo,
        depth_max=hi,
        occlusion_margin=params.occlusion_margin,
    )
    id_list = [int(i) for i in ids.tolist()]
    if wanted is None:
        wanted = id_list
    _check_instance_count(len(wanted), id_list)
    where = {inst: k for k, inst in enumerate(id_list)}

    results: dict[int, InstanceResult] = {}
    for inst in wanted:  # per instance, not per pixel
        k = where.get(inst)
        if k is None:
            results[inst] = empty_instance_result(inst)
            continue
        points, boundary, pix, cols = clouds[k]
        if pix.size == 0:
            results[inst] = no_depth_result(inst, int(n_pixels[k]), params)
            continue
        cloud = ObjectCloud(
            instance_id=inst,
            points=points,
            boundary=boundary,
            pixels=pix.astype(np.intp, copy=False),
            colors=cols,
            n_pixels=int(n_pixels[k]),
        )
        results[inst] = InstanceResult(inst, cloud=cloud)
    return results


#: What one instance's processing may raise and still leave the others to go on: thor's typed
#: errors, and the ValueError / ArithmeticError (LinAlgError is a ValueError) NumPy and SciPy
#: raise on degenerate numbers -- a cloud of one instance must never fail the whole frame.
_NUMERIC_FAILURES = (ValueError, ArithmeticError)


def _typed(exc: Exception, name: str, stage: str) -> ThorValueError:
    """``exc`` as the typed per-instance error (thor's own errors unchanged)."""
    if isinstance(exc, ThorValueError):
        return exc
    err = InvalidCloudError(f"{name}: numeric failure in {stage} ({type(exc).__name__}: {' '.join(str(exc).split())})")
    err.__cause__ = exc
    return err


def process_instance(
    res: InstanceResult,
    preprocess: PreprocessParams = REAL_SENSOR,
    *,
    keep_colors: bool = True,
    orient_x: bool = True,
    pca: Literal["hull", "points"] = "hull",
    name: str | None = None,
) -> InstanceResult:
    """One extracted instance -> its view-normalized cloud: the instance-view chain.

    :func:`thor.preprocess.preprocess_cloud` (points end in metres x σs; colours carried
    along when ``keep_colors``), then :func:`thor.normalize.normalize_view` (``orient_x``,
    ``pca``) with the camera at the origin looking along +z.  Every caller that turns a
    frame's instance into a view (recognition, calibration, the demo, ``thor describe``) goes
    through here, so a failure mode or a timing is handled once.

    Returns ``res`` with ``processed`` and ``view`` set and ``timings_ms`` holding the
    ``"preprocess"`` and ``"normalize"`` wall times (ms) of the stages that finished.  A
    :class:`ThorValueError`, or a numeric ``ValueError`` / ``ArithmeticError`` from NumPy or
    SciPy (recorded as an :class:`InvalidCloudError` naming it), is recorded in the result
    (``error``, ``stage``); other exceptions are bugs and propagate.  A result without a
    cloud (failed extraction) is returned unchanged.  ``name`` (default ``"instance ID"``)
    names the instance in error messages.
    """
    if res.cloud is None:
        return res
    inst, cloud = res.instance_id, res.cloud
    label = f"instance {inst}" if name is None else name
    timings = dict(res.timings_ms)
    t = time.perf_counter()
    try:
        colors = cloud.colors if keep_colors else None
        processed = preprocess_cloud(cloud.points, preprocess, cloud.boundary, colors, name=label)
    except _NUMERIC_FAILURES as exc:  # recorded per instance, not swallowed
        err = _typed(exc, label, "preprocess")
        return InstanceResult(inst, cloud=cloud, error=err, stage="preprocess", timings_ms=timings)
    timings["preprocess"] = (time.perf_counter() - t) * 1e3
    t = time.perf_counter()
    try:
        view = normalize_view(processed.points, boundary=processed.boundary, orient_x=orient_x, pca=pca, name=label)
    except _NUMERIC_FAILURES as exc:
        err = _typed(exc, label, "normalize")
        return InstanceResult(inst, cloud=cloud, processed=processed, error=err, stage="normalize", timings_ms=timings)
    timings["normalize"] = (time.perf_counter() - t) * 1e3
    return InstanceResult(inst, cloud=cloud, processed=processed, view=view, timings_ms=timings)


def process_frame(
    depth: NDArray[Any],
    labels: NDArray[Any],
    intrinsics: CameraIntrinsics,
    color: NDArray[Any] | None = None,
    *,
    params: FrameParams = FrameParams(),
    preprocess: PreprocessParams = REAL_SENSOR,
    instance_ids: Iterable[int] | None = None,
    orient_x: bool = True,
    pca: Literal["hull", "points"] = "hull",
) -> dict[int, InstanceResult]:
    """Frame -> view-normalized object clouds, one :class:`InstanceResult` per instance.

    :func:`extract_instances`, then :func:`process_instance` on every extracted instance
    (its error policy and timings).  Returns ``{id: InstanceResult}`` in id order; frame-level
    problems raise as :func:`extract_instances` says.
    """
    results = extract_instances(depth, labels, intrinsics, color, params=params, instance_ids=instance_ids)
    return {inst: process_instance(res, preprocess, orient_x=orient_x, pca=pca) for inst, res in results.items()}
