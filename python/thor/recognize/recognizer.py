"""The :class:`Recognizer`: one loaded library, frames in, one answer per instance out.

Parallelism: ``RecognizerParams(max_workers=2)`` spreads a frame's instances over a bounded
pool of processes (started once per recognizer, each loading the library itself and pinned
to ``blas_threads``; the per-instance work is mostly Python under the GIL, so threads do not
scale).  The workers import only thor's runtime and never re-run the caller's script, so a
script without an ``if __name__ == "__main__":`` guard starts them safely.  Use the
recognizer as a context manager (or call :meth:`Recognizer.close`) to stop them.  A pool is
never (re)started on a folder that no longer holds the library the recognizer loaded (its
:attr:`~thor.library.Library.fingerprint`): :class:`~thor.errors.LibraryChangedError`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import replace
from functools import partial
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray
from threadpoolctl import ThreadpoolController, threadpool_limits

from thor.camera import CameraIntrinsics
from thor.curvature import surface_flows
from thor.descriptor import diagrams, stack_diagrams
from thor.errors import FrameError, InvalidParameterError, LibraryChangedError, ThorError, WorkerError
from thor.faces import analyze_faces, model_sets
from thor.frames import FrameParams, InstanceResult, extract_instances, process_instance
from thor.groups import GROUPS
from thor.library import Library
from thor.normalize import NormalizedView, mirror, occluded_end_is_low
from thor.parallel.pool import WorkerPool
from thor.recognize.decision import choose, choose_sized, open_set, restrict, support_novelty
from thor.recognize.params import RecognizerParams
from thor.recognize.results import Evidence, FrameRecognition, InstanceRecognition

if TYPE_CHECKING:
    from thor.segment import Segmentation, SegmentParams


#: Environment variables that set the BLAS / OpenMP thread counts of a worker process.
_BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")

_WORKER: Recognizer | None = None
_BLAS: ThreadpoolController | None = None


@contextmanager
def _timed(timings: dict[str, float], stage: str) -> Iterator[None]:
    """Record the wall time of the block in ``timings[stage]`` (milliseconds); a stage that
    raises records nothing, so a failed instance's timings are those of its finished stages."""
    t = time.perf_counter()
    yield
    timings[stage] = (time.perf_counter() - t) * 1e3


def _blas() -> ThreadpoolController:
    """One controller per process: its library scan (~0.7 ms) is done once; a limit
    through it costs ~13 us."""
    global _BLAS
    if _BLAS is None:
        _BLAS = ThreadpoolController()
    return _BLAS


def _start_worker(
    library_path: str, params: RecognizerParams, fingerprint: str | None = None
) -> Callable[[InstanceResult, bool], InstanceRecognition]:
    """Worker set-up (:class:`thor.parallel.pool.WorkerPool`, which also ends each worker with its
    owner): load the library once per worker, pin BLAS threads; returns the task function.
    ``fingerprint``: the owner's library (:attr:`Library.fingerprint`); another library now at
    ``library_path`` is a :class:`~thor.errors.LibraryChangedError`."""
    global _WORKER
    if params.blas_threads is not None:
        threadpool_limits(params.blas_threads)  # this worker process only
    library = Library.load(library_path)
    if fingerprint is not None and library.fingerprint != fingerprint:
        raise LibraryChangedError(f"library {library_path} is not the one its recognizer loaded")
    _WORKER = Recognizer(library, replace(params, max_workers=1))
    return _work


def _work(res: InstanceResult, use_heuristics: bool) -> InstanceRecognition:
    assert _WORKER is not None, "worker process without a library (set-up not run)"
    return _WORKER._instance(res, use_heuristics)


def _failed_stage(stage: str, timings: Mapping[str, float]) -> str:
    """Where an instance failed: ``stage`` of the chain, or -- once the view exists -- the
    first stage of :meth:`Recognizer.recognize_view` that recorded no time."""
    if stage != "descriptor":
        return stage
    return next((s for s in ("descriptor", "faces", "classify") if s not in timings), "classify")


def _size(res: InstanceResult) -> int:
    return 0 if res.cloud is None else int(res.cloud.points.shape[0])


