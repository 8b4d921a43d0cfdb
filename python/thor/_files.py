"""Checked readers of the files users pass: one place per kind of file.

Each reader bounds what it allocates by what the file *declares*, before allocating, so a
small file never expands into gigabytes (YAML aliases, a PNG or ``.npy`` header claiming a
huge size, a PLY/STL header declaring 10^9 vertices, a zip member inflating 1000-fold).
Every problem is one typed error (``error=``, a :class:`~thor.errors.ThorError` subclass the
caller chooses, e.g. :class:`~thor.errors.DatasetError`) whose one-line message names the
file and the limit; nothing echoes unbounded input (:func:`brief`).

Limits (module constants): text documents (JSON, YAML, CSV) up to :data:`MAX_TEXT_BYTES` and
:data:`MAX_NESTING` levels deep, YAML up to :data:`MAX_YAML_NODES` nodes and never with
aliases; images up to :data:`MAX_IMAGE_PIXELS`; arrays up to :data:`MAX_ARRAY_BYTES`; mesh
and cloud files up to :data:`MAX_ELEMENTS` vertices or faces; zip archives (skops models,
``.npz`` caches) up to :data:`MAX_ZIP_BYTES` uncompressed and :data:`MAX_ZIP_RATIO` x packed.
"""

from __future__ import annotations

import io
import json
import os
import re
import reprlib
import struct
import warnings
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import numpy as np
import yaml
from numpy.typing import NDArray
from PIL import Image

from thor.errors import InputFileError, ThorError

__all__ = [
    "MAX_ARRAY_BYTES",
    "MAX_ELEMENTS",
    "MAX_IMAGE_PIXELS",
    "MAX_NESTING",
    "MAX_TEXT_BYTES",
    "MAX_YAML_NODES",
    "MAX_ZIP_BYTES",
    "MAX_ZIP_RATIO",
    "brief",
    "check_mesh_header",
    "check_zip",
    "open_image",
    "read_json",
    "read_npy",
    "read_npy_stream",
    "read_text",
    "read_yaml",
]

#: Largest JSON / YAML / CSV document read (bytes).
MAX_TEXT_BYTES = 64 * 2**20
#: Deepest nesting of lists and mappings in a JSON or YAML document.
MAX_NESTING = 64
#: Most nodes (scalars, lists, mappings) in a YAML document.
MAX_YAML_NODES = 1_000_000
#: Largest image read (width x height pixels; 8K frames have 33 M).
MAX_IMAGE_PIXELS = 64_000_000
#: Largest ``.npy`` array read (bytes of data).
MAX_ARRAY_BYTES = 2**30
#: Most vertices, faces or points a mesh or cloud file may declare.
MAX_ELEMENTS = 50_000_000
#: Largest total uncompressed size of a zip archive's members (bytes).
MAX_ZIP_BYTES = 2**30
#: Largest uncompressed / compressed size ratio of a zip archive above 16 MiB (model
#: weights and descriptors compress 1-10-fold; a bomb 1000-fold).
MAX_ZIP_RATIO = 100
_ZIP_SMALL = 16 * 2**20

ErrorType = type[ThorError]

_REPR = reprlib.Repr()
_REPR.maxlevel = 3
_REPR.maxstring = 40
_REPR.maxother = 40
_REPR.maxdict = _REPR.maxlist = _REPR.maxtuple = _REPR.maxset = 6


def brief(obj: object, limit: int = 80) -> str:
    """A repr of ``obj`` cut to ``limit`` characters, computed in bounded time and memory
    (``f"{obj!r:.80}"`` builds the whole repr first)."""
    text = _REPR.repr(obj)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:200]


