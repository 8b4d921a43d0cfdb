"""The npz array files of a library: named numeric arrays beside the models.

``write_library(arrays=...)`` maps relative paths (``<folder>/<name>.npz``, outside ``models/``)
to named numeric arrays, e.g. the Mahalanobis statistics of :mod:`thor.library.novelty` that
the manifest's ``"novelty"`` names.  Each file is an uncompressed ``.npz`` whose bytes depend on
the arrays alone, listed in the manifest with its sha256 and size like the models, and read back
by :func:`load_arrays` member by member as checked ``.npy`` arrays (never unpickled), within
:data:`MAX_ARRAY_FILE_BYTES` per file and :data:`MAX_LIBRARY_ARRAY_BYTES` in all.
"""

from __future__ import annotations

import io
import os
import re
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from thor._files import check_zip, read_npy_stream
from thor.errors import LibraryFormatError, LibraryIntegrityError
from thor.library.format.files import REBUILD, check_file, safe_relpath, stable_zip

__all__ = ["MAX_ARRAY_FILE_BYTES", "MAX_LIBRARY_ARRAY_BYTES", "array_files", "load_arrays"]

_ARRAY_NAME_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,63}")
#: Largest array file (bytes, listed and uncompressed) a library may hold: the Mahalanobis
#: statistics of a model whose last hidden layer has 4096 units (a (4096, 4096) float32
#: whitening matrix).  Thor's default layer has 64 units: 17 KiB per file.
MAX_ARRAY_FILE_BYTES = 2**26
#: Largest sum over all array files of a library (bytes, listed and uncompressed): every one
#: stays in memory while the library is loaded (120 models of 1024-unit layers: 480 MiB).
MAX_LIBRARY_ARRAY_BYTES = 2**29


def array_files(arrays: Mapping[str, Mapping[str, Any]], where: str) -> dict[str, bytes]:
    """The bytes of each ``.npz`` file of ``write_library``'s ``arrays``, checked."""
    out: dict[str, bytes] = {}
    for rel, named in arrays.items():
        safe_relpath(rel, f"{where}: array file")
        if not rel.endswith(".npz") or rel.startswith("models/") or "/" not in rel:
            raise LibraryFormatError(f"{where}: array file {rel!r} must be '<folder>/<name>.npz' outside models/")
        if not isinstance(named, Mapping) or not named:
            raise LibraryFormatError(f"{where}: array file {rel!r} must map array names to arrays")
        checked = {}
        for name, arr in named.items():
            if not (isinstance(name, str) and _ARRAY_NAME_RE.fullmatch(name)):
                raise LibraryFormatError(f"{where}: array file {rel!r}: array name {name!r} is not an identifier")
            if not isinstance(arr, np.ndarray) or arr.dtype.kind not in "biuf":
                raise LibraryFormatError(
                    f"{where}: array file {rel!r}: {name!r} is a {type(arr).__name__}"
                    f"{'' if not isinstance(arr, np.ndarray) else ' of ' + str(arr.dtype)}, expected a numeric ndarray"
                )
            checked[name] = arr
        out[rel] = _npz_bytes(checked)
        if len(out[rel]) > MAX_ARRAY_FILE_BYTES:
            raise LibraryFormatError(
                f"{where}: array file {rel!r} would hold {len(out[rel])} bytes, more than the {MAX_ARRAY_FILE_BYTES} "
                "a library can load; use a smaller last hidden layer"
            )
    total = sum(len(data) for data in out.values())
    if total > MAX_LIBRARY_ARRAY_BYTES:
        raise LibraryFormatError(
            f"{where}: the array files would hold {total} bytes in all, more than the {MAX_LIBRARY_ARRAY_BYTES} a "
            "library can load; use a smaller last hidden layer or fewer slices"
        )
    return out


