"""Evaluation records (for the accuracies of paper Sec. VI): one :class:`InstanceRecord` per ground-truth instance --
failed (``"failed"``) and rejected (``"unknown"``) instances included: they count as wrong
answers, never dropped -- and their CSV form (``instances.csv`` of a report folder).
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from numbers import Integral, Real
from pathlib import Path
from typing import TYPE_CHECKING

from thor.errors import InvalidParameterError

if TYPE_CHECKING:
    from thor.recognize import FrameRecognition

__all__ = [
    "CSV_FIELDS",
    "STATUSES",
    "InstanceRecord",
    "read_instances_csv",
    "records_from_recognition",
    "write_instances_csv",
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
        uncalibrated: (class, probability) the models' own probabilities answered when the
            library's temperatures changed the answer's probability
            (:attr:`thor.recognize.InstanceRecognition.uncalibrated`); ``None`` otherwise.  The
            "before" of the report's reliability diagram; not a column of ``instances.csv``.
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
    uncalibrated: tuple[str, float] | None = None

    def __post_init__(self) -> None:
        where = f"record (frame {self.frame_id!r}, instance {self.instance_id!r})"
        if not isinstance(self.frame_id, str) or not self.frame_id:
            raise InvalidParameterError(f"{where}: frame_id must be a non-empty string")
        # object, not int: a caller can pass anything, and mypy cannot tell that int is an Integral.
        instance_id: object = self.instance_id
        if isinstance(instance_id, bool) or not isinstance(instance_id, Integral):
            got = type(instance_id).__name__
            raise InvalidParameterError(f"{where}: instance_id must be an integer, got {got}")
        object.__setattr__(self, "instance_id", int(instance_id))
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
        probability: object = self.probability  # object: checked here (mypy sees no float as a Real)
        if probability is not None:
            if not isinstance(probability, Real) or not 0.0 <= float(probability) <= 1.0:
                raise InvalidParameterError(f"{where}: probability = {probability!r}: must be in [0, 1] or None")
            object.__setattr__(self, "probability", float(probability))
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
        time_ms: object = self.time_ms  # object: checked here (mypy sees no float as a Real)
        if time_ms is not None:
            if not isinstance(time_ms, Real) or not math.isfinite(time_ms) or time_ms < 0:
                raise InvalidParameterError(f"{where}: time_ms = {time_ms!r}: must be finite and >= 0, or None")
            object.__setattr__(self, "time_ms", float(time_ms))
        raw: object = self.uncalibrated
        if raw is not None:
            if not (
                isinstance(raw, tuple)
                and len(raw) == 2
                and isinstance(raw[0], str)
                and raw[0]
                and isinstance(raw[1], Real)
                and 0.0 <= float(raw[1]) <= 1.0
            ):
                raise InvalidParameterError(
                    f"{where}: uncalibrated = {raw!r}: must be a (class, probability in [0, 1]) pair or None"
                )
            object.__setattr__(self, "uncalibrated", (raw[0], float(raw[1])))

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
                uncalibrated=r.uncalibrated,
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


# --------------------------------------------------------------------------- CSV


def _csv_columns(records: Sequence[InstanceRecord]) -> list[str]:
    return [*CSV_FIELDS, *sorted({k for r in records for k in r.attributes})]


def write_instances_csv(records: Sequence[InstanceRecord], path: Path) -> None:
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


def check_records(records: Sequence[InstanceRecord], what: str = "records") -> None:
    if len(records) == 0:
        raise InvalidParameterError(
            f"no {what} to evaluate: accuracy over nothing is undefined; check that the dataset "
            "has frames with ground truth and that no instance was filtered out"
        )
    for r in records:
        if not isinstance(r, InstanceRecord):
            raise InvalidParameterError(f"{what}: expected InstanceRecord items, got {type(r).__name__}")
