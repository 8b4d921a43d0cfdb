"""Calibrated probabilities for recognition in clutter: temperature scaling of the model groups,
fitted on held-out scenes and stored in the library's manifest; ECE and reliability bins.

A library's MLPs are ~99 % sure on their own held-out *views*, but scenes are not views:
occlusion, segmentation bleed and sensor noise make them wrong at high confidence.
:func:`calibrate_library` therefore fits a temperature on scenes generated from the
library's own meshes with seeds of their own (:class:`CalibrationParams`; never the seeds an
evaluation uses), by minimizing the negative log-likelihood of the true class over the
instances the models saw (Guo et al., "On Calibration of Modern Neural Networks", ICML
2017): by default one temperature shared by the model groups, with
``CalibrationParams(per_group=True)`` one per group (front / side / top, all slice counts of
a group sharing it).  The recognizer divides each group's logits by its temperature
(``RecognizerParams(calibrated=True)``, the default); the ranking within a group is
unchanged, the decision between groups (paper Sec. IV-D3, the most confident group) can
change.

The temperatures are stored in the manifest under ``"calibration"`` (:class:`Calibration`,
versioned: this thor writes ``version`` 2 and reads 1 and 2; a library without the key loads
as uncalibrated, and the manifest's sha256 sidecar covers the key like every other).
``calibrate_library`` rewrites the library through :func:`thor.library.format.write_library`
(atomic, checksummed), keeping its array files (the Mahalanobis statistics of
:mod:`thor.library.novelty`).  ``thor calibrate LIB`` runs it from the command line.

Version 2 adds the open-set operating point.  On the same calibration scenes (all of whose
instances are known) it stores the sorted support novelties and, for a library with
Mahalanobis statistics, the sorted distances (``reference``), and the thresholds that accept
``CalibrationParams.coverage`` (95 %) of those instances (``thresholds``, one per novelty kind),
used by ``RecognizerParams(max_novelty="calibrated")``.  The combined novelty
(:meth:`Calibration.combined`) is the mean of the two scores' mid-ranks among those known
instances: nothing is fitted to unknowns (there are none at calibration time) and no weight
or constant is chosen on a benchmark; each score only has to rank like itself on known
objects.  A version-1 record has no thresholds (asking for them is
:class:`~thor.errors.NotCalibratedError`) and the recognizer keeps the support novelty.

Measured (``benches/bench_openset.py``: 12 procedural classes, 3 left out per seed, demo
library config, calibration on scenes of seed 9000 + s, test on 8 scenes of seed 5000 + s,
demo scene configuration -- 4-6 objects on 0.9 x 0.6 m, both robot cameras, sensor noise;
seeds 0, 1, 2; 240 test instances, 177 known, 63 unknown; ECE with 15 bins of the answers on
the known test instances):

- Temperatures vary widely between libraries (per group 0.05-1.73, shared 0.25 / 1.30 / 0.81
  from 6 calibration scenes; 0.83 / 0.95 / 0.72 from 24): the demo MLPs are as often under-
  as over-confident on scenes.  ECE per seed, uncalibrated / per group / shared (6 scenes):
  0.067 / 0.017 / 0.005, 0.075 / 0.106 / 0.098, 0.082 / 0.080 / 0.084; shared from 24 scenes
  0.049, 0.083, 0.087 (0.073 +- 0.017; pooled over seeds 0.039 uncalibrated, 0.042).  With
  ~40 instances per group the per-group fit overfits (one temperature hit the 0.05 bound) and
  changes which group the decision trusts, hence the shared default.  The 0.05 aimed at is
  not reached on every seed, and more calibration scenes do not get there: temperature
  scaling on scenes of the same generator does not transfer reliably between scene seeds.
- AUROC known vs left-out (mean +- std over the seeds): 1 - probability (the softmax baseline,
  ``reject_below``) 0.802 +- 0.027, the support novelty 0.831 +- 0.016 (uncalibrated; 0.830
  temperature-scaled), the groups' disagreement 0.834 +- 0.018, -energy 0.804 +- 0.056, the
  Mahalanobis distance alone 0.722 +- 0.085, the combined novelty 0.876 +- 0.010 with a 6-scene
  reference and 0.889 +- 0.015 with 24 (hence ``n_scenes = 12`` per seed, 2 seeds, by default;
  a calibration of 24 scenes takes ~20 s).  Also measured, with the 6-scene reference: Fisher's
  combination of the two ranks 0.842 (0.885 with 24), their maximum 0.815, the distance to the
  answer's class instead of the closest 0.752 alone, the distance over all three groups instead
  of the selected ones 0.713 alone.
- At the threshold that keeps 95 % of the known test instances, accuracy on the accepted known
  instances rises from 92.3 % (no rejection) to 94.2 % with the support novelty and 93.0 % with
  the combined one, which keeps 49 % of the unknowns against 84 % (the +5 points aimed at are
  not reached: the novelty separates unknown objects, not the known objects the answer gets
  wrong).  The stored threshold (fitted on the calibration scenes, 24-scene reference) kept
  96.6 +- 1.4 % of the known test instances, 92.5 % of them right, and 60 +- 20 % of the
  unknowns.
- A YCB check (17 of the 21 YCB-Video classes at 20 deg, the other 4 -- cracker_box,
  mustard_bottle, pitcher_base, power_drill, drawn with ``default_rng(0)`` from the classes in
  the real frames -- left out; calibrated on 2 x 12 scenes of the 17 meshes): on 24 synthetic
  scenes of all 21 meshes (seed 5000, 224 instances, 44 unknown) AUROC 1 - probability 0.43,
  support 0.70, distance 0.97, combined 0.93; the stored combined threshold kept every known
  instance and 57 % of the unknowns.  On the 5 real YCB-Video frames (14 known, 9 unknown:
  the 7 left-out instances and the 2 non-YCB objects) 0.53, 0.67, 0.88 and 0.76; the stored
  threshold kept 13 of 14 known and 3 of 9 unknowns (both non-YCB objects accepted), and the
  temperature (2.05) changed the ECE of the real known answers from 0.30 to 0.27.  The support
  novelty is the better score on the procedural objects and the distance on the YCB ones; the
  combination is never the worst and the only one above 0.85 on both synthetic sets.  The
  21-class library of the README (built before the statistics: support novelty only),
  calibrated the same way (T = 2.25, calibration-scene ECE 0.076 -> 0.047): on the real frames
  (21 known, 2 non-YCB) AUROC 0.43, the stored threshold kept 18 of 21 known and 1 of 2
  unknowns, and the temperature cost one right answer (16 -> 15 of 21) and raised the ECE of
  the known answers from 0.20 to 0.23: on these few real frames calibration on synthetic
  scenes does not help.

The novelty costs ~4 us per instance and the distance with the combination ~45 us (three
groups, median of 2000 calls) beside the classify stage they share.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from thor._files import brief
from thor._validate import check_bool, check_int, check_number
from thor.errors import CalibrationError, InvalidParameterError, LibraryFormatError
from thor.synthetic.views import GROUPS

if TYPE_CHECKING:
    import trimesh

    from thor.recognize import RecognizerParams
    from thor.synthetic.scenes import SceneParams

__all__ = [
    "CALIBRATION_VERSION",
    "Calibration",
    "CalibrationParams",
    "CalibrationReport",
    "ReliabilityBins",
    "calibrate_library",
    "calibrate_library_report",
    "expected_calibration_error",
    "fit_temperature",
    "reliability_bins",
]

#: The version of the manifest's ``"calibration"`` object this thor writes (it reads 1 and 2;
#: version 1 has no thresholds and no novelty reference).
CALIBRATION_VERSION = 2
#: The temperatures a fit may return (below 0.05 or above 20 the data is degenerate).
TEMPERATURE_RANGE = (0.05, 20.0)
#: Most known instances a novelty reference keeps (more are thinned to evenly spaced order
#: statistics).
MAX_REFERENCE = 5000
#: The novelty scores a calibration holds a threshold for: ``"support"`` (one minus the
#: selected groups' mean support of the answer) and ``"combined"`` (with the Mahalanobis
#: distance of :mod:`thor.library.novelty`; needs a library with its statistics).
NOVELTY_KINDS = ("support", "combined")
_KEYS_V1 = ("version", "temperatures", "n_instances", "seeds", "n_scenes", "ece_before", "ece_after")
_KEYS = (*_KEYS_V1, "coverage", "thresholds", "reference")


@dataclass(frozen=True)
class Calibration:
    """A library's calibration: ``temperatures`` (model group -> temperature, > 0; groups
    without one use 1), the known instances each group was fitted on (``n_instances``), the
    scene ``seeds`` and ``n_scenes`` per seed, and the ECE (15 bins) of the answers on those
    scenes before and after (fractions).

    Version 2 adds the open-set operating point: ``reference`` (score -> the sorted scores of
    the known calibration instances, temperature-scaled: ``"support"``, and ``"distance"``
    when the library has Mahalanobis statistics), and ``thresholds`` (novelty kind of
    :data:`NOVELTY_KINDS` -> the novelty above which an answer is ``"unknown"``) that accept
    ``coverage`` (a fraction) of those instances.  Version 1 records have neither (empty
    mappings, ``coverage`` None)."""

    temperatures: Mapping[str, float]
    n_instances: Mapping[str, int]
    seeds: tuple[int, ...]
    n_scenes: int
    ece_before: float
    ece_after: float
    coverage: float | None = None
    thresholds: Mapping[str, float] = field(default_factory=dict)
    reference: Mapping[str, tuple[float, ...]] = field(default_factory=dict)
    #: 2 with an operating point (``coverage`` given), else 1 (computed)
    version: int = field(init=False)
    _sorted: dict[str, NDArray[np.float64]] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "version", 1 if self.coverage is None else CALIBRATION_VERSION)
        kinds = {"support"} | ({"combined"} if "distance" in self.reference else set())
        if self.coverage is not None and (
            not set(self.reference) <= {"support", "distance"}
            or "support" not in self.reference
            or set(self.thresholds) != kinds
        ):
            raise CalibrationError(
                f"Calibration: with a coverage, reference {sorted(self.reference)} must hold 'support' (and "
                f"optionally 'distance') and thresholds {sorted(self.thresholds)} exactly {sorted(kinds)}"
            )
        if self.coverage is None and (self.reference or self.thresholds):
            raise CalibrationError("Calibration: a reference or thresholds need the coverage they were fitted for")
        object.__setattr__(
            self, "_sorted", {k: np.sort(np.asarray(r, dtype=np.float64)) for k, r in self.reference.items()}
        )

    def to_dict(self) -> dict[str, Any]:
        """The manifest's ``"calibration"`` object (plain JSON)."""
        out: dict[str, Any] = {
            "version": self.version,
            "temperatures": {g: float(t) for g, t in self.temperatures.items()},
            "n_instances": {g: int(k) for g, k in self.n_instances.items()},
            "seeds": list(self.seeds),
            "n_scenes": self.n_scenes,
            "ece_before": self.ece_before,
            "ece_after": self.ece_after,
        }
        if self.version >= 2:
            out["coverage"] = self.coverage
            out["thresholds"] = {k: float(t) for k, t in self.thresholds.items()}
            out["reference"] = {k: [float(v) for v in r] for k, r in self.reference.items()}
        return out

    def combined(self, support: float, distance: float) -> float:
        """The combined novelty in [0, 1]: the mean of the mid-ranks of ``support`` and
        ``distance`` among the known calibration instances (:attr:`reference`; 0.5 is a
        typical known instance, 1 beyond every one).  Raises
        :class:`~thor.errors.CalibrationError` for a calibration without a distance reference."""
        if "distance" not in self.reference:
            raise CalibrationError(
                "this calibration has no Mahalanobis distance reference (a version-1 record, or a library "
                "without novelty statistics); rebuild the library with this thor and recalibrate it"
            )
        return _combine(self._sorted["support"], self._sorted["distance"], support, distance)

    @classmethod
    def from_dict(cls, doc: object, where: str = "calibration") -> Calibration:
        """Strictly parse the manifest's ``"calibration"`` object; raises
        :class:`~thor.errors.LibraryFormatError` naming the field."""
        fix = "recalibrate the library (thor calibrate LIB) or rebuild it"
        version = doc.get("version") if isinstance(doc, dict) else None
        if version not in (1, 2) or isinstance(version, bool):
            raise LibraryFormatError(
                f"{where}: calibration version {brief(version)} is not a version this thor reads "
                f"(1, {CALIBRATION_VERSION}); {fix}"
            )
        keys = _KEYS_V1 if version == 1 else _KEYS
        assert isinstance(doc, dict)
        if set(doc) != set(keys):
            raise LibraryFormatError(
                f"{where}: 'calibration' = {brief(doc)} (version {version}) must be an object with exactly the "
                f"keys {list(keys)}; {fix}"
            )
        temps, counts = doc["temperatures"], doc["n_instances"]
        lo, hi = TEMPERATURE_RANGE
        if not (
            isinstance(temps, dict)
            and set(temps) <= set(GROUPS)
            and all(_is_number(t) and lo <= t <= hi for t in temps.values())
        ):
            raise LibraryFormatError(
                f"{where}: calibration temperatures = {brief(temps)} must map model groups {list(GROUPS)} to "
                f"numbers in [{lo}, {hi}]; {fix}"
            )
        if not (isinstance(counts, dict) and set(counts) == set(temps) and all(_is_count(k) for k in counts.values())):
            raise LibraryFormatError(
                f"{where}: calibration n_instances = {brief(counts)} must give a count >= 0 for every group "
                f"with a temperature; {fix}"
            )
        seeds = doc["seeds"]
        if not (isinstance(seeds, list) and seeds and all(_is_count(s) for s in seeds) and _is_count(doc["n_scenes"])):
            raise LibraryFormatError(
                f"{where}: calibration seeds = {brief(seeds)} / n_scenes = {brief(doc['n_scenes'])} must be "
                f"non-negative integers (a non-empty list of seeds); {fix}"
            )
        for key in ("ece_before", "ece_after"):
            if not (_is_number(doc[key]) and 0 <= doc[key] <= 1):
                raise LibraryFormatError(f"{where}: calibration {key} = {brief(doc[key])} must be in [0, 1]; {fix}")
        common: dict[str, Any] = {
            "temperatures": {g: float(t) for g, t in temps.items()},
            "n_instances": {g: int(k) for g, k in counts.items()},
            "seeds": tuple(int(s) for s in seeds),
            "n_scenes": int(doc["n_scenes"]),
            "ece_before": float(doc["ece_before"]),
            "ece_after": float(doc["ece_after"]),
        }
        if version == 1:
            return cls(**common)
        coverage, thresholds, reference = doc["coverage"], doc["thresholds"], doc["reference"]
        if not (_is_number(coverage) and 0 < coverage <= 1):
            raise LibraryFormatError(f"{where}: calibration coverage = {brief(coverage)} must be in (0, 1]; {fix}")
        if not (
            isinstance(reference, dict)
            and "support" in reference
            and set(reference) <= {"support", "distance"}
            and all(
                isinstance(r, list)
                and 0 < len(r) <= MAX_REFERENCE
                and all(_is_number(v) for v in r)
                and all(a <= b for a, b in zip(r, r[1:], strict=False))
                for r in reference.values()
            )
            and all(0 <= v <= 1 for v in reference["support"])
        ):
            raise LibraryFormatError(
                f"{where}: calibration reference = {brief(reference)} must map 'support' (novelties in [0, 1]) and "
                f"optionally 'distance' to sorted lists of 1..{MAX_REFERENCE} finite numbers; {fix}"
            )
        kinds = {"support"} | ({"combined"} if "distance" in reference else set())
        if not (
            isinstance(thresholds, dict)
            and set(thresholds) == kinds
            and all(_is_number(t) and 0 <= t <= 1 for t in thresholds.values())
        ):
            raise LibraryFormatError(
                f"{where}: calibration thresholds = {brief(thresholds)} must give a novelty in [0, 1] for exactly "
                f"{sorted(kinds)} (the scores its reference holds); {fix}"
            )
        return cls(
            **common,
            coverage=float(coverage),
            thresholds={k: float(t) for k, t in thresholds.items()},
            reference={k: tuple(float(v) for v in r) for k, r in reference.items()},
        )


