"""Library generation (paper Sec. IV): meshes -> training samples
(:mod:`thor.library.trainset`) -> one classifier per group (front/side/top) and slice
count n = 1 .. Ns -> a verified, versioned library directory (:mod:`thor.library.format`).

``build_library(None, "lib/")`` builds from the embedded procedural objects;
``Library.load("lib/")`` (:mod:`thor.library.load`) verifies and loads one for recognition.

A build runs four stages -- load meshes, views -> descriptors, classifiers, write
library -- each timed (wall seconds) with the building process's peak resident memory at
its end, reported in :class:`BuildReport`.
"""

from __future__ import annotations

import json
import logging
import os
import resource
import time
import warnings
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sklearn.exceptions import ConvergenceWarning
from sklearn.pipeline import Pipeline
from threadpoolctl import threadpool_limits
from tqdm.auto import tqdm

from thor._extras import requires
from thor._workers import exit_with_parent
from thor.errors import LibraryCostWarning, LibraryInputError
from thor.library.classifiers import make_classifier
from thor.library.config import LibraryConfig, TrainsetConfig
from thor.library.format import write_library
from thor.library.novelty import MahalanobisStats, fit_model_stats, pack_stats
from thor.library.trainset import (
    ObjectSamples,
    check_cache_dir,
    load_cached_samples,
    object_samples,
    store_samples,
    view_chunks,
)
from thor.synthetic.meshes import load_mesh_set
from thor.synthetic.views import GROUPS

with requires("train", "building a library (thor.library.build)"):
    import trimesh
    from joblib import Parallel, delayed

__all__ = [
    "BuildReport",
    "build_library",
    "estimate_build_seconds",
    "heldout_masks",
    "stack_slices",
]


log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BuildReport:
    """What a build did: per-stage wall time (s); peak RSS (MiB) of the build and, per
    stage, of the building process up to the end of that stage (worker processes are in
    the total once they have exited); sample counts, per-model held-out accuracy, skipped views."""

    path: Path
    stage_seconds: dict[str, float]
    peak_rss_mib: float
    stage_peak_rss_mib: dict[str, float]
    n_samples: dict[str, int]
    metrics: dict[str, dict[str, Any]]
    skipped_views: dict[str, int]
    cached_objects: list[str]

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
#: modelled.  Per group and slice count, an MLP costs 6.3e-11 s per fitted
#: sample x forward multiply-add x max_epochs (fits the 17-object 10-degree build: 1086 s
#: measured, early stopping included); a calibrated SVM costs 1.9e-10 s per (fold
#: samples)^2 x feature x fold (fits 547 s for 17 objects at 15 degrees; the measured
#: growth is samples^1.81, so the quadratic model overestimates larger builds).
#: Constant-feature removal keeps ~66 % of the pixels; a group holds ~1.22/3 of the samples.
_VIEW_CORE_SECONDS = 0.018
_VIEW_CORE_SECONDS_SENSOR = 0.031
_MLP_SECONDS_PER_MAC = 6.3e-11
_SVM_SECONDS_PER_PAIR_FEATURE = 1.9e-10
_KEPT_FEATURES = 0.66
_GROUP_SHARE = 1.22


def estimate_build_seconds(n_objects: int, config: LibraryConfig, n_slices: int = 7) -> float:
    """Estimated wall time (s) of a build on a 2-core machine, from the measured rates
    above: samples, plus for each of the 3 groups and each slice count n = 1 .. n_slices
    an MLP (``max_epochs`` epochs) or a calibrated SVM (quadratic in samples)."""
    ts, cl = config.trainset, config.classifier
    views = n_objects * ts.n_views
    per_view = _VIEW_CORE_SECONDS_SENSOR if ts.noise is not None or ts.outlier_removal else _VIEW_CORE_SECONDS
    seconds = 5.0 + views * per_view / min(config.n_jobs, 2)
    train = views * (4 if ts.mirror else 1) * (1 - config.heldout_fraction) * _GROUP_SHARE / 3
    for n in range(1, n_slices + 1):
        feats = _KEPT_FEATURES * n * ts.tops.pi_size if cl.remove_constant else n * ts.tops.pi_size
        if cl.kind == "mlp":
            layers = (feats, *cl.hidden_layers, n_objects)
            macs = sum(a * b for a, b in zip(layers[:-1], layers[1:], strict=True))
            fit = train * (1 - cl.validation_fraction)
            seconds += 3 * _MLP_SECONDS_PER_MAC * fit * macs * cl.max_epochs
        else:
            fold = train * (1 - 1 / cl.calibration_cv)
            seconds += 3 * _SVM_SECONDS_PER_PAIR_FEATURE * fold**2 * feats * cl.calibration_cv
    return seconds


