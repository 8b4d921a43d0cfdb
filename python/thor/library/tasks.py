"""The tasks of a library build (:func:`thor.library.build.build_library`) and the
bookkeeping between them: one samples task per (object, chunk of views), each object cached
as soon as its chunks are in; one training matrix per group, memory-mapped from the cache;
one model task per (group, slice count n) reading only its rows and its n slices.

Tasks receive meshes as :class:`MeshPayload` (vertices, faces, sha256) and run with one BLAS
thread, so their results do not depend on where they ran.  The building process holds one
object's samples at a time.
"""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sklearn.exceptions import ConvergenceWarning
from sklearn.pipeline import Pipeline

from thor._extras import requires
from thor.errors import CacheMismatchError, LibraryInputError, MeshError
from thor.groups import GROUPS
from thor.library.classifiers import make_classifier
from thor.library.config import LibraryConfig, TrainsetConfig
from thor.library.novelty import MahalanobisStats, fit_model_stats
from thor.library.trainset import (
    ObjectSamples,
    load_cached_samples,
    mesh_digest,
    object_samples,
    store_samples,
    view_chunks,
)
from thor.parallel import Runner, Task

with requires("train", "building a library (thor.library.tasks)"):
    import trimesh

__all__ = [
    "MeshPayload",
    "ObjectSummary",
    "all_samples",
    "heldout_masks",
    "heldout_views",
    "stack_slices",
    "train_models",
    "training_dir",
    "training_matrices",
    "view_extents_mm",
]

# The build's log: its lines keep the logger name they had before the tasks moved here.
log = logging.getLogger("thor.library.build")


def stack_slices(
    images: NDArray[np.float32], n_slices: NDArray[np.int16], n: int, pad_value: float
) -> NDArray[np.float32]:
    """Descriptors of the first ``n`` slices: (m, S, P) slice images -> (m, n * P) float32,
    slices a sample does not have (index >= its ``n_slices``) set to ``pad_value``."""
    m, s, p = images.shape
    out = np.full((m, n, p), pad_value, dtype=np.float32)
    k = min(n, s)
    out[:, :k] = images[:, :k]
    missing = np.arange(n)[None, :] >= n_slices[:, None]
    out[missing] = pad_value
    return out.reshape(m, n * p)


@dataclass(frozen=True)
class MeshPayload:
    """One class's mesh as a task receives it: its vertices and triangles with their sha256
    (:func:`~thor.library.trainset.mesh_digest`), so that a worker without the mesh files
    (no shared filesystem) rebuilds exactly the mesh the client loaded, and notices if it
    did not."""

    name: str
    vertices: NDArray[np.float64]
    faces: NDArray[np.int64]
    sha256: str

    @classmethod
    def of(cls, name: str, mesh: trimesh.Trimesh) -> MeshPayload:
        return cls(
            name=name,
            vertices=np.ascontiguousarray(mesh.vertices, dtype=np.float64),
            faces=np.ascontiguousarray(mesh.faces, dtype=np.int64),
            sha256=mesh_digest(mesh),
        )

    def mesh(self) -> trimesh.Trimesh:
        """The mesh (not re-processed: vertices and faces exactly as sent)."""
        out = trimesh.Trimesh(vertices=self.vertices, faces=self.faces, process=False)
        out.metadata["thor_source"] = self.name
        if mesh_digest(out) != self.sha256:
            raise MeshError(
                f"mesh of class {self.name!r} arrived changed (sha256 {mesh_digest(out)[:12]} != "
                f"{self.sha256[:12]}); check the worker's memory and network"
            )
        return out


def _samples_task(payload: MeshPayload, views: range, config: TrainsetConfig, tolerance: float) -> ObjectSamples:
    """Samples of one chunk of views of one object (run by a runner, one BLAS thread)."""
    from thor.faces import FaceParams, analyze_faces

    fp = FaceParams(tolerance=tolerance)
    return object_samples(payload.mesh(), views, config, relation=lambda v: analyze_faces(v, fp).relation.code)


