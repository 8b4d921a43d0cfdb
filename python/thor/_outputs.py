"""Output paths, checked before any work and never on an input: :func:`check_output_path`.

Every command calls it for each path it will write, before it reads or computes anything,
with the files and folders it reads (``inputs``) and its other outputs (``others``).  Paths
are compared as the kernel resolves them (symlinks and ``..`` resolved; files also by device
and inode, so a hard link is seen).  A thor library is found by its manifest wherever it is,
input or not.  The rule and its reasons: docs/decisions.md, "An output never lands on an
input".
"""

from __future__ import annotations

import json
import os
import stat
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from fnmatch import fnmatchcase
from pathlib import Path

from thor._io import read_regular_file
from thor.errors import OutputPathError

__all__ = ["LIBRARY_FORMAT", "LIBRARY_MANIFEST", "check_output_path", "is_library_folder"]

#: A thor library folder holds this file naming :data:`LIBRARY_FORMAT` under "format" (the
#: names of thor.library.format, repeated here so the check needs no scikit-learn; a test
#: keeps them equal).
LIBRARY_MANIFEST = "manifest.json"
LIBRARY_FORMAT = "thor-library"
_MANIFEST_LIMIT = 16 * 2**20  # thor.library.format.manifest.MAX_MANIFEST_BYTES

PathLike = str | os.PathLike[str]


def _resolved(path: PathLike) -> Path:
    return Path(os.path.realpath(path))


def _inside(inner: Path, outer: Path) -> bool:
    """``inner`` is ``outer`` or below it (both resolved)."""
    return inner == outer or outer in inner.parents


def _stat(path: Path) -> os.stat_result | None:
    try:
        return os.stat(path)
    except OSError:
        return None


def _same_file(a: os.stat_result | None, b: os.stat_result | None) -> bool:
    """Two regular files that are one (hard links of each other)."""
    return a is not None and b is not None and stat.S_ISREG(a.st_mode) and (a.st_dev, a.st_ino) == (b.st_dev, b.st_ino)


def is_library_folder(folder: Path) -> bool:
    """Whether ``folder`` holds a thor library's manifest (a regular file, read bounded and
    never through a symlink, so a FIFO or a device named ``manifest.json`` is not one)."""
    try:
        doc = json.loads(read_regular_file(folder / LIBRARY_MANIFEST, _MANIFEST_LIMIT))
    except (OSError, ValueError, RecursionError):
        return False
    return isinstance(doc, dict) and doc.get("format") == LIBRARY_FORMAT


def _resolves(p: Path, real: Path) -> str:
    return "" if Path(os.path.abspath(p)) == real else f" (resolved: {real})"


def _check_inputs(p: Path, real: Path, what: str, inputs: Iterable[PathLike | None]) -> None:
    out_stat = _stat(real)
    for given in inputs:
        if given is None:
            continue
        src = Path(given)
        rs = _resolved(src)
        if rs == real or _same_file(out_stat, _stat(rs)):
            link = "" if rs == real else " (a hard link of it)"
            raise OutputPathError(
                f"{what} {p}: is the command's input {src}{link}{_resolves(p, real)}; writing it would destroy the "
                "input -- choose another path"
            )
        if rs.is_dir() and _inside(real, rs):
            raise OutputPathError(
                f"{what} {p}: lies inside the input folder {src}{_resolves(p, real)}; write it outside the "
                "command's inputs"
            )
        if _inside(rs, real):
            raise OutputPathError(
                f"{what} {p}: holds the input {src}{_resolves(p, real)}; choose a path that holds none of the "
                "command's inputs"
            )


def _check_others(p: Path, real: Path, what: str, others: Mapping[str, PathLike | None]) -> None:
    for name, other in others.items():
        if other is None:
            continue
        ro = _resolved(other)
        if ro == real or _same_file(_stat(ro), _stat(real)):
            raise OutputPathError(f"{what} {p}: is also the {name} ({other}); give each output its own path")
        if _inside(real, ro) or _inside(ro, real):
            raise OutputPathError(
                f"{what} {p}: and the {name} {other} lie one inside the other; give each output its own place"
            )


