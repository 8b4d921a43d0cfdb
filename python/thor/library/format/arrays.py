"""The npz array files of a library: named numeric arrays beside the models.

``write_library(arrays=...)`` maps relative paths (``<folder>/<name>.npz``, outside ``models/``)
to named numeric arrays, e.g. the Mahalanobis statistics of :mod:`thor.library.novelty` that
the manifest's ``"novelty"`` names.  Each file is an uncompressed ``.npz`` whose bytes depend on
the arrays alone, listed in the manifest with its sha256 and size like the models, and read back
by :func:`load_arrays` with ``allow_pickle=False``.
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

from thor._files import check_zip
from thor.errors import LibraryFormatError, LibraryIntegrityError
from thor.library.format.files import REBUILD, check_file, safe_relpath, stable_zip

__all__ = ["MAX_ARRAY_FILE_BYTES", "array_files", "load_arrays"]

_ARRAY_NAME_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,63}")
#: Largest array file (bytes) a library may list.
MAX_ARRAY_FILE_BYTES = 2**30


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
    loaded with ``allow_pickle=False`` (never executing anything)."""
    root = Path(path)
    out: dict[str, dict[str, np.ndarray[Any, Any]]] = {}
    model_files = {entry["file"] for entry in manifest["models"].values()}
    for rel in sorted(manifest["files"]):
        if rel in model_files or not rel.endswith(".npz"):
            continue
        size = manifest["sizes"][rel]
        if size > MAX_ARRAY_FILE_BYTES:
            raise LibraryIntegrityError(
                f"{root / rel}: {size} bytes, more than the {MAX_ARRAY_FILE_BYTES} an array file may have; {REBUILD}"
            )
        data = check_file(root, rel, manifest["files"][rel], size)
        try:
            with zipfile.ZipFile(io.BytesIO(data)) as archive:
                check_zip(archive, len(data), f"{root / rel} ({REBUILD})", error=LibraryIntegrityError)
            with np.load(io.BytesIO(data), allow_pickle=False) as npz:
                out[rel] = {name: npz[name] for name in npz.files}
        except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as exc:
            raise LibraryIntegrityError(f"{root / rel}: not a readable .npz file ({exc}); {REBUILD}") from exc
    return out
