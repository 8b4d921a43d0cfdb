"""The swap journal trusts a marker only as far as thor's writer could have written it
(issue 27, part 2): a forged ``.<name>.swap`` -- naming a sibling, the target itself, a path
outside; a FIFO; a symlink to ``/dev/zero``; a huge file -- is refused with a
:class:`~thor.errors.SwapJournalError` naming the marker and the fix, and nothing is touched;
recovery only ever moves or deletes the writer's own staging and aside folders (real
folders, never through a symlink), and says what it did.  Genuine interrupted replacements
are still finished (more of them in test_hostile_state.py).
"""

from __future__ import annotations

import fnmatch
import json
import logging
import os
import shutil
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any
from unittest import mock

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from _trees import tree_digest
from thor._io import MAX_MARKER_BYTES, StagedOutput, read_regular_file, recover_output
from thor.cli import main
from thor.errors import SwapJournalError
from thor.library import Library

TMP = ".lib.tmp-7-0123456789ab"  # names the writer of "lib" makes (pid 7)
OLD = ".lib.old-7-0123456789ab"


@contextmanager
def _confined(root: Path) -> Iterator[None]:
    """Make every rename, unlink and rmtree outside ``root`` an AssertionError instead of
    done: a regression in recovery (or a mutation of it) fails these tests without deleting
    anything of the machine's (a forged name like "/" or "/tmp" is the point of them)."""
    top = os.path.realpath(root) + os.sep
    real = {"rmtree": shutil.rmtree, "rename": os.rename, "unlink": os.unlink}

    def check(path: Any) -> None:
        p = os.path.abspath(os.fspath(path))
        where = os.path.join(os.path.realpath(os.path.dirname(p)), os.path.basename(p))  # the entry, not followed
        if not where.startswith(top):
            raise AssertionError(f"recovery touched {path}, outside the test's folder {root}")

    def rmtree(path: Any, *args: Any, **kwargs: Any) -> None:
        check(path)
        real["rmtree"](path, *args, **kwargs)

    def rename(src: Any, dst: Any, **kwargs: Any) -> None:
        if "src_dir_fd" not in kwargs:
            check(src)
            check(dst)
        real["rename"](src, dst, **kwargs)

    def unlink(path: Any, **kwargs: Any) -> None:
        if kwargs.get("dir_fd") is None:  # shutil.rmtree's own, below a checked top
            check(path)
        real["unlink"](path, **kwargs)

    with (
        mock.patch.object(shutil, "rmtree", rmtree),
        mock.patch.object(os, "rename", rename),
        mock.patch.object(os, "unlink", unlink),
    ):
        yield


def _recover(target: Path) -> list[str]:
    with _confined(target.parent.parent):
        return recover_output(target)


def _folder(path: Path, content: str) -> Path:
    path.mkdir()
    (path / "data.txt").write_text(content)
    return path


def _layout(parent: Path) -> None:
    """A target ``lib``, a sibling ``precious`` and a folder ``outside`` beside the parent."""
    parent.mkdir(exist_ok=True)
    _folder(parent / "lib", "the library")
    _folder(parent / "precious", "not thor's")
    if not (parent.parent / "outside").exists():
        _folder(parent.parent / "outside", "far away")


def _marker(parent: Path, doc: object) -> Path:
    marker = parent / ".lib.swap"
    marker.write_text(json.dumps(doc))
    return marker


def _refused(parent: Path, match: str) -> SwapJournalError:
    before = tree_digest(parent.parent)
    with pytest.raises(SwapJournalError, match=match) as info:
        _recover(parent / "lib")
    assert tree_digest(parent.parent) == before  # nothing was changed
    message = str(info.value)
    assert "\n" not in message and str(parent / ".lib.swap") in message and "remove" in message
    return info.value


