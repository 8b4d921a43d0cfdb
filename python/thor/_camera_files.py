"""Camera files: their bounded reading and the 3x3 matrices they hold (:mod:`thor.camera`).

:func:`read_camera_file` parses a JSON or YAML camera file, refused before parsing at
:data:`MAX_CAMERA_FILE_BYTES` (and a YAML one beyond :data:`MAX_CAMERA_YAML_NODES` nodes);
:func:`camera_matrix` finds K in a ROS CameraInfo or Open3D document; :func:`check_pinhole`
refuses a K without the pinhole model's zeros.  Every problem is an
:class:`~thor.errors.IntrinsicsError` naming the file and the field.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from thor._files import brief, read_json, read_yaml
from thor._validate import finite_float
from thor.errors import IntrinsicsError

__all__ = ["MAX_CAMERA_FILE_BYTES", "MAX_CAMERA_YAML_NODES", "camera_matrix", "check_pinhole", "read_camera_file"]

#: Camera files (JSON, YAML) are refused at this size or more, before they are parsed: one
#: holds a few hundred bytes (a ROS CameraInfo with its comments ~2 KB).  Parsing hostile
#: JSON costs up to ~25 bytes of memory per byte (a list of empty objects), so at most
#: ~26 MiB; YAML (PyYAML, pure Python) ~300 bytes per byte, so a YAML camera file is also
#: refused beyond :data:`MAX_CAMERA_YAML_NODES` nodes, while it is parsed.
MAX_CAMERA_FILE_BYTES = 2**20
#: The most YAML nodes (scalars, lists, mappings) of a camera file (a CameraInfo has ~60).
MAX_CAMERA_YAML_NODES = 10_000


def read_camera_file(path: Path) -> Any:
    """The parsed document of a camera file: YAML for ``.yaml`` / ``.yml``, else JSON, refused
    (:class:`IntrinsicsError`) at :data:`MAX_CAMERA_FILE_BYTES` or more before it is parsed."""
    limit = MAX_CAMERA_FILE_BYTES - 1
    if path.suffix.lower() in (".yaml", ".yml"):
        return read_yaml(
            path,
            "intrinsics file",
            error=IntrinsicsError,
            trailing_separator=True,
            limit=limit,
            max_nodes=MAX_CAMERA_YAML_NODES,
        )
    return read_json(path, "intrinsics file", error=IntrinsicsError, limit=limit)


def camera_matrix(data: dict[str, Any], where: str) -> tuple[NDArray[np.float64], Any, Any, str] | None:
    """``(K, width, height, what)`` of a ROS CameraInfo (message or calibration file, K
    row-major) or an Open3D document (``intrinsic_matrix`` column-major), or ``None`` for
    neither; ``what`` names the matrix in messages.  K is not checked here (:func:`check_pinhole`)."""
    ros = _ros_camera_info(data, where)
    if ros is not None or "intrinsic_matrix" not in data:
        return ros
    name = f"{where}: intrinsic_matrix"
    k = nine_numbers(data["intrinsic_matrix"], name, "column-major 3x3").T  # column-major -> K
    missing = [key for key in ("width", "height") if key not in data]
    if missing:
        raise IntrinsicsError(f"{where}: missing key(s) {missing} next to intrinsic_matrix")
    return k, data["width"], data["height"], name


def _ros_camera_info(data: dict[str, Any], where: str) -> tuple[NDArray[np.float64], Any, Any, str] | None:
    """``(K, width, height, what)`` of a ROS CameraInfo mapping (message or calibration file),
    or ``None`` when ``data`` is not one; ``what`` names the matrix in messages."""
    raw: Any
    if "camera_matrix" in data:  # camera_calibration / camera_info_manager file
        block = data["camera_matrix"]
        raw = block.get("data") if isinstance(block, dict) else None
        size_keys = ("image_width", "image_height")
        name = "camera_matrix.data"
    else:
        key = "K" if "K" in data else "k" if "k" in data else None
        if key is None:
            return None
        raw = data[key]
        size_keys = ("width", "height")
        name = key
    k = nine_numbers(raw, f"{where}: ROS camera info {name}", "row-major 3x3")
    missing = [k for k in size_keys if k not in data]
    if missing:
        raise IntrinsicsError(f"{where}: missing key(s) {missing} next to the ROS camera info {name}")
    return k, data[size_keys[0]], data[size_keys[1]], f"{where}: ROS camera info {name}"


def nine_numbers(raw: object, where: str, layout: str) -> NDArray[np.float64]:
    """A camera file's 9 matrix entries as a 3x3 array in their stored order, or
    :class:`IntrinsicsError`: not a list of 9 finite numbers (a 400-digit one included)."""
    values = [finite_float(v) for v in raw] if isinstance(raw, list) and len(raw) == 9 else [None]
    if any(v is None for v in values):
        raise IntrinsicsError(
            f"{where} must be a list of 9 numbers ({layout}; finite, each a double), got {brief(raw)}"
        )
    return np.array(values, dtype=np.float64).reshape(3, 3)


def check_pinhole(m: NDArray[np.float64], where: str) -> None:
    """Raise :class:`IntrinsicsError` unless ``m`` is ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``
    with ``fx, fy > 0``; a transposed matrix (``cx, cy`` in the bottom row) is named as such."""
    if not np.isfinite(m).all():
        raise IntrinsicsError(f"{where}: camera matrix {brief(m.tolist())} holds NaN or infinity")
    if m[2, 0] != 0 or m[2, 1] != 0:
        if m[0, 2] == 0 and m[1, 2] == 0 and m[1, 0] == 0 and m[0, 1] == 0 and m[2, 2] == 1:
            raise IntrinsicsError(
                f"{where}: camera matrix {brief(m.tolist())} looks transposed (cx, cy in the bottom row); "
                "K is [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]: ROS K and camera_matrix.data are row-major, "
                "Open3D's intrinsic_matrix column-major ([fx, 0, 0, 0, fy, 0, cx, cy, 1])"
            )
    if m[0, 1] != 0 or m[1, 0] != 0 or m[2, 0] != 0 or m[2, 1] != 0 or m[2, 2] != 1 or m[0, 0] <= 0 or m[1, 1] <= 0:
        raise IntrinsicsError(
            f"{where}: camera matrix {brief(m.tolist())} is not a pinhole matrix [[fx, 0, cx], [0, fy, cy], "
            "[0, 0, 1]] with fx, fy > 0 (skewed, not normalized, or not a camera matrix)"
        )