def view_extents_mm(extents: NDArray[np.floating]) -> list[list[int]]:
    """The distinct sorted view extents of one class in whole millimetres (>= 1), as the
    manifest stores them for the recognizer's size check: mirror copies and neighbouring
    views collapse, so the list stays short."""
    mm = np.maximum(np.rint(np.asarray(extents, dtype=np.float64) * 1000.0), 1).astype(np.int64)
    return [[int(v) for v in row] for row in np.unique(mm, axis=0)]


def heldout_views(views: Mapping[str, NDArray[np.integer]], config: LibraryConfig) -> dict[str, NDArray[np.int64]]:
    """Per class (in sorted order), the held-out view indices: a seeded choice of
    ``heldout_fraction`` of the class's distinct views (``views``: the view index of each of
    its samples, or the distinct ones)."""
    rng = np.random.default_rng(config.random_state)
    out = {}
    for name in sorted(views):
        distinct = np.unique(views[name])
        n_out = int(round(config.heldout_fraction * distinct.size))
        held = rng.choice(distinct, size=n_out, replace=False) if n_out else np.array([], dtype=distinct.dtype)
        out[name] = np.asarray(held, dtype=np.int64)
    return out


def heldout_masks(samples: Mapping[str, ObjectSamples], config: LibraryConfig) -> dict[str, NDArray[np.bool_]]:
    """Per class (in sorted order), the held-out mask over its samples: the views of
    :func:`heldout_views`, all mirror images of a view together."""
    held = heldout_views({n: s.view for n, s in samples.items()}, config)
    return {n: np.isin(samples[n].view, held[n]) for n in sorted(samples)}


@dataclass(frozen=True)
class ObjectSummary:
    """What the build keeps of one object once its samples are in the cache: the counts the
    training matrices need and the manifest's per-class fields (never the images)."""

    n_samples: int
    n_slices_max: int
    pixels: int
    group_counts: tuple[int, ...]
    views: NDArray[np.int32]
    rule_codes: list[int]
    view_extents_mm: list[list[int]]
    skipped: dict[int, str]

    @classmethod
    def of(cls, samples: ObjectSamples) -> ObjectSummary:
        return cls(
            n_samples=samples.n_samples,
            n_slices_max=int(samples.n_slices.max()),
            pixels=int(samples.images.shape[2]),
            group_counts=tuple(int(c) for c in samples.groups.sum(axis=0)),
            views=np.unique(samples.view),
            rule_codes=sorted({int(c) for c in np.unique(samples.relation) if c >= 0}),
            view_extents_mm=view_extents_mm(samples.extents[~samples.occluded]),
            skipped=dict(samples.skipped),
        )


def all_samples(
    objects: Mapping[str, trimesh.Trimesh], config: LibraryConfig, cdir: Path, runner: Runner, progress: bool
) -> tuple[dict[str, ObjectSummary], list[str], float]:
    """Every object's samples in the cache ``cdir``: cached objects are checked, the others
    render over (object, view chunk) tasks and are cached as soon as they are complete (the
    resume point).  This process holds one object's samples at a time.  Returns (summary by
    class, the classes that came from the cache, seconds this process spent joining and
    writing samples)."""
    names = sorted(objects)
    cached = [n for n in names if (cdir / f"{n}.npz").exists()]
    todo = [n for n in names if n not in cached]
    chunks = view_chunks(config.trainset.n_views, max(1, 2 * runner.n_workers))
    handles = {n: runner.share(MeshPayload.of(n, objects[n])) for n in todo}
    owners = [n for n in todo for _ in chunks]
    tasks = [
        Task(
            "samples",
            f"samples of class {n!r}, views {ch.start}-{ch.stop - 1}",
            _samples_task,
            (handles[n], ch, config.trainset, config.face_tolerance),
        )
        for n in todo
        for ch in chunks
    ]
    parts: dict[str, list[ObjectSamples]] = {n: [] for n in todo}
    summaries: dict[str, ObjectSummary] = {}
    writes = 0.0
    results = runner.run(
        tasks,
        total=len(tasks),
        desc="views -> descriptors",
        unit="chunk",
        progress=progress,
        window=4 * runner.n_workers,
    )
    for n, part in zip(owners, results, strict=True):
        parts[n].append(part)
        if len(parts[n]) == len(chunks):  # object complete: cache it now, so a crash loses only the rest
            t = time.perf_counter()
            samples = ObjectSamples.concatenate(parts.pop(n))
            store_samples(n, objects[n], samples, cdir)
            summaries[n] = ObjectSummary.of(samples)
            del samples
            writes += time.perf_counter() - t
    for n in cached:
        summaries[n] = ObjectSummary.of(load_cached_samples(n, objects[n], cdir))
    for n in names:
        if summaries[n].skipped:
            log.info(
                "class %s: %d views skipped, e.g. %s",
                n,
                len(summaries[n].skipped),
                next(iter(summaries[n].skipped.values())),
            )
    return {n: summaries[n] for n in names}, cached, writes


