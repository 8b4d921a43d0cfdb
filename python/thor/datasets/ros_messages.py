"""ROS image and camera messages as arrays: ``sensor_msgs/Image``, ``sensor_msgs/CompressedImage``
(image_transport's ``compressed`` and ``compressedDepth``) and ``sensor_msgs/CameraInfo``.

The messages are the objects rosbags deserializes (attributes as in the ``.msg`` files); this
module does not import rosbags.  Depth: ``16UC1`` / ``mono16`` (raw units, millimetres by
REP 118) and ``32FC1`` (metres, NaN = no reading), raw or as ``compressedDepth`` PNG (a 12-byte
``ConfigHeader`` -- int32 format, float32 quantization A, B -- then a 16-bit PNG: the depth
itself for ``16UC1``, the inverse depth ``q = A / z + B`` for ``32FC1``, decoded as
``z = A / (q - B)``, 0 = no reading).  RVL (``compressedDepth rvl``) is refused: no encoder
was at hand to test a decoder against.  Every problem is a :class:`~thor.errors.RecordingError`
naming the recording, the topic and what was expected.
"""

from __future__ import annotations

import io
import struct
import warnings
from typing import Any

import numpy as np
from numpy.typing import NDArray
from PIL import Image

from thor._files import MAX_IMAGE_PIXELS
from thor.camera import CameraIntrinsics
from thor.errors import IntrinsicsError, RecordingError

__all__ = [
    "COLOR_ENCODINGS",
    "DEPTH_ENCODINGS",
    "LABEL_ENCODINGS",
    "decode_color",
    "decode_depth",
    "decode_labels",
    "encode_compressed_depth",
    "intrinsics_from_info",
    "stamp_ns",
]

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"

#: encoding -> (element dtype, channels) of the raw encodings read.
_RAW: dict[str, tuple[str, int]] = {
    "16UC1": ("u2", 1),
    "mono16": ("u2", 1),
    "32FC1": ("f4", 1),
    "mono8": ("u1", 1),
    "8UC1": ("u1", 1),
    "32SC1": ("i4", 1),
    "rgb8": ("u1", 3),
    "bgr8": ("u1", 3),
    "8UC3": ("u1", 3),
    "rgba8": ("u1", 4),
    "bgra8": ("u1", 4),
}
DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")
COLOR_ENCODINGS = ("rgb8", "bgr8", "8UC3", "rgba8", "bgra8", "mono8")
LABEL_ENCODINGS = ("mono8", "8UC1", "mono16", "16UC1", "32SC1")
_HEADER = struct.Struct("<iff")  # compressed_depth_image_transport's ConfigHeader


