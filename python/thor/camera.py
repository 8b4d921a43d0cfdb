"""Pinhole camera intrinsics, depth conversion and back-projection (paper Sec. VI-A4).

Conventions: the camera frame is OpenCV's -- x right, y down, z forward (the viewing
direction), origin at the optical centre, units metres.  Pixel ``(row, col)`` has its
centre at image coordinates ``u = col``, ``v = row`` (Open3D's and OpenCV's convention),
so ``x = (u - cx) z / fx`` and ``y = (v - cy) z / fy`` (:func:`pixels_to_points`).

Invalid depth: :func:`depth_to_metres` returns ``NaN`` for every pixel without a usable
reading (raw 0, negative, non-finite, or outside the depth range), never 0, so a depth of
0 m can never be mistaken for a measurement.  :func:`backproject` skips non-finite and
non-positive depths, so it accepts either convention.  (With ``depth_range=None`` a raw
``+inf`` stays ``+inf``; :func:`backproject` and :func:`thor.frames.extract_instances`
drop it as non-finite.)
Measurements: docs/decisions.md ("Back-projection: one formula in NumPy and Rust").
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from thor._camera_files import (
    MAX_CAMERA_FILE_BYTES,
    MAX_CAMERA_YAML_NODES,
    camera_matrix,
    check_pinhole,
    read_camera_file,
)
from thor._extras import requires
from thor._files import brief
from thor._io import atomic_write_text
from thor._validate import check_fields, finite_float
from thor.errors import FrameError, IntrinsicsError, InvalidParameterError

if TYPE_CHECKING:  # Open3D is imported lazily: ``import thor.camera`` stays cheap.
    import open3d as o3d

__all__ = [
    "CameraIntrinsics",
    "FOCAL_RANGE_PX",
    "MAX_CAMERA_FILE_BYTES",
    "MAX_CAMERA_YAML_NODES",
    "MAX_IMAGE_SIDE_PX",
    "PRINCIPAL_MARGIN_PX",
    "backproject",
    "check_depth_range",
    "check_depth_unit",
    "depth_to_metres",
    "depth_unit_from_scale",
    "read_depth_unit",
    "pixels_to_points",
    "raw_to_metres",
    "CAMERA_POSITION",
    "CAMERA_DIRECTION",
    "DEPTH_UNIT_RANGE",
]

#: Camera position in its own frame (metres): the optical centre.
CAMERA_POSITION = np.zeros(3)
#: Viewing direction in the camera frame: the optical axis, +z (OpenCV convention).
CAMERA_DIRECTION = np.array([0.0, 0.0, 1.0])


#: Physically meaningful intrinsics, checked by :class:`CameraIntrinsics`: focal lengths in
#: [1, 1e6] px (a 1-px focal length is a 90-degree field of view across 2 pixels; 1e6 px
#: is a telescope-like 0.04 degrees across a 640-px image -- far outside both ends of any
#: depth camera, 200-2000 px), at most 16384 px per image side, and a principal point no
#: more than 16384 px outside the image (a crop of any camera's image, even a corner crop,
#: keeps it within that; a value beyond is a unit or sign mistake that would make every
#: back-projected point overflow or collapse).
FOCAL_RANGE_PX: tuple[float, float] = (1.0, 1e6)
MAX_IMAGE_SIDE_PX = 16384
PRINCIPAL_MARGIN_PX = 16384.0


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics: focal lengths and principal point in pixels, image size; checked
    against :data:`FOCAL_RANGE_PX`, :data:`MAX_IMAGE_SIDE_PX` and :data:`PRINCIPAL_MARGIN_PX`."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
                raise IntrinsicsError(f"intrinsics field {name}={brief(value)} is not a number; pass a float in pixels")
            number = finite_float(value)
            if number is None:
                raise IntrinsicsError(
                    f"intrinsics field {name}={brief(value)} is not a finite number a double can hold; "
                    "pass a finite value in pixels"
                )
            object.__setattr__(self, name, number)
        for name in ("fx", "fy"):
            value = getattr(self, name)
            if value <= 0.0:
                raise IntrinsicsError(
                    f"intrinsics focal length {name}={brief(value)} must be > 0 pixels; check the "
                    "calibration file (a focal length is never zero or negative)"
                )
            if not FOCAL_RANGE_PX[0] <= value <= FOCAL_RANGE_PX[1]:
                raise IntrinsicsError(
                    f"intrinsics focal length {name}={value!r} pixels is outside the physical range "
                    f"[{FOCAL_RANGE_PX[0]:g}, {FOCAL_RANGE_PX[1]:g}] px; check the calibration file "
                    "(focal lengths are in pixels, not metres or millimetres)"
                )
        for name in ("width", "height"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer, float)):
                raise IntrinsicsError(f"intrinsics field {name}={brief(value)} is not an integer pixel count")
            if isinstance(value, float) and (not math.isfinite(value) or value != int(value)):
                raise IntrinsicsError(f"intrinsics field {name}={brief(value)} is not a whole number of pixels")
            if int(value) <= 0:
                raise IntrinsicsError(f"intrinsics image size {name}={brief(value)} must be a positive pixel count")
            if int(value) > MAX_IMAGE_SIDE_PX:
                raise IntrinsicsError(
                    f"intrinsics image size {name}={brief(value)} exceeds {MAX_IMAGE_SIDE_PX} pixels per side; "
                    "no depth camera has such images -- check the calibration file"
                )
            object.__setattr__(self, name, int(value))
        for name, size in (("cx", self.width), ("cy", self.height)):
            value = getattr(self, name)
            lo, hi = -PRINCIPAL_MARGIN_PX, size + PRINCIPAL_MARGIN_PX
            if not lo <= value <= hi:
                raise IntrinsicsError(
                    f"intrinsics principal point {name}={value!r} pixels is far outside the "
                    f"{self.width}x{self.height} image (allowed [{lo:g}, {hi:g}]: at most "
                    f"{PRINCIPAL_MARGIN_PX:g} px beyond its edges); check the calibration file"
                )

    # -- construction -----------------------------------------------------------------
    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> CameraIntrinsics:
        """Inverse of :meth:`to_dict` (thor's own files: scene metadata, library
        manifests): exactly the keys ``fx, fy, cx, cy, width, height``."""
        return cls(**check_fields(cls, data, error=IntrinsicsError))

    @classmethod
    def read(cls, source: str | PathLike[str] | dict[str, Any]) -> CameraIntrinsics:
        """Read a real camera's intrinsics from a JSON or YAML file path or an already-parsed dict.

        Accepts flat keys ``fx, fy, cx, cy, width, height`` (extra keys a camera file
        carries, such as ``depth_scale``, are ignored), Open3D's layout ``{"width",
        "height", "intrinsic_matrix": [9 values, column-major]}``, or a ROS
        ``sensor_msgs/CameraInfo``: the message as ``rostopic echo`` / ``ros2 topic echo``
        writes it (``K`` or ``k``: 9 values, row-major; ``width``, ``height``) or a
        ``camera_calibration`` file (``camera_matrix: {data: [9 values]}``,
        ``image_width``, ``image_height``).  ``.yaml`` / ``.yml`` files are read as YAML
        (a final ``---`` line, as ``rostopic echo`` ends a message, is allowed).
        Distortion (``D``) is not applied: thor back-projects through the pinhole model, so
        give the rectified camera's ``K`` for a distorting lens.  A file of
        :data:`MAX_CAMERA_FILE_BYTES` or more is refused unread; a K without the pinhole
        zeros (:meth:`from_matrix`) is refused.
        """
        if isinstance(source, dict):
            data: Any = source
            where = "intrinsics dict"
        else:
            path = Path(source)
            where = str(path)
            data = read_camera_file(path)
        if not isinstance(data, dict):
            raise IntrinsicsError(f"{where}: expected a mapping of camera fields, got {type(data).__name__}")
        found = camera_matrix(data, where)  # ROS CameraInfo or Open3D
        if found is not None:
            k, width, height, name = found
            return cls.from_matrix(k, width, height, where=name)
        keys = ("fx", "fy", "cx", "cy", "width", "height")
        missing = [key for key in keys if key not in data]
        if missing:
            raise IntrinsicsError(
                f"{where}: missing key(s) {missing}; expected {list(keys)}, Open3D's "
                "{width, height, intrinsic_matrix} or a ROS CameraInfo {K, width, height}"
            )
        return cls(**{key: data[key] for key in keys})

    @classmethod
    def from_matrix(cls, k: ArrayLike, width: Any, height: Any, *, where: str = "camera matrix") -> CameraIntrinsics:
        """From a 3x3 camera matrix K (pixels; the inverse of :attr:`matrix`) and the image
        size; the values are validated as for any intrinsics.

        K must have the pinhole model's zeros: ``K[0,1]`` (no skew), ``K[1,0]``, ``K[2,0]``,
        ``K[2,1]`` zero and ``K[2,2]`` one, with ``fx, fy > 0``; anything else raises
        :class:`IntrinsicsError` (a transposed K -- ``cx, cy`` in the bottom row -- says so).
        ``where`` names the matrix in messages."""
        try:
            m = np.asarray(k, dtype=np.float64)
        except (TypeError, ValueError, OverflowError):
            raise IntrinsicsError(f"{where}: {brief(k)} is not a 3x3 matrix of numbers") from None
        if m.shape != (3, 3):
            raise IntrinsicsError(f"{where}: camera matrix has shape {m.shape}; expected 3x3")
        check_pinhole(m, where)
        return cls(
            fx=float(m[0, 0]), fy=float(m[1, 1]), cx=float(m[0, 2]), cy=float(m[1, 2]), width=width, height=height
        )

    @classmethod
    def from_open3d(cls, intrinsic: o3d.camera.PinholeCameraIntrinsic) -> CameraIntrinsics:
        """Build from an Open3D ``PinholeCameraIntrinsic``."""
        fx, fy = intrinsic.get_focal_length()
        cx, cy = intrinsic.get_principal_point()
        return cls(
            fx=float(fx),
            fy=float(fy),
            cx=float(cx),
            cy=float(cy),
            width=int(intrinsic.width),
            height=int(intrinsic.height),
        )

    # -- export -----------------------------------------------------------------------
    def to_dict(self) -> dict[str, float | int]:
        """The flat-key form ``{fx, fy, cx, cy, width, height}`` (pixels)."""
        return {
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "width": self.width,
            "height": self.height,
        }

    def to_json(self) -> str:
        """:meth:`to_dict` as a JSON string (what :meth:`save` writes and :meth:`read` reads)."""
        return json.dumps(self.to_dict(), indent=2, allow_nan=False)

    def save(self, path: str | PathLike[str]) -> Path:
        """Write :meth:`to_json` to ``path`` atomically; returns the path."""
        return atomic_write_text(Path(path), self.to_json() + "\n")

    def to_open3d(self) -> o3d.camera.PinholeCameraIntrinsic:
        """Return an Open3D ``PinholeCameraIntrinsic`` with the same values."""
        with requires("train", "CameraIntrinsics.to_open3d"):
            import open3d as o3d

        return o3d.camera.PinholeCameraIntrinsic(self.width, self.height, self.fx, self.fy, self.cx, self.cy)

    @property
    def matrix(self) -> NDArray[np.float64]:
        """The 3x3 camera matrix K (pixels)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64)

    @property
    def shape(self) -> tuple[int, int]:
        """Image shape ``(height, width)`` as NumPy orders it."""
        return (self.height, self.width)

    def scaled(self, factor: float) -> CameraIntrinsics:
        """Intrinsics of the same camera with the image resized by ``factor`` (> 0).

        Uses the pixel-centre convention above: ``c' = (c + 0.5) * factor - 0.5``.  The
        new size is rounded to whole pixels.
        """
        if not (isinstance(factor, (int, float)) and math.isfinite(factor) and factor > 0):
            raise InvalidParameterError(f"scale factor {factor!r} must be a finite number > 0")
        return CameraIntrinsics(
            fx=self.fx * factor,
            fy=self.fy * factor,
            cx=(self.cx + 0.5) * factor - 0.5,
            cy=(self.cy + 0.5) * factor - 0.5,
            width=max(1, round(self.width * factor)),
            height=max(1, round(self.height * factor)),
        )


