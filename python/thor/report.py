"""Evaluation (SPEC §6): per-instance records -> numbers -> a report folder.

One :class:`InstanceRecord` per ground-truth instance -- failed (``"failed"``) and rejected
(``"unknown"``) instances included: they count as wrong answers, never dropped.
:func:`summarize` turns records into an :class:`EvaluationSummary`; :func:`write_report`
writes the folder people look at (confusion matrix, accuracy by attribute, the instances as
CSV, the summary as JSON / Markdown / HTML); :func:`format_table` is the terminal view.

Decisions:

- Accuracy is the *mean per-class accuracy*: the mean over the classes present in the
  records' ground truth of each class's fraction of correct answers.  A class without
  records is not in the mean (no NaN).
- "mean ± std" is over folds (seeds): the mean per-class accuracy of each fold on its own,
  then the mean and the *population* standard deviation (``ddof=0``, ``numpy.std``'s
  default, as ``benches/bench_accuracy.py`` does) of those values.  With one fold the std
  is 0 and ``n_folds`` is 1.  ``pooled`` is the same accuracy over all folds' records at
  once.  A breakdown cell (attribute value) is averaged over the folds that have records
  with that value; its ``n_folds`` says how many.
- Everything is ordered (classes, folds, attribute values, failures) so a summary does not
  depend on the order of the records.
- Plots use :class:`matplotlib.figure.Figure` with the Agg canvas directly: no pyplot, no
  global backend switch.
"""

from __future__ import annotations

import csv
import html
import json
import math
import re
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from numbers import Integral, Real
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from thor.errors import InvalidParameterError

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from thor.recognize import FrameRecognition

__all__ = [
    "STATUSES",
    "AttributeValueAccuracy",
    "ClassAccuracy",
    "ConfusionMatrix",
    "EvaluationSummary",
    "FailedInstance",
    "FoldStat",
    "InstanceRecord",
    "TimeStats",
    "format_table",
    "mean_per_class_accuracy",
    "read_instances_csv",
    "records_from_recognition",
    "summarize",
    "write_report",
]

#: The statuses of an answer (those of :class:`thor.recognize.InstanceRecognition`).
STATUSES = ("ok", "unknown", "failed")
#: The confusion matrix's extra columns; no class may carry these names.
UNKNOWN, FAILED = "unknown", "failed"
#: The record fields, in CSV column order; attribute columns follow, sorted.
CSV_FIELDS = (
    "frame_id",
    "instance_id",
    "fold",
    "truth",
    "predicted",
    "status",
    "correct",
    "probability",
    "reason",
    "time_ms",
)
CONFUSION_PNG = "confusion.png"
_ATTR_KEY = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_-]*\Z")


# --------------------------------------------------------------------------- records


