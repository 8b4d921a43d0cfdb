"""Depth frame -> instance label image: support plane, height band, grid clustering, size
limits, split-mask merging.  The decisions and their measurements are in :mod:`thor.segment`."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage
from scipy.spatial import ConvexHull, QhullError

from thor.camera import CameraIntrinsics
from thor.errors import FrameError
from thor.segment.params import SegmentParams
from thor.segment.plane import Plane, fit_plane, height_map

__all__ = ["Merge", "Segmentation", "merge_candidates", "segment_depth"]

#: 4-connectivity, as the occlusion boundary of :mod:`thor.frames` (paper Sec. IV-D3).
_FOUR = ndimage.generate_binary_structure(2, 1)


@dataclass(frozen=True)
class Merge:
    """Segments ``parts`` (ids before merging) that became instance ``into`` (id after
    relabelling), with the nearer segment ``occluder`` (id before merging) that cut them."""

    into: int
    parts: tuple[int, ...]
    occluder: int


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


def _neighbour_pairs(labels: NDArray[np.int32], z: NDArray[np.float32]) -> NDArray[np.int64]:
    """(m, 2) distinct (far, near) label pairs of 4-neighbouring pixels of two instances where
    the near one's depth is smaller: the segments each segment is occluded by."""
    out = []
    for axis in (0, 1):
        la = labels[:-1, :] if axis == 0 else labels[:, :-1]
        lb = labels[1:, :] if axis == 0 else labels[:, 1:]
        za = z[:-1, :] if axis == 0 else z[:, :-1]
        zb = z[1:, :] if axis == 0 else z[:, 1:]
        sel = (la != lb) & (la > 0) & (lb > 0)
        la, lb, za, zb = la[sel], lb[sel], za[sel], zb[sel]
        with np.errstate(invalid="ignore"):
            a_far = za > zb
            b_far = zb > za
        out.append(np.stack([la[a_far], lb[a_far]], axis=1))
        out.append(np.stack([lb[b_far], la[b_far]], axis=1))
    pairs = np.concatenate(out).astype(np.int64)
    return np.unique(pairs, axis=0) if pairs.size else pairs.reshape(0, 2)


def _points(
    pix: NDArray[np.intp], z: NDArray[np.float32], intrinsics: CameraIntrinsics, limit: int = 400
) -> NDArray[np.float64]:
    if pix.size > limit:
        pix = pix[np.linspace(0, pix.size - 1, limit).astype(np.intp)]
    w = intrinsics.width
    r, c = pix // w, pix % w
    zz = z.reshape(-1)[pix].astype(np.float64)
    return np.stack([(c - intrinsics.cx) / intrinsics.fx * zz, (r - intrinsics.cy) / intrinsics.fy * zz, zz], axis=1)


def _plane_basis(plane: Plane) -> NDArray[np.float64]:
    """(2, 3) orthonormal in-plane axes (deterministic from the normal)."""
    n = np.asarray(plane.normal)
    helper = np.eye(3)[int(np.argmin(np.abs(n)))]
    u = np.cross(n, helper)
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(n, u)])


def _support_hull(
    z: NDArray[np.float32], heights: NDArray[np.float32], intrinsics: CameraIntrinsics, plane: Plane, s: int, thr: float
) -> NDArray[np.float64] | None:
    """The (k, 3) half-plane equations (``a . x + b <= 0`` inside) of the convex hull of the
    plane's visible pixels in plane coordinates (:func:`_plane_basis`), or ``None`` if degenerate."""
    with np.errstate(invalid="ignore"):
        on = np.abs(heights[::s, ::s]) < np.float32(thr)
    rows, cols = np.nonzero(on)
    pix = (rows * s) * intrinsics.width + cols * s
    if pix.size < 3:
        return None
    try:
        hull = ConvexHull(_points(pix, z, intrinsics, limit=4000) @ _plane_basis(plane).T)
    except QhullError:  # a degenerate (collinear) visible plane: no footprint to test against
        return None
    eq: NDArray[np.float64] = hull.equations
    return eq


def _segment_pixels(labels: NDArray[np.int32], box: Any, i: int) -> NDArray[np.intp]:
    """Flat pixel indices of segment ``i`` inside its ``find_objects`` box."""
    rr, cc = np.nonzero(labels[box] == i)
    out: NDArray[np.intp] = (rr + box[0].start) * labels.shape[1] + (cc + box[1].start)
    return out


