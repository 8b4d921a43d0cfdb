"""Library generation (paper Sec. IV): meshes -> training samples (:mod:`thor.library.trainset`)
-> one classifier per group (front/side/top) and slice count n = 1 .. Ns -> a verified,
versioned library directory (:mod:`thor.library.format`).
``build_library(None, "lib/")`` builds from the embedded procedural objects;
``Library.load("lib/")`` (:mod:`thor.library.load`) verifies and loads one for recognition.

A build runs five stages -- load meshes, views -> descriptors, training matrices,
classifiers, write library -- each timed (wall seconds) with the building process's peak
resident memory at its end (:class:`BuildReport`).  The work is tasks (:mod:`thor.parallel.cluster`):
one per (object, chunk of views), then one per (group, n) classifier, run by
``config.n_jobs`` local processes or on a Dask cluster (``scheduler=``), each with one BLAS
thread, so the library does not depend on where its tasks ran.  The building process holds
one object's samples at a time; a model task reads only its rows of a memory-mapped matrix.
Measurements: docs/decisions/docstrings.md ("Library build: flat memory").
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import tempfile
import time
import warnings
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray
from sklearn.exceptions import ConvergenceWarning
from sklearn.pipeline import Pipeline

from thor._extras import requires
from thor.errors import CacheMismatchError, ClusterError, LibraryCostWarning, LibraryInputError, MeshError
from thor.groups import GROUPS
from thor.library.classifiers import make_classifier
from thor.library.config import LibraryConfig, TrainsetConfig
from thor.library.format import write_library
from thor.library.novelty import MahalanobisStats, fit_model_stats, pack_stats
from thor.library.trainset import (
    ObjectSamples,
    check_cache_dir,
    load_cached_samples,
    mesh_digest,
    object_samples,
    store_samples,
    view_chunks,
)
from thor.parallel import DaskRunner, LocalRunner, Runner, Task, TaskStats, connect, parse_scheduler, worker_peaks
from thor.parallel.workers import peak_rss_mib
from thor.synthetic.meshes import load_mesh_set

with requires("train", "building a library (thor.library.build)"):
    import trimesh

if TYPE_CHECKING:
    from distributed import Client

__all__ = [
    "BuildReport",
    "MeshPayload",
    "build_library",
    "estimate_build_seconds",
    "heldout_masks",
    "heldout_views",
    "stack_slices",
]


log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BuildReport:
    """What a build did: per-stage wall time (s); peak RSS (MiB) of the build and, per
    stage, of the building process up to the end of that stage (local worker processes are in
    the total once they have exited); sample counts, per-model held-out accuracy, skipped
    views; the scheduler used (``None``: local processes), every task's duration, worker and
    peak memory (:class:`thor.parallel.cluster.TaskStats`), the peak RSS of each worker process, and
    the seconds the building process spent joining and caching samples (inside the views ->
    descriptors stage: serial work, for the scaling model of ``benches/bench_cluster.py``)."""

    path: Path
    stage_seconds: dict[str, float]
    peak_rss_mib: float
    stage_peak_rss_mib: dict[str, float]
    n_samples: dict[str, int]
    metrics: dict[str, dict[str, Any]]
    skipped_views: dict[str, int]
    cached_objects: list[str]
    scheduler: str | None = None
    tasks: list[TaskStats] = field(default_factory=list)
    worker_peak_rss_mib: dict[str, float] = field(default_factory=dict)
    cache_write_seconds: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form (the path as a string)."""
        d = asdict(self)
        d["path"] = str(self.path)
        return d

    def to_json(self) -> str:
        """The report as a JSON string (for logs and benchmarks)."""
        return json.dumps(self.to_dict(), indent=1, default=float)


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