# ------------------------------------------------------------------------ forged markers
@pytest.mark.parametrize(
    "doc",
    [
        {"tmp": "nope", "old": "precious"},  # the case: a sibling
        {"tmp": "precious", "old": "nope"},
        {"tmp": "lib", "old": "lib"},  # the library itself
        {"tmp": TMP, "old": "lib"},
        {"tmp": "lib", "old": OLD},
        {"tmp": "../outside", "old": "../outside"},
        {"tmp": str(Path("/tmp")), "old": OLD},
        {"tmp": f"{TMP}/../precious", "old": OLD},
        {"tmp": ".precious.tmp-7-0123456789ab", "old": ".precious.old-7-0123456789ab"},  # another target's
        {"tmp": ".lib.old-7-0123456789ab", "old": ".lib.tmp-7-0123456789ab"},  # swapped roles
        {"tmp": TMP, "old": ".lib.old-8-0123456789ab"},  # two writers
        {"tmp": TMP},
        {"tmp": 1, "old": OLD},
        ["tmp", "old"],
    ],
)
def test_a_marker_naming_what_the_writer_does_not_make_is_refused(tmp_path: Path, doc: object) -> None:
    parent = tmp_path / "p"
    _layout(parent)
    _folder(parent / TMP, "new")  # even with a real staging folder next to it
    _marker(parent, doc)
    _refused(parent, "did not leave it; nothing was changed")


def test_a_fifo_marker_is_refused_at_once(tmp_path: Path) -> None:
    parent = tmp_path / "p"
    _layout(parent)
    os.mkfifo(parent / ".lib.swap")
    t = time.perf_counter()
    _refused(parent, "is a FIFO, not a regular file")
    assert time.perf_counter() - t < 5  # used to block forever


@pytest.mark.parametrize("device", ["/dev/zero", "/dev/urandom"])
def test_a_marker_symlinked_to_a_device_is_refused_unread(tmp_path: Path, device: str) -> None:
    parent = tmp_path / "p"
    _layout(parent)
    (parent / ".lib.swap").symlink_to(device)
    _refused(parent, "is a symbolic link")  # used to read 2.4 GB and die of MemoryError


def test_a_marker_symlinked_to_a_genuine_looking_one_is_refused(tmp_path: Path) -> None:
    parent = tmp_path / "p"
    _layout(parent)
    _folder(parent / OLD, "old")
    elsewhere = tmp_path / "elsewhere.json"
    elsewhere.write_text(json.dumps({"tmp": TMP, "old": OLD, "pid": 7}))
    (parent / ".lib.swap").symlink_to(elsewhere)
    _refused(parent, "symbolic link")


@pytest.mark.parametrize("size", [MAX_MARKER_BYTES + 1, 10 * MAX_MARKER_BYTES, 2**31])
def test_a_huge_marker_is_refused_unread(tmp_path: Path, size: int) -> None:
    parent = tmp_path / "p"
    _layout(parent)
    with open(parent / ".lib.swap", "wb") as fh:  # sparse: 2 GiB cost no disk
        fh.write(json.dumps({"tmp": TMP, "old": OLD}).encode())
        fh.truncate(size)
    _refused(parent, f"more than the {MAX_MARKER_BYTES}")


def test_a_marker_that_is_a_folder_or_not_json_is_refused(tmp_path: Path) -> None:
    parent = tmp_path / "p"
    _layout(parent)
    (parent / ".lib.swap").mkdir()
    _refused(parent, "is a folder")
    (parent / ".lib.swap").rmdir()
    (parent / ".lib.swap").write_bytes(b"\xff\xfe{not json")
    _refused(parent, "not the writer's JSON")


@pytest.mark.parametrize("which", [TMP, OLD])
def test_named_folders_that_are_symlinks_or_files_are_refused(tmp_path: Path, which: str) -> None:
    parent = tmp_path / "p"
    _layout(parent)
    (parent / which).symlink_to(parent / "precious")
    _marker(parent, {"tmp": TMP, "old": OLD, "pid": 7})
    _refused(parent, f"{which} is not a folder")
    (parent / which).unlink()
    (parent / which).write_text("a file")
    _refused(parent, f"{which} is not a folder")


