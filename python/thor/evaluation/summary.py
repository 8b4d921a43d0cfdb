"""Evaluation numbers (the metric of paper Sec. VI, Tables II-VIII): records -> :class:`EvaluationSummary`.

- Accuracy is the *mean per-class accuracy*: the mean over the classes present in the
  records' ground truth of each class's fraction of correct answers.  A class without
  records is not in the mean (no NaN).
- "mean ± std" is over folds (seeds): the mean per-class accuracy of each fold on its own,
  then the mean and the *population* standard deviation (``ddof=0``, ``numpy.std``'s
  default) of those values; one fold has std 0.  ``pooled`` is the same accuracy over all
  folds' records at once.  A breakdown cell (attribute value) is averaged over the folds
  that have records with that value; its ``n_folds`` says how many.
- Everything is ordered (classes, folds, attribute values, failures) so a summary does not
  depend on the order of the records.
"""

from __future__ import annotations

import json
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from thor.errors import InvalidParameterError
from thor.evaluation.records import FAILED, UNKNOWN, InstanceRecord, check_records

__all__ = [
    "AttributeValueAccuracy",
    "ClassAccuracy",
    "ConfusionMatrix",
    "EvaluationSummary",
    "FailedInstance",
    "FoldStat",
    "TimeStats",
    "mean_per_class_accuracy",
    "summarize",
]

# --------------------------------------------------------------------------- numbers


def _resolve_classes(records: Sequence[InstanceRecord], classes: Sequence[str] | None) -> list[str]:
    found = {r.truth for r in records} | {r.predicted for r in records if r.predicted is not None}
    if classes is None:
        return sorted(found)
    cls = list(classes)
    if len(set(cls)) != len(cls):
        raise InvalidParameterError(f"classes has duplicates: {cls}")
    bad = sorted(found - set(cls))
    if bad:
        raise InvalidParameterError(
            f"records name classes not in classes={cls}: {bad}; pass every class the library and "
            "the ground truth know, or classes=None"
        )
    for c in cls:
        if c in (UNKNOWN, FAILED) or not isinstance(c, str) or not c:
            raise InvalidParameterError(f"classes: {c!r} is not a valid class name")
    return cls


def _mpca(records: Iterable[InstanceRecord]) -> float:
    """Mean per-class accuracy of non-empty records (classes in sorted order: exact sums)."""
    n: dict[str, int] = defaultdict(int)
    k: dict[str, int] = defaultdict(int)
    for r in records:
        n[r.truth] += 1
        k[r.truth] += r.correct
    return float(sum(k[c] / n[c] for c in sorted(n)) / len(n))


def mean_per_class_accuracy(records: Sequence[InstanceRecord], classes: Sequence[str] | None = None) -> float:
    """Mean over the classes present in the ground truth of the per-class accuracy.

    Failed and unknown instances count as wrong.  ``classes``, if given, must hold every
    class of the records (a class without records is not in the mean).  No records raise
    :class:`~thor.errors.InvalidParameterError`.
    """
    records = list(records)
    check_records(records)
    _resolve_classes(records, classes)
    return _mpca(records)


@dataclass(frozen=True)
class FoldStat:
    """A mean per-class accuracy as mean ± std over folds (``ddof=0``) and pooled."""

    mean: float
    std: float
    n_folds: int
    pooled: float
    per_fold: dict[str, float]


@dataclass(frozen=True)
class ClassAccuracy:
    """One class's pooled accuracy and counts (``accuracy`` None: no instance of it)."""

    name: str
    n: int
    n_correct: int
    n_unknown: int
    n_failed: int
    accuracy: float | None


@dataclass(frozen=True)
class AttributeValueAccuracy:
    """The instances with one value of an attribute: counts and mean per-class accuracy."""

    value: str
    n: int
    n_correct: int
    n_unknown: int
    n_failed: int
    accuracy: FoldStat


@dataclass(frozen=True)
class ConfusionMatrix:
    """Counts: rows are true classes, columns are ``classes + ["unknown", "failed"]``."""

    rows: list[str]
    columns: list[str]
    counts: list[list[int]]


@dataclass(frozen=True)
class TimeStats:
    """Per-instance recognition time (ms) over the ``n`` records that have one."""

    n: int
    median_ms: float
    p95_ms: float
    mean_ms: float


@dataclass(frozen=True)
class FailedInstance:
    """A failed instance and why."""

    frame_id: str
    instance_id: int
    fold: str
    truth: str
    reason: str | None