def _off_support(
    labels: NDArray[np.int32],
    z: NDArray[np.float32],
    intrinsics: CameraIntrinsics,
    plane: Plane,
    hull: NDArray[np.float64],
    fraction: float,
) -> NDArray[np.bool_]:
    """For each segment 1..K: True if under ``fraction`` of its points have their foot (the
    point dropped onto the plane) inside ``hull`` (plus 2 cm)."""
    basis = _plane_basis(plane)
    margin = 0.02  # metres: a segment's foot may overhang the visible table edge a little
    boxes = ndimage.find_objects(labels)
    off = np.zeros(len(boxes), dtype=bool)
    for k, box in enumerate(boxes):
        foot = _points(_segment_pixels(labels, box, k + 1), z, intrinsics, limit=200) @ basis.T
        inside = (foot @ hull[:, :2].T + hull[:, 2] <= margin).all(axis=1)
        off[k] = float(inside.mean()) < fraction
    return off


def merge_candidates(
    labels: NDArray[np.int32],
    z: NDArray[np.float32],
    heights: NDArray[np.float32],
    intrinsics: CameraIntrinsics,
    params: SegmentParams,
) -> list[tuple[int, int, int]]:
    """Pairs ``(a, b, occluder)`` of segments that may be one object cut by a nearer segment
    (the paper's "object unity"): both are occluded by ``occluder`` (a 4-neighbour of each that
    is nearer), they do not touch each other, their highest points above the plane are within
    ``merge_height_m``, their pixels facing the occluder come within ``merge_gap_m`` of each
    other in 3-D, and the midpoint of those closest points projects onto the occluder (it lies
    between them).  Sorted by gap, nearest first."""
    pairs = _neighbour_pairs(labels, z)
    if pairs.shape[0] < 2:
        return []
    touching = {(int(a), int(b)) for a, b in pairs} | {(int(b), int(a)) for a, b in pairs}
    by_occluder: dict[int, list[int]] = {}
    for far, near in pairs:
        by_occluder.setdefault(int(near), []).append(int(far))
    by_occluder = {o: p for o, p in by_occluder.items() if len(p) >= 2}
    if not by_occluder:
        return []
    boxes = ndimage.find_objects(labels)
    tops: dict[int, float] = {}
    for i in {i for p in by_occluder.values() for i in p}:
        hv = heights.reshape(-1)[_segment_pixels(labels, boxes[i - 1], i)]
        tops[i] = float(np.nanmax(hv)) if np.isfinite(hv).any() else -np.inf
    h, w = labels.shape
    out: list[tuple[float, int, int, int]] = []
    for occ, parts in sorted(by_occluder.items()):
        # The occluder's 4-neighbourhood (in its box grown by one): where its occluded neighbours face it.
        b = boxes[occ - 1]
        r0, r1 = max(b[0].start - 1, 0), min(b[0].stop + 1, h)
        c0, c1 = max(b[1].start - 1, 0), min(b[1].stop + 1, w)
        sub = labels[r0:r1, c0:c1]
        ring = ndimage.binary_dilation(sub == occ, _FOUR) & (sub != occ)

        def facing(
            i: int, sub: NDArray[np.int32] = sub, ring: NDArray[np.bool_] = ring, r0: int = r0, c0: int = c0
        ) -> NDArray[np.float64]:
            rr, cc = np.nonzero(ring & (sub == i))
            return _points((rr + r0) * w + (cc + c0), z, intrinsics)

        for i, a in enumerate(parts):
            for b_ in parts[i + 1 :]:
                if (a, b_) in touching or abs(tops[a] - tops[b_]) > params.merge_height_m:
                    continue
                pa, pb = facing(a), facing(b_)
                if pa.shape[0] == 0 or pb.shape[0] == 0:
                    continue
                d2 = ((pa[:, None, :] - pb[None, :, :]) ** 2).sum(axis=2)
                ia, ib = np.unravel_index(int(np.argmin(d2)), d2.shape)
                gap = float(np.sqrt(d2[ia, ib]))
                # The occluder must lie between the two parts: the midpoint of their closest
                # facing points projects onto it (two objects side by side behind it do not).
                mid = (pa[ia] + pb[ib]) / 2
                u = int(round(intrinsics.fx * mid[0] / mid[2] + intrinsics.cx))
                v = int(round(intrinsics.fy * mid[1] / mid[2] + intrinsics.cy))
                between = 0 <= v < h and 0 <= u < w and int(labels[v, u]) == occ
                if gap <= params.merge_gap_m and between:
                    out.append((gap, a, b_, occ))
    out.sort()
    return [(a, b, occ) for _, a, b, occ in out]


#: ``accept(labels, a, b)``: whether segments ``a`` and ``b`` of ``labels`` are one object
#: (e.g. recognition of their union is more confident than of either part).
MergeCheck = Callable[[NDArray[np.int32], int, int], bool]


