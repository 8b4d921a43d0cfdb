"""Organized point clouds (PCD) and intrinsics fitted to them, for datasets that ship no
camera file (OCID).

:func:`read_pcd` reads ASCII, binary and binary_compressed (LZF) PCD files;
:func:`fit_intrinsics` fits a pinhole camera by least squares to an organized cloud.
"""

from __future__ import annotations

import io
from collections.abc import Callable
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from thor._files import MAX_ELEMENTS
from thor.camera import CameraIntrinsics
from thor.datasets.base import one_line
from thor.errors import DatasetError

__all__ = ["MAX_FIT_RMS_PX", "fit_intrinsics", "read_pcd"]

_PCD_TYPES = {("F", 4): "<f4", ("F", 8): "<f8", ("I", 1): "i1", ("I", 2): "<i2", ("I", 4): "<i4",
              ("I", 8): "<i8", ("U", 1): "u1", ("U", 2): "<u2", ("U", 4): "<u4", ("U", 8): "<u8"}  # fmt: skip


#: LZF expands at most ~88-fold (a 3-byte back-reference of 264 bytes); more is a forged size.
_LZF_MAX_RATIO = 100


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


def _read_header(p: Path, raw: bytes) -> tuple[dict[str, list[str]], int]:
    """The PCD header of ``raw`` (upper-case key -> values, up to and including DATA) and
    the offset of the data after it."""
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
            return header, pos


@dataclass(frozen=True)
class _Layout:
    """What a PCD header says of the points: per field its name, count and dtype; the grid
    size; the DATA kind (lower case, not yet checked)."""

    fields: list[str]
    counts: list[int]
    dtypes: list[np.dtype[Any]]
    width: int
    height: int
    kind: str

    @property
    def n(self) -> int:
        return self.width * self.height


def _layout(p: Path, header: dict[str, list[str]]) -> _Layout:
    """The layout of an organized x, y, z cloud, checked against the header's own counts."""
    try:
        fields = header["FIELDS"]
        sizes = [int(s) for s in header["SIZE"]]
        types = [t.upper() for t in header["TYPE"]]
        counts = [int(c) for c in header.get("COUNT", ["1"] * len(fields))]
        width, height = int(header["WIDTH"][0]), int(header["HEIGHT"][0])
        data_kind = header["DATA"][0].lower()
    except (KeyError, IndexError, ValueError) as exc:
        raise DatasetError(
            f"{p}: PCD header lacks or mangles {one_line(exc)}; expected FIELDS, SIZE, TYPE, COUNT, WIDTH, HEIGHT, DATA"
        ) from exc
    if not (len(fields) == len(sizes) == len(types) == len(counts)):
        raise DatasetError(f"{p}: PCD header FIELDS/SIZE/TYPE/COUNT have different lengths")
    missing = [f for f in ("x", "y", "z") if f not in fields]
    if missing:
        raise DatasetError(f"{p}: PCD has fields {fields}, lacks {missing}; expected x y z")
    if height <= 1:
        raise DatasetError(f"{p}: PCD is not organized (HEIGHT {height}); expected a WIDTH x HEIGHT grid")
    n = width * height
    if not 0 < n <= MAX_ELEMENTS:
        raise DatasetError(f"{p}: PCD header declares {width}x{height} points; expected 1..{MAX_ELEMENTS}")
    if "POINTS" in header and int(header["POINTS"][0]) != n:
        raise DatasetError(f"{p}: PCD POINTS {header['POINTS'][0]} != WIDTH*HEIGHT {n}")
    dtypes = []
    for t, s in zip(types, sizes, strict=True):
        if (t, s) not in _PCD_TYPES:
            raise DatasetError(f"{p}: PCD field TYPE {t} SIZE {s} is not a PCD type")
        dtypes.append(np.dtype(_PCD_TYPES[(t, s)]))
    return _Layout(fields, counts, dtypes, width, height, data_kind)