def _resolve_meshes(
    meshes: Mapping[str, trimesh.Trimesh] | str | Path | list[Any] | None,
) -> dict[str, trimesh.Trimesh]:
    if meshes is None:
        from thor.synthetic.procedural import default_objects

        return dict(default_objects())
    if isinstance(meshes, Mapping):
        return dict(meshes)
    return dict(load_mesh_set(meshes))


def _samples_task(
    mesh: trimesh.Trimesh, views: range, config: TrainsetConfig, tolerance: float, owner_pid: int
) -> ObjectSamples:
    from thor.faces import FaceParams, analyze_faces

    exit_with_parent(owner_pid)  # a killed build takes its workers with it

    fp = FaceParams(tolerance=tolerance)
    with threadpool_limits(1):  # one BLAS thread per worker process (competing BLAS threads doubled training time)
        return object_samples(mesh, views, config, relation=lambda v: analyze_faces(v, fp).relation.code)


def view_extents_mm(extents: NDArray[np.floating]) -> list[list[int]]:
    """The distinct sorted view extents of one class in whole millimetres (>= 1), as the
    manifest stores them for the recognizer's size check: mirror copies and neighbouring
    views collapse, so the list stays short (~2.8k rows for 21 YCB objects at 20°)."""
    mm = np.maximum(np.rint(np.asarray(extents, dtype=np.float64) * 1000.0), 1).astype(np.int64)
    return [[int(v) for v in row] for row in np.unique(mm, axis=0)]


def heldout_masks(samples: Mapping[str, ObjectSamples], config: LibraryConfig) -> dict[str, NDArray[np.bool_]]:
    """Per class (in sorted order), the held-out mask over its samples: a seeded choice of
    ``heldout_fraction`` of its views, all mirror images of a view together."""
    rng = np.random.default_rng(config.random_state)
    out = {}
    for name in sorted(samples):
        views = np.unique(samples[name].view)
        n_out = int(round(config.heldout_fraction * views.size))
        held = rng.choice(views, size=n_out, replace=False) if n_out else np.array([], dtype=views.dtype)
        out[name] = np.isin(samples[name].view, held)
    return out