def test_writer_names_that_are_symlinks_are_never_followed(tmp_path: Path) -> None:
    """Without a marker, recovery deletes dead writers' folders; a symlink of such a name
    (to a folder of someone else's) is not one, and neither is a marker temporary of another
    shape than the writer's."""
    parent = tmp_path / "p"
    _layout(parent)
    for name in (TMP, OLD, ".lib.old-0123456789ab"):  # staging, aside, thor <= 0.1's aside
        (parent / name).symlink_to(parent / "precious")
    (parent / "..lib.swap.k1ll3d.tmp").write_text("{")  # not _new_temp_file's 8 hex digits
    os.mkfifo(parent / "..lib.swap.0badf00d.tmp")
    shutil.rmtree(parent / "lib")  # even with the target missing (legacy restore)
    before = tree_digest(tmp_path)
    assert _recover(parent / "lib") == []
    assert tree_digest(tmp_path) == before


def test_a_marker_naming_a_live_writers_staging_folder_leaves_it(tmp_path: Path) -> None:
    parent = tmp_path / "p"
    _layout(parent)
    with StagedOutput(parent / "lib") as staged:
        assert staged.path is not None
        (staged.path / "half").write_text("written")
        pid, token = staged.path.name.split("-")[1:]
        _marker(parent, {"tmp": staged.path.name, "old": f".lib.old-{pid}-{token}"})
        before = tree_digest(tmp_path)
        (note,) = _recover(parent / "lib")
        assert "its writer" in note and "is running" in note
        assert tree_digest(tmp_path) == before  # neither published nor deleted
        (parent / ".lib.swap").unlink()


# ------------------------------------------------------------------------ genuine recovery
@pytest.mark.parametrize(
    ("aside", "staged", "note", "content"),
    [
        (False, True, "rolled back * removed */.lib.tmp-7-*", "the library"),  # killed before the first rename
        (True, True, "completed * (moved .lib.tmp-7-* into place); removed */.lib.old-7-*", "new"),  # between them
        (False, False, "completed *; removed */.lib.old-7-*, the replaced folder", "the library"),  # after them
        (True, False, "rolled back * (restored .lib.old-7-*)", "the library"),  # the new folder gone
    ],
)
def test_a_genuine_interrupted_replacement_is_finished_and_said(
    tmp_path: Path, aside: bool, staged: bool, note: str, content: str
) -> None:
    parent = tmp_path / "p"
    _layout(parent)
    if aside:  # the first rename was done: the target is the aside folder
        os.rename(parent / "lib", parent / OLD)
    elif not staged:  # both renames were done: the aside folder is left
        _folder(parent / OLD, "old")
    if staged:
        _folder(parent / TMP, "new")
    _marker(parent, {"tmp": TMP, "old": OLD, "pid": 7})
    (said,) = _recover(parent / "lib")
    assert fnmatch.fnmatchcase(said, note), said
    assert (parent / "lib" / "data.txt").read_text() == content
    assert sorted(os.listdir(parent)) == ["lib", "precious"]