@dataclass(frozen=True)
class EvaluationSummary:
    """The numbers of an evaluation (fractions in [0, 1]); see the module doc for the
    definitions.  ``breakdowns`` maps each attribute key to its values' rows and
    ``missing`` to how many records lack the key."""

    n_instances: int
    n_correct: int
    n_failed: int
    n_unknown: int
    classes: list[str]
    folds: list[str]
    accuracy: FoldStat
    instance_accuracy: float
    per_class: list[ClassAccuracy]
    breakdowns: dict[str, list[AttributeValueAccuracy]]
    missing: dict[str, int]
    confusion: ConfusionMatrix
    time: TimeStats | None
    failures: list[FailedInstance]

    @property
    def n_folds(self) -> int:
        return len(self.folds)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able data (nested dicts and lists)."""
        return asdict(self)

    def to_json(self) -> str:
        """The summary as a JSON document (no NaN: every number is defined)."""
        return json.dumps(self.to_dict(), indent=1, allow_nan=False)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> EvaluationSummary:
        """The inverse of :meth:`to_dict` (e.g. of a ``summary.json`` read back)."""
        try:
            return cls(
                n_instances=int(d["n_instances"]),
                n_correct=int(d["n_correct"]),
                n_failed=int(d["n_failed"]),
                n_unknown=int(d["n_unknown"]),
                classes=list(d["classes"]),
                folds=list(d["folds"]),
                accuracy=FoldStat(**d["accuracy"]),
                instance_accuracy=float(d["instance_accuracy"]),
                per_class=[ClassAccuracy(**c) for c in d["per_class"]],
                breakdowns={
                    k: [AttributeValueAccuracy(**{**row, "accuracy": FoldStat(**row["accuracy"])}) for row in rows]
                    for k, rows in d["breakdowns"].items()
                },
                missing={k: int(v) for k, v in d["missing"].items()},
                confusion=ConfusionMatrix(**d["confusion"]),
                time=TimeStats(**d["time"]) if d["time"] is not None else None,
                failures=[FailedInstance(**f) for f in d["failures"]],
            )
        except (KeyError, TypeError) as exc:
            raise InvalidParameterError(f"not an evaluation summary: {type(exc).__name__}: {exc}") from exc

    @classmethod
    def from_json(cls, text: str) -> EvaluationSummary:
        """The inverse of :meth:`to_json`."""
        return cls.from_dict(json.loads(text))


def _fold_stat(records: Sequence[InstanceRecord]) -> FoldStat:
    by_fold: dict[str, list[InstanceRecord]] = defaultdict(list)
    for r in records:
        by_fold[r.fold].append(r)
    per_fold = {f: _mpca(by_fold[f]) for f in sorted(by_fold)}
    v = np.array(list(per_fold.values()), dtype=np.float64)
    std = 0.0 if v.size == 1 else float(np.std(v))  # ddof=0: population std over folds
    return FoldStat(mean=float(np.mean(v)), std=std, n_folds=int(v.size), pooled=_mpca(records), per_fold=per_fold)


def _counts(records: Sequence[InstanceRecord]) -> tuple[int, int, int, int]:
    return (
        len(records),
        sum(r.correct for r in records),
        sum(r.status == "unknown" for r in records),
        sum(r.status == "failed" for r in records),
    )


def _ordered_values(values: Iterable[str], order: Sequence[str] | None) -> list[str]:
    vals = set(values)
    first = [v for v in (order or ()) if v in vals]
    return first + sorted(vals - set(first))


def summarize(
    records: Sequence[InstanceRecord],
    classes: Sequence[str] | None = None,
    *,
    value_order: Mapping[str, Sequence[str]] | None = None,
) -> EvaluationSummary:
    """The :class:`EvaluationSummary` of ``records``.

    ``classes`` fixes the class list and order (default: every class named, sorted);
    ``value_order`` the order of an attribute's values (e.g. ``{"occlusion": ["none",
    "low", "high"]}``; values not listed follow, sorted).  No records raise
    :class:`~thor.errors.InvalidParameterError`.
    """
    records = list(records)
    check_records(records)
    cls = _resolve_classes(records, classes)
    by_truth: dict[str, list[InstanceRecord]] = defaultdict(list)
    for r in records:
        by_truth[r.truth].append(r)
    per_class = []
    for c in cls:
        n, k, u, f = _counts(by_truth.get(c, []))
        per_class.append(ClassAccuracy(c, n, k, u, f, k / n if n else None))

    keys = sorted({k for r in records for k in r.attributes})
    breakdowns: dict[str, list[AttributeValueAccuracy]] = {}
    missing: dict[str, int] = {}
    for key in keys:
        groups: dict[str, list[InstanceRecord]] = defaultdict(list)
        for r in records:
            if key in r.attributes:
                groups[r.attributes[key]].append(r)
        missing[key] = len(records) - sum(len(g) for g in groups.values())
        rows = []
        for v in _ordered_values(groups, (value_order or {}).get(key)):
            n, k, u, f = _counts(groups[v])
            rows.append(AttributeValueAccuracy(v, n, k, u, f, _fold_stat(groups[v])))
        breakdowns[key] = rows

    columns = [*cls, UNKNOWN, FAILED]
    col = {c: i for i, c in enumerate(columns)}
    counts = [[0] * len(columns) for _ in cls]
    row = {c: i for i, c in enumerate(cls)}
    for r in records:
        j = col[r.predicted] if r.predicted is not None else col[r.status]
        counts[row[r.truth]][j] += 1

    times = np.array([r.time_ms for r in records if r.time_ms is not None], dtype=np.float64)
    time = (
        TimeStats(
            n=int(times.size),
            median_ms=float(np.median(times)),
            p95_ms=float(np.percentile(times, 95)),
            mean_ms=float(np.mean(np.sort(times))),
        )
        if times.size
        else None
    )
    failures = [
        FailedInstance(r.frame_id, r.instance_id, r.fold, r.truth, r.reason)
        for r in sorted(records, key=lambda r: (r.fold, r.frame_id, r.instance_id, r.truth, r.reason or ""))
        if r.status == "failed"
    ]
    n, k, u, f = _counts(records)
    return EvaluationSummary(
        n_instances=n,
        n_correct=k,
        n_failed=f,
        n_unknown=u,
        classes=cls,
        folds=sorted({r.fold for r in records}),
        accuracy=_fold_stat(records),
        instance_accuracy=k / n,
        per_class=per_class,
        breakdowns=breakdowns,
        missing=missing,
        confusion=ConfusionMatrix(rows=cls, columns=columns, counts=counts),
        time=time,
        failures=failures,
    )
