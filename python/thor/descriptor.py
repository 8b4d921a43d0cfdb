"""TOPS descriptors of view-normalized clouds (paper Sec. IV-B; PI parameters Sec. VI-A2).

Diagrams come from the Rust core (:mod:`thor._tops`); persistence images are computed here
with exactly persim's definition (Gaussian kernel integrated over each pixel, weight
persistence ** power) on the grid of :class:`~thor.params.TopsParams`.

Shapes: a cloud is (n, 3) in scaled units (metres x sigma_s), already view-normalized; a
diagram is (k, 2) (birth, death); an image is (nb, np) indexed [birth, persistence]; a
descriptor is 1-D, n_slices x nb x np values, slice after slice, each image in C order.

Limits (:data:`thor._tops.MAX_SLICES` etc., checked from the extents before allocating, so no
cloud costs more than O(n + MAX_SLICES)): ``MAX_SLICES`` = 1,000 slices per cloud or descriptor
(else :class:`SliceCountError`), ``MAX_STRIPS`` = 100,000 strips along x and sigma2 widths along
y (else :class:`GridRangeError`), magnitude ``MAX_MAGNITUDE`` = 1e300 (else :class:`InvalidCloudError`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import ndtr

from thor import _tops
from thor._validate import as_cloud, check_int
from thor.errors import GridRangeError, InvalidFiltrationError, SliceCountError
from thor.params import TopsParams

__all__ = [
    "align",
    "diagrams",
    "diagrams_batch",
    "persistence_images",
    "stack_diagrams",
    "StripTable",
    "strip_table",
    "tops_descriptor",
    "tops_descriptors",
]

Method = Literal["closed_form", "union_find"]
_DEFAULT = TopsParams()


def _split(pairs: NDArray[np.float64], offsets: NDArray[np.int64]) -> list[NDArray[np.float64]]:
    return [pairs[offsets[i] : offsets[i + 1]] for i in range(len(offsets) - 1)]


def _core_kwargs(params: TopsParams) -> dict[str, float]:
    return {"sigma1": params.sigma1, "sigma2": params.sigma2, "alpha": params.alpha}


def align(points: ArrayLike, params: TopsParams | None = None) -> NDArray[np.float64]:
    """Rotate by -alpha about y and translate to the first octant: (n, 3) -> (n, 3)."""
    p = params or _DEFAULT
    return _tops.align(as_cloud(points, finite=False), p.alpha)


def diagrams(
    points: ArrayLike, params: TopsParams | None = None, method: Method = "closed_form"
) -> list[NDArray[np.float64]]:
    """TOPS diagrams of one cloud: one (k_i, 2) (birth, death) array per slice, slices
    0 .. floor(h / sigma1) (empty slices give (0, 2) arrays), pairs ascending in birth.
    ``method="union_find"`` runs the definition instead of the closed form (same result)."""
    p = params or _DEFAULT
    return _split(*_tops.diagrams(as_cloud(points, finite=False), method=method, **_core_kwargs(p)))


def diagrams_batch(
    clouds: Sequence[ArrayLike], params: TopsParams | None = None, method: Method = "closed_form"
) -> list[list[NDArray[np.float64]]]:
    """:func:`diagrams` of many clouds, computed in parallel in Rust (deterministic)."""
    p = params or _DEFAULT
    arrays = [as_cloud(c, f"clouds[{k}]", finite=False) for k, c in enumerate(clouds)]
    return [_split(*r) for r in _tops.diagrams_batch(arrays, method=method, **_core_kwargs(p))]


@dataclass(frozen=True)
class StripTable:
    """The core's slicing of one cloud (:func:`strip_table`), scaled units.

    - ``aligned`` (n, 3): the cloud rotated by -alpha about y, in the first octant (as
      :func:`align`).
    - ``point_slice``, ``point_strip`` (n,) int64: each point's slice i
      (i·sigma1 <= z < (i+1)·sigma1) and strip j (j·sigma2 <= x < (j+1)·sigma2).
    - ``slice``, ``strip``, ``n_points`` (k,) int64: every non-empty strip's (i, j) and
      point count, sorted by (i, j).
    - ``origins``, ``terminations`` (k, 2): per strip, o = (x', min y) and t = (x', max y),
      x' = (j+1)·sigma2 (their z, i·sigma1 + eps1 and + eps2, is left out).
    - ``offsets`` (n_slices + 1,) int64: slice i's strips are ``offsets[i]:offsets[i + 1]``.
    """

    aligned: NDArray[np.float64]
    point_slice: NDArray[np.int64]
    point_strip: NDArray[np.int64]
    slice: NDArray[np.int64]
    strip: NDArray[np.int64]
    n_points: NDArray[np.int64]
    origins: NDArray[np.float64]
    terminations: NDArray[np.float64]
    offsets: NDArray[np.int64]

    @property
    def n_slices(self) -> int:
        """Number of slices, floor(h / sigma1) + 1 (empty slices included), as :func:`diagrams`."""
        return len(self.offsets) - 1

    def diagrams(self) -> list[NDArray[np.float64]]:
        """Per slice, (x', x' + (t_y - o_y)) for each strip: equal to :func:`diagrams`."""
        births = self.origins[:, 0]
        pairs = np.stack([births, births + (self.terminations[:, 1] - self.origins[:, 1])], axis=1)
        return _split(pairs, self.offsets)


def strip_table(points: ArrayLike, params: TopsParams | None = None) -> StripTable:
    """Slices, strips, origin and termination points of a cloud (n, 3), scaled units,
    from the Rust core (the slicing behind :func:`diagrams`)."""
    p = params or _DEFAULT
    aligned, cells, strips, counts, origins, terminations, offsets = _tops.strip_table(
        as_cloud(points, finite=False), **_core_kwargs(p)
    )
    return StripTable(
        aligned=aligned,
        point_slice=cells[:, 0],
        point_strip=cells[:, 1],
        slice=strips[:, 0],
        strip=strips[:, 1],
        n_points=counts,
        origins=origins,
        terminations=terminations,
        offsets=offsets,
    )


def _as_pairs(dgms: Sequence[ArrayLike]) -> list[NDArray[np.float64]]:
    """Each diagram as a (k, 2) float64 array, or :class:`InvalidFiltrationError` naming it:
    a diagram of another shape is refused, never reshaped into pairs it does not hold."""
    out = []
    for i, d in enumerate(dgms):
        try:
            a = np.asarray(d, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise InvalidFiltrationError(f"dgms[{i}] is not an array of numbers: {exc}") from None
        if a.size == 0:
            a = a.reshape(0, 2)
        if a.ndim != 2 or a.shape[1] != 2:
            raise InvalidFiltrationError(f"dgms[{i}] has shape {a.shape}: a diagram is (k, 2) (birth, death) pairs")
        out.append(a)
    return out


def _check_pairs(arrays: Sequence[NDArray[np.float64]]) -> None:
    """Refuse what is no persistence pair: a NaN, or a death before the birth (whose
    persistence would be weighted as persistence ** power, NaN for a fractional power)."""
    for i, a in enumerate(arrays):
        with np.errstate(invalid="ignore"):  # inf - inf is NaN, and refused here too
            bad = np.isnan(a).any(axis=1) | ~(a[:, 1] - a[:, 0] >= 0)
        if bad.any():
            b, d = a[int(np.argmax(bad))]
            raise InvalidFiltrationError(
                f"dgms[{i}] holds the pair (birth {b:.6g}, death {d:.6g}): a persistence pair has no "
                f"NaN and dies no earlier than it is born (death >= birth)"
            )


def _check_grid(births: NDArray[np.float64], pers: NDArray[np.float64], params: TopsParams) -> None:
    for what, values, (lo, hi), field in (
        ("birth", births, params.pi_birth_range, "pi_birth_range"),
        ("persistence", pers, params.pi_pers_range, "pi_pers_range"),
    ):
        outside = ~((values >= lo) & (values <= hi))  # NaN-safe: a NaN is outside too
        if outside.any():
            worst = values[outside][np.argmax(np.abs(values[outside]))]
            raise GridRangeError(
                f"a persistence pair has {what} {worst:.6g}, outside the image grid {field} = "
                f"({lo:g}, {hi:g}): the object is too wide for the grid (in scaled units). "
                f"Widen {field} (by whole pixels of {params.pi_pixel_size:g}) or check the "
                f"cloud's scale (metres x sigma_s = {params.sigma_s:g})"
            )


def persistence_images(
    dgms: Sequence[ArrayLike], params: TopsParams | None = None, *, strict: bool = True
) -> NDArray[np.float64]:
    """Persistence images of diagrams, one per diagram: (len(dgms), nb, np).

    Equal to ``persim.PersistenceImager`` (Gaussian kernel with variance ``pi_variance``,
    weight persistence ** ``pi_weight_power``) on the params' grid, to ~1e-12.  A pair
    outside the grid raises :class:`GridRangeError` with ``strict`` (the default) instead
    of being dropped; with ``strict=False`` it contributes what persim gives it, the part
    of its Gaussian mass that falls inside the grid (a pair with an infinite birth or
    death contributes nothing).  A pair with a NaN or a death before its birth raises
    :class:`InvalidFiltrationError` either way (never a NaN image).
    """
    p = params or _DEFAULT
    nb, npers = p.pi_shape
    arrays = _as_pairs(dgms)
    _check_pairs(arrays)
    if not strict:
        arrays = [a[np.isfinite(a).all(axis=1)] for a in arrays]
    out = np.zeros((len(arrays), nb, npers))
    counts = np.array([len(a) for a in arrays], dtype=np.int64)
    if counts.sum() == 0:
        return out
    allp = np.concatenate(arrays)
    births, pers = allp[:, 0], allp[:, 1] - allp[:, 0]
    if strict:
        _check_grid(births, pers, p)
    b_edges, p_edges = p.pixel_edges()
    std = np.sqrt(p.pi_variance)
    # Pixel integral of a product kernel = product of the 1-D CDF differences.
    db = np.diff(ndtr((b_edges[None, :] - births[:, None]) / std), axis=1)  # (m, nb)
    dp = np.diff(ndtr((p_edges[None, :] - pers[:, None]) / std), axis=1)  # (m, np)
    dp *= (pers**p.pi_weight_power)[:, None]
    starts = np.concatenate([[0], np.cumsum(counts)])
    for i in np.flatnonzero(counts):
        s = slice(starts[i], starts[i + 1])
        out[i] = db[s].T @ dp[s]
    return out


def stack_diagrams(
    dgms: Sequence[NDArray[np.float64]],
    params: TopsParams,
    n_slices: int | None = None,
    name: str = "points",
    *,
    strict: bool = True,
) -> NDArray[np.float64]:
    """Descriptor of per-slice diagrams: their flattened images, padded with
    ``params.pad_value`` to ``n_slices`` slices (1-D, n_slices * pi_size).  More diagrams
    than ``n_slices`` raise :class:`SliceCountError` naming ``name``; ``strict`` is that of
    :func:`persistence_images` (recognition passes ``False``: no library object fails on
    the grid)."""
    n = len(dgms)
    if n_slices is None:
        n_slices = n
    if n > n_slices:
        raise SliceCountError(
            f"{name} has {n} slices but the descriptor holds n_slices = {n_slices}: the object is "
            f"taller (after the alpha rotation) than any the descriptor was sized for; raise "
            f"n_slices or check the cloud's scale"
        )
    out = np.full((n_slices, params.pi_size), params.pad_value, dtype=np.float64)
    out[:n] = persistence_images(dgms, params, strict=strict).reshape(n, -1)
    return out.reshape(-1)


def _check_n_slices(n_slices: int | None) -> None:
    # At most the core's slice limit: no cloud has more, and the descriptor's memory
    # (n_slices x pi_size values) stays bounded by it.
    if n_slices is not None:
        check_int("", "n_slices", n_slices, lo=1, hi=_tops.MAX_SLICES, what="descriptor length in slices, or None")


def tops_descriptor(
    points: ArrayLike, params: TopsParams | None = None, n_slices: int | None = None
) -> NDArray[np.float64]:
    """The TOPS descriptor of a view-normalized cloud (n, 3), scaled units.

    Returns a 1-D float64 array of ``n_slices * params.pi_size`` values: the flattened
    persistence image of each slice, slices the cloud does not have set to
    ``params.pad_value``.  ``n_slices=None`` uses the cloud's own slice count.
    Raises :class:`SliceCountError` if the cloud has more slices than ``n_slices``
    (at most ``thor._tops.MAX_SLICES``).
    """
    p = params or _DEFAULT
    _check_n_slices(n_slices)
    return stack_diagrams(diagrams(points, p), p, n_slices, "points")


def tops_descriptors(
    clouds: Sequence[ArrayLike], params: TopsParams | None = None, n_slices: int | None = None
) -> NDArray[np.float64]:
    """Descriptors of many clouds (diagrams in parallel in Rust): (len(clouds), n_slices * pi_size).
    ``n_slices=None`` uses the largest slice count among the clouds."""
    p = params or _DEFAULT
    _check_n_slices(n_slices)
    all_dgms = diagrams_batch(clouds, p)
    if n_slices is None:
        n_slices = max((len(d) for d in all_dgms), default=1)
    out = np.empty((len(all_dgms), n_slices * p.pi_size))
    for k, d in enumerate(all_dgms):
        out[k] = stack_diagrams(d, p, n_slices, f"clouds[{k}]")
    return out