@dataclass(frozen=True)
class InstanceRecord:
    """One ground-truth instance and the answer for it.

    Attributes:
        frame_id: the frame (file stem, scene/frame name).
        instance_id: the instance's id in the frame's label image.
        truth: the ground-truth class.
        predicted: the answered class; ``None`` when ``status`` is ``"unknown"`` or ``"failed"``.
        status: ``"ok"``, ``"unknown"`` (open-set rejection) or ``"failed"``.
        probability: the answer's probability, if any.
        reason: why it failed (``None`` otherwise).
        attributes: breakdown attributes, e.g. ``{"occlusion": "low", "camera": "lower"}``.
            Keys are letters, digits, ``_`` and ``-`` (they name CSV columns and files).
        fold: the seed or fold name; mean ± std are taken over folds.
        time_ms: the recognition time of the instance, if measured.
    """

    frame_id: str
    instance_id: int
    truth: str
    predicted: str | None
    status: str
    probability: float | None = None
    reason: str | None = None
    attributes: dict[str, str] = field(default_factory=dict)
    fold: str = ""
    time_ms: float | None = None

    def __post_init__(self) -> None:
        where = f"record (frame {self.frame_id!r}, instance {self.instance_id!r})"
        if not isinstance(self.frame_id, str) or not self.frame_id:
            raise InvalidParameterError(f"{where}: frame_id must be a non-empty string")
        if isinstance(self.instance_id, bool) or not isinstance(self.instance_id, Integral):
            got = type(self.instance_id).__name__
            raise InvalidParameterError(f"{where}: instance_id must be an integer, got {got}")
        object.__setattr__(self, "instance_id", int(self.instance_id))
        if not isinstance(self.truth, str) or not self.truth.strip():
            raise InvalidParameterError(
                f"{where}: truth = {self.truth!r}: the ground-truth class must be a non-empty string "
                "(an instance without ground truth cannot be scored; leave it out of the evaluation "
                "explicitly, or give it its class)"
            )
        for name in (self.truth, self.predicted):
            if name in (UNKNOWN, FAILED):
                raise InvalidParameterError(
                    f"{where}: class name {name!r} is reserved for the confusion matrix's columns; "
                    f"use status={name!r} with predicted=None, or rename the class"
                )
        if self.status not in STATUSES:
            raise InvalidParameterError(f"{where}: status = {self.status!r}: must be one of {STATUSES}")
        if self.status == "ok":
            if not isinstance(self.predicted, str) or not self.predicted.strip():
                raise InvalidParameterError(f"{where}: status 'ok' needs the predicted class, got {self.predicted!r}")
        elif self.predicted is not None:
            raise InvalidParameterError(
                f"{where}: status {self.status!r} must have predicted=None, got {self.predicted!r}"
            )
        if self.probability is not None:
            if not isinstance(self.probability, Real) or not 0.0 <= float(self.probability) <= 1.0:
                raise InvalidParameterError(f"{where}: probability = {self.probability!r}: must be in [0, 1] or None")
            object.__setattr__(self, "probability", float(self.probability))
        if self.reason is not None and not isinstance(self.reason, str):
            raise InvalidParameterError(f"{where}: reason must be a string or None, got {type(self.reason).__name__}")
        if not isinstance(self.attributes, Mapping):
            raise InvalidParameterError(f"{where}: attributes must be a mapping of str to str")
        attrs: dict[str, str] = {}
        for k, v in self.attributes.items():
            if not isinstance(k, str) or not _ATTR_KEY.match(k):
                raise InvalidParameterError(
                    f"{where}: attribute key {k!r}: use letters, digits, '_' and '-' only (it names a CSV "
                    "column and a file accuracy_by_<key>.png)"
                )
            if k in CSV_FIELDS:
                raise InvalidParameterError(f"{where}: attribute key {k!r} is a record field; rename it")
            if not isinstance(v, str) or not v:
                raise InvalidParameterError(f"{where}: attribute {k!r} = {v!r}: values must be non-empty strings")
            attrs[k] = v
        object.__setattr__(self, "attributes", attrs)
        if not isinstance(self.fold, str):
            raise InvalidParameterError(f"{where}: fold must be a string (e.g. str(seed)), got {self.fold!r}")
        if self.time_ms is not None:
            if not isinstance(self.time_ms, Real) or not (math.isfinite(self.time_ms) and self.time_ms >= 0):
                raise InvalidParameterError(f"{where}: time_ms = {self.time_ms!r}: must be finite and >= 0, or None")
            object.__setattr__(self, "time_ms", float(self.time_ms))

    @property
    def correct(self) -> bool:
        """The answer is the true class (failed and unknown are wrong)."""
        return self.status == "ok" and self.predicted == self.truth


