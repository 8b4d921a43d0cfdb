"""The calibration record of a library and its maths: temperatures, the open-set operating
point, ECE and reliability bins.

:class:`Calibration` is what the manifest stores under ``"calibration"`` (versioned: this thor
writes ``version`` 2 and reads 1 and 2; a library without the key loads as uncalibrated, and
the manifest's sha256 sidecar covers it): one temperature per model group (the recognizer
divides the group's logits by it, ``RecognizerParams(calibrated=True)``), and from version 2
the sorted novelties of the known calibration instances (``reference``) and the thresholds
that keep ``coverage`` of them (``thresholds``).  :meth:`Calibration.combined` is the mean
mid-rank of the support novelty and the Mahalanobis distance among those known instances
(nothing fitted to unknowns).  The workflow that fits a record on held-out scenes is
:func:`thor.calibrate.calibrate_library` (``thor calibrate``), which lives above the
recognizer; this module never needs it.  Measurements behind the defaults: ``docs/decisions.md``
("Calibration and the open-set score").
"""

from __future__ import annotations

import importlib
import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from thor._files import brief
from thor._validate import check_int, finite_float
from thor.errors import CalibrationError, InvalidParameterError, LibraryFormatError
from thor.groups import GROUPS

__all__ = [
    "CALIBRATION_VERSION",
    "Calibration",
    "ReliabilityBins",
    "combined_rank",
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
        return combined_rank(self._sorted["support"], self._sorted["distance"], support, distance)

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
        return cls(**common, **_operating_point(doc, where, fix))


def _operating_point(doc: dict[str, Any], where: str, fix: str) -> dict[str, Any]:
    """The version-2 fields of a calibration object (``coverage``, ``reference``,
    ``thresholds``), strictly checked; raises :class:`~thor.errors.LibraryFormatError`."""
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
    return {
        "coverage": float(coverage),
        "thresholds": {k: float(t) for k, t in thresholds.items()},
        "reference": {k: tuple(float(v) for v in r) for k, r in reference.items()},
    }


def combined_rank(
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
    return finite_float(v) is not None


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


#: The calibration workflow moved to :mod:`thor.calibrate` (it drives the recognizer, which a
#: library on disk must never need); these names still resolve here, with a warning, for one release.
_MOVED = ("CalibrationParams", "CalibrationReport", "calibrate_library", "calibrate_library_report")


def __getattr__(name: str) -> Any:
    if name in _MOVED:
        warnings.warn(
            f"thor.library.calibration.{name} moved to thor.calibrate.{name}; import it from there "
            "(the old path goes in the next release)",
            DeprecationWarning,
            stacklevel=2,
        )
        return getattr(importlib.import_module("thor.calibrate"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