def _size(path: Path, what: str, error: ErrorType, limit: int) -> int:
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise error(f"{path}: cannot read the {what}: does not exist (no such file)") from None
    except OSError as exc:
        raise error(f"{path}: cannot read the {what} ({exc.strerror or exc})") from None
    if not os.path.isfile(path):
        raise error(f"{path}: cannot read the {what}: not a regular file")
    if st.st_size > limit:
        raise error(
            f"{path}: cannot read the {what}: {st.st_size} bytes, more than the {limit} bytes a {what} may have"
        )
    return int(st.st_size)


def _read_bytes(path: Path, what: str, error: ErrorType, limit: int) -> bytes:
    _size(path, what, error, limit)
    try:
        with open(path, "rb") as fh:
            data = fh.read(limit + 1)
    except OSError as exc:
        raise error(f"{path}: cannot read the {what} ({exc.strerror or exc})") from None
    if len(data) > limit:  # grew since the stat
        raise error(f"{path}: cannot read the {what}: more than the {limit} bytes a {what} may have")
    return data


def read_text(
    path: str | os.PathLike[str], what: str, *, error: ErrorType = InputFileError, limit: int = MAX_TEXT_BYTES
) -> str:
    """The UTF-8 text of ``path`` (at most ``limit`` bytes, checked before reading);
    binary content is an error."""
    p = Path(path)
    data = _read_bytes(p, what, error, limit)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{p}: cannot read the {what}: not UTF-8 text (a binary file?) at byte {exc.start}") from None
    if "\x00" in text:
        raise error(f"{p}: cannot read the {what}: holds NUL bytes; expected a text file, not a binary one")
    return text


def _check_depth(doc: object, p: Path, what: str, error: ErrorType) -> None:
    stack: list[tuple[object, int]] = [(doc, 1)]
    while stack:
        node, depth = stack.pop()
        if isinstance(node, (dict, list)):
            if depth > MAX_NESTING:
                raise error(f"{p}: cannot read the {what}: nested more than {MAX_NESTING} levels deep")
            values = node.values() if isinstance(node, dict) else node
            stack.extend((v, depth + 1) for v in values)


def read_json(
    path: str | os.PathLike[str],
    what: str,
    *,
    error: ErrorType = InputFileError,
    allow_nan: bool = True,
    limit: int = MAX_TEXT_BYTES,
) -> Any:
    """The parsed JSON document of ``path``: UTF-8, at most ``limit`` bytes (checked before
    reading) and :data:`MAX_NESTING` levels deep (NaN/Infinity constants only with ``allow_nan``)."""
    p = Path(path)
    text = read_text(p, what, error=error, limit=limit)

    def _reject_constant(name: str) -> None:
        raise ValueError(f"non-standard JSON constant {name}")

    try:
        doc = json.loads(text) if allow_nan else json.loads(text, parse_constant=_reject_constant)
    except RecursionError:
        raise error(f"{p}: cannot read the {what}: nested more than {MAX_NESTING} levels deep") from None
    except ValueError as exc:
        raise error(f"{p}: cannot read the {what}: not valid JSON ({_one_line(exc)})") from None
    _check_depth(doc, p, what, error)
    return doc


class _RefusedYaml(Exception):
    pass


class _BoundedLoader(yaml.SafeLoader):
    """PyYAML's safe loader without aliases (the "billion laughs" expansion) and with
    bounded depth and node count, checked while the document is composed."""

    def __init__(self, stream: str, max_nodes: int = MAX_YAML_NODES) -> None:
        super().__init__(stream)
        self._depth = 0
        self._nodes = 0
        self._max_nodes = max_nodes

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            raise _RefusedYaml("uses YAML aliases (*name), which thor does not accept")
        self._nodes += 1
        if self._nodes > self._max_nodes:
            raise _RefusedYaml(f"has more than {self._max_nodes} nodes")
        self._depth += 1
        if self._depth > MAX_NESTING:
            raise _RefusedYaml(f"is nested more than {MAX_NESTING} levels deep")
        try:
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


