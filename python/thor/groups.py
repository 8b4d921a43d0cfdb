"""The three view groups (front/side/top) and how views map to them (paper Sec. IV-C1).

The three main orthographic views look along the object frame's x, y and z axes.  The one
whose projection has the largest bounding-box area (product of the other two axis-aligned
extents) is *front*, the smallest *top*, the other *side*.  A view belongs to the group of
the main axis nearest to its viewing direction (angle to the axis, either sign) and also to
every group whose axis is at most ``overlap`` (10°) farther than the nearest -- the
reference's 10° overlap bands.

Training (:mod:`thor.synthetic.views`, which re-exports these names) and recognition
(:mod:`thor.recognize`, :mod:`thor.library`) share this module; it imports only NumPy.
"""

from __future__ import annotations

import math
from typing import Protocol, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["GROUPS", "HasExtents", "main_view_axes", "view_groups"]

#: Group names, in the order front, side, top.
GROUPS: tuple[str, str, str] = ("front", "side", "top")


class HasExtents(Protocol):
    """Anything with axis-aligned bounding-box ``extents`` (3,), e.g. a ``trimesh.Trimesh``."""

    @property
    def extents(self) -> ArrayLike: ...


def main_view_axes(mesh: HasExtents) -> dict[str, int]:
    """Group name -> object-frame axis (0 = x, 1 = y, 2 = z) of that main orthographic view.

    The projection along axis k has bounding-box area ``prod(extents) / extents[k]``;
    largest -> front, smallest -> top (ties broken by axis order x, y, z).
    """
    ext = np.asarray(mesh.extents, dtype=np.float64)
    areas = np.array([ext[1] * ext[2], ext[0] * ext[2], ext[0] * ext[1]])
    order = np.argsort(-areas, kind="stable")
    return {GROUPS[i]: int(order[i]) for i in range(3)}


def view_groups(
    directions: NDArray[np.float64], axes: dict[str, int], overlap: float = math.radians(10.0)
) -> list[frozenset[str]]:
    """Groups of each view from its viewing direction (n, 3) in the object frame.

    A view joins the group of the nearest main axis (angle to ±axis) and every group whose
    axis is within ``overlap`` radians of that nearest angle.
    """
    d = np.asarray(directions, dtype=np.float64)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    ang = np.arccos(np.clip(np.abs(d), 0.0, 1.0))  # (n, 3): angle to x, y, z axes
    nearest = ang.min(axis=1, keepdims=True)
    member = ang <= nearest + overlap + 1e-9
    names: list[str | None] = [None, None, None]
    for g, k in axes.items():
        names[k] = g
    groups = [frozenset(names[k] for k in range(3) if row[k]) for row in member]
    # axes (from main_view_axes) maps the three groups onto 0, 1, 2: no None is left in names.
    return cast("list[frozenset[str]]", groups)