def _peak_rss_mib(children: bool = True) -> float:
    """Peak resident memory (MiB) of this process, or of it and its finished children."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    if children:
        peak = max(peak, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
    return peak / 1024.0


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
        self.peak_mib[name] = _peak_rss_mib(children=False)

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


def _all_samples(
    objects: Mapping[str, trimesh.Trimesh], config: LibraryConfig, cdir: Path | None, progress: bool
) -> tuple[dict[str, ObjectSamples], list[str]]:
    """Every object's samples: cached objects load, the others render in parallel over
    (object, view chunk) and are cached as soon as they are complete.  Returns (samples
    by class, the classes that came from the cache)."""
    names = sorted(objects)
    if cdir is not None:
        check_cache_dir(cdir, config.trainset)
    cached = [n for n in names if cdir is not None and (cdir / f"{n}.npz").exists()]
    todo = [n for n in names if n not in cached]
    chunks_per = max(1, 2 * config.n_jobs)
    tasks = [(n, ch) for n in todo for ch in view_chunks(config.trainset.n_views, chunks_per)]
    parts: dict[str, list[ObjectSamples]] = {n: [] for n in todo}
    samples: dict[str, ObjectSamples] = {}
    if tasks:
        results = Parallel(n_jobs=config.n_jobs, return_as="generator")(
            delayed(_samples_task)(objects[n], ch, config.trainset, config.face_tolerance, os.getpid())
            for n, ch in tasks
        )
        bar = tqdm(total=len(tasks), desc="views -> descriptors", unit="chunk", disable=not progress)
        remaining = {n: sum(1 for m, _ in tasks if m == n) for n in todo}
        for (n, _), part in zip(tasks, results, strict=True):
            parts[n].append(part)
            bar.update(1)
            remaining[n] -= 1
            if remaining[n] == 0:  # object complete: cache it now, so a crash loses only the rest
                samples[n] = ObjectSamples.concatenate(parts.pop(n))
                store_samples(n, objects[n], samples[n], cdir)
        bar.close()
    if cdir is not None:
        for n in cached:
            samples[n] = load_cached_samples(n, objects[n], cdir)
    for n in names:
        if samples[n].skipped:
            log.info(
                "class %s: %d views skipped, e.g. %s",
                n,
                len(samples[n].skipped),
                next(iter(samples[n].skipped.values())),
            )
    return samples, cached


def _train_models(
    samples: Mapping[str, ObjectSamples], config: LibraryConfig, progress: bool
) -> tuple[
    dict[tuple[str, int], Pipeline], dict[str, dict[str, Any]], int, dict[tuple[str, int], MahalanobisStats | None]
]:
    """One classifier per (group, n) for n = 1 .. Ns on the non-held-out samples of the
    group: (models, per-model metrics, Ns, per-model Mahalanobis statistics of
    :mod:`thor.library.novelty`).

    Model n learns the first n slices of every whole view and the occluded copies with
    exactly n slices: the recognizer sends an occluded instance of k slices to model k
    (and every unoccluded instance to model Ns), so that is what each model meets.
    Measured on 21 YCB-Video classes at 20° with one occluded copy per view
    (``benches/bench_accuracy.py``, 3 seeds x 6 scenes, heuristics), giving every copy to
    every model instead scored 90.7 +- 2.0 / 75.1 +- 4.1 % on the robot / handheld clutter
    configurations (this rule: 90.8 +- 0.8 / 81.5 +- 2.4; no copies: 89.0 +- 1.3 /
    84.4 +- 3.6) and 19/21 real YCB-Video instances (this rule 14/21, no copies 16/21):
    unoccluded handheld objects lost 10 points to the copies of larger objects that look like
    them.  Neither is better than no copies everywhere, hence ``occluded_copies = 0`` by default."""
    names = sorted(samples)
    tops = config.trainset.tops
    ns = int(max(int(s.n_slices.max()) for s in samples.values()))
    held = heldout_masks(samples, config)
    labels = np.concatenate([np.full(samples[n].n_samples, i, dtype=np.int32) for i, n in enumerate(names)])
    heldout = np.concatenate([held[n] for n in names])
    joined = ObjectSamples.concatenate([samples[n] for n in names])
    images, groups, n_sl, occluded = joined.images, joined.groups, joined.n_slices, joined.occluded
    models: dict[tuple[str, int], Pipeline] = {}
    metrics: dict[str, dict[str, Any]] = {}
    stats: dict[tuple[str, int], MahalanobisStats | None] = {}
    bar = tqdm(total=3 * ns, desc="classifiers", unit="model", disable=not progress)
    for gi, g in enumerate(GROUPS):
        in_g = groups[:, gi]
        tr, te = in_g & ~heldout, in_g & heldout
        present = np.unique(labels[tr])
        if present.size < 2:
            raise LibraryInputError(
                f"group {g!r} has training views of {present.size} class(es) only; use a finer view_step_deg"
            )
        for n in range(1, ns + 1):
            copies_of_n = occluded & (n_sl == n)
            trn, te_whole, te_occ = tr & (~occluded | copies_of_n), te & ~occluded, te & copies_of_n
            x = stack_slices(images, n_sl, n, tops.pad_value).astype(config.classifier.dtype, copy=False)
            clf = make_classifier(config.classifier, config.random_state)
            if config.classifier.kind == "mlp":  # small groups: a batch cannot exceed the data
                fit_part = int(trn.sum() * (1 - config.classifier.validation_fraction)) - 1
                clf.set_params(mlp__batch_size=max(1, min(config.classifier.batch_size, fit_part)))
            t_fit = time.perf_counter()
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", ConvergenceWarning)
                clf.fit(x[trn], labels[trn])
            notes = [str(w.message) for w in caught if issubclass(w.category, ConvergenceWarning)]
            fit_s = time.perf_counter() - t_fit
            acc = float(np.mean(clf.predict(x[te_whole]) == labels[te_whole])) if te_whole.any() else None
            acc_occ = float(np.mean(clf.predict(x[te_occ]) == labels[te_occ])) if te_occ.any() else None
            key = f"{g}/{n}"
            metrics[key] = {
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
                metrics[key]["epochs"] = int(clf[-1].n_iter_)
            models[(g, n)] = clf
            stats[(g, n)] = fit_model_stats(clf, x[trn], labels[trn])
            log.info(
                "model %s: held-out accuracy %s on %d views (trained on %d, %.1f s%s)",
                key,
                "n/a" if acc is None else f"{acc:.4f}",
                int(te_whole.sum()),
                int(trn.sum()),
                fit_s,
                "" if not notes else ", did not converge",
            )
            bar.set_postfix_str(f"{key}: " + ("no held-out views" if acc is None else f"{acc:.3f}"))
            bar.update(1)
    bar.close()
    return models, metrics, ns, stats


def build_library(
    meshes: Mapping[str, trimesh.Trimesh] | str | Path | list[Any] | None,
    out: str | Path,
    config: LibraryConfig = LibraryConfig(),
    *,
    cache_dir: str | Path | None = None,
    overwrite: bool = False,
    progress: bool = True,
) -> BuildReport:
    """Build a library at ``out`` from ``meshes`` (a folder, files, a name -> mesh mapping,
    or ``None`` for the embedded procedural objects).

    ``cache_dir`` keeps each object's samples so an interrupted build resumes where it
    stopped (it must have been made with the same training-set parameters).  The library
    directory appears atomically.  Raises :class:`~thor.errors.LibraryInputError` for
    fewer than two classes; warns :class:`~thor.errors.LibraryCostWarning` when the
    estimated time exceeds ``config.max_build_seconds``.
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
    with stage("views -> descriptors"):
        samples, cached = _all_samples(objects, config, Path(cache_dir) if cache_dir is not None else None, progress)
    with stage("classifiers"):
        models, metrics, ns, stats = _train_models(samples, config, progress)
    with stage("write library"):
        manifest = {
            "params": config.trainset.tops.to_dict(),
            "config": config.to_dict(),
            "classes": names,
            "n_slices": ns,
            "groups": list(GROUPS),
            "metrics": metrics,
            "rule_codes": {n: sorted({int(c) for c in np.unique(samples[n].relation) if c >= 0}) for n in names},
            "view_extents_mm": {n: view_extents_mm(samples[n].extents[~samples[n].occluded]) for n in names},
            "n_samples": {n: samples[n].n_samples for n in names},
            "skipped_views": {n: {str(k): v for k, v in samples[n].skipped.items()} for n in names},
        }
        novelty, arrays = pack_stats(stats)
        if novelty is not None:
            manifest["novelty"] = novelty
        path = write_library(out, manifest, models, overwrite=overwrite, arrays=arrays)
    return BuildReport(
        path=Path(path),
        stage_seconds=stage.total(),
        peak_rss_mib=_peak_rss_mib(),
        stage_peak_rss_mib=stage.peak_mib,
        n_samples={n: samples[n].n_samples for n in names},
        metrics=metrics,
        skipped_views={n: len(samples[n].skipped) for n in names},
        cached_objects=cached,
    )