def _combine(
    support_ref: NDArray[np.float64], distance_ref: NDArray[np.float64], support: float, distance: float
) -> float:
    """The mean of the mid-ranks of ``support`` and ``distance`` in their sorted references."""
    return 0.5 * (_mid_rank(support_ref, support) + _mid_rank(distance_ref, distance))


def _mid_rank(reference: NDArray[np.float64], value: float) -> float:
    """The fraction of ``reference`` (sorted) below ``value``, ties counted half."""
    lo = int(np.searchsorted(reference, value, side="left"))
    hi = int(np.searchsorted(reference, value, side="right"))
    return 0.5 * (lo + hi) / reference.size


def _is_number(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _is_count(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


def fit_temperature(logits: Sequence[ArrayLike], labels: Sequence[int]) -> float:
    """The temperature T in :data:`TEMPERATURE_RANGE` minimizing the mean negative
    log-likelihood of ``labels[i]`` (an index into row ``i``) under ``softmax(logits[i] / T)``.
    Rows may differ in length (models of one group may know different classes).  Raises
    :class:`~thor.errors.CalibrationError` for no rows or a label outside its row."""
    from scipy.optimize import minimize_scalar

    if len(logits) != len(labels) or not logits:
        raise CalibrationError(
            f"fit_temperature: {len(logits)} logit rows and {len(labels)} labels; need as many, at least one; "
            "calibrate on scenes that show the library's classes"
        )
    rows = [np.asarray(z, dtype=np.float64).ravel() for z in logits]
    for i, (row, label) in enumerate(zip(rows, labels, strict=True)):
        if not (0 <= int(label) < row.size) or not np.isfinite(row).all():
            raise CalibrationError(
                f"fit_temperature: row {i}: label {label} is not an index into its {row.size} logits, or a logit is "
                "not finite; pass each instance's logits and the index of its true class among them"
            )
    width = max(row.size for row in rows)
    z = np.full((len(rows), width), -np.inf)
    for i, r in enumerate(rows):
        z[i, : r.size] = r
    y = np.asarray(labels, dtype=np.intp)
    picked = z[np.arange(len(rows)), y]

    def nll(log_t: float) -> float:
        s = z / math.exp(log_t)
        top = s.max(axis=1)
        lse = top + np.log(np.exp(s - top[:, None]).sum(axis=1))
        return float(np.mean(lse - picked / math.exp(log_t)))

    lo, hi = TEMPERATURE_RANGE
    res = minimize_scalar(nll, bounds=(math.log(lo), math.log(hi)), method="bounded", options={"xatol": 1e-4})
    return float(min(hi, max(lo, math.exp(float(res.x)))))


@dataclass(frozen=True)
class ReliabilityBins:
    """``n_bins`` equal-width confidence bins on [0, 1]: per bin the instance ``count``, mean
    ``confidence`` and ``accuracy`` (NaN for an empty bin)."""

    edges: NDArray[np.float64]
    count: NDArray[np.int64]
    confidence: NDArray[np.float64]
    accuracy: NDArray[np.float64]

    @property
    def ece(self) -> float:
        """Expected calibration error: the count-weighted mean |accuracy - confidence|."""
        used = self.count > 0
        total = int(self.count.sum())
        if total == 0:
            return 0.0
        gap = np.abs(self.accuracy[used] - self.confidence[used])
        return float((gap * self.count[used]).sum() / total)


def reliability_bins(confidence: ArrayLike, correct: ArrayLike, n_bins: int = 15) -> ReliabilityBins:
    """Bin answers by ``confidence`` (probabilities in [0, 1]; bin ``k`` holds
    ``k/n < c <= (k+1)/n``, 0 in the first) against ``correct`` (booleans)."""
    check_int("reliability_bins", "n_bins", n_bins, lo=1)
    c = np.asarray(confidence, dtype=np.float64).ravel()
    ok = np.asarray(correct, dtype=bool).ravel()
    if c.shape != ok.shape or not np.isfinite(c).all() or (c < 0).any() or (c > 1).any():
        raise InvalidParameterError(
            f"reliability_bins: confidence ({c.size} values) must be probabilities in [0, 1], as many as "
            f"correct ({ok.size})"
        )
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    idx = np.clip(np.ceil(c * n_bins).astype(np.int64) - 1, 0, n_bins - 1)
    count = np.bincount(idx, minlength=n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        conf = np.bincount(idx, weights=c, minlength=n_bins) / count
        acc = np.bincount(idx, weights=ok.astype(np.float64), minlength=n_bins) / count
    return ReliabilityBins(edges=edges, count=count, confidence=conf, accuracy=acc)


def expected_calibration_error(confidence: ArrayLike, correct: ArrayLike, n_bins: int = 15) -> float:
    """ECE of answers with ``confidence`` against ``correct`` over ``n_bins`` equal bins."""
    return reliability_bins(confidence, correct, n_bins).ece


@dataclass(frozen=True)
class CalibrationParams:
    """The held-out scenes a library is calibrated on.

    Attributes:
        seeds: scene seeds (never the ones an evaluation uses; ``thor demo`` tests on
            1000-1002, the open-set benchmark on 5000+).
        n_scenes: scenes per seed (each seen by every camera of ``scenes``).
        scenes: the scene configuration (``None``: the demo's, 4-6 objects on 0.9 x 0.6 m).
        use_heuristics: model-set selection as at recognition (paper Sec. IV-D2).
        per_group: fit one temperature per model group; ``False`` (default): one temperature
            shared by the groups, fitted on all their instances (stored for each group); see
            the module docstring for the measurement behind the default.
        recognizer: how instances are read and recognized (``None``: ``RecognizerParams()``;
            run in this process whatever its ``max_workers``, without open-set rejection).
        coverage: the fraction of the known calibration instances the stored novelty
            thresholds accept (0.95: the operating point of the issue's goal).
    """

    seeds: tuple[int, ...] = (9000, 9001)
    n_scenes: int = 12
    scenes: SceneParams | None = None
    use_heuristics: bool = True
    recognizer: RecognizerParams | None = field(default=None, repr=False)
    per_group: bool = False
    coverage: float = 0.95

    def __post_init__(self) -> None:
        owner = "CalibrationParams"
        check_number(owner, "coverage", self.coverage, lo=0, lo_open=True, hi=1, unit="a fraction")
        if not isinstance(self.seeds, tuple) or not self.seeds:
            raise InvalidParameterError(f"{owner}.seeds = {self.seeds!r}: must be a non-empty tuple of seeds")
        for s in self.seeds:
            check_int(owner, "seeds", s, lo=0, what="numpy seeds are non-negative")
        check_int(owner, "n_scenes", self.n_scenes, lo=1)
        for name in ("use_heuristics", "per_group"):
            check_bool(owner, name, getattr(self, name))


@dataclass(frozen=True)
class _Instance:
    truth: int  # library class index
    evidence: Any  # thor.recognize._Evidence
    logits: dict[str, tuple[NDArray[np.float64], NDArray[np.intp]]]


@dataclass(frozen=True)
class CalibrationReport:
    """What :func:`calibrate_library_report` stored (``calibration``) and the reliability
    bins (15) of the answers on its scenes ``before`` and ``after`` the temperatures."""

    calibration: Calibration
    before: ReliabilityBins
    after: ReliabilityBins


def calibrate_library(
    path: str | Path,
    meshes: Mapping[str, trimesh.Trimesh] | str | Path | None = None,
    params: CalibrationParams = CalibrationParams(),
) -> Calibration:
    """Fit per-group temperatures for the library at ``path`` on scenes of ``meshes`` (the
    library's own; ``None``: the embedded procedural objects, restricted to the library's
    classes), and the open-set operating point (the novelty references and the thresholds
    that accept ``params.coverage`` of the known instances); store them in its manifest and
    return them.  Needs the ``train`` extra (scenes are rendered).  Raises
    :class:`~thor.errors.CalibrationError` when the scenes show no instance of the
    library's classes that a group's models can score."""
    return calibrate_library_report(path, meshes, params).calibration


def calibrate_library_report(
    path: str | Path,
    meshes: Mapping[str, trimesh.Trimesh] | str | Path | None = None,
    params: CalibrationParams = CalibrationParams(),
) -> CalibrationReport:
    """:func:`calibrate_library`, also returning the reliability bins before and after."""
    from thor.frames import FrameParams, extract_instances
    from thor.library.format import FORMAT_KEYS as _FORMAT_KEYS
    from thor.library.format import write_library
    from thor.library.load import Library
    from thor.normalize import normalize_view
    from thor.preprocess import preprocess_cloud
    from thor.recognize import Recognizer, RecognizerParams
    from thor.synthetic.procedural import default_objects
    from thor.synthetic.scene_format import read_frame
    from thor.synthetic.scenes import SceneParams, generate_scenes

    lib = Library.load(path)
    rp = replace(
        params.recognizer or RecognizerParams(), max_workers=1, max_novelty=None, reject_below=None, novelty="support"
    )
    rec = Recognizer(lib, rp)
    objects: Any = default_objects(lib.classes_) if meshes is None else meshes
    scene_params = params.scenes or SceneParams(n_objects=(4, 6), region_m=(0.9, 0.6))
    index = {c: i for i, c in enumerate(lib.classes_)}
    data: list[_Instance] = []
    with tempfile.TemporaryDirectory(prefix="thor-calibrate-") as tmp:
        for seed in params.seeds:
            folder = Path(tmp) / f"seed-{seed}"
            for json_path in generate_scenes(objects, folder, n=params.n_scenes, seed=seed, params=scene_params):
                frame = read_frame(json_path)
                fp = FrameParams(depth_unit=frame.depth_unit)
                for iid, res in extract_instances(frame.depth, frame.labels, frame.intrinsics, params=fp).items():
                    truth = frame.instances[iid].class_name
                    if res.cloud is None or truth not in index:
                        continue
                    try:
                        pre = preprocess_cloud(res.cloud.points, rp.preprocess, res.cloud.boundary)
                        view = normalize_view(pre.points, boundary=pre.boundary)
                        ev = rec._evidence(view, iid, params.use_heuristics, {})
                    except ValueError:  # an instance recognition would fail on: nothing to calibrate
                        continue
                    scored = {g: lib.logits(g, ev.n, ev.x.reshape(1, -1)) for g in ev.groups}
                    logits = {g: (s[0][0], s[1]) for g, s in scored.items() if s is not None}
                    data.append(_Instance(truth=index[truth], evidence=ev, logits=logits))
    temps: dict[str, float] = {}
    counts: dict[str, int] = {}
    usable: dict[str, list[tuple[NDArray[np.float64], int]]] = {}
    for g in GROUPS:
        rows = [(d.logits[g][0], np.flatnonzero(d.logits[g][1] == d.truth)) for d in data if g in d.logits]
        if any(k.size for _, k in rows):
            usable[g] = [(z, int(k[0])) for z, k in rows if k.size]
            counts[g] = len(usable[g])
    if params.per_group:
        temps = {g: fit_temperature([z for z, _ in u], [k for _, k in u]) for g, u in usable.items()}
    elif usable:
        pooled = [row for u in usable.values() for row in u]
        shared = fit_temperature([z for z, _ in pooled], [k for _, k in pooled])
        temps = {g: shared for g in usable}
    if not temps:
        raise CalibrationError(
            f"library {path}: the calibration scenes (seeds {list(params.seeds)}) show no instance its models "
            "can score; give the library's own meshes, or more scenes (n_scenes)"
        )
    before, after = [], []
    support, distance = [], []
    for d in data:
        plain = rec._decide(d.evidence, 0, {}, temperatures={}, novelty_kind="support")
        scaled = rec._decide(d.evidence, 0, {}, temperatures=temps, novelty_kind="support")
        before.append((plain.probability or 0.0, plain.label == lib.classes_[d.truth]))
        after.append((scaled.probability or 0.0, scaled.label == lib.classes_[d.truth]))
        support.append(float(scaled.novelty or 0.0))
        if scaled.distance is not None:
            distance.append(scaled.distance)
    reference = {"support": _thin(support)}
    scores = {"support": support}
    if lib.novelty_ and len(distance) == len(support):
        reference["distance"] = _thin(distance)
        refs = np.asarray(reference["support"]), np.asarray(reference["distance"])
        scores["combined"] = [_combine(*refs, a, b) for a, b in zip(support, distance, strict=True)]
    cal = Calibration(
        temperatures=temps,
        n_instances=counts,
        seeds=params.seeds,
        n_scenes=params.n_scenes,
        ece_before=expected_calibration_error([p for p, _ in before], [c for _, c in before]),
        ece_after=expected_calibration_error([p for p, _ in after], [c for _, c in after]),
        coverage=params.coverage,
        reference=reference,
        thresholds={k: float(np.quantile(v, params.coverage, method="higher")) for k, v in scores.items()},
    )
    manifest = {k: v for k, v in lib.manifest.items() if k not in _FORMAT_KEYS}
    manifest["calibration"] = cal.to_dict()
    write_library(path, manifest, lib.models_, overwrite=True, arrays=lib.arrays_)
    return CalibrationReport(
        calibration=cal,
        before=reliability_bins([p for p, _ in before], [c for _, c in before]),
        after=reliability_bins([p for p, _ in after], [c for _, c in after]),
    )


def _thin(values: Sequence[float]) -> tuple[float, ...]:
    """``values`` sorted, at most :data:`MAX_REFERENCE` of them (evenly spaced order statistics)."""
    v = np.sort(np.asarray(values, dtype=np.float64))
    if v.size > MAX_REFERENCE:
        v = v[np.linspace(0, v.size - 1, MAX_REFERENCE).round().astype(np.intp)]
    return tuple(float(x) for x in v)