def records_from_recognition(
    frame_id: str,
    recognition: FrameRecognition,
    truth: Mapping[int, str],
    *,
    attributes: Mapping[str, str] | None = None,
    instance_attributes: Mapping[int, Mapping[str, str]] | None = None,
    fold: str = "",
) -> list[InstanceRecord]:
    """The records of one recognized frame, one per ground-truth instance.

    ``truth`` maps instance id -> class.  ``attributes`` apply to every instance of the
    frame (camera, lighting, ...), ``instance_attributes`` per id (occlusion, ...) and win
    over them.  An instance recognized without ground truth raises
    :class:`~thor.errors.InvalidParameterError`; a ground-truth instance missing from
    ``recognition`` becomes a failed record (never dropped).
    """
    per_inst = instance_attributes or {}
    out: list[InstanceRecord] = []
    seen: set[int] = set()
    for r in recognition.instances:
        if r.instance_id not in truth:
            raise InvalidParameterError(
                f"frame {frame_id!r}: instance {r.instance_id} was recognized but has no ground truth; "
                f"truth has ids {sorted(truth)}"
            )
        seen.add(r.instance_id)
        reason = r.reason
        if r.status == "failed" and r.stage and reason:
            reason = f"[{r.stage}] {reason}"
        out.append(
            InstanceRecord(
                frame_id=frame_id,
                instance_id=r.instance_id,
                truth=truth[r.instance_id],
                predicted=r.label if r.status == "ok" else None,
                status=r.status,
                probability=r.probability,
                reason=reason,
                attributes={**(attributes or {}), **per_inst.get(r.instance_id, {})},
                fold=fold,
                time_ms=sum(r.timings_ms.values()) if r.timings_ms else None,
            )
        )
    for iid in sorted(set(truth) - seen):
        out.append(
            InstanceRecord(
                frame_id=frame_id,
                instance_id=iid,
                truth=truth[iid],
                predicted=None,
                status="failed",
                reason="no result: the instance is missing from the recognition output",
                attributes={**(attributes or {}), **per_inst.get(iid, {})},
                fold=fold,
            )
        )
    return out


# --------------------------------------------------------------------------- numbers


def _check_records(records: Sequence[InstanceRecord], what: str = "records") -> None:
    if len(records) == 0:
        raise InvalidParameterError(
            f"no {what} to evaluate: accuracy over nothing is undefined; check that the dataset "
            "has frames with ground truth and that no instance was filtered out"
        )
    for r in records:
        if not isinstance(r, InstanceRecord):
            raise InvalidParameterError(f"{what}: expected InstanceRecord items, got {type(r).__name__}")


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
    _check_records(records)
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
    _check_records(records)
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


# --------------------------------------------------------------------------- text


def _pct(x: float | None) -> str:
    return "—" if x is None else f"{100 * x:.1f}"


def _pm(s: FoldStat) -> str:
    return f"{100 * s.mean:.1f} ± {100 * s.std:.1f}"


def _fold_word(n: int) -> str:
    return f"{n} fold" + ("" if n == 1 else "s")


def _text_table(headers: Sequence[str], rows: Sequence[Sequence[str]], right: Sequence[bool]) -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(headers)]

    def line(cells: Sequence[str]) -> str:
        return "  ".join(c.rjust(w) if rj else c.ljust(w) for c, w, rj in zip(cells, widths, right)).rstrip()

    return "\n".join([line(headers), line(["-" * w for w in widths]), *(line(r) for r in rows)])


def _class_rows(s: EvaluationSummary) -> list[list[str]]:
    return [
        [c.name, str(c.n), str(c.n_correct), str(c.n_unknown), str(c.n_failed), _pct(c.accuracy)] for c in s.per_class
    ]


def _value_rows(rows: Sequence[AttributeValueAccuracy]) -> list[list[str]]:
    return [
        [v.value, str(v.n), str(v.n_unknown), str(v.n_failed), _pm(v.accuracy), str(v.accuracy.n_folds),
         _pct(v.accuracy.pooled)]
        for v in rows
    ]


_CLASS_HEAD = ["class", "n", "correct", "unknown", "failed", "accuracy %"]
_VALUE_HEAD = ["value", "n", "unknown", "failed", "accuracy % (mean ± std)", "folds", "pooled %"]


