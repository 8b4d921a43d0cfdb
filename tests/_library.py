"""The small procedural library that test_recognize, test_openset, test_novelty, test_serve,
test_runtime and test_cluster share:
three classes at 30° views, a 64-unit MLP.  Built once per session
(``conftest.small_library``); tests that change a library copy its folder first.  Also
``box_view``, a synthetic view-normalized box for recognizing without a frame."""

from __future__ import annotations

import numpy as np

from thor.library import LibraryConfig
from thor.library.classifiers import ClassifierConfig
from thor.library.config import TrainsetConfig
from thor.normalize import NormalizedView

CLASSES = ("cracker_box", "soup_can", "bottle")
CONFIG = LibraryConfig(
    trainset=TrainsetConfig(view_step_deg=30.0, polar_min_deg=30.0, polar_max_deg=150.0),
    classifier=ClassifierConfig(hidden_layers=(64,), max_epochs=60, patience=8),
    heldout_fraction=0.0,
    n_jobs=1,
)


def box_view(
    size: tuple[float, float, float] = (0.5, 0.2, 0.15), seed: int = 0, boundary_at: str | None = None
) -> NormalizedView:
    """A camera-facing box surface (scaled units); ``boundary_at`` ``"low"`` / ``"high"``
    flags the points within 2 cm of that end of x as occlusion boundary (``None``: unoccluded)."""
    rng = np.random.default_rng(seed)
    ex, ey, ez = size
    pts = np.column_stack([rng.random(3000) * ex, rng.random(3000) * ey, rng.random(3000) * 1e-3])
    pts[:, 2] += np.where(rng.random(3000) < 0.3, rng.random(3000) * ez, 0)
    boundary = np.zeros(3000, dtype=bool)
    if boundary_at == "low":
        boundary[pts[:, 0] < 0.02] = True
    elif boundary_at == "high":
        boundary[pts[:, 0] > ex - 0.02] = True
    return NormalizedView(
        points=pts,
        transform=np.eye(4),
        camera_position=np.array([ex / 2, ey / 2, -1.0]),
        camera_direction=np.array([0.0, 0.0, 1.0]),
        extents=pts.max(axis=0),
        boundary=boundary,
    )