def read_yaml(
    path: str | os.PathLike[str],
    what: str,
    *,
    error: ErrorType = InputFileError,
    trailing_separator: bool = False,
    limit: int = MAX_TEXT_BYTES,
    max_nodes: int = MAX_YAML_NODES,
) -> Any:
    """The parsed YAML document of ``path`` (safe types only, no aliases, at most ``limit``
    bytes and ``max_nodes`` nodes, bounded depth).  ``trailing_separator``: a final ``---``
    line (what ``rostopic echo`` writes after each message) ends the document instead of
    starting an empty one."""
    p = Path(path)
    text = read_text(p, what, error=error, limit=limit)
    if trailing_separator:
        text = re.sub(r"(?:\A|\n)---[ \t]*\n?\Z", "\n", text)
    try:
        loader = _BoundedLoader(text, max_nodes)  # its reader refuses control characters at once
    except yaml.YAMLError as exc:
        raise error(f"{p}: cannot read the {what}: not valid YAML ({_one_line(exc)})") from None
    try:
        return loader.get_single_data()
    except _RefusedYaml as exc:
        raise error(f"{p}: cannot read the {what}: {exc}") from None
    except RecursionError:
        raise error(f"{p}: cannot read the {what}: nested more than {MAX_NESTING} levels deep") from None
    except yaml.YAMLError as exc:
        raise error(f"{p}: cannot read the {what}: not valid YAML ({_one_line(exc)})") from None
    finally:
        loader.dispose()


@contextmanager
def open_image(path: str | os.PathLike[str], what: str, *, error: ErrorType = InputFileError) -> Iterator[Image.Image]:
    """An image opened and decoded only after its header's size was checked against
    :data:`MAX_IMAGE_PIXELS` (Pillow's open is lazy: the header is read, no pixels)."""
    p = Path(path)
    _size(p, what, error, 2**40)
    try:
        with warnings.catch_warnings():  # Pillow's own (higher) limit warns; ours is checked below
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            im = Image.open(p)
    except Image.DecompressionBombError as exc:
        raise error(f"{p}: cannot read the {what}: larger than {MAX_IMAGE_PIXELS} pixels ({_one_line(exc)})") from None
    except (OSError, ValueError, SyntaxError) as exc:  # UnidentifiedImageError is an OSError
        raise error(f"{p}: cannot read the {what}: not a readable image ({_one_line(exc)})") from None
    with im:
        width, height = im.size
        if width * height > MAX_IMAGE_PIXELS:
            raise error(
                f"{p}: cannot read the {what}: header declares {width}x{height} pixels, "
                f"more than the limit of {MAX_IMAGE_PIXELS}"
            )
        try:
            im.load()
        except Exception as exc:  # Pillow's decoders raise many types for corrupt data
            raise error(
                f"{p}: cannot read the {what}: image data is corrupt ({type(exc).__name__}: {_one_line(exc)})"
            ) from None
        yield im


def read_npy(path: str | os.PathLike[str], what: str, *, error: ErrorType = InputFileError) -> NDArray[Any]:
    """A ``.npy`` array whose header (shape, dtype) was checked before any data was read:
    no object dtype (no pickle), data size equal to what the file holds and at most
    :data:`MAX_ARRAY_BYTES`."""
    p = Path(path)
    file_size = _size(p, what, error, 2**40)
    try:
        with open(p, "rb") as fh:
            return read_npy_stream(fh, file_size, f"{p}: cannot read the {what}", error=error)
    except OSError as exc:
        raise error(f"{p}: cannot read the {what}: not a readable .npy array ({_one_line(exc)})") from None