def _headline(s: EvaluationSummary) -> list[str]:
    a = s.accuracy
    lines = [
        f"mean per-class accuracy: {_pm(a)} % ({_fold_word(a.n_folds)}; pooled {_pct(a.pooled)} %)",
        f"instances: {s.n_instances} ({s.n_correct} correct, {s.n_unknown} unknown, {s.n_failed} failed; "
        f"instance accuracy {_pct(s.instance_accuracy)} %); {len(s.classes)} classes",
    ]
    if s.time is not None:
        lines.append(f"time per instance: median {s.time.median_ms:.1f} ms, p95 {s.time.p95_ms:.1f} ms (n={s.time.n})")
    return lines


def format_table(summary: EvaluationSummary) -> str:
    """A plain-text view for the terminal: headline, per-class table, breakdowns."""
    parts = ["\n".join(_headline(summary)), _text_table(_CLASS_HEAD, _class_rows(summary), [False] + [True] * 5)]
    for key, rows in summary.breakdowns.items():
        extra = f" ({summary.missing[key]} instances without it)" if summary.missing.get(key) else ""
        parts.append(f"by {key}{extra}:\n" + _text_table(_VALUE_HEAD, _value_rows(rows), [False] + [True] * 6))
    if summary.failures:
        parts.append(f"{len(summary.failures)} failed instances (see the report's failures table)")
    return "\n\n".join(parts) + "\n"


def _md_cell(x: str) -> str:
    return " ".join(x.split()).replace("|", "\\|")