def test_the_cli_says_what_recovery_did_and_refuses_a_forged_marker(
    small_library: Library, tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    lib = tmp_path / "lib"
    shutil.copytree(small_library.path, lib)
    _folder(tmp_path / "precious", "not thor's")
    _marker(tmp_path, {"tmp": "nope", "old": "precious"})
    with pytest.raises(SystemExit) as exc:
        main(["inspect", str(lib)])
    err = capsys.readouterr().err
    assert exc.value.code == 1 and err.count("\n") == 1, err
    assert str(tmp_path / ".lib.swap") in err and "remove" in err and "Traceback" not in err
    assert (tmp_path / "precious" / "data.txt").read_text() == "not thor's"
    # a genuine leftover: a replacement killed between its renames
    os.rename(lib, tmp_path / OLD)
    shutil.copytree(tmp_path / OLD, tmp_path / TMP)
    _marker(tmp_path, {"tmp": TMP, "old": OLD, "pid": 7})
    with caplog.at_level(logging.WARNING, logger="thor.io"):
        assert main(["inspect", str(lib), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["classes"] == list(small_library.classes_)
    assert any(r.getMessage().startswith(f"completed an interrupted replacement of {lib}") for r in caplog.records)
    assert sorted(os.listdir(tmp_path)) == ["lib", "precious"]


# ------------------------------------------------------------------------ the reader
def test_read_regular_file(tmp_path: Path) -> None:
    f = tmp_path / "f"
    f.write_bytes(b"x" * 10)
    assert read_regular_file(f, 10) == b"x" * 10
    with pytest.raises(OSError, match="more than the 9"):
        read_regular_file(f, 9)
    with pytest.raises(FileNotFoundError):
        read_regular_file(tmp_path / "none", 10)
    (tmp_path / "link").symlink_to(f)
    with pytest.raises(OSError, match="symbolic link"):
        read_regular_file(tmp_path / "link", 10)
    with pytest.raises(OSError, match="a character device"):
        read_regular_file(Path("/dev/null"), 10)


# ------------------------------------------------------------------------ fuzz
_NAMES = st.one_of(
    st.sampled_from(
        [
            "lib",
            "precious",
            TMP,
            OLD,
            ".lib.old-8-0123456789ab",
            ".lib.old-0123456789ab",
            "../outside",
            "/",
            "/tmp",
            "lib/data.txt",
            ".lib.swap",
            "",
            ".",
            "..",
            ".precious.tmp-7-0123456789ab",
        ]
    ),
    st.text(max_size=24),
)
_JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=10),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner, max_size=3),
    max_leaves=6,
)
_MARKERS = st.one_of(
    st.builds(lambda pid: json.dumps({"tmp": TMP, "old": OLD, "pid": pid}).encode(), _JSON),  # the writer's
    st.binary(max_size=200),
    st.fixed_dictionaries({"tmp": _NAMES, "old": _NAMES}, optional={"pid": _JSON}).map(
        lambda d: json.dumps(d).encode()
    ),
    st.dictionaries(st.text(max_size=6), _JSON, max_size=4).map(lambda d: json.dumps(d).encode()),
)


def _writer_name(rel: str) -> bool:
    """Whether the top entry of ``rel`` (a path under the parent) is a name the writer of
    ``lib`` makes -- the only entries recovery may move or delete."""
    top = rel.split(os.sep)[0]
    return top == ".lib.swap" or top.startswith((".lib.tmp-", ".lib.old-", "..lib.swap."))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    content=_MARKERS,
    present=st.sets(st.sampled_from(["lib", TMP, OLD, ".lib.old-8-0123456789ab", ".lib.old-0123456789ab"])),
)
def test_fuzz_a_marker_never_removes_what_the_writer_did_not_make(content: bytes, present: set[str]) -> None:
    with tempfile.TemporaryDirectory() as root:
        parent = Path(root) / "p"
        _layout(parent)
        if "lib" not in present:
            shutil.rmtree(parent / "lib")
        for name in present - {"lib"}:
            _folder(parent / name, name)
        (parent / ".lib.swap").write_bytes(content)
        before = tree_digest(Path(root))
        try:
            notes = _recover(parent / "lib")
        except SwapJournalError as exc:
            event("refused")
            assert "\n" not in str(exc) and str(parent / ".lib.swap") in str(exc) and "remove" in str(exc)
            assert tree_digest(Path(root)) == before  # refused: nothing changed
            return
        event("recovered")
        after = tree_digest(Path(root))
        kept = {rel: v for rel, v in before.items() if not rel.startswith("p" + os.sep) or not _writer_name(rel[2:])}
        lost = {rel for rel, v in kept.items() if after.get(rel) != v}
        assert not lost, (content, present, notes, lost)
        assert notes and not (parent / ".lib.swap").exists()  # a genuine marker is finished and said so
        if present & {"lib", TMP, OLD, ".lib.old-0123456789ab"}:
            assert (parent / "lib" / "data.txt").is_file()  # a target that was there, or could be, is there
