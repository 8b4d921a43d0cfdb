"""How instances are recognized: :class:`RecognizerParams` (units and defaults)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from thor._validate import check_bool, check_choice, check_int, check_number
from thor.errors import InvalidParameterError
from thor.faces import FaceParams
from thor.frames import FrameParams
from thor.preprocess import REAL_SENSOR, PreprocessParams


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
        min_probability: the floor (a probability in [0, 1], 0.05) below which no answer is
            presented as a label: a size-check-restricted answer below it falls back to the
            unrestricted answer (the size check gives up); an answer still below it is
            ``"unknown"`` (label ``None``, ``top_k`` kept).  0 disables the floor.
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
    min_probability: float = 0.05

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
        check_number(owner, "min_probability", self.min_probability, lo=0, hi=1, unit="a probability")
        check_number(owner, "size_margin_m", self.size_margin_m, lo=0, hi=1, unit="metres")
        if self.blas_threads is not None:
            check_int(owner, "blas_threads", self.blas_threads, lo=1, what="or None")