#: Rates measured on this project's 2-core reference machine (benches/bench_library.py):
#: samples cost 18 ms of one core per view (render, voxel grid, normalization, faces, 4
#: mirrored descriptors) for the paper's ideal views and 31 ms through the sensor model,
#: 3 mm voxels and outlier removal (the default; 162 s for the 17 UW-IS objects at 10°,
#: 10.4k views; the whole build took 1210 s, 6.1 GB peak).  Occluded copies are not
#: modelled.  Per group and slice count, an MLP fitted on one core (the model tasks' one
#: BLAS thread) costs 8.5e-11 s per fitted sample x forward multiply-add x max_epochs
#: (``benches/bench_cluster.py``: the 17-object 20-degree build's 21 model tasks took 337 s
#: of one core, early stopping included; the rate of 6.3e-11 measured before on 2 BLAS
#: threads x 1.34); a calibrated SVM costs 1.9e-10 s per (fold samples)^2 x feature x fold
#: (547 s for 17 objects at 15 degrees, libsvm being single-threaded; the measured growth is
#: samples^1.81, so the quadratic model overestimates larger builds).  The model tasks run
#: on min(n_jobs, 2) cores (the 20-degree build's classifiers: 171 s wall for 337 s of work).
#: Constant-feature removal keeps ~66 % of the pixels; a group holds ~1.22/3 of the samples.
_VIEW_CORE_SECONDS = 0.018
_VIEW_CORE_SECONDS_SENSOR = 0.031
_MLP_SECONDS_PER_MAC = 8.5e-11
_SVM_SECONDS_PER_PAIR_FEATURE = 1.9e-10
_KEPT_FEATURES = 0.66
_GROUP_SHARE = 1.22


def estimate_build_seconds(n_objects: int, config: LibraryConfig, n_slices: int = 7) -> float:
    """Estimated wall time (s) of a local build on a 2-core machine, from the measured rates
    above: samples, plus for each of the 3 groups and each slice count n = 1 .. n_slices
    an MLP (``max_epochs`` epochs) or a calibrated SVM (quadratic in samples), the models
    fitted ``min(n_jobs, 2)`` at a time (a cluster: ``benches/bench_cluster.py scale``)."""
    ts, cl = config.trainset, config.classifier
    views = n_objects * ts.n_views
    per_view = _VIEW_CORE_SECONDS_SENSOR if ts.noise is not None or ts.outlier_removal else _VIEW_CORE_SECONDS
    seconds = 5.0 + views * per_view / min(config.n_jobs, 2)
    train = views * (4 if ts.mirror else 1) * (1 - config.heldout_fraction) * _GROUP_SHARE / 3
    fits = 0.0
    for n in range(1, n_slices + 1):
        feats = _KEPT_FEATURES * n * ts.tops.pi_size if cl.remove_constant else n * ts.tops.pi_size
        if cl.kind == "mlp":
            layers = (feats, *cl.hidden_layers, n_objects)
            macs = sum(a * b for a, b in zip(layers[:-1], layers[1:], strict=True))
            fit = train * (1 - cl.validation_fraction)
            fits += 3 * _MLP_SECONDS_PER_MAC * fit * macs * cl.max_epochs
        else:
            fold = train * (1 - 1 / cl.calibration_cv)
            fits += 3 * _SVM_SECONDS_PER_PAIR_FEATURE * fold**2 * feats * cl.calibration_cv
    return seconds + fits / min(config.n_jobs, 2)


def _resolve_meshes(
    meshes: Mapping[str, trimesh.Trimesh] | str | Path | list[Any] | None,
) -> dict[str, trimesh.Trimesh]:
    if meshes is None:
        from thor.synthetic.procedural import default_objects

        return dict(default_objects())
    if isinstance(meshes, Mapping):
        return dict(meshes)
    return dict(load_mesh_set(meshes))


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
    views collapse, so the list stays short.
    """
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


class _Stages:
    """Wall time and peak memory of each named stage of a build."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self.peak_mib: dict[str, float] = {}
        self._t0 = time.perf_counter()

    @contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        t = time.perf_counter()
        yield
        self.seconds[name] = time.perf_counter() - t
        self.peak_mib[name] = peak_rss_mib()

    def total(self) -> dict[str, float]:
        return {**self.seconds, "total": time.perf_counter() - self._t0}


