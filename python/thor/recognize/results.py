"""What recognition answers: :class:`InstanceRecognition` per instance, :class:`FrameRecognition`
per frame, and :class:`Evidence`, an instance as the models see it."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from thor.faces import FaceRelation
from thor.normalize import NormalizedView

Status = Literal["ok", "unknown", "failed"]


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
    """All instances of a frame, in id order, and the frame's wall time.

    ``total_ms``: milliseconds from the frame's arrival to its last answer -- extraction and
    every instance, plus segmentation for a segmented frame -- never the worker pool's
    start-up (:attr:`thor.recognize.Recognizer.startup_ms_`).  ``timings_ms``: the frame-level
    stages (``"extract"``, ``"segment"``)."""

    instances: list[InstanceRecognition]
    total_ms: float
    timings_ms: dict[str, float] = field(default_factory=dict)

    def to_json(self) -> str:
        """The results as a JSON document."""
        return json.dumps(asdict(self), indent=1, allow_nan=False)


@dataclass(frozen=True, eq=False)
class Evidence:
    """One instance as the models see it (:meth:`Recognizer.evidence`): the descriptor ``x``
    of ``n`` slices, the selected model ``groups``, the face relation, whether the view is
    ``occluded`` (has boundary points) and was ``flipped`` (occluded end last), and the view."""

    x: NDArray[np.floating]
    n: int
    groups: list[str]
    relation: FaceRelation
    occluded: bool
    flipped: bool
    view: NormalizedView