def check_depth_range(depth_range: tuple[float, float] | None) -> tuple[float, float]:
    """Validate a depth range in metres; ``None`` becomes ``(0, inf)``."""
    if depth_range is None:
        return (0.0, math.inf)
    if len(depth_range) != 2:
        raise InvalidParameterError(f"depth_range={depth_range!r} must be a pair (min, max) in metres")
    lo, hi = float(depth_range[0]), float(depth_range[1])
    if not (math.isfinite(lo) and lo >= 0.0 and hi > lo):
        raise InvalidParameterError(f"depth_range={depth_range!r} must satisfy 0 <= min < max (metres, max may be inf)")
    return (lo, hi)


#: Physical metres per raw depth unit: 1 um (a micrometre-quantized industrial sensor) to
#: 10 m (no depth format counts in coarser steps; 1.0 is float depth in metres).  A unit
#: outside makes every depth fall outside any depth range, so every instance fails silently.
DEPTH_UNIT_RANGE: tuple[float, float] = (1e-6, 10.0)


def check_depth_unit(depth_unit: object) -> float:
    """Validate metres per raw depth unit: a finite number in :data:`DEPTH_UNIT_RANGE`
    (:class:`InvalidParameterError` otherwise, a 400-digit integer included)."""
    lo, hi = DEPTH_UNIT_RANGE
    unit = finite_float(depth_unit)
    if unit is None or not lo <= unit <= hi:
        raise InvalidParameterError(
            f"depth_unit={brief(depth_unit, 40)} must be a number of metres per raw depth unit in "
            f"[{lo:g}, {hi:g}] (1e-3 for millimetre PNGs, 1/depth_scale in general, 1.0 for metres)"
        )
    return unit