def _ascii_xyz(p: Path, body: bytes, lay: _Layout) -> dict[str, NDArray[np.float64]]:
    try:
        table = np.loadtxt(io.StringIO(body.decode("ascii")), dtype=np.float64, ndmin=2)
    except ValueError as exc:
        raise DatasetError(f"{p}: PCD ascii data does not parse ({one_line(exc)})") from exc
    if table.shape != (lay.n, sum(lay.counts)):
        raise DatasetError(
            f"{p}: PCD ascii data is {table.shape[0]}x{table.shape[1]} values, expected "
            f"{lay.n} points x {sum(lay.counts)} values"
        )
    offsets = np.cumsum([0, *lay.counts])
    return {f: table[:, offsets[i]] for i, f in enumerate(lay.fields) if f in ("x", "y", "z")}


def _binary_xyz(p: Path, body: bytes, lay: _Layout) -> dict[str, NDArray[np.float64]]:
    point = np.dtype([(f"f{i}", dt, (c,)) for i, (dt, c) in enumerate(zip(lay.dtypes, lay.counts, strict=True))])
    if len(body) < lay.n * point.itemsize:
        raise DatasetError(
            f"{p}: PCD binary data holds {len(body)} bytes, expected {lay.n} points x {point.itemsize} bytes"
        )
    rec = np.frombuffer(body, dtype=point, count=lay.n)
    return {f: rec[f"f{i}"][:, 0].astype(np.float64) for i, f in enumerate(lay.fields) if f in ("x", "y", "z")}


def _compressed_xyz(p: Path, body: bytes, lay: _Layout) -> dict[str, NDArray[np.float64]]:
    n = lay.n
    if len(body) < 8:
        raise DatasetError(f"{p}: PCD binary_compressed data lacks its size header")
    csize, usize = (int(v) for v in np.frombuffer(body[:8], dtype="<u4"))
    expected = n * sum(dt.itemsize * c for dt, c in zip(lay.dtypes, lay.counts, strict=True))
    if usize != expected or len(body) < 8 + csize or usize > _LZF_MAX_RATIO * csize + 64:
        raise DatasetError(
            f"{p}: PCD binary_compressed sizes (compressed {csize}, uncompressed {usize}) do "
            f"not match the header ({expected} bytes) or the file ({len(body) - 8} bytes)"
        )
    try:
        data = _lzf_decompress(body[8 : 8 + csize], usize)
    except ValueError as exc:
        raise DatasetError(f"{p}: PCD binary_compressed data is corrupt ({exc})") from exc
    cols: dict[str, NDArray[np.float64]] = {}
    off = 0
    for f, dt, c in zip(lay.fields, lay.dtypes, lay.counts, strict=True):
        if f in ("x", "y", "z"):  # field-major: all points of one field, then the next
            cols[f] = np.frombuffer(data, dtype=dt, count=n * c, offset=off)[::c].astype(np.float64)
        off += n * c * dt.itemsize
    return cols


#: The x, y, z columns of a PCD body, per DATA kind.
_READERS: dict[str, Callable[[Path, bytes, _Layout], dict[str, NDArray[np.float64]]]] = {
    "ascii": _ascii_xyz,
    "binary": _binary_xyz,
    "binary_compressed": _compressed_xyz,
}


def read_pcd(path: str | PathLike[str]) -> NDArray[np.float64]:
    """Read the x, y, z fields of an organized PCD file (ASCII, binary or
    binary_compressed) as an (HEIGHT, WIDTH, 3) float64 array in the file's units,
    NaN where invalid."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise DatasetError(f"{p}: cannot read the PCD file ({one_line(exc)})") from exc
    header, pos = _read_header(p, raw)
    lay = _layout(p, header)
    reader = _READERS.get(lay.kind)
    if reader is None:
        raise DatasetError(f"{p}: PCD DATA {lay.kind!r}; expected ascii, binary or binary_compressed")
    cols = reader(p, raw[pos:], lay)
    return np.stack([cols["x"], cols["y"], cols["z"]], axis=1).reshape(lay.height, lay.width, 3)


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
