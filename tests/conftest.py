"""Shared fixtures.  Tests that need the real data under ../shared skip with a reason."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from thor.library import Library

REPO = Path(__file__).resolve().parents[1]
#: Real data for tests (never committed): YCB meshes and real RGB-D frames.
#: Override with THOR_SHARED_DATA=/path/to/shared/data.
SHARED_DATA = Path(os.environ.get("THOR_SHARED_DATA", REPO.parent / "shared" / "data"))


def _require(path: Path, what: str) -> Path:
    if not path.is_dir():
        pytest.skip(
            f"{what} not found at {path}; set THOR_SHARED_DATA to the folder holding "
            "ycb/ and realscenes/ to run this test"
        )
    return path


@pytest.fixture(scope="session")
def ycb_dir() -> Path:
    """Folder of real YCB meshes as flat ``<name>.ply`` files (metres)."""
    return _require(SHARED_DATA / "ycb", "YCB meshes (../shared/data/ycb)")


@pytest.fixture(scope="session")
def realscenes_dir() -> Path:
    """Folder of real RGB-D frames (``ycbv-demo/frameN-{color,depth,labels}.png``)."""
    return _require(SHARED_DATA / "realscenes", "real RGB-D frames (../shared/data/realscenes)")


@pytest.fixture(scope="session")
def small_library(tmp_path_factory: pytest.TempPathFactory) -> Library:
    """The library of ``tests/_library.py``, built once for the session (read-only: copy
    its folder to change it)."""
    from _library import CLASSES, CONFIG
    from thor.library import build_library
    from thor.synthetic.procedural import make_object

    path = tmp_path_factory.mktemp("small_library") / "lib"
    build_library({n: make_object(n) for n in CLASSES}, path, CONFIG, progress=False)
    return Library.load(path)