def training_dir(cdir: Path, objects: Mapping[str, trimesh.Trimesh], config: LibraryConfig) -> Path:
    """The build's private folder of training matrices in the cache (named by what they hold)."""
    key = {"classes": {n: mesh_digest(objects[n]) for n in sorted(objects)}, "config": config.to_dict()}
    digest = hashlib.sha256(json.dumps(key, sort_keys=True, allow_nan=False).encode()).hexdigest()[:16]
    return cdir / f".train-{digest}"


def training_matrices(
    summaries: Mapping[str, ObjectSummary],
    objects: Mapping[str, trimesh.Trimesh],
    config: LibraryConfig,
    cdir: Path,
    workdir: Path,
) -> int:
    """Write into ``workdir`` each group's training matrix -- the slice images of its
    samples of every class, padded to Ns slices -- as a ``.npy`` the model tasks
    memory-map, with its labels, slice counts, occluded and held-out flags beside it.
    Streams the cache one object at a time (the build never holds all samples, let alone
    twice).  Returns Ns."""
    names = sorted(summaries)
    ns = max(s.n_slices_max for s in summaries.values())
    pixels = {s.pixels for s in summaries.values()}
    if len(pixels) != 1:
        raise CacheMismatchError(
            f"descriptor cache {cdir}: the classes' slice images have different sizes {sorted(pixels)}; "
            f"delete {cdir} to rebuild them"
        )
    p = pixels.pop()
    held = heldout_views({n: summaries[n].views for n in names}, config)
    if workdir.exists():  # left by an interrupted build: made again
        shutil.rmtree(workdir)
    workdir.mkdir()
    sizes = [sum(summaries[n].group_counts[gi] for n in names) for gi in range(len(GROUPS))]
    images = [
        np.lib.format.open_memmap(workdir / f"{g}.images.npy", mode="w+", dtype=np.float32, shape=(m, ns, p))
        for g, m in zip(GROUPS, sizes, strict=True)
    ]
    meta: list[dict[str, list[NDArray[Any]]]] = [
        {"labels": [], "n_slices": [], "occluded": [], "heldout": []} for _ in GROUPS
    ]
    filled = [0] * len(GROUPS)
    for ci, n in enumerate(names):
        samples = load_cached_samples(n, objects[n], cdir)
        heldout = np.isin(samples.view, held[n])
        for gi in range(len(GROUPS)):
            rows = np.flatnonzero(samples.groups[:, gi])
            k, s = filled[gi], samples.images.shape[1]
            images[gi][k : k + rows.size, :s] = samples.images[rows]
            filled[gi] += rows.size
            meta[gi]["labels"].append(np.full(rows.size, ci, dtype=np.int32))
            meta[gi]["n_slices"].append(samples.n_slices[rows])
            meta[gi]["occluded"].append(samples.occluded[rows])
            meta[gi]["heldout"].append(heldout[rows])
        del samples
    for gi, g in enumerate(GROUPS):
        images[gi].flush()
        arrays = {k: np.concatenate(v) for k, v in meta[gi].items()}
        np.savez(workdir / f"{g}.meta.npz", allow_pickle=False, **arrays)
        present = np.unique(arrays["labels"][~arrays["heldout"]])
        if present.size < 2:
            raise LibraryInputError(
                f"group {g!r} has training views of {present.size} class(es) only; use a finer view_step_deg"
            )
    del images
    return ns


