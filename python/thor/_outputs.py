"""Output paths, checked before any work: :func:`check_output_path`."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from thor.errors import OutputPathError

__all__ = ["check_output_path"]


def check_output_path(
    path: str | os.PathLike[str], what: str, *, kind: str = "dir", parent_must_exist: bool = False
) -> Path:
    """Raise :class:`~thor.errors.OutputPathError` now, before minutes of work, if ``path``
    cannot be written: ``kind`` "dir" (a folder to create or fill) or "file"; the path, if
    present, must be of that kind; the nearest existing ancestor must be a folder in which a
    file can really be created (tried, so read-only mounts and permissions are both seen).
    ``parent_must_exist``: the immediate parent must exist (nothing is created above it)."""
    p = Path(path)
    if p.exists():
        if kind == "dir" and not p.is_dir():
            raise OutputPathError(f"{what} {p}: exists and is not a folder")
        if kind == "file" and p.is_dir():
            raise OutputPathError(f"{what} {p}: is a folder, expected a file name")
    parent = p.absolute().parent
    if parent_must_exist and not parent.is_dir():
        state = "is not a folder" if parent.exists() else "does not exist"
        raise OutputPathError(f"{what} {p}: parent folder {parent} {state}; create it first")
    probe = parent
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise OutputPathError(f"{what} {p}: {probe} is a file, not a folder, so {p} cannot be created")
    try:
        fd, name = tempfile.mkstemp(prefix=".thor-write-check.", dir=probe)
    except OSError as exc:
        raise OutputPathError(f"{what} {p}: cannot write in {probe} ({exc.strerror or exc})") from exc
    os.close(fd)
    os.unlink(name)
    return p