#: A depth scale (raw units per metre) is physical within 1 .. 1e6 (metres .. micrometres).
DEPTH_SCALE_RANGE = (1.0, 1e6)


def depth_unit_from_scale(scale: object, where: str, key: str = "depth_scale") -> float:
    """Metres per raw depth unit from a camera file's ``depth_scale`` (raw units per metre,
    e.g. 1000 for millimetre PNGs, 10000 for YCB-Video), or :class:`IntrinsicsError`
    naming ``where`` for a value that is not a number in :data:`DEPTH_SCALE_RANGE`."""
    lo, hi = DEPTH_SCALE_RANGE
    if finite_float(scale) is None:
        raise IntrinsicsError(
            f"{where}: {key} {brief(scale, 40)} is not a number a double can hold; expected raw units per metre"
        )
    assert isinstance(scale, (int, float))
    if not lo <= float(scale) <= hi:
        raise IntrinsicsError(
            f"{where}: {key} {scale:g} raw units per metre is outside [{lo:g}, {hi:g}] "
            "(1000 for millimetre PNGs, 10000 for YCB-Video)"
        )
    return 1.0 / float(scale)


def read_depth_unit(path: str | PathLike[str]) -> float | None:
    """The depth unit (metres per raw unit) a camera JSON states through ``depth_scale``,
    or ``None`` when it states none (a ROS CameraInfo YAML never does: a ROS depth image's
    encoding says it -- 16UC1 millimetres, 32FC1 metres).  Read errors are
    :class:`IntrinsicsError`."""
    p = Path(path)
    doc = read_camera_file(p)
    if not isinstance(doc, dict) or "depth_scale" not in doc:
        return None
    return depth_unit_from_scale(doc["depth_scale"], str(p))


