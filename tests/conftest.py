"""Shared fixtures.  Tests that need the real data under ../shared skip with a reason."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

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