def _model_task(
    workdir: str, gi: int, n: int, names: list[str], config: LibraryConfig
) -> tuple[Pipeline, dict[str, Any], MahalanobisStats | None]:
    """Fit the classifier of (group ``gi``, ``n`` slices) from the group's memory-mapped
    training matrix: (model, metrics, its Mahalanobis statistics of
    :mod:`thor.library.novelty`).  This task holds one model's training matrix.

    Model n learns the first n slices of every whole view and the occluded copies with
    exactly n slices: the recognizer sends an occluded instance of k slices to model k
    (and every unoccluded instance to model Ns), so that is what each model meets
    (measurements: ``docs/decisions.md``)."""
    g = GROUPS[gi]
    root = Path(workdir)
    images = np.load(root / f"{g}.images.npy", mmap_mode="r")
    with np.load(root / f"{g}.meta.npz") as z:
        labels, n_sl, occluded, heldout = z["labels"], z["n_slices"], z["occluded"], z["heldout"]
    pad, dtype = config.trainset.tops.pad_value, config.classifier.dtype
    copies_of_n = occluded & (n_sl == n)
    trn, te_whole, te_occ = ~heldout & (~occluded | copies_of_n), heldout & ~occluded, heldout & copies_of_n

    def matrix(mask: NDArray[np.bool_]) -> NDArray[Any]:
        rows = np.flatnonzero(mask)
        return stack_slices(np.asarray(images[rows, :n]), n_sl[rows], n, pad).astype(dtype, copy=False)

    clf = make_classifier(config.classifier, config.random_state)
    if config.classifier.kind == "mlp":  # small groups: a batch cannot exceed the data
        fit_part = int(trn.sum() * (1 - config.classifier.validation_fraction)) - 1
        clf.set_params(mlp__batch_size=max(1, min(config.classifier.batch_size, fit_part)))
    x = matrix(trn)
    t_fit = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ConvergenceWarning)
        clf.fit(x, labels[trn])
    notes = [str(w.message) for w in caught if issubclass(w.category, ConvergenceWarning)]
    fit_s = time.perf_counter() - t_fit
    stats = fit_model_stats(clf, x, labels[trn])
    del x
    acc = float(np.mean(clf.predict(matrix(te_whole)) == labels[te_whole])) if te_whole.any() else None
    acc_occ = float(np.mean(clf.predict(matrix(te_occ)) == labels[te_occ])) if te_occ.any() else None
    metrics: dict[str, Any] = {
        "heldout_accuracy": acc,
        "heldout_accuracy_occluded": acc_occ,
        "n_train": int(trn.sum()),
        "n_heldout": int(te_whole.sum()),
        "n_heldout_occluded": int(te_occ.sum()),
        "classes_trained": [names[i] for i in np.unique(labels[trn])],
        "fit_seconds": round(fit_s, 3),
        "converged": not notes,
    }
    if config.classifier.kind == "mlp":
        metrics["epochs"] = int(clf[-1].n_iter_)
    return clf, metrics, stats


def train_models(
    workdir: Path, ns: int, names: list[str], config: LibraryConfig, runner: Runner, progress: bool
) -> tuple[dict[tuple[str, int], Pipeline], dict[str, dict[str, Any]], dict[tuple[str, int], MahalanobisStats | None]]:
    """One classifier per (group, n) for n = 1 .. Ns, each a task (see :func:`_model_task`):
    (models, per-model metrics, per-model Mahalanobis statistics)."""
    keys = [(g, n) for g in GROUPS for n in range(1, ns + 1)]
    tasks = [
        Task("model", f"model {g}/{n}", _model_task, (str(workdir), GROUPS.index(g), n, names, config)) for g, n in keys
    ]
    models: dict[tuple[str, int], Pipeline] = {}
    metrics: dict[str, dict[str, Any]] = {}
    stats: dict[tuple[str, int], MahalanobisStats | None] = {}
    results = runner.run(tasks, total=len(tasks), desc="classifiers", unit="model", progress=progress, window=None)
    for (g, n), (clf, m, st) in zip(keys, results, strict=True):
        key = f"{g}/{n}"
        models[(g, n)], metrics[key], stats[(g, n)] = clf, m, st
        acc = m["heldout_accuracy"]
        log.info(
            "model %s: held-out accuracy %s on %d views (trained on %d, %.1f s%s)",
            key,
            "n/a" if acc is None else f"{acc:.4f}",
            m["n_heldout"],
            m["n_train"],
            m["fit_seconds"],
            "" if m["converged"] else ", did not converge",
        )
    return models, metrics, stats
