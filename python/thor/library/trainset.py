"""The training set of a library: meshes -> rendered views -> clouds -> view normalization
-> mirroring -> TOPS slice images, cached per object (paper Sec. IV-C, VI-A1).

How samples are made is :class:`thor.library.config.TrainsetConfig`.

One *sample* is one mirrored copy of one view.  Per object the samples are kept as
float32 slice images (m, S_obj, nb * np) with the sample's own slice count, so that the
library can pad them to any Ns and cut the first n slices for the n-slice models.

Everything a sample depends on is (mesh, view index, :class:`TrainsetConfig`): views can
be split over any number of worker processes and the result is bit-identical.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from thor._extras import requires
from thor._files import brief, check_zip, read_json
from thor._io import atomic_write, atomic_write_text
from thor.descriptor import diagrams_batch, persistence_images
from thor.errors import CacheMismatchError, MeshError, ThorValueError
from thor.groups import GROUPS
from thor.library.config import TrainsetConfig
from thor.normalize import NormalizedView, mirror, normalize_view, occluded_end_is_low
from thor.preprocess import PreprocessParams, preprocess_cloud
from thor.synthetic.render import MeshRaycaster, render_view

with requires("train", "building a library (thor.library.trainset)"):
    import trimesh

__all__ = [
    "ObjectSamples",
    "load_cached_samples",
    "load_samples",
    "mesh_digest",
    "object_samples",
    "occluder_cut",
    "save_samples",
    "store_samples",
    "require_views",
    "view_chunks",
]

#: Mirror codes of a sample: 0 = as rendered, then across x, y, both.
MIRRORS: tuple[Literal["x", "y", "xy"] | None, ...] = (None, "x", "y", "xy")


@dataclass(frozen=True)
class ObjectSamples:
    """The training samples of one object.

    - ``images`` (m, S, P) float32: the slice images of each sample, slices beyond the
      sample's own count are 0 (the library pads them with its pad value).
    - ``n_slices`` (m,) int16: each sample's own slice count (1 .. S).
    - ``groups`` (m, 3) bool: membership in front/side/top (:data:`thor.groups.GROUPS`).
    - ``view`` (m,) int32 view index on the sphere, ``mirror`` (m,) int8 (see :data:`MIRRORS`).
    - ``relation`` (m,) int16: the face-area relation code of the sample (-1 if unknown).
    - ``extents`` (m, 3) float32: the view's normalized box extents in metres, largest
      first (what the recognizer's size check compares an instance with).
    - ``occluded`` (m,) bool: an occluded copy of the view
      (:attr:`TrainsetConfig.occluded_copies`), not the whole view.
    - ``skipped``: {view index: reason} for views that gave no usable cloud.
    """

    images: NDArray[np.float32]
    n_slices: NDArray[np.int16]
    groups: NDArray[np.bool_]
    view: NDArray[np.int32]
    mirror: NDArray[np.int8]
    relation: NDArray[np.int16]
    extents: NDArray[np.float32]
    occluded: NDArray[np.bool_]
    skipped: dict[int, str]

    @property
    def n_samples(self) -> int:
        return int(self.n_slices.shape[0])

    @staticmethod
    def concatenate(parts: Sequence[ObjectSamples]) -> ObjectSamples:
        """Join samples (of several view chunks of one object, or of several objects), in the
        given order; images are padded to the most slices."""
        s = max((p.images.shape[1] for p in parts), default=1)
        pix = next((p.images.shape[2] for p in parts if p.images.ndim == 3), 0)
        images = np.zeros((sum(p.n_samples for p in parts), s, pix), dtype=np.float32)
        k = 0
        for p in parts:
            images[k : k + p.n_samples, : p.images.shape[1]] = p.images
            k += p.n_samples
        skipped: dict[int, str] = {}
        for p in parts:
            skipped.update(p.skipped)
        return ObjectSamples(
            images=images,
            skipped=skipped,
            **{k: np.concatenate([getattr(p, k) for p in parts]) for k in _PER_SAMPLE if k != "images"},
        )


RelationFn = Callable[[NormalizedView], int]


def occluder_cut(
    pixels: NDArray[np.intp], width: int, rng: np.random.Generator, visible_range: tuple[float, float]
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """An occluder with a straight edge over a view's ``pixels`` (flat row-major indices in
    an image ``width`` wide): (kept, boundary) masks over ``pixels``.  The edge's normal is
    at a uniform angle in the image and its offset keeps a uniform ``visible_range``
    fraction of the pixels; ``boundary`` marks the kept pixels with a 4-neighbour the
    occluder covers -- what :func:`thor.frames.occlusion_boundary` flags in a real frame."""
    rows, cols = np.divmod(pixels.astype(np.int64), int(width))
    theta = rng.uniform(0.0, 2.0 * np.pi)
    along = cols * np.cos(theta) + rows * np.sin(theta)
    keep_fraction = rng.uniform(*visible_range)
    kept = along >= np.quantile(along, 1.0 - keep_fraction)
    r0, c0 = rows.min(), cols.min()
    covered = np.zeros((int(rows.max() - r0) + 3, int(cols.max() - c0) + 3), dtype=bool)
    covered[rows[~kept] - r0 + 1, cols[~kept] - c0 + 1] = True
    r, c = rows - r0 + 1, cols - c0 + 1
    near = covered[r - 1, c] | covered[r + 1, c] | covered[r, c - 1] | covered[r, c + 1]
    return kept, kept & near


def object_samples(
    mesh: trimesh.Trimesh,
    views: Sequence[int],
    config: TrainsetConfig,
    relation: RelationFn | None = None,
) -> ObjectSamples:
    """Render ``views`` of ``mesh`` and turn each into (mirrored) samples.

    ``relation`` maps a normalized view to its face-area relation code (the library
    passes :func:`thor.faces` 's); ``None`` stores -1.  A view whose cloud is too small or
    degenerate is skipped with its reason; any other error propagates.
    """
    caster = MeshRaycaster(mesh)
    sphere, pre, tops = config.sphere(), config.preprocess(), config.tops
    mirrors = MIRRORS if config.mirror else MIRRORS[:1]
    clouds: list[NDArray[np.float64]] = []
    meta: list[tuple[int, int, NDArray[np.bool_], int, NDArray[np.float64], bool]] = []
    skipped: dict[int, str] = {}

    def add(v: int, groups: NDArray[np.bool_], view: NormalizedView, code: int, occluded: bool) -> None:
        size = np.sort(view.extents)[::-1] / pre.sigma_s  # mirroring keeps the box
        for m, axis in enumerate(mirrors):
            # an occluded copy only in the mirrors that keep its occluded end last (in y)
            if not occluded or axis in (None, "y"):
                clouds.append((mirror(view, axis) if axis else view).points)
                meta.append((v, m, groups, code, size, occluded))

    for v in views:
        rng = config.view_rng(int(v))
        distance = None
        if config.distance_range_m is not None:
            assert rng is not None
            distance = float(rng.uniform(*config.distance_range_m))
        rv = render_view(
            caster,
            int(v),
            sphere,
            config.intrinsics,
            nthreads=1,
            distance_m=distance,
            noise=config.view_noise(rng),
            rng=rng,
        )
        if rv.points.shape[0] == 0:
            skipped[int(v)] = "the mesh is not visible in this view (no pixel hit)"
            continue
        try:  # e.g. outlier removal leaving nothing of a far, small object: skipped, with the reason
            cloud = preprocess_cloud(rv.points, pre, name=f"view {v}")
        except ThorValueError as exc:
            skipped[int(v)] = str(exc)
            continue
        if cloud.points.shape[0] < config.min_points:
            skipped[int(v)] = (
                f"{cloud.points.shape[0]} points after the voxel grid (< min_points = {config.min_points})"
            )
            continue
        try:
            nv = normalize_view(cloud.points, name=f"view {v}")
        except ThorValueError as exc:  # degenerate (flat, collinear) views are skipped, with the reason
            skipped[int(v)] = str(exc)
            continue
        code = relation(nv) if relation is not None else -1
        groups = np.array([g in rv.groups for g in GROUPS])
        add(int(v), groups, nv, code, False)
        for copy in range(config.occluded_copies):
            ov = _occluded_copy(rv.points, rv.pixels, config, pre, int(v), copy)
            if ov is not None:
                add(int(v), groups, ov, -1, True)  # the rule codes stay those of whole views
    dgms = diagrams_batch(clouds, tops) if clouds else []
    s = max((len(d) for d in dgms), default=1)
    images = np.zeros((len(dgms), s, tops.pi_size), dtype=np.float32)
    for k, d in enumerate(dgms):
        images[k, : len(d)] = persistence_images(d, tops, strict=False).reshape(len(d), -1)
    return ObjectSamples(
        images=images,
        n_slices=np.array([len(d) for d in dgms], dtype=np.int16),
        groups=np.array([m[2] for m in meta], dtype=bool).reshape(-1, 3),
        view=np.array([m[0] for m in meta], dtype=np.int32),
        mirror=np.array([m[1] for m in meta], dtype=np.int8),
        relation=np.array([m[3] for m in meta], dtype=np.int16),
        extents=np.array([m[4] for m in meta], dtype=np.float32).reshape(-1, 3),
        occluded=np.array([m[5] for m in meta], dtype=bool),
        skipped=skipped,
    )


def _occluded_copy(
    points: NDArray[np.float64],
    pixels: NDArray[np.intp],
    config: TrainsetConfig,
    pre: PreprocessParams,
    view: int,
    copy: int,
) -> NormalizedView | None:
    """Occluded copy ``copy`` of a rendered view, normalized, boundary-flagged and flipped
    as the recognizer flips an occluded instance; ``None`` if too little of it survives
    preprocessing or no boundary point does (then it is not an occluded view)."""
    kept, edge = occluder_cut(pixels, config.intrinsics.width, config.occlusion_rng(view, copy), config.visible_range)
    try:
        cloud = preprocess_cloud(points[kept], pre, edge[kept], name=f"view {view}, occluded copy {copy}")
        if cloud.points.shape[0] < config.min_points:
            return None
        ov = normalize_view(cloud.points, boundary=cloud.boundary, name=f"view {view}, occluded copy {copy}")
    except ThorValueError:  # emptied or degenerate: this copy is not made (the whole view was)
        return None
    if not ov.boundary.any():
        return None
    return mirror(ov, "xy") if occluded_end_is_low(ov) else ov


def view_chunks(n_views: int, n_chunks: int) -> list[range]:
    """Split view indices 0..n_views-1 into ``n_chunks`` contiguous ranges (some may be empty)."""
    bounds = np.linspace(0, n_views, n_chunks + 1).round().astype(int)
    return [range(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]


def mesh_digest(mesh: trimesh.Trimesh) -> str:
    """sha256 of a mesh's vertices and faces (what an object's cache must match)."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return h.hexdigest()