class Recognizer:
    """Recognizes the instances of frames with one loaded :class:`~thor.library.Library`.

    With ``params.max_workers > 1`` the worker pool starts on the first frame (or at
    :meth:`start`) and lives until :meth:`close` (or the end of a ``with`` block).  Its
    start-up is never part of a frame's ``total_ms``: ``startup_ms_`` holds the wall time (ms)
    of the last pool start (``None`` before any)."""

    def __init__(self, library: Library, params: RecognizerParams = RecognizerParams()) -> None:
        self.library = library
        self.params = params
        self._pool: WorkerPool | ThreadPoolExecutor | None = None
        self._running = False
        self.startup_ms_: float | None = None
        self.novelty_kind_, self.max_novelty_ = open_set(library, params)

    def __enter__(self) -> Recognizer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> Recognizer:
        """Start the worker pool now (it otherwise starts on the first frame, before that
        frame's clock starts); ``startup_ms_`` records how long it took.  Returns ``self``."""
        if self.params.max_workers > 1:
            pool = self._executor()
            if isinstance(pool, WorkerPool):
                self._start(pool)
            else:
                self._running = True
        return self

    def _start(self, pool: WorkerPool) -> None:
        if not self._running:  # the workers load the library from its folder: it must be ours
            self._check_pinned()
        t = time.perf_counter()
        try:
            pool.start()
        except WorkerError as exc:
            self._check_pinned()  # replaced between that check and the workers' load
            raise self._broken(exc) from exc
        if not self._running:
            self._running = True
            self.startup_ms_ = (time.perf_counter() - t) * 1e3

    def _check_pinned(self) -> None:
        """Raise :class:`~thor.errors.LibraryChangedError` unless the library's folder still
        holds the library this recognizer loaded (:attr:`Library.fingerprint`): workers
        (re)started on another library would answer some instances from it."""
        from thor.library.format import manifest_fingerprint, read_manifest

        path = self.library.path
        try:
            now = manifest_fingerprint(read_manifest(path))
        except ThorError as exc:
            raise LibraryChangedError(
                f"library {path} can no longer be read ({exc}); this recognizer loaded it and does not start "
                "workers without it: load the library again (restart thor serve)"
            ) from None
        if now != self.library.fingerprint:
            raise LibraryChangedError(
                f"library {path} was changed or replaced since this recognizer loaded it (manifest sha256 "
                f"{self.library.fingerprint[:12]}... is now {now[:12]}...); its workers are not started on "
                "another library: load the library again (restart thor serve)"
            )

    def _broken(self, exc: WorkerError) -> WorkerError:
        """Forget a broken pool (the next frame starts a new one) and say what happened."""
        self._pool = None
        self._running = False
        return WorkerError(
            f"library {self.library.path}: {exc}; run with max_workers=1 to see the error in this process"
        )

    def close(self) -> None:
        """Stop the worker pool (if any); the recognizer can still be used (it restarts)."""
        if isinstance(self._pool, ThreadPoolExecutor):
            self._pool.shutdown(wait=True, cancel_futures=True)
        elif self._pool is not None:
            self._pool.close()
        self._pool = None
        self._running = False

    def _executor(self) -> WorkerPool | ThreadPoolExecutor:
        if self._pool is None:
            p = self.params
            if p.executor == "thread":
                self._pool = ThreadPoolExecutor(max_workers=p.max_workers)
            else:
                # The pool watches for the owner's death in each worker itself (after its fork);
                # BLAS is pinned through the environment so that no BLAS thread exists at the fork.
                blas = {} if p.blas_threads is None else {v: str(p.blas_threads) for v in _BLAS_THREAD_VARS}
                args = (str(self.library.path), p, self.library.fingerprint)
                self._pool = WorkerPool(p.max_workers, _start_worker, args, env=blas)
        return self._pool

    def _check(self) -> None:
        lib_s = self.library.params_.sigma_s
        if self.params.preprocess.sigma_s != lib_s:
            raise InvalidParameterError(
                f"preprocess.sigma_s = {self.params.preprocess.sigma_s} but library {self.library.path} "
                f"was built with sigma_s = {lib_s}; use the library's scale"
            )

    def recognize_frame(
        self,
        depth: NDArray[Any],
        labels: NDArray[Any],
        intrinsics: CameraIntrinsics,
        color: NDArray[Any] | None = None,
        *,
        instance_ids: Iterable[int] | None = None,
        use_heuristics: bool | None = None,
        frame_params: FrameParams | None = None,
    ) -> FrameRecognition:
        """Recognize every instance (or ``instance_ids``) of a frame.

        ``depth`` (H, W) raw (metres = raw x ``params.frame.depth_unit``), ``labels`` (H, W)
        integer instance ids, ``color`` optional (H, W, 3).  ``frame_params`` overrides
        ``params.frame`` for this frame (e.g. a dataset's depth unit and background ids).
        Mismatched images, or an id in
        ``instance_ids`` that does not occur in ``labels``, raise
        :class:`~thor.errors.FrameError`; any per-instance problem is a ``"failed"`` result.
        """
        self._check()
        if self.params.max_workers > 1 and not self._running:
            self.start()  # the pool's start-up is the recognizer's (startup_ms_), not this frame's
        t0 = time.perf_counter()
        fp = self.params.frame if frame_params is None else frame_params
        if instance_ids is not None:
            wanted = sorted({int(i) for i in instance_ids})
            present = set(np.unique(np.asarray(labels)).tolist()) if wanted else set()
            missing = [i for i in wanted if i not in present]
            if missing:
                raise FrameError(
                    f"instance ids {missing} do not occur in the label map (ids present: "
                    f"{sorted(present - set(fp.background_ids))}); check the "
                    "ground truth against the labels image"
                )
            instance_ids = wanted
        instances = extract_instances(depth, labels, intrinsics, color, params=fp, instance_ids=instance_ids)
        t_extract = (time.perf_counter() - t0) * 1e3
        heur = self.params.use_heuristics if use_heuristics is None else use_heuristics
        items = list(instances.values())
        if self.params.max_workers > 1 and len(items) > 1:
            pool = self._executor()
            # Largest clouds first: the frame waits for its slowest instance, so the big
            # ones must not start last.
            order = sorted(range(len(items)), key=lambda k: -_size(items[k]))
            todo = [items[k] for k in order]
            if isinstance(pool, WorkerPool):
                self._start(pool)
                try:
                    done = pool.map([(r, heur) for r in todo])
                except WorkerError as exc:
                    raise self._broken(exc) from exc
            else:
                done = list(pool.map(lambda r: self._instance(r, heur), todo))
            results = sorted(done, key=lambda r: r.instance_id)  # back in id order, as extracted
        else:
            results = [self._instance(r, heur) for r in items]
        return FrameRecognition(
            instances=results,
            total_ms=(time.perf_counter() - t0) * 1e3,
            timings_ms={"extract": t_extract},
        )

    def recognize_depth(
        self,
        depth: NDArray[Any],
        intrinsics: CameraIntrinsics,
        segment: SegmentParams | None = None,
        color: NDArray[Any] | None = None,
        *,
        use_heuristics: bool | None = None,
        confident_merges: bool = True,
    ) -> tuple[Segmentation, FrameRecognition]:
        """Segment a depth frame (:func:`thor.segment.segment_depth`; depth unit and range from
        ``segment``) and recognize every segment.  With ``segment.merge`` on and ``confident_merges``
        a split-mask merge candidate is merged only if the union's answer is more confident than
        both parts' (the paper's object unity, Sec. I).  Returns the segmentation and the recognition."""
        from thor.segment import SegmentParams, segment_depth

        sp = SegmentParams() if segment is None else segment
        fp = FrameParams(
            depth_unit=sp.depth_unit,
            depth_range=sp.depth_range,
            occlusion_margin=self.params.frame.occlusion_margin,
        )

        def confident(labels: NDArray[np.int32], a: int, b: int) -> bool:
            run = partial(self.recognize_frame, depth, use_heuristics=use_heuristics, frame_params=fp)
            parts = run(labels, intrinsics, color, instance_ids=[a, b]).instances
            joint = run(np.where(labels == b, a, labels), intrinsics, color, instance_ids=[a]).instances[0]
            best_part = max([r.probability or 0.0 for r in parts if r.status != "failed"], default=0.0)
            return joint.status != "failed" and (joint.probability or 0.0) > best_part

        seg = segment_depth(depth, intrinsics, sp, accept_merge=confident if confident_merges else None)
        ids = range(1, seg.n_instances + 1)
        result = self.recognize_frame(
            depth, seg.labels, intrinsics, color, instance_ids=ids, use_heuristics=use_heuristics, frame_params=fp
        )
        t_segment = sum(seg.timings_ms.values())
        return seg, replace(
            result, total_ms=result.total_ms + t_segment, timings_ms={**result.timings_ms, "segment": t_segment}
        )

    def _instance(self, res: InstanceResult, use_heuristics: bool) -> InstanceRecognition:
        stage = "extract"
        timings: dict[str, float] = {}
        try:
            # the instance-view chain of every caller (its error policy and its timings);
            # colours are not carried: recognition reads geometry only
            res = process_instance(res, self.params.preprocess, keep_colors=False)
            timings = dict(res.timings_ms)
            if res.view is None:
                stage = res.stage or "extract"
                raise (
                    res.error
                    if res.error is not None
                    else InvalidParameterError(f"instance {res.instance_id}: no view")
                )
            stage = "descriptor"
            return self.recognize_view(res.view, res.instance_id, use_heuristics=use_heuristics, timings=timings)
        except Exception as exc:  # every failure becomes a result with its reason, never a dropped instance
            return InstanceRecognition(
                instance_id=res.instance_id,
                status="failed",
                reason=f"{type(exc).__name__}: {exc}",
                stage=_failed_stage(stage, timings),
                timings_ms=timings,
            )

    def recognize_view(
        self,
        view: NormalizedView,
        instance_id: int = 0,
        *,
        use_heuristics: bool | None = None,
        timings: dict[str, float] | None = None,
    ) -> InstanceRecognition:
        """Recognize one view-normalized cloud (scaled units, boundary flags set)."""
        heur = self.params.use_heuristics if use_heuristics is None else use_heuristics
        timings = dict(timings or {})
        ev = self.evidence(view, instance_id, use_heuristics=heur, timings=timings)
        return self.decide(ev, instance_id, timings=timings)

    def evidence(
        self,
        view: NormalizedView,
        instance_id: int = 0,
        *,
        use_heuristics: bool | None = None,
        timings: dict[str, float] | None = None,
    ) -> Evidence:
        """The descriptor and face stages of :meth:`recognize_view`: what the models see
        (also what :func:`thor.calibrate.calibrate_library` fits on).  ``timings`` (ms per
        stage) is filled in place when given.  Raises the descriptor's and face analysis'
        typed errors (:class:`~thor.errors.ThorValueError`) for a view they cannot read."""
        lib, p = self.library, self.params
        heur = p.use_heuristics if use_heuristics is None else use_heuristics
        timings = {} if timings is None else timings
        with _timed(timings, "descriptor"):
            occluded = bool(view.boundary.any())
            flipped = occluded and occluded_end_is_low(view, p.end_bin, p.end_bins)
            if flipped:  # the occluded end goes last: rotate pi about z (= mirror in x and y)
                view = mirror(view, "xy")
            dgms = diagrams(view.points, lib.params_)
            n = min(len(dgms), lib.n_slices_) if occluded else lib.n_slices_
            x = stack_diagrams(dgms[:n], lib.params_, n, f"instance {instance_id}", strict=False)

        with _timed(timings, "faces"):
            analysis = analyze_faces(view, p.faces, name=f"instance {instance_id}")
            relation = analysis.relation
            if heur:
                flows = surface_flows(view, analysis) if relation.primary_rank == "mid" else None
                groups = list(model_sets(relation, flows))
            else:
                groups = list(GROUPS)
        return Evidence(x=x, n=n, groups=groups, relation=relation, occluded=occluded, flipped=flipped, view=view)

    def decide(
        self,
        ev: Evidence,
        instance_id: int = 0,
        *,
        timings: dict[str, float] | None = None,
        temperatures: Mapping[str, float] | None = None,
        novelty_kind: Literal["support", "combined"] | None = None,
    ) -> InstanceRecognition:
        """The classify stage of :meth:`recognize_view` on :meth:`evidence`: model scores
        (each group's logits divided by its temperature: ``temperatures``, else the library's
        calibration when ``params.calibrated``; ``{}``: the models' own), the decision (paper
        Sec. IV-D3), the size check and the novelty (of ``novelty_kind``, else the
        recognizer's), and open-set rejection.  ``timings`` gains ``"classify"`` (ms)."""
        lib, p = self.library, self.params
        timings = {} if timings is None else timings
        x, n, groups, relation, view = ev.x, ev.n, ev.groups, ev.relation, ev.view
        occluded, flipped = ev.occluded, ev.flipped
        temps: Mapping[str, float] = {}
        if temperatures is not None:
            temps = temperatures
        elif p.calibrated and lib.calibration_ is not None:
            temps = lib.calibration_.temperatures
        with _timed(timings, "classify"):
            if p.blas_threads is None:
                scores = {g: lib.model_scores(g, n, x.reshape(1, -1), temps.get(g, 1.0)) for g in groups}
            else:
                with _blas().limit(limits=p.blas_threads, user_api="blas"):
                    scores = {g: lib.model_scores(g, n, x.reshape(1, -1), temps.get(g, 1.0)) for g in groups}
            probas = {g: pr[0] for g, (pr, _, _, _) in scores.items()}
            energies = [float(e[0]) for _, e, _, _ in scores.values() if e is not None]
            distances = [float(d[0]) for _, _, d, _ in scores.values() if d is not None]
            fits = None
            if p.size_check and lib.view_extents_ is not None:
                fits = lib.view_extents_.plausible(
                    view.extents / lib.params_.sigma_s, occluded, p.size_tolerance, p.size_margin_m
                )
        probas, pr, label_index, best, sized = choose_sized(lib, p, probas, fits, groups, relation.code)
        excluded = int(np.count_nonzero(~fits)) if sized and fits is not None else None
        uncalibrated = None
        if temps and any(temps.get(g, 1.0) != 1.0 for g in groups):
            raw = {g: pr_[0] for g, (_, _, _, pr_) in scores.items()}
            if excluded is not None and fits is not None:
                raw = {g: restrict(r, fits) for g, r in raw.items()}
            raw_pr, raw_index, _ = choose(lib, p, raw, groups, relation.code)
            uncalibrated = (lib.classes_[raw_index], float(raw_pr[raw_index]))
        order = np.argsort(-pr, kind="stable")[: p.top_k]
        top = [(lib.classes_[i], float(pr[i])) for i in order]
        prob = float(pr[label_index])
        distance = float(np.mean(distances)) if len(distances) == len(groups) else None
        kind = self.novelty_kind_ if novelty_kind is None else novelty_kind
        novelty = support_novelty(probas, groups, label_index)
        cal = lib.calibration_
        if kind == "combined":
            if distance is None or cal is None:  # the recognizer checked the library; a model without statistics
                kind = "support"
            else:
                novelty = cal.combined(novelty, distance)
        rejected = (
            prob < p.min_probability
            or (p.reject_below is not None and prob < p.reject_below)
            or (self.max_novelty_ is not None and novelty > self.max_novelty_)
        )
        return InstanceRecognition(
            instance_id=instance_id,
            status="unknown" if rejected else "ok",
            label=None if rejected else lib.classes_[label_index],
            probability=prob,
            novelty=novelty,
            novelty_kind=kind,
            distance=distance,
            uncalibrated=uncalibrated,
            energy=float(np.mean(energies)) if len(energies) == len(groups) else None,
            top_k=top,
            groups=groups,
            n_slices=n,
            occluded=occluded,
            flipped=flipped,
            relation=relation.code,
            predictions={g: (lib.classes_[best[g]], float(probas[g][best[g]])) for g in groups},
            size_excluded=excluded,
            timings_ms=timings,
        )
