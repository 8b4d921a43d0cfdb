"""Test-time recognition (paper Sec. IV-D): per instance, occluded-end flip, slice count, face
analysis, model-set selection, and the decision by face-area relation then probability.

``Recognizer(Library.load("lib/")).recognize_frame(depth, labels, intrinsics)`` returns a
:class:`FrameRecognition` with one :class:`InstanceRecognition` per instance -- failed
instances included, with their reason, never dropped.

Open set (not in the paper, whose decision, Sec. IV-D3, always answers a library class):
every answer carries a ``novelty`` in [0, 1] beside its probability, and
``RecognizerParams(max_novelty=...)`` / ``reject_below`` answer ``"unknown"``; a library
calibrated by :func:`thor.library.calibration.calibrate_library` has its groups' logits
temperature-scaled (``RecognizerParams.calibrated``), and its stored threshold is
``max_novelty="calibrated"``.  With a library built with Mahalanobis statistics
(:mod:`thor.library.novelty`) and calibrated by this thor, the novelty is the combined score
(support and distance ranked against the known calibration instances); otherwise it is the
support novelty.  The measured choice of the score is recorded in
:mod:`thor.library.calibration`.

Parallelism: ``RecognizerParams(max_workers=2)`` spreads a frame's instances over a bounded
pool.  The default executor is processes (started once per :class:`Recognizer`, each loading
the library itself and pinned to ``blas_threads``): the per-instance work is mostly Python
and NumPy under the GIL, so threads do not scale.  The processes are :mod:`thor._pool`
workers, which import only thor's runtime and never re-run the caller's script, so a plain
script without an ``if __name__ == "__main__":`` guard starts them safely.  Use the
recognizer as a context manager (or call :meth:`Recognizer.close`) to stop the workers.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from functools import partial
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray
from threadpoolctl import ThreadpoolController, threadpool_limits

from thor._validate import check_bool, check_choice, check_int, check_number
from thor.camera import CameraIntrinsics
from thor.curvature import surface_flows
from thor.descriptor import diagrams, stack_diagrams
from thor.errors import FrameError, InvalidParameterError, NotCalibratedError, WorkerError
from thor.faces import FaceParams, FaceRelation, analyze_faces, model_sets
from thor.frames import FrameParams, InstanceResult, extract_instances
from thor.groups import GROUPS
from thor.library import Library
from thor.normalize import NormalizedView, mirror, normalize_view, occluded_end_is_low
from thor.parallel.pool import WorkerPool
from thor.preprocess import REAL_SENSOR, PreprocessParams, preprocess_cloud

if TYPE_CHECKING:
    from thor.segment import Segmentation, SegmentParams

__all__ = [
    "FrameRecognition",
    "InstanceRecognition",
    "Recognizer",
    "RecognizerParams",
    "occluded_end_is_low",
]

Status = Literal["ok", "unknown", "failed"]


@dataclass(frozen=True)
class RecognizerParams:
    """How instances are recognized.

    Attributes:
        use_heuristics: select model sets by face areas and curvature flow (paper Sec. IV-D2);
            ``False`` uses all three groups, as the ablation of paper Sec. VI-C does.
        reject_below: open-set threshold: a best probability below it answers
            ``"unknown"`` (``None``: off, the paper's behaviour).
        max_novelty: open-set threshold on the novelty score (see :class:`InstanceRecognition`;
            a number in [0, 1]): a novelty above it answers ``"unknown"`` (``None``: off);
            ``"calibrated"``: the threshold the library's calibration fitted for the novelty
            in use (it keeps the calibration's ``coverage``, 95 % by default, of the known
            calibration instances; needs ``calibrated=True`` and a library calibrated by
            this thor, else :class:`~thor.errors.NotCalibratedError` when the recognizer is made).
        novelty: which novelty score answers carry and ``max_novelty`` thresholds:
            ``"support"`` (one minus the selected groups' mean support of the answer),
            ``"combined"`` (the support and the Mahalanobis distance ranked against the
            calibration's known instances, :meth:`thor.library.calibration.Calibration.combined`;
            needs a library with statistics and a version-2 calibration, and ``calibrated``),
            ``"auto"`` (default): ``"combined"`` when the library allows it, else ``"support"``.
        top_k: how many (class, probability) pairs to report.
        end_bin: width of the x bins that locate the occluded end (scaled units; 0.01).
        end_bins: how many bins at each end of x count as that end (5 -> 0.05 = 2 cm).
        frame: how the depth/label images are read.
        preprocess: real-sensor preprocessing (its ``sigma_s`` must be the library's).
        faces: neighbourhood and area tolerance of the face analysis.
        max_workers: workers over a frame's instances (1: in the caller's thread).
        executor: ``"process"`` (default; scales with cores) or ``"thread"``.
        blas_threads: BLAS threads while classifying (1: a one-sample prediction gains
            nothing from more, and idle BLAS threads spinning against busy cores cost
            ~8 ms per prediction here); ``None`` leaves the BLAS setting alone.
        decision: how the selected model groups' probabilities become one answer.
            ``"max"`` (the paper's, Sec. IV-D3): the groups whose best class agrees with
            the face-area rule codes, then the single most confident group.
            ``"product"``: the class maximizing the sum of log-probabilities over the
            selected groups (each group an independent view of the same object), after
            the same rule-code filter; the reported probability is the renormalized
            product.
        size_check: exclude the classes that no training view of the library could have
            produced at the instance's physical size (see :meth:`thor.library.load.ViewExtents.plausible`):
            a visible part is never larger than the object, and an unoccluded view is
            about as large as some training view of it.  Needs a library whose manifest
            records its view extents (``view_extents_mm``); libraries built before that
            have no size check.  When no class is plausible, none is excluded.
        size_tolerance: relative slack of the size check (0.15 = 15 %: segmentation
            bleed, sensor noise and voxelization make real views larger or smaller).
        size_margin_m: absolute slack of the size check (metres, 0.005).
        calibrated: divide each model group's logits by the temperature the library's
            calibration stored (:mod:`thor.library.calibration`; a library without one is
            used as it is); ``False``: the models' own probabilities.
    """

    use_heuristics: bool = True
    reject_below: float | None = None
    max_novelty: float | Literal["calibrated"] | None = None
    novelty: Literal["auto", "support", "combined"] = "auto"
    top_k: int = 3
    end_bin: float = 0.01
    end_bins: int = 5
    frame: FrameParams = field(default_factory=FrameParams)
    preprocess: PreprocessParams = REAL_SENSOR
    faces: FaceParams = field(default_factory=FaceParams)
    max_workers: int = 1
    executor: Literal["process", "thread"] = "process"
    blas_threads: int | None = 1
    decision: Literal["max", "product"] = "max"
    size_check: bool = True
    size_tolerance: float = 0.15
    size_margin_m: float = 0.005
    calibrated: bool = True

    def __post_init__(self) -> None:
        owner = "RecognizerParams"
        if self.reject_below is not None:
            check_number(owner, "reject_below", self.reject_below, lo=0, hi=1, unit="a probability, or None")
        if isinstance(self.max_novelty, str):
            check_choice(owner, "max_novelty", self.max_novelty, ("calibrated",))
        elif self.max_novelty is not None:
            check_number(
                owner, "max_novelty", self.max_novelty, lo=0, hi=1, unit="a novelty in [0, 1], 'calibrated', or None"
            )
        check_choice(owner, "novelty", self.novelty, ("auto", "support", "combined"))
        check_int(owner, "top_k", self.top_k, lo=1)
        check_number(owner, "end_bin", self.end_bin, lo=0, lo_open=True, unit="scaled units")
        check_int(owner, "end_bins", self.end_bins, lo=1)
        check_int(owner, "max_workers", self.max_workers, lo=1)
        check_choice(owner, "executor", self.executor, ("process", "thread"))
        check_choice(owner, "decision", self.decision, ("max", "product"))
        for name in ("use_heuristics", "size_check", "calibrated"):
            check_bool(owner, name, getattr(self, name))
        if not self.calibrated and (self.max_novelty == "calibrated" or self.novelty == "combined"):
            raise InvalidParameterError(
                f"{owner}: max_novelty = {self.max_novelty!r} / novelty = {self.novelty!r} with calibrated = False: "
                "the calibration's thresholds and references were fitted on temperature-scaled answers; "
                "set calibrated=True or give a numeric max_novelty and novelty='support'"
            )
        check_number(owner, "size_tolerance", self.size_tolerance, lo=0, hi=1, hi_open=True, unit="a fraction")
        check_number(owner, "size_margin_m", self.size_margin_m, lo=0, hi=1, unit="metres")
        if self.blas_threads is not None:
            check_int(owner, "blas_threads", self.blas_threads, lo=1, what="or None")


@dataclass(frozen=True)
class InstanceRecognition:
    """The answer for one instance.  ``status`` is ``"ok"``, ``"unknown"`` (open-set
    rejection; ``label`` None, ``top_k`` still filled) or ``"failed"`` (``reason`` says
    why, ``stage`` where).  Timings in milliseconds per stage.

    ``novelty`` (in [0, 1]; higher: less like anything in the library) is the score
    ``novelty_kind`` names (:attr:`RecognizerParams.novelty`): ``"support"``, one minus the
    mean probability the selected model groups give the answer, or ``"combined"``, the mean
    rank of that and of ``distance`` among the known instances of the library's calibration
    (see :mod:`thor.library.calibration` for the measurements behind them).  ``distance`` is
    the mean over the selected groups of the Mahalanobis distance of the last hidden layer
    (:mod:`thor.library.novelty`; log scale, 0 = a median training view; ``None`` for a
    library without statistics); ``uncalibrated`` is the (label, probability) the models' own
    probabilities would have answered (``None`` when no temperature was applied: the answer
    is the same); ``energy`` is the mean over the selected groups of each
    model's ``logsumexp`` of logits (``None`` for models without logits, the SVM)."""

    instance_id: int
    status: Status
    label: str | None = None
    probability: float | None = None
    novelty: float | None = None
    novelty_kind: Literal["support", "combined"] | None = None
    distance: float | None = None
    uncalibrated: tuple[str, float] | None = None
    energy: float | None = None
    top_k: list[tuple[str, float]] = field(default_factory=list)
    groups: list[str] = field(default_factory=list)
    n_slices: int | None = None
    occluded: bool | None = None
    flipped: bool | None = None
    relation: int | None = None
    predictions: dict[str, tuple[str, float]] = field(default_factory=dict)
    size_excluded: int | None = None
    reason: str | None = None
    stage: str | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class FrameRecognition:
    """All instances of a frame, in id order, and the frame's wall time (ms)."""

    instances: list[InstanceRecognition]
    total_ms: float
    timings_ms: dict[str, float] = field(default_factory=dict)

    def to_json(self) -> str:
        """The results as a JSON document."""
        return json.dumps(asdict(self), indent=1)


def _restrict(proba: NDArray[np.float64], allowed: NDArray[np.bool_]) -> NDArray[np.float64]:
    """``proba`` with the classes not ``allowed`` set to 0, not renormalized: a model that
    put its mass on excluded classes keeps only its (low) confidence in the others, so it
    cannot outvote a model that was confident in a plausible class.  Unchanged if the
    model gives the allowed classes no mass at all (it has nothing to say about them)."""
    kept = np.where(allowed, proba, 0.0)
    return kept if float(kept.sum()) > 0 else proba


@dataclass(frozen=True, eq=False)
class _Evidence:
    """One instance as the models see it: descriptor ``x`` of ``n`` slices, the selected
    model ``groups``, the face relation, and the (possibly flipped) view."""

    x: NDArray[np.floating]
    n: int
    groups: list[str]
    relation: FaceRelation
    occluded: bool
    flipped: bool
    view: NormalizedView


def _novelty(probas: dict[str, NDArray[np.float64]], groups: list[str], label_index: int) -> float:
    """One minus the mean probability the selected groups give class ``label_index``, in [0, 1]:
    low when every selected model agrees on the answer with confidence, high when they
    disagree or none is sure."""
    support = float(np.mean([probas[g][label_index] for g in groups]))
    return min(1.0, max(0.0, 1.0 - support))


def _open_set(library: Library, p: RecognizerParams) -> tuple[Literal["support", "combined"], float | None]:
    """The novelty kind and the numeric ``max_novelty`` a recognizer with ``p`` uses on ``library``."""
    cal = library.calibration_ if p.calibrated else None
    can_combine = cal is not None and "distance" in cal.reference and bool(library.novelty_)
    kind: Literal["support", "combined"]
    if p.novelty == "auto":
        kind = "combined" if can_combine else "support"
    elif p.novelty == "combined" and not can_combine:
        why = (
            "was built without Mahalanobis statistics (rebuild it with this thor, then run thor calibrate on it)"
            if not library.novelty_
            else f"has no novelty reference in its calibration (run: thor calibrate {library.path})"
        )
        raise NotCalibratedError(f"novelty='combined' asked of library {library.path}, which {why}")
    else:
        kind = "support" if p.novelty == "support" else "combined"
    if p.max_novelty != "calibrated":
        return kind, p.max_novelty
    if cal is None or kind not in cal.thresholds:
        state = (
            "was never calibrated"
            if cal is None
            else f"has a version-{cal.version} calibration without a {kind!r} threshold"
        )
        raise NotCalibratedError(
            f"max_novelty='calibrated' asked of library {library.path}, which {state}; run: thor calibrate "
            f"{library.path} (or give a numeric max_novelty)"
        )
    return kind, cal.thresholds[kind]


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


def _start_worker(library_path: str, params: RecognizerParams) -> Callable[[InstanceResult, bool], InstanceRecognition]:
    """Worker set-up (:class:`thor._pool.WorkerPool`, which also ends each worker with its
    owner): load the library once per worker, pin BLAS threads; returns the task function."""
    global _WORKER
    if params.blas_threads is not None:
        threadpool_limits(params.blas_threads)  # this worker process only
    _WORKER = Recognizer(Library.load(library_path), replace(params, max_workers=1))
    return _work


def _work(res: InstanceResult, use_heuristics: bool) -> InstanceRecognition:
    assert _WORKER is not None, "worker process without a library (set-up not run)"
    return _WORKER._instance(res, use_heuristics)


def _size(res: InstanceResult) -> int:
    return 0 if res.cloud is None else int(res.cloud.points.shape[0])


class Recognizer:
    """Recognizes the instances of frames with one loaded :class:`~thor.library.Library`.

    With ``params.max_workers > 1`` the worker pool starts on the first frame and lives
    until :meth:`close` (or the end of a ``with`` block)."""

    def __init__(self, library: Library, params: RecognizerParams = RecognizerParams()) -> None:
        self.library = library
        self.params = params
        self._pool: WorkerPool | ThreadPoolExecutor | None = None
        self.novelty_kind_, self.max_novelty_ = _open_set(library, params)

    def __enter__(self) -> Recognizer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> Recognizer:
        """Start the worker pool now (it otherwise starts on the first frame, whose time
        then includes loading the library in every worker); returns ``self``."""
        if self.params.max_workers > 1:
            pool = self._executor()
            if isinstance(pool, WorkerPool):
                self._start(pool)
        return self

    def _start(self, pool: WorkerPool) -> None:
        try:
            pool.start()
        except WorkerError as exc:
            raise self._broken(exc) from exc

    def _broken(self, exc: WorkerError) -> WorkerError:
        """Forget a broken pool (the next frame starts a new one) and say what happened."""
        self._pool = None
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

    def _executor(self) -> WorkerPool | ThreadPoolExecutor:
        if self._pool is None:
            p = self.params
            if p.executor == "thread":
                self._pool = ThreadPoolExecutor(max_workers=p.max_workers)
            else:
                # The pool watches for the owner's death in each worker itself (after its fork);
                # BLAS is pinned through the environment so that no BLAS thread exists at the fork.
                blas = {} if p.blas_threads is None else {v: str(p.blas_threads) for v in _BLAS_THREAD_VARS}
                self._pool = WorkerPool(p.max_workers, _start_worker, (str(self.library.path), p), env=blas)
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
        return seg, replace(result, timings_ms={**result.timings_ms, "segment": sum(seg.timings_ms.values())})

    def _instance(self, res: InstanceResult, use_heuristics: bool) -> InstanceRecognition:
        timings: dict[str, float] = {}
        stage = "extract"
        name = f"instance {res.instance_id}"
        try:
            if res.cloud is None:
                raise res.error if res.error is not None else InvalidParameterError(f"{name}: no cloud")
            stage = "preprocess"
            with _timed(timings, stage):
                pre = preprocess_cloud(res.cloud.points, self.params.preprocess, res.cloud.boundary, name=name)
            stage = "normalize"
            with _timed(timings, stage):
                view = normalize_view(pre.points, boundary=pre.boundary, name=name)
            return self.recognize_view(view, res.instance_id, use_heuristics=use_heuristics, timings=timings)
        except Exception as exc:  # every failure becomes a result with its reason, never a dropped instance
            return InstanceRecognition(
                instance_id=res.instance_id,
                status="failed",
                reason=f"{type(exc).__name__}: {exc}",
                stage=stage,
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
        ev = self._evidence(view, instance_id, heur, timings)
        return self._decide(ev, instance_id, timings)

    def _choose(
        self, probas: Mapping[str, NDArray[np.float64]], groups: list[str], code: int
    ) -> tuple[NDArray[np.float64], int, dict[str, int]]:
        """The decision (paper Sec. IV-D3, or ``decision="product"``) over the selected groups'
        probabilities: (the answer's class probabilities, its class index, each group's best)."""
        lib, p = self.library, self.params
        best = {g: int(np.argmax(pr)) for g, pr in probas.items()}
        candidates = list(groups)
        if len({best[g] for g in groups}) > 1:
            valid = [g for g in groups if code in lib.rule_codes_.get(lib.classes_[best[g]], frozenset())]
            if 0 < len(valid) < len(groups):
                candidates = valid
        if p.decision == "product":
            # log of 0 (a class a group's model never saw) stays finite, so one group cannot veto
            logp = sum(np.log(np.maximum(probas[g], 1e-12)) for g in candidates)
            pr = np.exp(logp - np.max(logp))
            return pr / pr.sum(), int(np.argmax(pr)), best
        chosen = max(candidates, key=lambda g: (probas[g][best[g]], -groups.index(g)))
        return probas[chosen], best[chosen], best

    def _evidence(self, view: NormalizedView, instance_id: int, heur: bool, timings: dict[str, float]) -> _Evidence:
        """The descriptor and face stages of :meth:`recognize_view`: what the models see
        (also what :func:`thor.library.calibration.calibrate_library` fits on)."""
        lib, p = self.library, self.params
        with _timed(timings, "descriptor"):
            occluded = bool(view.boundary.any())
            flipped = occluded and occluded_end_is_low(view, p.end_bin, p.end_bins)
            if flipped:  # the occluded end goes last: rotate pi about z (= mirror in x and y)
                view = mirror(view, "xy")
            dgms = diagrams(view.points, lib.params_)
            n = min(len(dgms), lib.n_slices_) if occluded else lib.n_slices_
            x = stack_diagrams(dgms[:n], lib.params_, n, f"instance {instance_id}")

        with _timed(timings, "faces"):
            analysis = analyze_faces(view, p.faces, name=f"instance {instance_id}")
            relation = analysis.relation
            if heur:
                flows = surface_flows(view, analysis) if relation.primary_rank == "mid" else None
                groups = list(model_sets(relation, flows))
            else:
                groups = list(GROUPS)
        return _Evidence(x=x, n=n, groups=groups, relation=relation, occluded=occluded, flipped=flipped, view=view)

    def _decide(
        self,
        ev: _Evidence,
        instance_id: int,
        timings: dict[str, float],
        temperatures: Mapping[str, float] | None = None,
        novelty_kind: Literal["support", "combined"] | None = None,
    ) -> InstanceRecognition:
        """The classify stage of :meth:`recognize_view`: model scores (divided by the group's
        temperature: ``temperatures``, else the library's calibration when ``params.calibrated``),
        the decision, the novelty (of ``novelty_kind``, else the recognizer's)."""
        lib, p = self.library, self.params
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
            excluded = None
            fits = None
            if p.size_check and lib.view_extents_ is not None:
                fits = lib.view_extents_.plausible(
                    view.extents / lib.params_.sigma_s, occluded, p.size_tolerance, p.size_margin_m
                )
                if fits.any():
                    excluded = int(np.count_nonzero(~fits))
                    probas = {g: _restrict(pr, fits) for g, pr in probas.items()}
        pr, label_index, best = self._choose(probas, groups, relation.code)
        uncalibrated = None
        if temps and any(temps.get(g, 1.0) != 1.0 for g in groups):
            raw = {g: pr_[0] for g, (_, _, _, pr_) in scores.items()}
            if excluded is not None and fits is not None:
                raw = {g: _restrict(r, fits) for g, r in raw.items()}
            raw_pr, raw_index, _ = self._choose(raw, groups, relation.code)
            uncalibrated = (lib.classes_[raw_index], float(raw_pr[raw_index]))
        order = np.argsort(-pr, kind="stable")[: p.top_k]
        top = [(lib.classes_[i], float(pr[i])) for i in order]
        prob = float(pr[label_index])
        distance = float(np.mean(distances)) if len(distances) == len(groups) else None
        kind = self.novelty_kind_ if novelty_kind is None else novelty_kind
        novelty = _novelty(probas, groups, label_index)
        cal = lib.calibration_
        if kind == "combined":
            if distance is None or cal is None:  # the recognizer checked the library; a model without statistics
                kind = "support"
            else:
                novelty = cal.combined(novelty, distance)
        rejected = (p.reject_below is not None and prob < p.reject_below) or (
            self.max_novelty_ is not None and novelty > self.max_novelty_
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