def _check_own(p: Path, real: Path, what: str, own: Sequence[str]) -> None:
    """A present folder holds only names the command writes (and their hidden temporaries)."""
    if is_library_folder(real):
        raise OutputPathError(f"{what} {p}: is a thor library; give a new or empty folder")
    for entry in sorted(os.listdir(real)):
        hidden = entry.startswith(".")
        if not any(fnmatchcase(entry, pat) or (hidden and fnmatchcase(entry.lstrip("."), f"{pat}.*")) for pat in own):
            raise OutputPathError(
                f"{what} {p}: holds {entry!r}, which this command does not write; give a new or empty folder, or "
                "one an earlier run of this command wrote"
            )


def _check_writable(p: Path, what: str, kind: str, parent_must_exist: bool) -> None:
    parent = p.absolute().parent
    if (parent_must_exist or kind == "file") and not parent.is_dir():
        state = "is not a folder" if parent.exists() else "does not exist"
        raise OutputPathError(f"{what} {p}: parent folder {parent} {state}; create it first")
    probe = parent
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise OutputPathError(
            f"{what} {p}: {probe} is a file, not a folder, so {p} cannot be created; choose another path"
        )
    try:
        fd, name = tempfile.mkstemp(prefix=".thor-write-check.", dir=probe)
    except OSError as exc:
        raise OutputPathError(f"{what} {p}: cannot write in {probe} ({exc.strerror or exc})") from exc
    os.close(fd)
    os.unlink(name)


def check_output_path(
    path: PathLike,
    what: str,
    *,
    kind: str = "dir",
    parent_must_exist: bool = False,
    inputs: Iterable[PathLike | None] = (),
    others: Mapping[str, PathLike | None] | None = None,
    own: Sequence[str] | None = None,
) -> Path:
    """Raise :class:`~thor.errors.OutputPathError` now -- before minutes of work, before any
    input is read -- if ``path`` cannot or must not be written; return ``Path(path)``.

    ``what`` names the output in the one-line message, which also says the fix.  ``kind``:
    "dir" (a folder to create or fill) or "file" (a regular file, written into a folder that
    exists: nothing is created above a file); ``parent_must_exist``: a folder's parent must
    exist too.  ``inputs``: the files and folders the command reads; ``others``: its other
    outputs by name (``None`` entries are skipped in both).  ``own`` (a folder): glob
    patterns of the names the command writes into it; a present folder holding anything else
    is refused (hidden ``.<name>.*`` temporaries of those names count as its own); ``None``:
    the folder's writer decides (a library or scene folder is replaced whole, after its own
    check).

    Refused: a path of the wrong kind; a file that is not a regular file (a device, a FIFO)
    or has more than one hard link; the filesystem root; an input, a hard link of an input
    file, a path inside an input folder, a folder holding an input; another output's path,
    or one inside another; a path inside a thor library (any, found by its manifest); under
    ``own``, a thor library or a folder of other files; a folder where no file can really be
    created (tried, so read-only mounts and permissions are both seen).
    """
    p = Path(path)
    real = _resolved(p)
    st = _stat(real)
    if st is not None:
        if kind == "dir" and not stat.S_ISDIR(st.st_mode):
            raise OutputPathError(f"{what} {p}: exists and is not a folder; give a folder's path")
        if kind == "file" and stat.S_ISDIR(st.st_mode):
            raise OutputPathError(f"{what} {p}: is a folder, expected a file name; give a file's path")
        if kind == "file" and not stat.S_ISREG(st.st_mode):
            raise OutputPathError(f"{what} {p}: is not a regular file (a device or a FIFO); give a file's path")
    if real.parent == real:
        raise OutputPathError(f"{what} {p}: is the filesystem root; give a folder of its own")
    _check_inputs(p, real, what, inputs)
    _check_others(p, real, what, others or {})
    library = next((f for f in real.parents if is_library_folder(f)), None)
    if library is not None:
        raise OutputPathError(
            f"{what} {p}: lies inside the thor library {library}{_resolves(p, real)}, which must hold only its own "
            "files (it would no longer load); write it outside the library"
        )
    if kind == "dir" and own is not None and st is not None:
        _check_own(p, real, what, own)
    if kind == "file" and st is not None and st.st_nlink > 1:
        raise OutputPathError(
            f"{what} {p}: has {st.st_nlink} hard links, so writing it would change the file under its other names "
            "too; remove it first or choose another path"
        )
    _check_writable(p, what, kind, parent_must_exist)
    return p