def save_samples(path: Path, samples: ObjectSamples, meta: dict[str, Any]) -> None:
    """Write samples and their metadata to ``path`` (.npz, no pickle) atomically."""

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            np.savez_compressed(
                f,
                **{k: getattr(samples, k) for k in _PER_SAMPLE},
                meta=np.frombuffer(
                    json.dumps({**meta, "skipped": samples.skipped}, allow_nan=False).encode(), dtype=np.uint8
                ),
            )

    atomic_write(path, write)


#: The per-sample arrays of :class:`ObjectSamples`, as a cache file stores them (with ``meta``).
_PER_SAMPLE = ("images", "n_slices", "groups", "view", "mirror", "relation", "extents", "occluded")
_SAMPLE_ARRAYS = (*_PER_SAMPLE, "meta")


def load_samples(path: Path) -> tuple[ObjectSamples, dict[str, Any]]:
    """Read samples written by :func:`save_samples`: (samples, metadata).  A file that is
    not such a cache (truncated, a zip bomb, empty, NaN, inconsistent shapes) is a
    :class:`CacheMismatchError` naming it, checked before the arrays are used."""
    where = f"cached samples {path}"
    hint = f"; delete {path} to rebuild them"
    try:
        with zipfile.ZipFile(path) as archive:
            check_zip(archive, path.stat().st_size, where + hint, error=CacheMismatchError)
        with np.load(path, allow_pickle=False) as z:
            older = "images" in z.files and not {"extents", "occluded"} <= set(z.files)
            arrays = {} if older else {k: z[k] for k in _SAMPLE_ARRAYS}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        raise CacheMismatchError(f"{where}: not a readable sample cache ({brief(str(exc))}){hint}") from None
    if older:
        raise CacheMismatchError(f"{where}: made by an older thor, without view extents{hint}")
    try:
        meta = json.loads(arrays.pop("meta").tobytes().decode("utf-8"))
        skipped = {int(k): str(v) for k, v in meta.pop("skipped").items()}
    except (ValueError, KeyError, TypeError, AttributeError, RecursionError) as exc:
        raise CacheMismatchError(f"{where}: malformed metadata ({brief(str(exc))}){hint}") from None
    images = arrays["images"]
    m = images.shape[0] if images.ndim == 3 else -1
    problem = None
    if images.dtype != np.float32 or m < 1 or 0 in images.shape:
        problem = f"images of dtype {images.dtype} and shape {images.shape}, expected (m >= 1, S, P) float32"
    elif not np.isfinite(images).all():
        problem = "images hold NaN or infinite values"
    else:
        shapes = {
            "n_slices": (m,),
            "groups": (m, len(GROUPS)),
            "view": (m,),
            "mirror": (m,),
            "relation": (m,),
            "extents": (m, 3),
            "occluded": (m,),
        }
        for name, shape in shapes.items():
            a = arrays[name]
            kind = {"groups": "b", "occluded": "b", "extents": "f"}.get(name, "iu")
            if a.shape != shape or a.dtype.kind not in kind:
                problem = f"{name} of dtype {a.dtype} and shape {a.shape}, expected {shape}"
                break
        else:
            ns, ext = arrays["n_slices"], arrays["extents"]
            if ns.min() < 1 or ns.max() > images.shape[1]:
                problem = f"n_slices outside 1..{images.shape[1]}"
            elif not (np.isfinite(ext).all() and (ext >= 0).all()):
                problem = "extents hold negative, NaN or infinite values"
    if problem is not None:
        raise CacheMismatchError(f"{where}: {problem}{hint}")
    samples = ObjectSamples(skipped=skipped, **arrays)
    return samples, meta