def _check_cost(n_objects: int, config: LibraryConfig) -> None:
    est = estimate_build_seconds(n_objects, config)
    if est > config.max_build_seconds:
        warnings.warn(
            f"estimated build time {est / 3600:.1f} h for {n_objects} objects x {config.trainset.n_views} views "
            f"with a {config.classifier.kind.upper()} library exceeds max_build_seconds = "
            f"{config.max_build_seconds:.0f} s; coarsen view_step_deg, use fewer objects"
            + (", or use the MLP" if config.classifier.kind == "svm" else ", or lower max_epochs"),
            LibraryCostWarning,
            stacklevel=3,
        )


@dataclass(frozen=True)
class _ObjectSummary:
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
    def of(cls, samples: ObjectSamples) -> _ObjectSummary:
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


def _all_samples(
    objects: Mapping[str, trimesh.Trimesh], config: LibraryConfig, cdir: Path, runner: Runner, progress: bool
) -> tuple[dict[str, _ObjectSummary], list[str], float]:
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
    summaries: dict[str, _ObjectSummary] = {}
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
            summaries[n] = _ObjectSummary.of(samples)
            del samples
            writes += time.perf_counter() - t
    for n in cached:
        summaries[n] = _ObjectSummary.of(load_cached_samples(n, objects[n], cdir))
    for n in names:
        if summaries[n].skipped:
            log.info(
                "class %s: %d views skipped, e.g. %s",
                n,
                len(summaries[n].skipped),
                next(iter(summaries[n].skipped.values())),
            )
    return {n: summaries[n] for n in names}, cached, writes


def _training_dir(cdir: Path, objects: Mapping[str, trimesh.Trimesh], config: LibraryConfig) -> Path:
    """The build's private folder of training matrices in the cache (named by what they hold)."""
    key = {"classes": {n: mesh_digest(objects[n]) for n in sorted(objects)}, "config": config.to_dict()}
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    return cdir / f".train-{digest}"


