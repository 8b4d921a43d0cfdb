"""Depth frame -> instance label image: support plane, height band, grid clustering, size
limits, split-mask merging (:mod:`thor.segment`; measurements: docs/decisions.md).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from thor.camera import CameraIntrinsics
from thor.errors import FrameError, SegmentationError
from thor.segment.merge import (
    FOUR,
    Merge,
    MergeCheck,
    merge_candidates,
    merge_split_masks,
    neighbour_pairs,
    off_support,
    support_hull,
)
from thor.segment.params import SegmentParams
from thor.segment.plane import Plane, fit_plane, height_map

__all__ = ["MAX_SEGMENT_PIXELS", "Merge", "Segmentation", "merge_candidates", "segment_depth"]

#: The largest depth frame :func:`segment_depth` segments (pixels: 4096 x 4096, beyond any
#: depth camera's native resolution); a larger one is refused before any work.  Peak memory
#: is ~25 bytes per pixel (measured: 0.4 GiB above the input at this size).
MAX_SEGMENT_PIXELS = 4096 * 4096


@dataclass(frozen=True, eq=False)
class Segmentation:
    """A segmented frame.

    ``labels`` (H, W) int32, 0 background, instances 1..K; ``plane`` the support plane;
    ``merges`` the split masks that were joined; ``dropped`` how many segments each size or
    support rule removed; ``timings_ms`` per step."""

    labels: NDArray[np.int32] = field(repr=False)
    plane: Plane
    merges: list[Merge] = field(default_factory=list)
    dropped: dict[str, int] = field(default_factory=dict)
    timings_ms: dict[str, float] = field(default_factory=dict)

    @property
    def n_instances(self) -> int:
        """K, the number of instances."""
        return int(self.labels.max()) if self.labels.size else 0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (no image)."""
        return {
            "n_instances": self.n_instances,
            "plane": self.plane.coefficients(),
            "plane_inliers": self.plane.inliers,
            "merges": [{"into": m.into, "parts": list(m.parts), "occluder": m.occluder} for m in self.merges],
            "dropped": dict(self.dropped),
            "timings_ms": dict(self.timings_ms),
        }


def _metres(depth: NDArray[Any], intrinsics: CameraIntrinsics, params: SegmentParams) -> NDArray[np.float32]:
    if depth.ndim != 2:
        raise FrameError(f"depth image must be 2-D (H, W), got shape {depth.shape}")
    if not (np.issubdtype(depth.dtype, np.integer) or np.issubdtype(depth.dtype, np.floating)):
        raise FrameError(f"depth image dtype {depth.dtype} is neither integer nor float")
    if depth.shape != intrinsics.shape:
        raise FrameError(
            f"depth image shape {depth.shape} differs from the intrinsics' (height, width) "
            f"{intrinsics.shape}; pass the intrinsics of this image (CameraIntrinsics.scaled)"
        )
    lo, hi = max(params.depth_range[0], 1e-6), params.depth_range[1]
    if depth.dtype == np.uint16:  # raw sensor depth: one gather through a 64k-entry table
        table = np.arange(65536, dtype=np.float32) * np.float32(params.depth_unit)
        table[~((table >= lo) & (table <= hi))] = np.nan
        out: NDArray[np.float32] = np.take(table, depth)  # take: twice as fast as indexing here
        return out
    z = depth.astype(np.float32)
    z *= np.float32(params.depth_unit)
    with np.errstate(invalid="ignore"):
        z[~((z >= lo) & (z <= hi))] = np.nan  # 0, negative, NaN, out of range: no depth
    return z


def _far_side(z: NDArray[np.float32], fg: NDArray[np.bool_], params: SegmentParams) -> NDArray[np.bool_]:
    """Foreground pixels on the far side of a depth jump to a 4-neighbour: removed before the
    components are labelled, so that surfaces at different depths do not connect."""
    far = np.zeros(z.shape, dtype=bool)
    jr, jm = np.float32(params.jump_rel), np.float32(params.jump_m)
    with np.errstate(invalid="ignore"):
        for axis in (0, 1):
            a = z[:-1, :] if axis == 0 else z[:, :-1]
            b = z[1:, :] if axis == 0 else z[:, 1:]
            diff = b - a
            thr = np.minimum(a, b) * jr + jm
            b_far = diff > thr
            a_far = -diff > thr
            if axis == 0:
                far[1:, :] |= b_far
                far[:-1, :] |= a_far
            else:
                far[:, 1:] |= b_far
                far[:, :-1] |= a_far
    if params.crease_m > 0:  # a concave crease between touching objects: a valley in depth
        k = params.crease_px
        with np.errstate(invalid="ignore"):
            for axis in (0, 1):
                if axis == 0:
                    mid, lo_, hi_ = z[k:-k, :], z[: -2 * k, :], z[2 * k :, :]
                else:
                    mid, lo_, hi_ = z[:, k:-k], z[:, : -2 * k], z[:, 2 * k :]
                valley = (mid - (lo_ + hi_) * np.float32(0.5)) > np.float32(params.crease_m)
                if axis == 0:
                    far[k:-k, :] |= valley
                else:
                    far[:, k:-k] |= valley
    far &= fg
    return far