def _md_table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    out = ["| " + " | ".join(_md_cell(h) for h in headers) + " |", "|" + "---|" * len(headers)]
    out += ["| " + " | ".join(_md_cell(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def _failure_rows(s: EvaluationSummary) -> list[list[str]]:
    return [[f.fold, f.frame_id, str(f.instance_id), f.truth, f.reason or "(no reason given)"] for f in s.failures]


_FAIL_HEAD = ["fold", "frame", "instance", "truth", "reason"]


def _markdown(s: EvaluationSummary, title: str, images: Mapping[str, str], figures: Mapping[str, str]) -> str:
    """``images`` maps each breakdown key to its chart's file name; ``figures`` caption -> file."""
    out = [f"# {_md_cell(title)}", "", *(f"- {line}" for line in _headline(s)), ""]
    out += ["Files: [instances.csv](instances.csv), [summary.json](summary.json), [summary.html](summary.html)", ""]
    out += ["## Confusion matrix", "", f"![confusion matrix]({CONFUSION_PNG})", ""]
    out += ["## Per class", "", _md_table(_CLASS_HEAD, _class_rows(s)), ""]
    for key, rows in s.breakdowns.items():
        out += [f"## By {_md_cell(key)}", ""]
        if s.missing.get(key):
            out += [f"{s.missing[key]} instances have no {_md_cell(key)}.", ""]
        out += [_md_table(_VALUE_HEAD, _value_rows(rows)), "", f"![accuracy by {_md_cell(key)}]({images[key]})", ""]
    out += [f"## Failed instances ({len(s.failures)})", ""]
    out += [_md_table(_FAIL_HEAD, _failure_rows(s)) if s.failures else "None.", ""]
    for caption, name in figures.items():
        out += [f"## {_md_cell(caption)}", "", f"![{_md_cell(caption)}]({name})", ""]
    return "\n".join(out)


def _html_table(headers: Sequence[str], rows: Sequence[Sequence[str]], right: Sequence[bool]) -> str:
    def cell(tag: str, x: str, rj: bool) -> str:
        return f'<{tag}{" class=r" if rj else ""}>{html.escape(x)}</{tag}>'

    head = "<tr>" + "".join(cell("th", h, rj) for h, rj in zip(headers, right)) + "</tr>"
    body = "".join("<tr>" + "".join(cell("td", c, rj) for c, rj in zip(r, right)) + "</tr>" for r in rows)
    return f"<table>{head}{body}</table>"


_CSS = (
    "body{font-family:system-ui,sans-serif;margin:2em;max-width:75em}"
    "table{border-collapse:collapse;margin:.5em 0 1.5em}"
    "td,th{border:1px solid #ccc;padding:.2em .6em}th{background:#f3f3f3}.r{text-align:right}"
    "img{max-width:100%}"
)


def _html(s: EvaluationSummary, title: str, images: Mapping[str, str], figures: Mapping[str, str]) -> str:
    e = html.escape
    out = [
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{e(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{e(title)}</h1><ul>" + "".join(f"<li>{e(line)}</li>" for line in _headline(s)) + "</ul>",
        "<p>Files: <a href='instances.csv'>instances.csv</a>, <a href='summary.json'>summary.json</a>, "
        "<a href='summary.md'>summary.md</a></p>",
        f"<h2>Confusion matrix</h2><img src='{CONFUSION_PNG}' alt='confusion matrix'>",
        "<h2>Per class</h2>" + _html_table(_CLASS_HEAD, _class_rows(s), [False] + [True] * 5),
    ]
    for key, rows in s.breakdowns.items():
        out.append(f"<h2>By {e(key)}</h2>")
        if s.missing.get(key):
            out.append(f"<p>{s.missing[key]} instances have no {e(key)}.</p>")
        out.append(_html_table(_VALUE_HEAD, _value_rows(rows), [False] + [True] * 6))
        out.append(f"<img src='{e(images[key])}' alt='accuracy by {e(key)}'>")
    out.append(f"<h2>Failed instances ({len(s.failures)})</h2>")
    if s.failures:
        out.append(_html_table(_FAIL_HEAD, _failure_rows(s), [False, False, True, False, False]))
    else:
        out.append("<p>None.</p>")
    for caption, name in figures.items():
        out.append(f"<h2>{e(caption)}</h2><img src='{e(name)}' alt='{e(caption)}'>")
    out.append("</body></html>\n")
    return "\n".join(out)


# --------------------------------------------------------------------------- CSV


def _csv_columns(records: Sequence[InstanceRecord]) -> list[str]:
    return [*CSV_FIELDS, *sorted({k for r in records for k in r.attributes})]


def _write_csv(records: Sequence[InstanceRecord], path: Path) -> None:
    cols = _csv_columns(records)
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for r in sorted(records, key=lambda r: (r.fold, r.frame_id, r.instance_id, r.truth)):
            row: dict[str, str] = {
                "frame_id": r.frame_id,
                "instance_id": str(r.instance_id),
                "fold": r.fold,
                "truth": r.truth,
                "predicted": r.predicted or "",
                "status": r.status,
                "correct": "1" if r.correct else "0",
                "probability": "" if r.probability is None else repr(r.probability),
                "reason": r.reason or "",
                "time_ms": "" if r.time_ms is None else repr(r.time_ms),
            }
            row.update(r.attributes)
            w.writerow(row)


def read_instances_csv(path: str | Path) -> list[InstanceRecord]:
    """The records of an ``instances.csv`` written by :func:`write_report` (empty cells:
    ``None`` or a missing attribute)."""
    path = Path(path)
    with path.open(newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        cols = reader.fieldnames or []
        lacking = [c for c in CSV_FIELDS if c not in cols]
        if lacking:
            raise InvalidParameterError(f"{path}: not an instances.csv: columns {lacking} missing")
        attr_cols = [c for c in cols if c not in CSV_FIELDS]
        out = []
        for i, row in enumerate(reader, start=2):
            try:
                out.append(
                    InstanceRecord(
                        frame_id=row["frame_id"],
                        instance_id=int(row["instance_id"]),
                        truth=row["truth"],
                        predicted=row["predicted"] or None,
                        status=row["status"],
                        probability=float(row["probability"]) if row["probability"] else None,
                        reason=row["reason"] or None,
                        attributes={c: row[c] for c in attr_cols if row[c]},
                        fold=row["fold"],
                        time_ms=float(row["time_ms"]) if row["time_ms"] else None,
                    )
                )
            except (ValueError, TypeError) as exc:
                raise InvalidParameterError(f"{path}, line {i}: {exc}") from exc
    return out


# --------------------------------------------------------------------------- plots


def _new_figure(w_in: float, h_in: float, dpi: int = 110) -> Figure:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w_in, h_in), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def _plot_confusion(s: EvaluationSummary, path: Path, title: str) -> None:
    cm = np.array(s.confusion.counts, dtype=np.int64).reshape(len(s.confusion.rows), len(s.confusion.columns))
    n_r, n_c = cm.shape
    tot = cm.sum(axis=1, keepdims=True)
    norm = np.divide(cm, tot, out=np.zeros(cm.shape, dtype=np.float64), where=tot > 0)
    n_by_class = {c.name: c.n for c in s.per_class}
    ylabels = [f"{c} (n={n_by_class.get(c, 0)})" for c in s.confusion.rows]
    xlabels = list(s.confusion.columns)
    cell = 0.42 if max(n_r, n_c) <= 24 else 0.3
    fs = 8 if n_c <= 14 else 7
    ch = fs / 72 * 0.6  # approximate character width (DejaVu Sans), inches
    left = 0.45 + ch * max(len(t) for t in ylabels)
    bottom = 0.55 + ch * max(len(t) for t in xlabels) * 0.77  # labels at 50°: sin 50°
    top, right = 0.7, 1.1
    w, h = left + n_c * cell + right, bottom + n_r * cell + top
    fig = _new_figure(w, h)
    ax = fig.add_axes((left / w, bottom / h, n_c * cell / w, n_r * cell / h))
    im = ax.imshow(norm, cmap="Blues", vmin=0.0, vmax=1.0, aspect="auto", interpolation="nearest")
    for i in range(n_r):
        for j in range(n_c):
            if cm[i, j]:
                ax.text(j, i, str(cm[i, j]), ha="center", va="center", fontsize=fs,
                        color="white" if norm[i, j] > 0.55 else "black")
    ax.set_xticks(range(n_c))
    ax.set_xticklabels(xlabels, rotation=50, ha="right", rotation_mode="anchor", fontsize=fs)
    ax.set_yticks(range(n_r))
    ax.set_yticklabels(ylabels, fontsize=fs)
    ax.set_xticks(np.arange(-0.5, n_c), minor=True)
    ax.set_yticks(np.arange(-0.5, n_r), minor=True)
    ax.grid(which="minor", color="#dddddd", linewidth=0.5)
    ax.tick_params(which="minor", length=0)
    ax.axvline(n_r - 0.5, color="#444444", linewidth=1.2)  # classes | unknown, failed
    for i in range(min(n_r, n_c - 2)):
        ax.add_patch(_diag_box(i))
    ax.set_xlabel("predicted", fontsize=fs + 1)
    ax.set_ylabel("truth", fontsize=fs + 1)
    a = s.accuracy
    ax.set_title(
        f"{title}\nmean per-class accuracy {_pm(a)} % ({_fold_word(a.n_folds)}), n={s.n_instances}",
        fontsize=fs + 2,
    )
    cax = fig.add_axes(((left + n_c * cell + 0.2) / w, bottom / h, 0.15 / w, n_r * cell / h))
    cb = fig.colorbar(im, cax=cax)
    cb.set_label("fraction of the true class (row)", fontsize=fs)
    cb.ax.tick_params(labelsize=fs)
    fig.savefig(path, format="png")


def _diag_box(i: int) -> Any:
    from matplotlib.patches import Rectangle

    return Rectangle((i - 0.5, i - 0.5), 1, 1, fill=False, edgecolor="#e08000", linewidth=0.9)


def _plot_attribute(
    key: str, rows: Sequence[AttributeValueAccuracy], overall: FoldStat, path: Path, title: str
) -> None:
    n = len(rows)
    labels = [r.value for r in rows]
    rotate = n > 6 or max(len(t) for t in labels) > 10
    bottom = 0.6 + (0.06 * max(len(t) for t in labels) if rotate else 0.0)
    w = max(5.0, 1.3 + 0.75 * n)
    h = 3.0 + 0.7 + bottom
    fig = _new_figure(w, h)
    ax = fig.add_axes((0.85 / w, bottom / h, (w - 1.1) / w, 3.0 / h))
    x = np.arange(n)
    means = np.array([100 * r.accuracy.mean for r in rows])
    stds = np.array([100 * r.accuracy.std for r in rows])
    multi = any(r.accuracy.n_folds > 1 for r in rows)  # one fold: no error bars to draw
    ax.bar(x, means, yerr=stds if multi else None, capsize=4, color="#4c78a8", edgecolor="#2c4868", width=0.7,
           error_kw={"elinewidth": 1.0, "ecolor": "#222222"})
    for xi, m, sd, r in zip(x, means, stds, rows):
        label = f"{m:.1f} ± {sd:.1f}" if r.accuracy.n_folds > 1 else f"{m:.1f}"
        ax.text(xi, min(m + sd, 100) + 2, f"{label}\nn={r.n}", ha="center", va="bottom", fontsize=7,
                bbox={"facecolor": "white", "edgecolor": "none", "pad": 0.5, "alpha": 0.8})
    ax.axhline(100 * overall.mean, color="#c44e52", linestyle="--", linewidth=1,
               label=f"overall {_pm(overall)} %")
    ax.set_xticks(x)
    if rotate:
        ax.set_xticklabels(labels, rotation=45, ha="right", rotation_mode="anchor", fontsize=8)
    else:
        ax.set_xticklabels(labels, fontsize=9)
    ax.set_xlim(-0.6, n - 0.4)
    ax.set_ylim(0, 125)
    ax.set_yticks(range(0, 101, 20))
    ax.set_ylabel("mean per-class accuracy %", fontsize=9)
    ax.set_xlabel(key, fontsize=9)
    ax.legend(loc="upper right", fontsize=7, frameon=False)
    ax.set_title(f"{title}\naccuracy by {key}, mean ± std over {_fold_word(overall.n_folds)}", fontsize=9)
    fig.savefig(path, format="png")


# --------------------------------------------------------------------------- report


def write_report(
    summary: EvaluationSummary,
    records: Sequence[InstanceRecord],
    out_dir: str | Path,
    *,
    title: str = "THOR evaluation",
    figures: Mapping[str, str] | None = None,
) -> Path:
    """Write the report folder ``out_dir`` and return the path of its ``summary.md``.

    Files (overwritten if present): ``confusion.png``, ``accuracy_by_<attribute>.png`` per
    breakdown attribute (stale ``accuracy_by_*.png`` of earlier reports are removed),
    ``instances.csv``, ``summary.json``, ``summary.md``, ``summary.html``.  ``records``
    must be the ones ``summary`` was made from (their count is checked).  ``figures``:
    caption -> file name of more images already in ``out_dir`` (e.g. a label overlay),
    shown at the end of the summaries; a name that is not a file there is an error.
    """
    records = list(records)
    _check_records(records)
    if len(records) != summary.n_instances:
        raise InvalidParameterError(
            f"write_report: {len(records)} records but the summary counts {summary.n_instances}; "
            "pass the records the summary was made from"
        )
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InvalidParameterError(f"report folder {out} exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    extra = dict(figures or {})
    for caption, name in extra.items():
        if Path(name).name != name or not (out / name).is_file():
            raise InvalidParameterError(
                f"write_report: figure {caption!r} = {name!r} must be the name of a file in {out}"
            )
    images = {k: f"accuracy_by_{k}.png" for k in summary.breakdowns}
    for old in out.glob("accuracy_by_*.png"):
        if old.name not in images.values():
            old.unlink()
    _plot_confusion(summary, out / CONFUSION_PNG, title)
    for key, rows in summary.breakdowns.items():
        _plot_attribute(key, rows, summary.accuracy, out / images[key], title)
    _write_csv(records, out / "instances.csv")
    (out / "summary.json").write_text(summary.to_json() + "\n", encoding="utf-8")
    (out / "summary.html").write_text(_html(summary, title, images, extra), encoding="utf-8")
    md = out / "summary.md"
    md.write_text(_markdown(summary, title, images, extra), encoding="utf-8")
    return md
