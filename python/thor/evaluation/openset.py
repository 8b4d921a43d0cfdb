"""Open-set evaluation: instances of classes the library does not know are *unknowns*, and
the right answer for them is ``"unknown"`` (a rejection by ``RecognizerParams(max_novelty=...)``
or ``reject_below``).  Not in the paper, whose decision (Sec. IV-D3) always answers a
library class.

:func:`summarize_open_set` counts, for the known and the unknown instances, how many were
accepted (status ``"ok"``), rejected (``"unknown"``) or failed, the accuracy on the accepted
known instances, and the confusion matrix whose rows are the library's classes plus one
``"unknown"`` row pooling every instance of a class the library does not know (columns: the
library's classes, ``"unknown"``, ``"failed"``).  ``thor evaluate --open-set`` prints it and
writes it to ``openset.json`` in the report folder.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from thor._io import atomic_write_text
from thor.errors import InvalidParameterError
from thor.evaluation.records import FAILED, UNKNOWN, InstanceRecord, check_records
from thor.evaluation.summary import ConfusionMatrix

__all__ = ["OpenSetCounts", "OpenSetSummary", "format_open_set", "summarize_open_set", "write_open_set"]


@dataclass(frozen=True)
class OpenSetCounts:
    """How many instances were ``accepted`` (answered with a class), ``rejected`` (answered
    ``"unknown"``) and ``failed``; ``correct`` of the accepted ones are the true class."""

    n: int
    accepted: int
    rejected: int
    failed: int
    correct: int


@dataclass(frozen=True)
class OpenSetSummary:
    """The open-set numbers of an evaluation (fractions in [0, 1], ``None`` if undefined).

    Attributes:
        classes: the library's classes (the known ones).
        known / unknown: the counts of the known instances and of the unknown ones
            (``unknown.correct`` is always 0: no class is right for them).
        accuracy_accepted_known: correct / accepted of the known instances.
        known_accepted: accepted / all of the known instances (coverage).
        unknown_rejected: rejected / all of the unknown instances.
        open_set_accuracy: (known correct + unknown rejected) / all instances.
        unknown_classes: the ground-truth classes the library does not know.
        confusion: rows ``classes + ["unknown"]``, columns ``classes + ["unknown", "failed"]``.
    """

    classes: list[str]
    known: OpenSetCounts
    unknown: OpenSetCounts
    accuracy_accepted_known: float | None
    known_accepted: float | None
    unknown_rejected: float | None
    open_set_accuracy: float
    unknown_classes: list[str]
    confusion: ConfusionMatrix

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON."""
        return asdict(self)


def _counts(records: Sequence[InstanceRecord]) -> OpenSetCounts:
    return OpenSetCounts(
        n=len(records),
        accepted=sum(r.status == "ok" for r in records),
        rejected=sum(r.status == "unknown" for r in records),
        failed=sum(r.status == "failed" for r in records),
        correct=sum(r.correct for r in records),
    )


def summarize_open_set(records: Sequence[InstanceRecord], classes: Sequence[str]) -> OpenSetSummary:
    """The :class:`OpenSetSummary` of ``records`` for a library of ``classes``: a record
    whose truth is not in ``classes`` is an unknown.  Raises
    :class:`~thor.errors.InvalidParameterError` for no records, no classes, or an answer
    naming a class outside ``classes``."""
    records = list(records)
    check_records(records)
    cls = list(classes)
    if not cls or len(set(cls)) != len(cls):
        raise InvalidParameterError(f"summarize_open_set: classes = {cls}: give the library's distinct class names")
    known_set = set(cls)
    stray = sorted({r.predicted for r in records if r.predicted is not None and r.predicted not in known_set})
    if stray:
        raise InvalidParameterError(
            f"summarize_open_set: answers {stray} are not library classes {cls}; pass the library's classes"
        )
    known = [r for r in records if r.truth in known_set]
    unknown = [r for r in records if r.truth not in known_set]
    columns = [*cls, UNKNOWN, FAILED]
    col = {c: i for i, c in enumerate(columns)}
    rows = [*cls, UNKNOWN]
    row = {c: i for i, c in enumerate(cls)}
    counts = [[0] * len(columns) for _ in rows]
    for r in records:
        j = col[r.predicted] if r.predicted is not None else col[r.status]
        counts[row.get(r.truth, len(cls))][j] += 1
    k, u = _counts(known), _counts(unknown)
    return OpenSetSummary(
        classes=cls,
        known=k,
        unknown=u,
        accuracy_accepted_known=k.correct / k.accepted if k.accepted else None,
        known_accepted=k.accepted / k.n if k.n else None,
        unknown_rejected=u.rejected / u.n if u.n else None,
        open_set_accuracy=(k.correct + u.rejected) / len(records),
        unknown_classes=sorted({r.truth for r in unknown}),
        confusion=ConfusionMatrix(rows=rows, columns=columns, counts=counts),
    )


def _pct(v: float | None) -> str:
    return "n/a" if v is None else f"{100 * v:.1f} %"


def format_open_set(s: OpenSetSummary) -> str:
    """A few lines for the terminal."""
    k, u = s.known, s.unknown
    return "\n".join(
        [
            f"open set: {k.n} known instances: {k.accepted} accepted ({k.correct} correct), {k.rejected} rejected, "
            f"{k.failed} failed; {u.n} unknown instances ({', '.join(s.unknown_classes) or 'none'}): "
            f"{u.rejected} rejected, {u.accepted} accepted, {u.failed} failed",
            f"accuracy on accepted known {_pct(s.accuracy_accepted_known)}; known accepted {_pct(s.known_accepted)}; "
            f"unknowns rejected {_pct(s.unknown_rejected)}; open-set accuracy {_pct(s.open_set_accuracy)}",
        ]
    )


def write_open_set(s: OpenSetSummary, out_dir: str | Path) -> Path:
    """Write ``openset.json`` into ``out_dir`` (atomically); return its path."""
    path = Path(out_dir) / "openset.json"
    return atomic_write_text(path, json.dumps(s.to_dict(), indent=1, allow_nan=False) + "\n")