def _reattach(labels: NDArray[np.int32], z: NDArray[np.float32], far: NDArray[np.bool_], params: SegmentParams) -> None:
    """Give each removed far-side pixel the label of a 4-neighbour on its own surface (depth
    within the jump threshold), in place; one without such a neighbour stays background."""
    h, w = labels.shape
    idx = np.flatnonzero(far)
    flat_l, flat_z = labels.reshape(-1), z.reshape(-1)
    for _ in range(params.crease_px + 1):  # a crease band is up to ~crease_px wide: peel it from both sides
        if idx.size == 0:
            return
        got = _reattach_once(flat_l, flat_z, idx, h, w, params)
        idx = idx[~got]


def _reattach_once(
    flat_l: NDArray[np.int32],
    flat_z: NDArray[np.float32],
    idx: NDArray[np.intp],
    h: int,
    w: int,
    params: SegmentParams,
) -> NDArray[np.bool_]:
    """One pass of :func:`_reattach` over the pixels ``idx``; returns which got a label."""
    zi = flat_z[idx]
    thr = zi * np.float32(params.jump_rel) + np.float32(params.jump_m)
    r, c = idx // w, idx % w
    best = np.zeros(idx.size, dtype=np.int32)
    best_dz = np.full(idx.size, np.inf, dtype=np.float32)
    for dr, dc in ((0, -1), (0, 1), (-1, 0), (1, 0)):
        rr, cc = r + dr, c + dc
        inside = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
        j = np.where(inside, rr * w + cc, 0)
        lab = np.where(inside, flat_l[j], 0)
        with np.errstate(invalid="ignore"):
            dz = np.abs(flat_z[j] - zi)
            better = (lab > 0) & (dz <= thr) & (dz < best_dz)
        best = np.where(better, lab, best)
        best_dz = np.where(better, dz, best_dz)
    flat_l[idx] = best
    got: NDArray[np.bool_] = best > 0
    return got


def _drop_by_size(
    labels: NDArray[np.int32],
    n: int,
    zc: NDArray[np.float32],
    hc: NDArray[np.float32],
    params: SegmentParams,
    dropped: dict[str, int],
) -> NDArray[np.int32]:
    """Segments 1..``n`` of ``labels`` less those under ``min_pixels``, over ``max_pixels``
    and floating (no pixel at most ``max_base_height_m`` above the plane, not occluded by a
    kept segment), relabelled 1..K; counts what each rule removed into ``dropped``."""
    sizes = np.bincount(labels.reshape(-1), minlength=n + 1)
    keep = sizes >= params.min_pixels
    dropped["small"] = int(np.count_nonzero(~keep[1:]))
    if params.max_pixels is not None:
        big = sizes > params.max_pixels
        dropped["large"] = int(np.count_nonzero(big[1:] & keep[1:]))
        keep &= ~big
    keep[0] = False
    if params.max_base_height_m is not None and keep.any():
        with np.errstate(invalid="ignore"):
            low = labels[hc <= np.float32(params.max_base_height_m)]
        rests = np.zeros(n + 1, dtype=bool)
        rests[low] = True
        if (keep & ~rests).any():  # an occluded segment may hide its base behind its occluder: not floating
            pairs = neighbour_pairs(np.where(keep[labels], labels, 0), zc)
            rests[pairs[:, 0]] = True
        floating = keep & ~rests
        dropped["floating"] = int(np.count_nonzero(floating))
        keep &= rests
    lut = np.zeros(n + 1, dtype=np.int32)
    lut[keep] = np.arange(1, int(np.count_nonzero(keep)) + 1, dtype=np.int32)
    return np.take(lut, labels)


