"""The one way thor writes files that must never be seen half-written.

- :func:`atomic_write` / :func:`atomic_write_bytes` / :func:`atomic_write_text`: the data
  goes to a uniquely named temporary file next to the target, is flushed and fsynced, then
  ``os.replace``-d over the target and the folder is fsynced.  A reader sees the old file
  or the new one, never a mix; a crash leaves at most a ``.<name>.*.tmp`` file behind.
- :func:`write_new_file` and :func:`fsync_dir` for files inside a staging folder that is
  itself moved into place at the end.
- :class:`StagedOutput` / :func:`recover_output`: folder outputs (libraries, scene folders)
  built in a locked staging sibling and published by a journaled swap that the next open or
  write finishes after a crash (see the notes above :func:`recover_output`).
"""

from __future__ import annotations

import errno
import fcntl
import json
import logging
import os
import re
import secrets
import shutil
import stat
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from thor.errors import SwapJournalError

__all__ = [
    "StagedOutput",
    "atomic_write",
    "atomic_write_bytes",
    "atomic_write_text",
    "fsync_dir",
    "fsync_tree",
    "read_regular_file",
    "recover_output",
    "write_new_file",
]

log = logging.getLogger("thor.io")


def fsync_dir(path: Path) -> None:
    """Make a folder's entries (a rename, a new file) durable."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _new_temp_file(path: Path) -> Path:
    """Create an empty ``.<name>.<random>.tmp`` next to ``path``, as any new file is created:
    mode 0666 less the umask (and the folder's default ACL), not the 0600 of
    :func:`tempfile.mkstemp`, since it becomes ``path`` itself."""
    while True:
        tmp = path.parent / f".{path.name}.{secrets.token_hex(4)}.tmp"
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o666)
        except FileExistsError:
            continue
        os.close(fd)
        return tmp


def atomic_write(path: Path, write: Callable[[Path], object]) -> Path:
    """Call ``write(tmp)`` on a temporary file next to ``path``, then move it into place.

    ``write`` may write the file by name (Pillow, NumPy); it is fsynced afterwards.  The file
    gets the mode a plain ``open(path, "w")`` of a new file would: 0666 less the umask.  On
    any error the temporary file is removed and the error propagates; ``path`` is untouched.
    """
    path = Path(path)
    tmp = _new_temp_file(path)
    try:
        write(tmp)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)
    return path


def atomic_write_bytes(path: Path, data: bytes) -> Path:
    """:func:`atomic_write` of ``data``."""
    return atomic_write(path, lambda tmp: tmp.write_bytes(data) and None)


def atomic_write_text(path: Path, text: str) -> Path:
    """:func:`atomic_write` of ``text`` as UTF-8."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def write_new_file(path: Path, data: bytes) -> None:
    """Create ``path`` (it must not exist) with ``data``, flushed to disk; parents are made."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "xb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())


# --------------------------------------------------------------------------------------------
# staged output folders: build beside the target, publish with a recoverable swap
#
# A folder output (a library, a scene folder) is written into a *staging* sibling
# ``.<name>.tmp-<pid>-<hex>`` and published by renames.  Replacing an existing folder takes
# two renames (target -> ``.<name>.old-<pid>-<hex>``, staging -> target), so a crash between
# them would leave the target missing.  Hence a journal:
#
# 1. the staging folder is complete and fsynced;
# 2. the intent marker ``.<name>.swap`` (JSON: the staging and aside names) is written
#    atomically;
# 3. target -> aside (from here on the swap is *decided*), staging -> target, fsync the parent;
# 4. the aside folder is deleted, then the marker.
#
# :func:`recover_output` -- run by every open and every write of such a folder -- finishes a
# swap whose marker it finds (whatever step it stopped at; every step is idempotent): rolls
# it back if the target was never moved aside, completes it if it was; and deletes staging
# folders of writers that are gone.  It trusts a marker only as far as the writer could have
# written it: a small regular file (never followed through a symlink, never a FIFO or
# device) naming the writer's own staging and aside names beside the target; anything else
# is refused (:class:`~thor.errors.SwapJournalError`) and nothing is touched.  "Gone" is decided by a lock, not by a
# pid: a writer holds an exclusive ``flock`` on its staging folder for as long as it lives
# (the kernel drops it when the process dies, even by SIGKILL; a recycled pid cannot keep a
# dead writer's folder alive, nor can a pid in another PID namespace make a live one look
# dead).  The pid in the name is for people reading ``ls -a``.  Swaps and recovery hold an
# exclusive ``flock`` on the parent folder, so a reader never sees a swap half-done and two
# recoveries never race.

_STAGE_RE = re.compile(r"\.(?P<name>.+)\.(?P<tag>tmp|old)-(?P<pid>[0-9]+)-[0-9a-f]{12}")
_LEGACY_OLD_RE = re.compile(r"\.(?P<name>.+)\.old-[0-9a-f]{12}")  # thor <= 0.1: no pid, no marker

#: Largest swap marker read (bytes); the writer's own is about 100.
MAX_MARKER_BYTES = 4096

_FILE_KINDS = {
    stat.S_IFDIR: "a folder",
    stat.S_IFIFO: "a FIFO",
    stat.S_IFSOCK: "a socket",
    stat.S_IFCHR: "a character device",
    stat.S_IFBLK: "a block device",
    stat.S_IFLNK: "a symbolic link",
}


def read_regular_file(path: Path, limit: int) -> bytes:
    """The bytes of ``path`` if it is a regular file of at most ``limit`` bytes.

    Never follows a symlink at ``path`` itself and never opens a FIFO, socket or device (so
    it cannot block, or read forever): ``lstat`` first, then ``open`` with ``O_NOFOLLOW |
    O_NONBLOCK``, ``fstat`` of what was opened, and at most ``limit + 1`` bytes read.
    Raises ``FileNotFoundError`` if absent, else ``OSError`` whose ``strerror`` says why
    (``ELOOP``: a symlink; ``EINVAL``: not a regular file; ``EFBIG``: over ``limit``).
    """

    def check(st: os.stat_result) -> None:
        kind = stat.S_IFMT(st.st_mode)
        if kind != stat.S_IFREG:
            code = errno.ELOOP if kind == stat.S_IFLNK else errno.EINVAL
            raise OSError(code, f"is {_FILE_KINDS.get(kind, 'not a regular file')}, not a regular file", str(path))
        if st.st_size > limit:
            raise OSError(errno.EFBIG, f"holds {st.st_size} bytes, more than the {limit} allowed", str(path))

    check(os.lstat(path))
    fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
    try:
        check(os.fstat(fd))  # what was opened, not what was looked at
        chunks, left = [], limit + 1
        while left > 0 and (chunk := os.read(fd, left)):
            chunks.append(chunk)
            left -= len(chunk)
    finally:
        os.close(fd)
    data = b"".join(chunks)
    if len(data) > limit:  # grew after the fstat
        raise OSError(errno.EFBIG, f"holds more than the {limit} bytes allowed", str(path))
    return data


def _entry_kind(path: Path) -> str:
    """``"missing"``, ``"dir"`` (a real folder, not a symlink to one), ``"file"`` (a
    regular file) or ``"other"``; never follows a symlink."""
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        return "missing"
    return "dir" if stat.S_ISDIR(mode) else "file" if stat.S_ISREG(mode) else "other"


def _swap_marker(target: Path) -> Path:
    return target.parent / f".{target.name}.swap"


@contextmanager
def _locked(fd_path: Path, *, blocking: bool = True, nofollow: bool = False) -> Iterator[bool]:
    """Hold an exclusive flock on the file or folder ``fd_path``; yields whether it was taken
    (always True when ``blocking``).  ``nofollow``: a symlink at ``fd_path`` is an error."""
    fd = os.open(fd_path, os.O_RDONLY | (os.O_NOFOLLOW | os.O_DIRECTORY if nofollow else 0))
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
        except BlockingIOError:
            yield False
            return
        yield True
    finally:
        os.close(fd)  # closing drops the lock


def _rmtree(path: Path) -> bool:
    """Delete the real folder ``path`` (a symlink or a file is left alone); whether it is gone."""
    if _entry_kind(path) == "dir":
        shutil.rmtree(path, ignore_errors=True)  # never follows symlinks inside
    return not os.path.lexists(path)


def _removed(path: Path, why: str) -> str:
    if _rmtree(path):
        return f"removed {path}, {why}"
    return f"could not remove {path} ({why}) completely; remove it by hand"


def _bad_marker(marker: Path, target: Path, why: str) -> SwapJournalError:
    return SwapJournalError(
        f"{marker}: {why}, so thor's writer of {target.name} did not leave it; nothing was changed -- if no thor "
        f"command is writing {target.name}, remove {marker}"
    )


def _read_marker(target: Path) -> tuple[Path, Path] | None:
    """The (staging, aside) folders a swap marker names, or None without a marker.  Only
    names the writer makes (``.<name>.tmp-<pid>-<hex>``, ``.<name>.old-<pid>-<hex>``, one
    pid) pass; raises :class:`~thor.errors.SwapJournalError` for anything else."""
    marker = _swap_marker(target)
    try:
        data = read_regular_file(marker, MAX_MARKER_BYTES)
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise _bad_marker(marker, target, str(exc.strerror or exc)) from exc
    try:
        doc = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise _bad_marker(marker, target, "it is not the writer's JSON") from exc
    if not isinstance(doc, dict) or not all(isinstance(doc.get(k), str) for k in ("tmp", "old")):
        raise _bad_marker(marker, target, 'it is not a JSON object with the strings "tmp" and "old"')
    pids = set()
    for key in ("tmp", "old"):
        m = _STAGE_RE.fullmatch(doc[key])
        if m is None or m["name"] != target.name or m["tag"] != key:
            shown = json.dumps(doc[key][:60])
            raise _bad_marker(marker, target, f'its "{key}" {shown} is not a .{target.name}.{key}-<pid>-<hex> name')
        pids.add(m["pid"])
    if len(pids) != 1:
        raise _bad_marker(marker, target, "its two names carry different writer pids")
    return target.parent / doc["tmp"], target.parent / doc["old"]


def _finish_swap(target: Path) -> str | None:
    """With the parent locked: finish the swap recorded in ``target``'s marker -- complete it
    once the old folder was moved aside, roll it back before that (the target was never
    touched) -- and say what was done; None when there is no marker.  Only the marker's own
    staging and aside folders are moved or deleted, only real folders, never a symlink;
    raises :class:`~thor.errors.SwapJournalError` (nothing changed) for anything else."""
    names = _read_marker(target)
    if names is None:
        return None
    tmp, old = names
    marker, parent = _swap_marker(target), target.parent
    kinds = {p: _entry_kind(p) for p in (tmp, old)}
    for p, kind in kinds.items():
        if kind not in ("missing", "dir"):
            raise _bad_marker(marker, target, f"{p.name} is not a folder")
    present = _entry_kind(target) != "missing"
    if kinds[tmp] == "dir":
        with _locked(tmp, blocking=False, nofollow=True) as free:
            if not free:
                return f"left the replacement of {target} to its writer, which holds {tmp.name} and is running"
        if present and kinds[old] == "dir":
            raise SwapJournalError(
                f"{target}: an interrupted replacement left both {old.name} and {tmp.name} while {target.name} "
                f"exists again; nothing was changed -- inspect them, keep what you need, and remove {marker}"
            )
        if present:  # killed before the target was moved aside: it is intact, keep it
            what = "rolled back an interrupted replacement of {}; " + _removed(tmp, "its unpublished new folder")
        else:
            os.rename(tmp, target)
            what = f"completed an interrupted replacement of {{}} (moved {tmp.name} into place)"
    elif not present and kinds[old] == "dir":
        os.rename(old, target)  # the new folder is gone: put the old one back
        what = f"rolled back an interrupted replacement of {{}} (restored {old.name})"
    else:
        what = "completed an interrupted replacement of {}"
    fsync_dir(parent)
    if _entry_kind(old) == "dir":
        what += "; " + _removed(old, "the replaced folder")
    marker.unlink(missing_ok=True)
    fsync_dir(parent)
    return what.format(target)


def recover_output(target: str | os.PathLike[str]) -> list[str]:
    """Finish or roll back an interrupted replacement of the folder ``target`` and delete the
    staging folders of dead writers; return one note per action (empty if nothing was left),
    each also logged as a warning.

    Only names the writer makes beside ``target`` are touched (its staging, aside and marker
    names), only real folders and regular files, never through a symlink.  Cheap when there
    is nothing to do (one listing of the parent, no lock, no write), and a no-op where the
    parent cannot be written (a read-only copy is simply read as it is).

    Raises:
        SwapJournalError: a swap marker thor's writer cannot have left (see
            :func:`_finish_swap`); nothing is changed.
    """
    target = Path(target).absolute()
    parent = target.parent
    prefix = f".{target.name}."
    # The swap marker's own atomic-write temporary (``..<name>.swap.<hex>.tmp``): a writer
    # killed while writing the marker, before the swap was decided, leaves it behind.
    marker_tmp = re.compile(re.escape(f".{_swap_marker(target).name}.") + r"[0-9a-f]{8}\.tmp")
    try:
        leftovers = [e for e in os.listdir(parent) if e.startswith((prefix, f".{prefix}"))]
    except OSError:
        return []
    if not leftovers or not os.access(parent, os.W_OK | os.X_OK):
        return []
    notes: list[str] = []
    with _locked(parent):
        done = _finish_swap(target)
        if done:
            notes.append(done)
        journal_left = _entry_kind(_swap_marker(target)) != "missing"
        for entry in sorted(os.listdir(parent)):
            m = _STAGE_RE.fullmatch(entry)
            path = parent / entry
            kind = _entry_kind(path)
            if m and m["name"] == target.name and m["tag"] == "tmp" and kind == "dir":
                try:
                    with _locked(path, blocking=False, nofollow=True) as free:
                        if free:
                            notes.append(_removed(path, f"left by a writer (pid {m['pid']}) that is gone"))
                except FileNotFoundError:
                    pass
            elif m and m["name"] == target.name and m["tag"] == "old" and kind == "dir" and not journal_left:
                # no marker (finished above), so this is a deleted old folder's remains
                notes.append(_removed(path, "the remains of a replaced folder"))
            elif marker_tmp.fullmatch(entry) and kind == "file":
                # markers are written under the parent's lock, which we hold: this one's
                # writer is gone, and the swap it was about to decide never started
                path.unlink(missing_ok=True)
                notes.append(f"removed {path}, a swap marker its writer never finished")
        legacy = [
            parent / e for e in os.listdir(parent) if (m2 := _LEGACY_OLD_RE.fullmatch(e)) and m2["name"] == target.name
        ]
        if _entry_kind(target) == "missing" and len(legacy) == 1 and _entry_kind(legacy[0]) == "dir":
            os.rename(legacy[0], target)  # an older thor died between its two renames
            notes.append(f"restored {target} from {legacy[0].name}, left by an interrupted replacement")
        fsync_dir(parent)
    for note in notes:
        log.warning("%s", note)
    return notes


class StagedOutput:
    """A staging folder beside ``target``, locked while this process lives; see the notes
    above.  Use as a context manager: write into :attr:`path`, call :meth:`publish`; leaving
    the block without publishing deletes the staging folder."""

    def __init__(self, target: str | os.PathLike[str]) -> None:
        self.target = Path(target).absolute()
        self.path: Path | None = None
        self._fd: int | None = None
        self._decided = False

    def __enter__(self) -> StagedOutput:
        recover_output(self.target)
        parent = self.target.parent
        with _locked(parent):  # no recovery can see the folder before it is locked
            while True:
                path = parent / f".{self.target.name}.tmp-{os.getpid()}-{secrets.token_hex(6)}"
                try:
                    path.mkdir()
                except FileExistsError:
                    continue
                break
            self._fd = os.open(path, os.O_RDONLY)
            fcntl.flock(self._fd, fcntl.LOCK_EX)
        self.path = path
        return self

    def __exit__(self, *exc: object) -> None:
        if self.path is not None and not self._decided:
            _rmtree(self.path)
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def publish(self, *, replace: bool, replaceable: Callable[[Path], str | None] | None = None) -> Path:
        """Move the finished staging folder to ``target``.

        ``replace=False``: a plain rename, which fails with ``FileExistsError`` if a non-empty
        folder (or a file) is at the target.  ``replace=True``: an existing target is swapped
        out through the journal and deleted; ``replaceable(target)`` (under the lock) may veto
        it by returning a reason, raised as ``FileExistsError``.  A rename that fails leaves
        the old folder in place (and the error raised); if the process dies after the marker
        is written, the next :func:`recover_output` completes the swap once the old folder was
        moved aside, and rolls it back before that.
        """
        assert self.path is not None, "publish() outside the with block"
        tmp, target, parent = self.path, self.target, self.target.parent
        fsync_tree(tmp)
        with _locked(parent):
            present = target.exists() or target.is_symlink()
            if not (replace and present):
                try:
                    os.rename(tmp, target)  # atomic; fails on a non-empty folder or a file
                except OSError as exc:
                    if exc.errno in (errno.EEXIST, errno.ENOTEMPTY, errno.ENOTDIR, errno.EISDIR):
                        raise FileExistsError(errno.EEXIST, "exists and is not empty", str(target)) from exc
                    raise
                self._decided = True
                fsync_dir(parent)
                return target
            reason = replaceable(target) if replaceable is not None else None
            if reason:
                raise FileExistsError(errno.EEXIST, reason, str(target))
            old = parent / f".{target.name}.old-{os.getpid()}-{secrets.token_hex(6)}"
            marker = _swap_marker(target)
            atomic_write_text(marker, json.dumps({"tmp": tmp.name, "old": old.name, "pid": os.getpid()}))
            self._decided = True  # from here on the staging folder belongs to the journal
            try:
                os.rename(target, old)
                os.rename(tmp, target)
                fsync_dir(parent)
                _rmtree(old)
                marker.unlink()
                fsync_dir(parent)
            except BaseException as exc:
                # Still alive: the caller gets the error, so keep the old folder if the new
                # one is not in place yet, and finish the swap if it is.  Only if that fails
                # too is the journal left for the next open (which then finishes the swap).
                try:
                    if tmp.is_dir():
                        if not (target.exists() or target.is_symlink()) and old.is_dir():
                            os.rename(old, target)
                        marker.unlink(missing_ok=True)
                        fsync_dir(parent)
                        self._decided = False  # the staging folder is ours again: deleted on exit
                    else:
                        _finish_swap(target)
                        log.warning("replacement of %s was interrupted (%s) and has been completed", target, exc)
                        if isinstance(exc, Exception):
                            return target
                except BaseException:
                    log.warning("replacement of %s interrupted; the next open or write finishes it", target)
                raise
        return target


def fsync_tree(root: Path) -> None:
    """fsync every file and folder under ``root`` (before it is renamed into place)."""
    for dirpath, _dirnames, filenames in os.walk(root):
        for name in filenames:
            p = Path(dirpath) / name
            if p.is_symlink():
                continue
            with open(p, "rb") as fh:
                os.fsync(fh.fileno())
        fsync_dir(Path(dirpath))
