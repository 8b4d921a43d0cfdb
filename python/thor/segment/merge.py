"""Split-mask merging (the paper's object unity, Sec. I): segments cut apart by a nearer one
that may be one object, and their merge into one label."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage
from scipy.spatial import ConvexHull, QhullError

from thor.camera import CameraIntrinsics
from thor.segment.params import SegmentParams
from thor.segment.plane import Plane, sample_grid

#: 4-connectivity, as the occlusion boundary of :mod:`thor.frames` (paper Sec. IV-D3).
FOUR = ndimage.generate_binary_structure(2, 1)


@dataclass(frozen=True)
class Merge:
    """Segments ``parts`` (ids before merging) that became instance ``into`` (id after
    relabelling), with the nearer segment ``occluder`` (id before merging) that cut them."""

    into: int
    parts: tuple[int, ...]
    occluder: int


def sample_points(
    pix: NDArray[np.intp], z: NDArray[np.float32], intrinsics: CameraIntrinsics, limit: int = 400
) -> NDArray[np.float64]:
    if pix.size > limit:
        pix = pix[np.linspace(0, pix.size - 1, limit).astype(np.intp)]
    w = intrinsics.width
    r, c = pix // w, pix % w
    zz = z.reshape(-1)[pix].astype(np.float64)
    return np.stack([(c - intrinsics.cx) / intrinsics.fx * zz, (r - intrinsics.cy) / intrinsics.fy * zz, zz], axis=1)


def neighbour_pairs(labels: NDArray[np.int32], z: NDArray[np.float32]) -> NDArray[np.int64]:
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


def plane_basis(plane: Plane) -> NDArray[np.float64]:
    """(2, 3) orthonormal in-plane axes (deterministic from the normal)."""
    n = np.asarray(plane.normal)
    helper = np.eye(3)[int(np.argmin(np.abs(n)))]
    u = np.cross(n, helper)
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(n, u)])


def support_hull(
    z: NDArray[np.float32],
    heights: NDArray[np.float32],
    intrinsics: CameraIntrinsics,
    plane: Plane,
    params: SegmentParams,
) -> NDArray[np.float64] | None:
    """The (k, 3) half-plane equations (``a . x + b <= 0`` inside) of the convex hull of the
    plane's visible pixels (those of :func:`~thor.segment.plane.sample_grid` within
    ``plane_threshold_m`` of it) in plane coordinates (:func:`plane_basis`), or ``None`` if
    degenerate."""
    rows, cols = sample_grid(heights.shape, params)
    with np.errstate(invalid="ignore"):
        on = np.abs(heights[rows, cols]) < np.float32(params.plane_threshold_m)
    pix = rows[on] * intrinsics.width + cols[on]
    if pix.size < 3:
        return None
    try:
        hull = ConvexHull(sample_points(pix, z, intrinsics, limit=4000) @ plane_basis(plane).T)
    except QhullError:  # a degenerate (collinear) visible plane: no footprint to test against
        return None
    eq: NDArray[np.float64] = hull.equations
    return eq


def segment_pixels(labels: NDArray[np.int32], box: Any, i: int) -> NDArray[np.intp]:
    """Flat pixel indices of segment ``i`` inside its ``find_objects`` box."""
    rr, cc = np.nonzero(labels[box] == i)
    out: NDArray[np.intp] = (rr + box[0].start) * labels.shape[1] + (cc + box[1].start)
    return out


def off_support(
    labels: NDArray[np.int32],
    z: NDArray[np.float32],
    intrinsics: CameraIntrinsics,
    plane: Plane,
    hull: NDArray[np.float64],
    fraction: float,
) -> NDArray[np.bool_]:
    """For each segment 1..K: True if under ``fraction`` of its points have their foot (the
    point dropped onto the plane) inside ``hull`` (plus 2 cm)."""
    basis = plane_basis(plane)
    margin = 0.02  # metres: a segment's foot may overhang the visible table edge a little
    boxes = ndimage.find_objects(labels)
    off = np.zeros(len(boxes), dtype=bool)
    for k, box in enumerate(boxes):
        foot = sample_points(segment_pixels(labels, box, k + 1), z, intrinsics, limit=200) @ basis.T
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
    pairs = neighbour_pairs(labels, z)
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
        hv = heights.reshape(-1)[segment_pixels(labels, boxes[i - 1], i)]
        tops[i] = float(np.nanmax(hv)) if np.isfinite(hv).any() else -np.inf
    h, w = labels.shape
    out: list[tuple[float, int, int, int]] = []
    for occ, parts in sorted(by_occluder.items()):
        # The occluder's 4-neighbourhood (in its box grown by one): where its occluded neighbours face it.
        b = boxes[occ - 1]
        r0, r1 = max(b[0].start - 1, 0), min(b[0].stop + 1, h)
        c0, c1 = max(b[1].start - 1, 0), min(b[1].stop + 1, w)
        sub = labels[r0:r1, c0:c1]
        ring = ndimage.binary_dilation(sub == occ, FOUR) & (sub != occ)

        def facing(
            i: int, sub: NDArray[np.int32] = sub, ring: NDArray[np.bool_] = ring, r0: int = r0, c0: int = c0
        ) -> NDArray[np.float64]:
            rr, cc = np.nonzero(ring & (sub == i))
            return sample_points((rr + r0) * w + (cc + c0), z, intrinsics)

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


def apply_merges(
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


def merge_split_masks(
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

    groups = apply_merges(labels, cands, check) if cands else []
    if not groups:
        return labels, []
    ids = np.unique(labels)
    ids = ids[ids > 0]
    lut = np.zeros(int(labels.max()) + 1, dtype=np.int32)
    lut[ids] = np.arange(1, ids.size + 1, dtype=np.int32)
    return np.take(lut, labels), [Merge(int(lut[min(parts)]), parts, occ) for parts, occ in groups]