def read_npy_stream(
    fh: IO[bytes], size: int, where: str, *, error: ErrorType = InputFileError, limit: int = MAX_ARRAY_BYTES
) -> NDArray[Any]:
    """The ``.npy`` array of the ``size`` bytes ``fh`` holds (a file, or a zip member whose
    declared size is ``size``), its header checked before any data is read: no object dtype,
    ``shape x itemsize`` equal to the bytes after the header and at most ``limit``.
    ``where`` starts every message."""
    try:
        version = np.lib.format.read_magic(fh)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
        elif version in ((2, 0), (3, 0)):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
        else:
            raise ValueError(f"unsupported .npy format version {version}")
        offset = fh.tell()
        if dtype.hasobject:
            raise error(f"{where}: holds Python objects (dtype {dtype}); only numeric arrays are read")
        count = 1
        for n in shape:
            count *= int(n)
        nbytes = count * dtype.itemsize
        if nbytes > limit:
            raise error(
                f"{where}: header declares shape {brief(shape)} ({nbytes} bytes), more than the limit of {limit} bytes"
            )
        if nbytes != size - offset:
            raise error(
                f"{where}: header declares shape {brief(shape)} of {dtype} ({nbytes} bytes) but the "
                f"file holds {size - offset} bytes of data (truncated or not a .npy file)"
            )
        return _read_npy_data(fh, shape, fortran, dtype, count)
    except ThorError:
        raise
    except (OSError, ValueError, SyntaxError, TypeError, EOFError, zipfile.BadZipFile) as exc:
        raise error(f"{where}: not a readable .npy array ({_one_line(exc)})") from None


def _read_npy_data(
    fh: IO[bytes], shape: tuple[int, ...], fortran: bool, dtype: np.dtype[Any], count: int
) -> NDArray[Any]:
    if not count:
        data = np.empty(0, dtype=dtype)
    elif isinstance(fh, io.BufferedReader):  # a real file: read in place
        data = np.fromfile(fh, dtype=dtype, count=count)
    else:  # a zip member: read into the array's own buffer (no second copy)
        buf = bytearray(count * dtype.itemsize)
        view, got = memoryview(buf), 0
        while got < len(buf):
            n = fh.readinto(view[got:])  # type: ignore[attr-defined]
            if not n:
                raise EOFError(f"the data ends after {got} of {len(buf)} bytes")
            got += n
        data = np.frombuffer(buf, dtype=dtype)
    if fortran:
        return data.reshape(shape[::-1]).transpose()
    return data.reshape(shape)


# --------------------------------------------------------------------------- meshes / clouds
_PLY_SIZES = {
    "char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2, "uint16": 2,
    "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8, "float64": 8,
}  # fmt: skip


def _check_count(p: Path, what: str, error: ErrorType, name: str, count: int, need: int, size: int) -> None:
    if count < 0 or count > MAX_ELEMENTS:
        raise error(
            f"{p}: cannot read the {what}: header declares {count} {name}, more than the limit of {MAX_ELEMENTS}"
        )
    if need > size:
        raise error(
            f"{p}: cannot read the {what}: header declares {count} {name}, which need at least {need} bytes, "
            "but the file "
            f"has {size} (truncated or a forged header)"
        )


def _check_ply(p: Path, what: str, error: ErrorType, size: int) -> None:
    with open(p, "rb") as fh:
        head = fh.read(65536)
    end = head.find(b"end_header")
    if end < 0:
        raise error(f"{p}: cannot read the {what}: PLY header has no end_header within 64 KiB")
    binary = False
    elements: list[list[Any]] = []  # [name, count, bytes per element (lower bound), properties]
    for line in head[:end].decode("ascii", errors="replace").splitlines():
        words = line.split()
        try:
            if words and words[0] == "format":
                binary = words[1].startswith("binary")
            elif words and words[0] == "element":
                elements.append([words[1], int(words[2]), 0, 0])
            elif words and words[0] == "property" and elements:
                # a list property takes at least its (zero) count
                elements[-1][2] += _PLY_SIZES.get(words[2] if words[1] == "list" else words[1], 1)
                elements[-1][3] += 1
        except (IndexError, ValueError):
            raise error(f"{p}: cannot read the {what}: malformed PLY header line {brief(line)}") from None
    need = 0
    for name, count, nbytes, nprops in elements:
        # binary: the properties' bytes; ascii: at least a digit and a separator per property
        need += count * (nbytes if binary else 2 * max(nprops, 1))
        _check_count(p, what, error, f"{name} elements", count, need, size)