def segment_depth(
    depth: NDArray[Any],
    intrinsics: CameraIntrinsics,
    params: SegmentParams | None = None,
    *,
    plane: Plane | None = None,
    accept_merge: MergeCheck | None = None,
) -> Segmentation:
    """Segment a depth frame into tabletop object instances (see :mod:`thor.segment`).

    ``depth`` (H, W) raw (metres = raw x ``params.depth_unit``), the shape of ``intrinsics``.
    ``params``: :class:`SegmentParams` (``None``: the defaults).  ``plane``: the support plane,
    if known (else RANSAC, :func:`~thor.segment.plane.fit_plane`).  ``accept_merge``: a check
    every split-mask merge candidate (:func:`merge_candidates`) must also pass (``None``: the
    geometric rule alone).

    Clustering removes (a) the far pixel of every 4-neighbour pair whose depths differ by more
    than ``jump_m + jump_rel * depth`` (neighbouring pixels are ~1 mm apart laterally at 1 m, so
    their 3-D distance is their depth difference) and (b) concave creases (``crease_m``,
    ``crease_px``).  The removed pixels then rejoin the neighbour on their own surface, so an
    occluded segment touches its occluder and :func:`thor.frames.occlusion_boundary` flags it as
    for given masks.  Faces of touching objects that lie in one plane (two boxes side by side,
    fronts aligned) stay one segment: depth alone cannot tell them apart.  Segments are then
    dropped by size (``min_pixels``, ``max_pixels``), when their lowest point is over
    ``max_base_height_m`` above the plane and nothing nearer occludes them, or when their foot
    is not over the convex hull of the visible plane (``on_support``).

    Raises :class:`~thor.errors.FrameError` for a malformed depth image and
    :class:`~thor.errors.SegmentationError` for a frame over :data:`MAX_SEGMENT_PIXELS`
    (before any work) or when no support plane is found.
    """
    params = SegmentParams() if params is None else params
    timings: dict[str, float] = {}
    t = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal t
        now = time.perf_counter()
        timings[name] = (now - t) * 1e3
        t = now

    depth = np.asarray(depth)
    if depth.size > MAX_SEGMENT_PIXELS:  # before any work: segmenting costs ~25 bytes per pixel
        raise SegmentationError(
            f"depth frame of {depth.shape} = {depth.size} pixels is larger than the {MAX_SEGMENT_PIXELS} "
            "(4096 x 4096) that segmentation works on; downscale the frame (with CameraIntrinsics.scaled) "
            "or pass the labels"
        )
    z = _metres(depth, intrinsics, params)
    lap("depth")
    if plane is None:
        plane = fit_plane(z, intrinsics, params)
    lap("plane")
    heights = height_map(z, intrinsics, plane)
    with np.errstate(invalid="ignore"):
        fg = (heights > np.float32(params.min_height_m)) & (heights < np.float32(params.max_height_m))
    lap("height")
    # Everything below works in the bounding box of the band (plus the crease reach), with the
    # intrinsics shifted to it: objects cover a part of the frame.
    full = np.zeros(z.shape, dtype=np.int32)
    rows, cols = np.flatnonzero(fg.any(axis=1)), np.flatnonzero(fg.any(axis=0))
    dropped = {"small": 0, "large": 0, "floating": 0, "off_support": 0}
    if rows.size == 0:
        lap("cluster")
        return Segmentation(labels=full, plane=plane, dropped=dropped, timings_ms=timings)
    m = params.crease_px + 1
    r0, r1 = max(int(rows[0]) - m, 0), min(int(rows[-1]) + m + 1, z.shape[0])
    c0, c1 = max(int(cols[0]) - m, 0), min(int(cols[-1]) + m + 1, z.shape[1])
    crop = CameraIntrinsics(
        intrinsics.fx, intrinsics.fy, intrinsics.cx - c0, intrinsics.cy - r0, width=c1 - c0, height=r1 - r0
    )
    zc, hc, fgc = z[r0:r1, c0:c1], heights[r0:r1, c0:c1], fg[r0:r1, c0:c1]
    far = _far_side(zc, fgc, params)
    labels = np.zeros(zc.shape, dtype=np.int32)
    n = int(ndimage.label(fgc & ~far, structure=FOUR, output=labels))
    _reattach(labels, zc, far, params)
    lap("cluster")
    labels = _drop_by_size(labels, n, zc, hc, params, dropped)
    if params.on_support is not None and labels.max() > 0:
        hull = support_hull(z, heights, intrinsics, plane, params)
        if hull is not None:
            off = off_support(labels, zc, crop, plane, hull, params.on_support)
            dropped["off_support"] = int(np.count_nonzero(off))
            if off.any():
                lut = np.zeros(off.size + 1, dtype=np.int32)
                lut[1:][~off] = np.arange(1, int(np.count_nonzero(~off)) + 1, dtype=np.int32)
                labels = np.take(lut, labels)
    lap("filter")
    window = (slice(r0, r1), slice(c0, c1))
    labels, merges = merge_split_masks(labels, zc, hc, crop, params, accept_merge, full, window)
    full[window] = labels
    labels = full
    lap("merge")
    return Segmentation(labels=labels, plane=plane, merges=merges, dropped=dropped, timings_ms=timings)