def _apply_merges(
    labels: NDArray[np.int32],
    candidates: Sequence[tuple[int, int, int]],
    accept: MergeCheck | None,
) -> list[tuple[tuple[int, ...], int]]:
    """Union the accepted candidate pairs (in order) in place; returns (parts, occluder) per group."""
    parent = {i: i for c in candidates for i in c[:2]}

    def root(i: int) -> int:
        while parent[i] != i:
            i = parent[i]
        return i

    occluder_of: dict[int, int] = {}
    for a, b, occ in candidates:
        ra, rb = root(a), root(b)
        if ra == rb:
            continue
        if accept is not None and not accept(labels, ra, rb):
            continue
        keep, gone = min(ra, rb), max(ra, rb)
        labels[labels == gone] = keep
        parent[gone] = keep
        occluder_of[keep] = occ
    groups: dict[int, list[int]] = {}
    for i in parent:
        groups.setdefault(root(i), []).append(i)
    return [(tuple(sorted(g)), occluder_of[r]) for r, g in sorted(groups.items()) if len(g) > 1]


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
            pairs = _neighbour_pairs(np.where(keep[labels], labels, 0), zc)
            rests[pairs[:, 0]] = True
        floating = keep & ~rests
        dropped["floating"] = int(np.count_nonzero(floating))
        keep &= rests
    lut = np.zeros(n + 1, dtype=np.int32)
    lut[keep] = np.arange(1, int(np.count_nonzero(keep)) + 1, dtype=np.int32)
    return np.take(lut, labels)


def _merge_split_masks(
    labels: NDArray[np.int32],
    zc: NDArray[np.float32],
    hc: NDArray[np.float32],
    crop: CameraIntrinsics,
    params: SegmentParams,
    accept_merge: MergeCheck | None,
    full: NDArray[np.int32],
    window: tuple[slice, slice],
) -> tuple[NDArray[np.int32], list[Merge]]:
    """Join the split masks of ``labels`` (the crop at ``window`` of the frame ``full``) that
    :func:`merge_candidates` finds and ``accept_merge`` accepts, relabelled 1..K: (labels,
    merges).  ``accept_merge`` sees the whole frame, written into ``full``."""
    if not (params.merge and labels.max() > 2):
        return labels, []
    cands = merge_candidates(labels, zc, hc, crop, params)
    check = accept_merge
    if accept_merge is not None:

        def check(lab: NDArray[np.int32], a: int, b: int, accept: MergeCheck = accept_merge) -> bool:
            full[window] = lab  # the check sees the whole frame, as the caller gave it
            return accept(full, a, b)

    groups = _apply_merges(labels, cands, check) if cands else []
    if not groups:
        return labels, []
    ids = np.unique(labels)
    ids = ids[ids > 0]
    lut = np.zeros(int(labels.max()) + 1, dtype=np.int32)
    lut[ids] = np.arange(1, ids.size + 1, dtype=np.int32)
    return np.take(lut, labels), [Merge(int(lut[min(parts)]), parts, occ) for parts, occ in groups]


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
    if known (else RANSAC).  ``accept_merge``: a check every split-mask merge candidate must
    also pass (``None``: the geometric rule alone).
    Raises :class:`~thor.errors.FrameError` for a malformed depth image and
    :class:`~thor.errors.SegmentationError` when no support plane is found.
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
    n = int(ndimage.label(fgc & ~far, structure=_FOUR, output=labels))
    _reattach(labels, zc, far, params)
    lap("cluster")
    labels = _drop_by_size(labels, n, zc, hc, params, dropped)
    if params.on_support is not None and labels.max() > 0:
        hull = _support_hull(z, heights, intrinsics, plane, params.plane_stride, params.plane_threshold_m)
        if hull is not None:
            off = _off_support(labels, zc, crop, plane, hull, params.on_support)
            dropped["off_support"] = int(np.count_nonzero(off))
            if off.any():
                lut = np.zeros(off.size + 1, dtype=np.int32)
                lut[1:][~off] = np.arange(1, int(np.count_nonzero(~off)) + 1, dtype=np.int32)
                labels = np.take(lut, labels)
    lap("filter")
    window = (slice(r0, r1), slice(c0, c1))
    labels, merges = _merge_split_masks(labels, zc, hc, crop, params, accept_merge, full, window)
    full[window] = labels
    labels = full
    lap("merge")
    return Segmentation(labels=labels, plane=plane, merges=merges, dropped=dropped, timings_ms=timings)