def check_cache_dir(cache_dir: Path, config: TrainsetConfig) -> None:
    """Create ``cache_dir`` for ``config``, or check that it was made for the same config."""
    cache_dir.mkdir(parents=True, exist_ok=True)
    stamp = cache_dir / "trainset.json"
    want: dict[str, Any] = {"digest": config.digest(), "config": config.to_dict()}
    if stamp.exists():
        have = read_json(stamp, "descriptor cache stamp", error=CacheMismatchError)
        if not (isinstance(have, dict) and isinstance(have.get("config"), dict)):
            raise CacheMismatchError(
                f"descriptor cache stamp {stamp}: expected an object with 'digest' and 'config' "
                f"(not a thor cache?); use another cache folder or delete {cache_dir}"
            )
        if have.get("digest") != want["digest"]:
            diff = sorted(
                k
                for k in set(want["config"]) | set(have.get("config", {}))
                if want["config"].get(k) != have.get("config", {}).get(k)
            )
            raise CacheMismatchError(
                f"descriptor cache {cache_dir} was made with other training-set parameters "
                f"(differing: {diff}); use another cache folder or delete {cache_dir}"
            )
    else:
        atomic_write_text(stamp, json.dumps(want, indent=1, sort_keys=True, allow_nan=False))


def require_views(name: str, samples: ObjectSamples) -> None:
    """Raise :class:`MeshError` naming the class if none of its views gave a sample."""
    if samples.n_samples == 0:
        raise MeshError(
            f"mesh of class {name!r} rendered to no usable view ({len(samples.skipped)} views skipped, e.g. "
            f"{next(iter(samples.skipped.values()), 'none')}); check its scale (metres) and geometry"
        )


def load_cached_samples(name: str, mesh: trimesh.Trimesh, cache_dir: Path) -> ObjectSamples:
    """The cached samples of class ``name``; :class:`CacheMismatchError` if they were made
    from another mesh."""
    path = cache_dir / f"{name}.npz"
    samples, meta = load_samples(path)
    if meta.get("mesh_sha256") != mesh_digest(mesh):
        raise CacheMismatchError(
            f"cached samples {path} are of another mesh for class {name!r} (mesh changed?); "
            f"delete {path} to rebuild them"
        )
    return samples


def store_samples(name: str, mesh: trimesh.Trimesh, samples: ObjectSamples, cache_dir: Path | None) -> None:
    """Check that class ``name`` has samples (:func:`require_views`) and, with a
    ``cache_dir``, cache them atomically with the mesh's digest."""
    require_views(name, samples)
    if cache_dir is not None:
        save_samples(cache_dir / f"{name}.npz", samples, {"mesh_sha256": mesh_digest(mesh), "class": name})
