"""Library generation (paper Sec. IV): meshes -> training samples (:mod:`thor.library.trainset`)
-> one classifier per group (front/side/top) and slice count n = 1 .. Ns -> a verified,
versioned library directory (:mod:`thor.library.format`).  ``build_library(None, "lib/")``
builds from the embedded procedural objects; ``Library.load("lib/")`` loads one.

A build runs five stages -- load meshes, views -> descriptors, training matrices,
classifiers, write library -- each timed (wall seconds) with the building process's peak
resident memory at its end (:class:`BuildReport`).  The work is tasks
(:mod:`thor.parallel.cluster`, :mod:`thor.library.tasks`): one per (object, chunk of views),
then one per (group, n) classifier, on ``config.n_jobs`` local processes or a Dask cluster
(``scheduler=``), each with one BLAS thread, so the library does not depend on where its
tasks ran.  Memory stays flat: one object's samples at a time, and a model task reads only
its own rows.  Measurements: docs/decisions.md ("Library build: flat memory").
"""

from __future__ import annotations

import json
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

from thor._extras import requires
from thor.errors import ClusterError, LibraryCostWarning, LibraryInputError
from thor.groups import GROUPS
from thor.library.config import LibraryConfig
from thor.library.format import write_library
from thor.library.novelty import pack_stats
from thor.library.tasks import (
    MeshPayload,
    all_samples,
    heldout_masks,
    heldout_views,
    stack_slices,
    train_models,
    training_dir,
    training_matrices,
)
from thor.library.tasks import view_extents_mm as view_extents_mm
from thor.library.trainset import check_cache_dir
from thor.parallel import DaskRunner, LocalRunner, Runner, TaskStats, connect, parse_scheduler, worker_peaks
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
        return json.dumps(self.to_dict(), indent=1, default=float, allow_nan=False)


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
                summaries, cached, write_s = all_samples(objects, config, cdir, runner, progress)
            workdir = training_dir(cdir, objects, config)
            try:
                with stage("training matrices"):
                    ns = training_matrices(summaries, objects, config, cdir, workdir)
                with stage("classifiers"):
                    models, metrics, stats = train_models(workdir, ns, names, config, runner, progress)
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