def _training_matrices(
    summaries: Mapping[str, _ObjectSummary],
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
    (and every unoccluded instance to model Ns), so that is what each model meets.  Why
    ``occluded_copies = 0`` by default: docs/decisions/docstrings.md ("Occluded training
    copies: which model learns them").
    """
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


def _train_models(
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


def _is_local(scheduler: str | Client, client: Client) -> bool:
    """Whether the cluster's workers are processes of this machine started for this run."""
    if isinstance(scheduler, str):
        return parse_scheduler(scheduler)[0] == "local"
    from distributed import LocalCluster

    return isinstance(getattr(client, "cluster", None), LocalCluster)


@contextmanager
def _runner(scheduler: str | Client | None, n_jobs: int, progress: bool) -> Iterator[tuple[Runner, bool]]:
    """(runner, whether its workers share this machine's filesystem for certain)."""
    if scheduler is None:
        yield LocalRunner(n_jobs), True
        return
    with connect(scheduler, progress=progress) as client:
        yield DaskRunner(client), _is_local(scheduler, client)


@contextmanager
def _cache_folder(cache_dir: str | Path | None, shared: bool, scheduler: object) -> Iterator[Path]:
    """The samples cache: the user's folder, or a temporary one removed afterwards (only when
    the workers are on this machine: a cluster's workers read the training matrices from it)."""
    if cache_dir is not None:
        yield Path(cache_dir)
        return
    if not shared:
        raise ClusterError(
            f"a build on the Dask cluster {scheduler} needs cache_dir (--cache-dir) on a path every worker "
            "can read (a shared filesystem): the workers read the training matrices from it"
        )
    with tempfile.TemporaryDirectory(prefix="thor-build-") as tmp:
        yield Path(tmp)


def _check_visible(runner: Runner, cdir: Path) -> None:
    """Every Dask worker must see the cache folder (the stamp ``check_cache_dir`` wrote)."""
    if not isinstance(runner, DaskRunner):
        return
    stamp = str(cdir.absolute() / "trainset.json")
    seen = runner.client.run(os.path.isfile, stamp)
    blind = sorted(w for w, ok in seen.items() if not ok)
    if blind:
        raise ClusterError(
            f"the cache folder {cdir.absolute()} is not visible on Dask workers {blind}; give --cache-dir a "
            "path on a filesystem every worker mounts at the same place"
        )


def build_library(
    meshes: Mapping[str, trimesh.Trimesh] | str | Path | list[Any] | None,
    out: str | Path,
    config: LibraryConfig = LibraryConfig(),
    *,
    cache_dir: str | Path | None = None,
    overwrite: bool = False,
    progress: bool = True,
    scheduler: str | Client | None = None,
) -> BuildReport:
    """Build a library at ``out`` from ``meshes`` (a folder, files, a name -> mesh mapping,
    or ``None`` for the embedded procedural objects).

    ``cache_dir`` keeps each object's samples so an interrupted build resumes where it
    stopped (it must have been made with the same training-set parameters); without it the
    samples go to a temporary folder.  ``scheduler`` runs the tasks on a Dask cluster
    (:mod:`thor.parallel.cluster`: ``"local:N"``, ``"tcp://HOST:8786"`` or a ``distributed.Client``)
    instead of ``config.n_jobs`` local processes; the library is the same file for file.  A
    remote cluster needs ``cache_dir`` on a path all its workers can read.  The library
    directory appears atomically.  Raises :class:`~thor.errors.LibraryInputError` for fewer
    than two classes; warns :class:`~thor.errors.LibraryCostWarning` when the estimated time
    exceeds ``config.max_build_seconds``.
    """
    stage = _Stages()
    with stage("load meshes"):
        objects = _resolve_meshes(meshes)
        if len(objects) < 2:
            raise LibraryInputError(
                f"a library needs at least two classes, got {len(objects)} ({sorted(objects)}) from {meshes!r}; "
                "add meshes of other objects"
            )
    names = sorted(objects)
    _check_cost(len(names), config)
    with _runner(scheduler, config.n_jobs, progress) as (runner, shared):
        with _cache_folder(cache_dir, shared, scheduler) as cdir:
            check_cache_dir(cdir, config.trainset)
            _check_visible(runner, cdir)
            with stage("views -> descriptors"):
                summaries, cached, write_s = _all_samples(objects, config, cdir, runner, progress)
            workdir = _training_dir(cdir, objects, config)
            try:
                with stage("training matrices"):
                    ns = _training_matrices(summaries, objects, config, cdir, workdir)
                with stage("classifiers"):
                    models, metrics, stats = _train_models(workdir, ns, names, config, runner, progress)
            finally:
                shutil.rmtree(workdir, ignore_errors=True)
    with stage("write library"):
        manifest = {
            "params": config.trainset.tops.to_dict(),
            "config": config.to_dict(),
            "classes": names,
            "n_slices": ns,
            "groups": list(GROUPS),
            "metrics": metrics,
            "rule_codes": {n: summaries[n].rule_codes for n in names},
            "view_extents_mm": {n: summaries[n].view_extents_mm for n in names},
            "n_samples": {n: summaries[n].n_samples for n in names},
            "skipped_views": {n: {str(k): v for k, v in summaries[n].skipped.items()} for n in names},
        }
        novelty, arrays = pack_stats(stats)
        if novelty is not None:
            manifest["novelty"] = novelty
        path = write_library(out, manifest, models, overwrite=overwrite, arrays=arrays)
    return BuildReport(
        path=Path(path),
        stage_seconds=stage.total(),
        peak_rss_mib=peak_rss_mib(children=True),
        stage_peak_rss_mib=stage.peak_mib,
        n_samples={n: summaries[n].n_samples for n in names},
        metrics=metrics,
        skipped_views={n: len(summaries[n].skipped) for n in names},
        cached_objects=cached,
        scheduler=None if scheduler is None else str(scheduler),
        tasks=list(runner.stats),
        worker_peak_rss_mib=worker_peaks(runner.stats),
        cache_write_seconds=write_s,
    )
