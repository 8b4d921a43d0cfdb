"""The one parameter object of :mod:`thor.segment` (units in the docstring, validated)."""

from __future__ import annotations

from dataclasses import dataclass

from thor._validate import as_vector3, check_bool, check_int, check_number
from thor.camera import check_depth_range, check_depth_unit
from thor.errors import InvalidParameterError

__all__ = ["SegmentParams"]


@dataclass(frozen=True)
class SegmentParams:
    """How a depth frame becomes an instance label image (see :mod:`thor.segment`).

    Reading the depth:
        depth_unit: metres per raw depth unit (1e-3 for mm PNGs, ``1 / depth_scale``).
        depth_range: valid depths ``(min, max)``, metres, inclusive.

    Support plane (RANSAC over the back-projected cloud, paper Sec. VI-A4's tabletop setting):
        plane_stride: sample one pixel per ``plane_stride`` x ``plane_stride`` cell, at a place in
            the cell drawn from ``random_state`` (pixels; :func:`~thor.segment.plane.sample_grid`).
        plane_points: at most this many of those points enter RANSAC (points).
        plane_iterations: RANSAC hypotheses (each 3 points).
        plane_threshold_m: inlier distance to a plane (metres).
        plane_min_inliers: fraction of the sampled points the chosen plane must hold (0-1).
        max_camera_height_m: only planes at most this far from the camera are support planes
            (metres; ``None``: any): a tabletop camera is well under 1.2 m above the table, and
            a larger floor further away is not the table.
        up: a camera-frame direction the plane normal must be near (e.g. ``(0, -1, 0)``: the
            camera's "up" for an upright camera); ``None`` takes the largest plane.
        max_tilt_deg: the largest angle between the normal and ``up`` (degrees).
        random_state: seed of the RANSAC sampler (results are deterministic given it).

    Objects (points above the plane, clustered on the image grid):
        min_height_m, max_height_m: the height band above the plane that is object (metres).
        jump_m, jump_rel: two 4-neighbours are one surface unless their depths differ by more
            than ``jump_m + jump_rel * depth`` (metres, and a fraction of the depth).
        crease_m, crease_px: a pixel whose depth is more than ``crease_m`` behind the mean of
            the pixels ``crease_px`` to either side (along a row or a column) lies in a concave
            crease -- where two touching objects meet -- and separates them like a depth jump
            (metres, pixels; ``crease_m`` 0: off).
        max_base_height_m: a segment whose lowest point is higher than this above the plane, and
            that no nearer segment occludes (which could hide its base), does not rest on the
            plane and is dropped (metres; ``None`` keeps every segment).
        on_support: a segment is kept only if at least this fraction of its points stand over
            the convex hull of the plane's visible pixels (plus 2 cm): clutter beyond the table's
            edge is not on the table (0-1; ``None``: no footprint test).
        min_pixels, max_pixels: instance size limits (pixels of the label image); smaller
            segments are dropped, larger ones too (``max_pixels`` ``None``: no upper limit).

    Split masks ("object unity", paper Sec. I and IV-D3):
        merge: merge two segments that are parts of one object cut by a nearer segment (off by
            default; why: docs/decisions.md, "Depth segmentation: creases, merges, speed").
        merge_height_m: their highest points above the plane differ by at most this (metres).
        merge_gap_m: their facing ends are at most this far apart in 3-D (metres); the
            occluder lies between them.
    """

    depth_unit: float = 0.001
    depth_range: tuple[float, float] = (0.26, 2.5)
    plane_stride: int = 4
    plane_points: int = 3000
    plane_iterations: int = 150
    plane_threshold_m: float = 0.01
    plane_min_inliers: float = 0.05
    max_camera_height_m: float | None = 1.2
    up: tuple[float, float, float] | None = None
    max_tilt_deg: float = 45.0
    random_state: int = 0
    min_height_m: float = 0.008
    max_height_m: float = 0.5
    jump_m: float = 0.008
    jump_rel: float = 0.02
    crease_m: float = 0.004
    crease_px: int = 4
    max_base_height_m: float | None = 0.05
    on_support: float | None = 0.5
    min_pixels: int = 150
    max_pixels: int | None = None
    merge: bool = False
    merge_height_m: float = 0.02
    merge_gap_m: float = 0.15

    def __post_init__(self) -> None:
        owner = "SegmentParams"
        object.__setattr__(self, "depth_unit", check_depth_unit(self.depth_unit))
        object.__setattr__(self, "depth_range", check_depth_range(self.depth_range))
        check_int(owner, "plane_stride", self.plane_stride, lo=1, hi=64, what="pixels")
        check_int(owner, "plane_points", self.plane_points, lo=10, hi=1_000_000, what="points")
        check_int(owner, "plane_iterations", self.plane_iterations, lo=1, hi=100_000)
        check_number(owner, "plane_threshold_m", self.plane_threshold_m, lo=0, hi=1, lo_open=True, unit="metres")
        check_number(owner, "plane_min_inliers", self.plane_min_inliers, lo=0, hi=1, lo_open=True, unit="a fraction")
        if self.up is not None:
            up = as_vector3(self.up, "up", owner)
            norm = float(abs(up).max())
            if norm == 0.0:
                raise InvalidParameterError(f"{owner}.up = {self.up!r}: must be a non-zero direction, or None")
            object.__setattr__(self, "up", tuple(float(v) for v in up))
        if self.max_camera_height_m is not None:
            check_number(
                owner,
                "max_camera_height_m",
                self.max_camera_height_m,
                lo=0,
                lo_open=True,
                hi=100,
                unit="metres, or None",
            )
        check_number(owner, "max_tilt_deg", self.max_tilt_deg, lo=0, hi=90, lo_open=True, unit="degrees")
        check_int(owner, "random_state", self.random_state, lo=0, hi=2**63 - 1)
        check_number(owner, "min_height_m", self.min_height_m, lo=0, hi=1, unit="metres")
        check_number(owner, "max_height_m", self.max_height_m, lo=0, hi=10, lo_open=True, unit="metres")
        if self.max_height_m <= self.min_height_m:
            raise InvalidParameterError(
                f"{owner}.max_height_m = {self.max_height_m!r}: must be above min_height_m = {self.min_height_m!r}"
            )
        check_number(owner, "jump_m", self.jump_m, lo=0, hi=1, unit="metres")
        check_number(owner, "jump_rel", self.jump_rel, lo=0, hi=1, unit="a fraction of the depth")
        if self.jump_m == 0 and self.jump_rel == 0:
            raise InvalidParameterError(f"{owner}.jump_m and jump_rel are both 0: every pixel would be its own segment")
        check_number(owner, "crease_m", self.crease_m, lo=0, hi=1, unit="metres; 0: off")
        check_int(owner, "crease_px", self.crease_px, lo=1, hi=64, what="pixels")
        if self.max_base_height_m is not None:
            check_number(owner, "max_base_height_m", self.max_base_height_m, lo=0, hi=10, unit="metres, or None")
        if self.on_support is not None:
            check_number(owner, "on_support", self.on_support, lo=0, hi=1, unit="a fraction, or None")
        check_int(owner, "min_pixels", self.min_pixels, lo=1, what="pixels")
        if self.max_pixels is not None:
            check_int(owner, "max_pixels", self.max_pixels, lo=self.min_pixels, what="pixels, >= min_pixels, or None")
        check_bool(owner, "merge", self.merge)
        check_number(owner, "merge_height_m", self.merge_height_m, lo=0, hi=1, unit="metres")
        check_number(owner, "merge_gap_m", self.merge_gap_m, lo=0, hi=2, unit="metres")