def _check_stl(p: Path, what: str, error: ErrorType, size: int) -> None:
    with open(p, "rb") as fh:
        head = fh.read(84)
    if len(head) < 84:
        return  # too short to be binary: trimesh reports it
    (count,) = struct.unpack("<I", head[80:84])
    if size == 84 + 50 * count or head[:5].lower() == b"solid":
        return  # a consistent binary STL, or ASCII (text, as large as the file)
    _check_count(p, what, error, "triangles", count, 84 + 50 * count, size)


def _check_pcd(p: Path, what: str, error: ErrorType, size: int) -> None:
    with open(p, "rb") as fh:
        head = fh.read(65536)
    header: dict[str, list[str]] = {}
    for raw in head.split(b"\n"):
        words = raw.decode("ascii", errors="replace").split()
        if words and not words[0].startswith("#"):
            header[words[0].upper()] = words[1:]
            if words[0].upper() == "DATA":
                break
    try:
        sizes = [int(s) for s in header["SIZE"]]
        counts = [int(c) for c in header.get("COUNT", ["1"] * len(sizes))]
        n = int(header["POINTS"][0]) if "POINTS" in header else int(header["WIDTH"][0]) * int(header["HEIGHT"][0])
        kind = header["DATA"][0].lower()
    except (KeyError, IndexError, ValueError):
        raise error(
            f"{p}: cannot read the {what}: malformed PCD header (expected SIZE, COUNT, POINTS or WIDTH/HEIGHT, DATA)"
        ) from None
    per = sum(s * c for s, c in zip(sizes, counts, strict=False))
    need = n * per if kind == "binary" else 2 * n * max(len(sizes), 1) if kind == "ascii" else 0
    _check_count(p, what, error, "points", n, need, size)


def check_mesh_header(path: str | os.PathLike[str], what: str, *, error: ErrorType = InputFileError) -> None:
    """Refuse a PLY, PCD or binary STL file whose header declares more vertices/faces than
    :data:`MAX_ELEMENTS` or than the file can hold (before a loader allocates for them).
    Other formats are text (OBJ) or self-sized (GLB) and pass."""
    p = Path(path)
    size = _size(p, what, error, 2**40)
    suffix = p.suffix.lower()
    try:
        if suffix == ".ply":
            _check_ply(p, what, error, size)
        elif suffix == ".stl":
            _check_stl(p, what, error, size)
        elif suffix == ".pcd":
            _check_pcd(p, what, error, size)
    except OSError as exc:
        raise error(f"{p}: cannot read the {what} ({exc.strerror or exc})") from None


def check_zip(archive: zipfile.ZipFile, compressed: int, where: str, *, error: ErrorType = InputFileError) -> None:
    """Refuse a zip archive whose members declare more than :data:`MAX_ZIP_BYTES` in all,
    or more than :data:`MAX_ZIP_RATIO` times the archive's ``compressed`` size (above
    16 MiB).  zipfile never inflates a member beyond its declared size (it stops there and
    fails the CRC), so checking the declared sizes bounds what reading allocates."""
    infos = archive.infolist()
    if len(infos) > 100_000:
        raise error(f"{where}: zip archive has {len(infos)} members, more than 100000")
    total = sum(i.file_size for i in infos)
    if total > MAX_ZIP_BYTES or (total > _ZIP_SMALL and total > MAX_ZIP_RATIO * max(compressed, 1)):
        biggest = max(infos, key=lambda i: i.file_size)
        raise error(
            f"{where}: zip members declare {total} bytes uncompressed ({biggest.filename!r}: "
            f"{biggest.file_size}) from {compressed} bytes, beyond the limits of {MAX_ZIP_BYTES} bytes and "
            f"{MAX_ZIP_RATIO}x compression (a zip bomb?)"
        )
