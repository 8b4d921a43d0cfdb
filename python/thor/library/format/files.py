"""What every file of a library folder shares: the manifest's two file names, the sha256, size
and path checks of a listed file, and the one zip writer of model and array files.

A listed file is a regular file (no symlink on its path) of exactly its listed size and sha256;
:func:`check_file` returns the very bytes it hashed, so they are the bytes then audited and
loaded (no check-then-use gap).  :func:`stable_zip` dates every member at the zip epoch, so a
library built twice, or on a cluster, is the same file for file.
"""

from __future__ import annotations

import hashlib
import io
import os
import zipfile
from pathlib import Path, PurePosixPath

from thor.errors import LibraryFormatError, LibraryIntegrityError

__all__ = [
    "MANIFEST_NAME",
    "MANIFEST_HASH_NAME",
    "REBUILD",
    "ZIP_EPOCH",
    "sha256",
    "safe_relpath",
    "check_file",
    "stable_zip",
]

MANIFEST_NAME = "manifest.json"
MANIFEST_HASH_NAME = "manifest.sha256"
#: The advice that ends every message about a damaged or unreadable library.
REBUILD = "rebuild the library"
#: The time stamp of every member of a model or array file (the zip format's epoch).
ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)


def sha256(data: bytes) -> str:
    """The sha256 of ``data`` as 64 lower-case hex digits."""
    return hashlib.sha256(data).hexdigest()


def safe_relpath(rel: object, where: str) -> str:
    """Check that a manifest path is a plain relative POSIX path inside the library."""
    if not isinstance(rel, str) or not rel:
        raise LibraryFormatError(f"{where}: file path {rel!r} is not a non-empty string; {REBUILD}")
    pure = PurePosixPath(rel)
    if (
        pure.is_absolute()
        or "\\" in rel
        or any(part in ("", ".", "..") for part in rel.split("/"))
        or str(pure) != rel
        or rel in (MANIFEST_NAME, MANIFEST_HASH_NAME)
    ):
        raise LibraryIntegrityError(
            f"{where}: file path {rel!r} is not a plain relative path inside the library "
            f"(no '..', no absolute path, not the manifest); {REBUILD}"
        )
    return rel


def check_file(root: Path, rel: str, digest: str, size: int) -> bytes:
    """Return the bytes of a listed file after checking its type, size and sha256 (the
    returned bytes are the very bytes that were hashed)."""
    file = root / rel
    try:
        st = os.lstat(file)
    except FileNotFoundError as exc:
        raise LibraryIntegrityError(f"{file}: listed in the manifest but missing; {REBUILD}") from exc
    if not os.path.isfile(file) or os.path.islink(file):
        raise LibraryIntegrityError(f"{file}: not a regular file (symlink or directory); {REBUILD}")
    for parent in PurePosixPath(rel).parents:
        if str(parent) != "." and (root / parent).is_symlink():
            raise LibraryIntegrityError(f"{file}: {root / parent} is a symlink; {REBUILD}")
    if st.st_size != size:
        raise LibraryIntegrityError(_size_message(file, st.st_size, size))
    data = file.read_bytes()
    if len(data) != size:
        raise LibraryIntegrityError(_size_message(file, len(data), size))
    actual = sha256(data)
    if actual != digest:
        raise LibraryIntegrityError(
            f"{file}: sha256 {actual} does not match {digest} in the manifest; the file was "
            f"modified or damaged after writing; {REBUILD}"
        )
    return data


def _size_message(file: Path, actual: int, expected: int) -> str:
    what = "truncated" if actual < expected else "longer than written"
    return (
        f"{file}: {actual} bytes, expected {expected} ({what}); the file was damaged or "
        f"modified after writing; {REBUILD}"
    )


def stable_zip(members: list[tuple[str, int, bytes]]) -> bytes:
    """A zip of ``(name, compression, data)`` members in the given order, each dated at the zip
    epoch with fixed permissions: bytes that depend on the members alone."""
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as dst:
        for name, compression, data in members:
            info = zipfile.ZipInfo(name, date_time=ZIP_EPOCH)
            info.compress_type = compression
            info.external_attr = 0o644 << 16
            dst.writestr(info, data)
    return out.getvalue()