def depth_to_metres(
    depth: NDArray[Any],
    depth_unit: float = 0.001,
    depth_range: tuple[float, float] | None = (0.26, 2.5),
) -> NDArray[np.float64]:
    """Convert a raw depth image (H, W) to metres, float64, ``NaN`` where invalid.

    ``depth_unit`` is metres per raw unit (1 mm default; 1e-4 for ``depth_scale`` 10000;
    1.0 for float depth already in metres).  Invalid: raw value 0, negative, non-finite,
    or outside the inclusive ``depth_range`` (metres; ``None`` keeps every positive depth).
    """
    arr = np.asarray(depth)
    if arr.ndim != 2:
        raise FrameError(f"depth image must be 2-D (H, W), got shape {arr.shape}")
    if not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)):
        raise FrameError(f"depth image dtype {arr.dtype} is neither integer nor float")
    return raw_to_metres(arr, check_depth_unit(depth_unit), check_depth_range(depth_range))


def raw_to_metres(raw: NDArray[Any], depth_unit: float, depth_range: tuple[float, float]) -> NDArray[np.float64]:
    """Raw depth values of any shape -> metres, ``NaN`` where invalid (unchecked inputs:
    ``depth_unit`` > 0, ``depth_range`` a valid ``(min, max)``, as validated by
    :func:`depth_to_metres` or :class:`thor.frames.FrameParams`)."""
    lo, hi = depth_range
    metres = raw.astype(np.float64) * depth_unit
    with np.errstate(invalid="ignore"):
        valid = (metres > 0.0) & (metres >= lo) & (metres <= hi)  # NaN compares False
    metres[~valid] = np.nan
    return metres


