"""Files written through thor._io get the mode any new file gets, 0666 less the umask
(not the 0600 of tempfile.mkstemp), whichever helper writes them."""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from pathlib import Path

import pytest
from PIL import Image

from thor._io import atomic_write, atomic_write_bytes, atomic_write_text, write_new_file
from thor.camera import CameraIntrinsics


@pytest.fixture(params=[0o022, 0o077, 0o002], ids=lambda m: f"umask-{m:03o}")
def umask(request: pytest.FixtureRequest) -> Iterator[int]:
    old = os.umask(request.param)
    try:
        yield request.param
    finally:
        os.umask(old)


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_atomic_helpers_honour_the_umask(tmp_path: Path, umask: int) -> None:
    want = 0o666 & ~umask
    written = [
        atomic_write_bytes(tmp_path / "a.bin", b"x"),
        atomic_write_text(tmp_path / "b.txt", "y"),
        atomic_write(tmp_path / "c.png", lambda tmp: Image.new("L", (4, 3)).save(tmp, format="PNG")),  # by name
        CameraIntrinsics(fx=500, fy=500, cx=320, cy=240, width=640, height=480).save(tmp_path / "cam.json"),
    ]
    write_new_file(tmp_path / "new" / "d.bin", b"z")
    written.append(tmp_path / "new" / "d.bin")
    assert {p.name: _mode(p) for p in written} == {p.name: want for p in written}
    # replacing a file gives the new one the same mode, whatever the old one had
    (tmp_path / "e.txt").write_text("old")
    os.chmod(tmp_path / "e.txt", 0o600)
    assert _mode(atomic_write_text(tmp_path / "e.txt", "new")) == want
    assert not list(tmp_path.glob(".*.tmp"))  # no temporary left behind