def _npz_bytes(arrays: Mapping[str, np.ndarray[Any, Any]]) -> bytes:
    """An uncompressed ``.npz`` (what :func:`numpy.load` reads) whose bytes depend on the
    arrays alone: members in name order with a fixed timestamp (``numpy.savez`` stamps the
    time of writing), so a library's files are the same whenever and wherever it is built."""
    members = []
    for name in sorted(arrays):
        member = io.BytesIO()
        np.lib.format.write_array(member, np.ascontiguousarray(arrays[name]), allow_pickle=False)
        members.append((f"{name}.npy", zipfile.ZIP_STORED, member.getvalue()))
    return stable_zip(members)


def load_arrays(
    path: str | os.PathLike[str], manifest: Mapping[str, Any]
) -> dict[str, dict[str, np.ndarray[Any, Any]]]:
    """The named arrays of every ``.npz`` file the (verified) ``manifest`` of the library at
    ``path`` lists: each file's bytes are read once, checked against its sha256 and size, and
    its members read as checked ``.npy`` arrays (never executing anything).

    Bounded before anything is inflated: the manifest's listed sizes were bounded when it was
    validated (:mod:`thor.library.format.manifest`); here the sum of each file's members'
    declared (uncompressed) sizes is at most :data:`MAX_ARRAY_FILE_BYTES`, over all the
    library's array files at most :data:`MAX_LIBRARY_ARRAY_BYTES`, and each member's ``.npy``
    header (shape x dtype) must equal its declared size; anything else is a
    :class:`~thor.errors.LibraryIntegrityError`."""
    root = Path(path)
    out: dict[str, dict[str, np.ndarray[Any, Any]]] = {}
    model_files = {entry["file"] for entry in manifest["models"].values()}
    declared_total = 0
    for rel in sorted(manifest["files"]):
        if rel in model_files or not rel.endswith(".npz"):
            continue
        data = check_file(root, rel, manifest["files"][rel], manifest["sizes"][rel])
        try:
            with zipfile.ZipFile(io.BytesIO(data)) as archive:
                check_zip(archive, len(data), f"{root / rel} ({REBUILD})", error=LibraryIntegrityError)
                declared = sum(info.file_size for info in archive.infolist())
                declared_total += declared
                if declared > MAX_ARRAY_FILE_BYTES or declared_total > MAX_LIBRARY_ARRAY_BYTES:
                    raise LibraryIntegrityError(
                        f"{root / rel}: its members declare {declared} bytes uncompressed ({declared_total} with the "
                        f"array files before it), more than the {MAX_ARRAY_FILE_BYTES} per file or "
                        f"{MAX_LIBRARY_ARRAY_BYTES} in all that a library's arrays may hold; {REBUILD}"
                    )
                out[rel] = _read_members(archive, root / rel)
        except LibraryIntegrityError:
            raise
        except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as exc:
            raise LibraryIntegrityError(f"{root / rel}: not a readable .npz file ({exc}); {REBUILD}") from exc
    return out


def _read_members(archive: zipfile.ZipFile, where: Path) -> dict[str, np.ndarray[Any, Any]]:
    """Each ``<name>.npy`` member of an array file as an array, its header checked against
    its declared size before its data is read (:func:`thor._files.read_npy_stream`)."""
    arrays: dict[str, np.ndarray[Any, Any]] = {}
    for info in archive.infolist():
        name = info.filename[:-4] if info.filename.endswith(".npy") else ""
        if not _ARRAY_NAME_RE.fullmatch(name) or name in arrays:
            raise LibraryIntegrityError(
                f"{where}: member {info.filename[:80]!r} is not a distinct '<identifier>.npy' array; {REBUILD}"
            )
        with archive.open(info) as fh:
            arrays[name] = read_npy_stream(
                fh,
                info.file_size,
                f"{where}: member {info.filename!r}",
                error=LibraryIntegrityError,
                limit=MAX_ARRAY_FILE_BYTES,
            )
    return arrays