def backproject(
    depth_m: NDArray[np.floating[Any]],
    intrinsics: CameraIntrinsics,
    mask: NDArray[np.bool_] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """Back-project valid depth pixels to 3-D points in the camera frame.

    ``depth_m`` is (H, W) in metres; pixels with non-finite or non-positive depth are
    skipped, as are pixels outside ``mask`` ((H, W) bool) if given.  Returns
    ``(points, pixels)``: points (n, 3) float64 metres (x right, y down, z forward) and
    the flat (row-major) pixel index (n,) of each point, in increasing order.
    """
    depth = np.asarray(depth_m)
    if depth.ndim != 2:
        raise FrameError(f"depth image must be 2-D (H, W), got shape {depth.shape}")
    if depth.shape != intrinsics.shape:
        raise FrameError(
            f"depth image shape {depth.shape} differs from the intrinsics' image size "
            f"(height, width) = {intrinsics.shape}; use CameraIntrinsics.scaled or the "
            "intrinsics of this image"
        )
    flat = depth.reshape(-1)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(flat) & (flat > 0)
    if mask is not None:
        m = np.asarray(mask)
        if m.shape != depth.shape:
            raise FrameError(f"mask shape {m.shape} differs from depth image shape {depth.shape}")
        if m.dtype != np.bool_:
            raise FrameError(f"mask dtype {m.dtype} must be bool")
        valid &= m.reshape(-1)
    pixels = np.flatnonzero(valid)
    points = pixels_to_points(pixels, flat[pixels].astype(np.float64), intrinsics)
    return points, pixels


def pixels_to_points(
    pixels: NDArray[np.integer[Any]], z: NDArray[np.float64], intrinsics: CameraIntrinsics
) -> NDArray[np.float64]:
    """Points (n, 3) metres for flat pixel indices (n,) with depths ``z`` (n,) in metres.

    One ray slope per column and per row, ``(u - cx) / fx`` and ``(v - cy) / fy``, multiplied
    by ``z``: two roundings, no fused multiply-add (paper Sec. VI-A4).  The Rust frame kernel
    behind :func:`thor.frames.extract_instances` performs exactly these operations in this
    order, so its points are bit-identical (property-tested, ``tests/test_frames_kernel.py``).
    """
    # Float division is exact here (a multiple of width divides exactly; otherwise the
    # fraction is >= 1/width, far from rounding up) and twice as fast as divmod.
    rows = (pixels / float(intrinsics.width)).astype(np.intp)
    cols = pixels - rows * intrinsics.width
    # Per-column / per-row ray slopes: one gather and one product per coordinate.
    x_slope = (np.arange(intrinsics.width) - intrinsics.cx) / intrinsics.fx
    y_slope = (np.arange(intrinsics.height) - intrinsics.cy) / intrinsics.fy
    return np.stack([x_slope[cols] * z, y_slope[rows] * z, np.asarray(z, dtype=np.float64)], axis=1)