def stamp_ns(header: Any) -> int:
    """A ``std_msgs/Header``'s stamp in nanoseconds."""
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _raw_image(msg: Any, allowed: tuple[str, ...], what: str, where: str) -> NDArray[Any]:
    """A ``sensor_msgs/Image`` as (H, W) or (H, W, C) in native byte order, rows unpadded."""
    enc = str(msg.encoding)
    if enc not in allowed:
        raise RecordingError(
            f"{where}: {what} encoding {enc!r} is not supported; thor reads {', '.join(allowed)} "
            "(republish or convert the topic, e.g. with image_transport / cv_bridge)"
        )
    dt, ch = _RAW[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    dtype = np.dtype(dt).newbyteorder(">" if msg.is_bigendian else "<")
    row = w * ch * dtype.itemsize
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if h <= 0 or w <= 0 or h * w > MAX_IMAGE_PIXELS:
        raise RecordingError(f"{where}: {what} image of {w}x{h} pixels; expected 1..{MAX_IMAGE_PIXELS} pixels")
    if step < row or data.size < step * h:
        raise RecordingError(
            f"{where}: {what} image {w}x{h} {enc} has step {step} and {data.size} data bytes; expected a step "
            f">= {row} and step x height = {step * h} bytes (a truncated or malformed message)"
        )
    rows = np.ascontiguousarray(data[: step * h].reshape(h, step)[:, :row])
    arr = rows.view(dtype).reshape((h, w, ch) if ch > 1 else (h, w))
    return arr.astype(dtype.newbyteorder("="), copy=False)


def _png(data: bytes, what: str, where: str) -> NDArray[Any]:
    """A PNG/JPEG payload decoded by Pillow, its size checked from the header first."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            im = Image.open(io.BytesIO(data))
        with im:
            if im.size[0] * im.size[1] > MAX_IMAGE_PIXELS:
                raise RecordingError(f"{where}: {what} image declares {im.size[0]}x{im.size[1]} pixels, over the limit")
            im.load()
            # colour as RGB; depth and labels as stored (an indexed label PNG: its indices)
            return np.asarray(im.convert("RGB") if what == "colour" else im)
    except RecordingError:
        raise
    except Exception as exc:  # Pillow raises many types for corrupt data
        raise RecordingError(
            f"{where}: {what} image data cannot be decoded ({type(exc).__name__}: {' '.join(str(exc).split())})"
        ) from exc


def _compressed_depth(msg: Any, where: str) -> tuple[NDArray[Any], str]:
    """A ``compressedDepth`` CompressedImage (or a plain 16-bit PNG one): (depth, encoding)."""
    fmt = str(msg.format)
    enc, _, rest = fmt.partition(";")
    enc, words = enc.strip(), rest.split()
    data = bytes(np.asarray(msg.data, dtype=np.uint8))
    if "compressedDepth" not in words:  # image_transport "compressed" of a 16-bit image: a PNG
        depth = _png(data, "depth", where)
        if depth.ndim != 2 or depth.dtype.itemsize < 2 or enc not in ("16UC1", "mono16"):
            raise RecordingError(
                f"{where}: compressed depth of format {fmt!r} is not a 16-bit PNG depth image; thor reads "
                "'16UC1; compressedDepth png', '32FC1; compressedDepth png' and 16UC1 PNGs"
            )
        return depth.astype(np.uint16), "16UC1"
    codec = words[words.index("compressedDepth") + 1] if words[-1] != "compressedDepth" else "png"
    if codec != "png":
        raise RecordingError(
            f"{where}: compressedDepth codec {codec!r} (format {fmt!r}) is not supported; thor reads the PNG "
            "codec: record with the compressed_depth_image_transport parameter format=png, or the raw topic"
        )
    if len(data) <= _HEADER.size:
        raise RecordingError(f"{where}: compressedDepth message of {len(data)} bytes has no image after its header")
    _, quant_a, quant_b = _HEADER.unpack_from(data)
    image = _png(data[_HEADER.size :], "depth", where)
    if image.ndim != 2 or image.dtype.itemsize < 2:
        raise RecordingError(f"{where}: compressedDepth PNG has shape {image.shape} {image.dtype}; expected 16-bit")
    q = image.astype(np.uint16)
    if enc in ("16UC1", "mono16"):
        return q, "16UC1"
    if enc != "32FC1":
        raise RecordingError(f"{where}: compressedDepth of encoding {enc!r}; expected 16UC1 or 32FC1")
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.float32(quant_a) / (q.astype(np.float32) - np.float32(quant_b))
    return np.where(q > 0, z, np.float32(np.nan)).astype(np.float32), "32FC1"


def decode_depth(msg: Any, msgtype: str, where: str) -> tuple[NDArray[Any], float | None]:
    """A depth message as (depth (H, W), metres per raw unit): ``uint16`` with ``None`` (the
    unit is the caller's: REP 118 says millimetres) or ``float32`` metres with ``1.0``."""
    if msgtype == IMAGE:
        depth = _raw_image(msg, DEPTH_ENCODINGS, "depth", where)
        enc = str(msg.encoding)
    elif msgtype == COMPRESSED:
        depth, enc = _compressed_depth(msg, where)
    else:
        raise RecordingError(f"{where}: depth topic of type {msgtype}; expected {IMAGE} or {COMPRESSED}")
    return (depth, 1.0) if enc == "32FC1" else (depth, None)


def decode_color(msg: Any, msgtype: str, where: str) -> NDArray[np.uint8]:
    """A colour message as (H, W, 3) uint8 RGB."""
    if msgtype == COMPRESSED:
        return _png(bytes(np.asarray(msg.data, dtype=np.uint8)), "colour", where)
    if msgtype != IMAGE:
        raise RecordingError(f"{where}: colour topic of type {msgtype}; expected {IMAGE} or {COMPRESSED}")
    img = _raw_image(msg, COLOR_ENCODINGS, "colour", where)
    enc = str(msg.encoding)
    if img.ndim == 2:
        return np.repeat(img[:, :, None], 3, axis=2)
    img = img[:, :, :3]
    return np.ascontiguousarray(img[:, :, ::-1] if enc.startswith("bgr") else img)


def decode_labels(msg: Any, msgtype: str, where: str) -> NDArray[np.integer[Any]]:
    """A label message (instance ids) as (H, W) integers."""
    if msgtype == COMPRESSED:
        img = _png(bytes(np.asarray(msg.data, dtype=np.uint8)), "labels", where)
    elif msgtype == IMAGE:
        img = _raw_image(msg, LABEL_ENCODINGS, "labels", where)
    else:
        raise RecordingError(f"{where}: labels topic of type {msgtype}; expected {IMAGE} or {COMPRESSED}")
    if img.ndim != 2 or not np.issubdtype(img.dtype, np.integer):
        raise RecordingError(f"{where}: labels image of shape {img.shape} {img.dtype}; expected one integer channel")
    return img


def intrinsics_from_info(msg: Any, where: str) -> CameraIntrinsics:
    """A ``sensor_msgs/CameraInfo`` (ROS 1 ``K`` or ROS 2 ``k``) as pinhole intrinsics.  The
    depth image is taken as rectified: the distortion ``D`` is not applied."""
    k = getattr(msg, "k", None)
    if k is None:
        k = getattr(msg, "K", None)
    try:
        return CameraIntrinsics.from_matrix(np.asarray(k, dtype=np.float64).reshape(3, 3), msg.width, msg.height)
    except (IntrinsicsError, ValueError, TypeError) as exc:
        raise RecordingError(
            f"{where}: CameraInfo does not give usable intrinsics ({' '.join(str(exc).split())}); pass --intrinsics"
        ) from exc


def encode_compressed_depth(
    depth: NDArray[Any], *, depth_max: float = 10.0, depth_quantization: float = 100.0
) -> tuple[str, bytes]:
    """The ``(format, data)`` of a ``compressedDepth`` PNG CompressedImage of ``depth``, as
    compressed_depth_image_transport encodes it: ``uint16`` (H, W) stored as is
    (``"16UC1; compressedDepth png"``), ``float32`` metres as quantized inverse depth
    (``"32FC1; compressedDepth png"``; depths outside (0, ``depth_max``) become 0 = none)."""
    arr = np.asarray(depth)
    if arr.ndim != 2:
        raise RecordingError(f"compressedDepth: depth must be (H, W), got shape {arr.shape}")
    if arr.dtype == np.uint16:
        fmt, q, a, b = "16UC1; compressedDepth png", arr, np.float32(0), np.float32(0)
    elif arr.dtype == np.float32:
        a = np.float32(depth_quantization) * (np.float32(depth_quantization) + np.float32(1.0))
        b = np.float32(1.0) - a / np.float32(depth_max)
        with np.errstate(divide="ignore", invalid="ignore"):
            valid = np.isfinite(arr) & (arr > 0) & (arr < depth_max)
            inv = np.where(valid, a / np.where(valid, arr, 1) + b, 0)
        # OpenCV's saturate_cast to ushort rounds to nearest
        q, fmt = np.clip(np.rint(inv), 0, 65535).astype(np.uint16), "32FC1; compressedDepth png"
    else:
        raise RecordingError(f"compressedDepth: depth dtype {arr.dtype}; expected uint16 or float32")
    buf = io.BytesIO()
    Image.fromarray(q).save(buf, format="PNG")
    return fmt, _HEADER.pack(0, float(a), float(b)) + buf.getvalue()
