"""Segmentation quality, and recognition from depth alone (``thor evaluate --segment``).

The metrics of the tabletop instance-segmentation literature (OCID / OSD), per frame
(:func:`score_segmentation`) and overall (:func:`summarize_segmentation`): IoU >= 0.5
matches, one to one (:func:`match_segments`); precision = matched / predicted segments,
recall = matched / ground-truth instances; over- and under-segmentation; the boundary
F-measure (:func:`boundary_f`).

Every non-background id of the ground-truth label map is an object for these metrics (an
object of no known class included); recognition is scored only on the instances with a
class (:class:`~thor.datasets.DatasetFrame`'s ``instances``).  In recognition from depth
alone a ground-truth instance without a matching segment is a failed record -- a wrong
answer, never dropped -- and the false-positive segments are counted in the quality report.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from thor._outputs import check_output_path
from thor.datasets import Dataset, DatasetFrame
from thor.errors import FrameError, InvalidParameterError
from thor.evaluation.records import InstanceRecord
from thor.evaluation.report import REPORT_FILES
from thor.recognize import Recognizer
from thor.segment import Segmentation, SegmentParams

__all__ = [
    "IOU_THRESHOLD",
    "FrameSegmentationScore",
    "SegmentedOutcome",
    "boundary_f",
    "evaluate_segmented",
    "evaluate_segmented_frame",
    "match_segments",
    "score_segmentation",
    "summarize_segmentation",
    "write_segmentation_report",
]

#: The IoU at or above which a segment matches an instance.
IOU_THRESHOLD = 0.5


@dataclass(frozen=True)
class FrameSegmentationScore:
    """One frame's segmentation quality (:func:`score_segmentation`).  ``matches`` maps ground-truth
    id to predicted id; ``best_iou`` every ground-truth id to its best IoU with any segment.
    """

    frame_id: str
    n_truth: int
    n_predicted: int
    matched: int
    over: int
    under: int
    boundary_precision: float
    boundary_recall: float
    boundary_f: float
    matches: dict[int, int] = field(default_factory=dict)
    best_iou: dict[int, float] = field(default_factory=dict)
    merges: int = 0

    @property
    def false_positives(self) -> int:
        """Predicted segments that match no ground-truth instance."""
        return self.n_predicted - self.matched

    @property
    def misses(self) -> int:
        """Ground-truth instances that no segment matches."""
        return self.n_truth - self.matched

    @property
    def precision(self) -> float:
        """matched / predicted (1 when nothing is predicted and nothing is there)."""
        return self.matched / self.n_predicted if self.n_predicted else float(self.n_truth == 0)

    @property
    def recall(self) -> float:
        """matched / ground-truth instances (1 when the frame has none)."""
        return self.matched / self.n_truth if self.n_truth else 1.0


def _objects(labels: NDArray[Any], background: Sequence[int]) -> NDArray[np.bool_]:
    out = np.ones(labels.shape, dtype=bool)
    for b in background:
        out &= labels != b
    return out


def _contingency(
    pred: NDArray[Any], truth: NDArray[Any], background: Sequence[int]
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """Ground-truth ids, predicted ids, the (truth x pred) pixel-count table and both sizes."""
    if pred.shape != truth.shape or pred.ndim != 2:
        raise FrameError(f"predicted label image {pred.shape} and ground truth {truth.shape} must be equal and 2-D")
    t_obj = _objects(truth, background)
    p_obj = pred != 0
    t_ids = np.unique(truth[t_obj]).astype(np.int64)
    p_ids = np.unique(pred[p_obj]).astype(np.int64)
    both = t_obj & p_obj
    ti = np.searchsorted(t_ids, truth[both])
    pi = np.searchsorted(p_ids, pred[both])
    table = np.zeros((t_ids.size, p_ids.size), dtype=np.int64)
    np.add.at(table, (ti, pi), 1)
    t_size = np.array([np.count_nonzero(truth == i) for i in t_ids], dtype=np.int64)
    p_size = np.bincount(np.searchsorted(p_ids, pred[p_obj]), minlength=p_ids.size).astype(np.int64)
    return t_ids, p_ids, table, t_size, p_size


def match_segments(
    pred: NDArray[Any], truth: NDArray[Any], background: Sequence[int] = (0,)
) -> tuple[dict[int, int], dict[int, float]]:
    """``({truth id: pred id}, {truth id: best IoU})``: the IoU >= 0.5 matches (``pred`` 0 is
    background; ``background`` the ground truth's background ids).

    One to one: above 0.5 a match is unique; at exactly 0.5 two instances can tie for one
    segment, and the pairs are then taken in decreasing IoU, each side once.  Unmatched
    segments are false positives, unmatched instances misses.
    """
    t_ids, p_ids, table, t_size, p_size = _contingency(pred, truth, background)
    union = t_size[:, None] + p_size[None, :] - table
    iou = np.where(union > 0, table / np.maximum(union, 1), 0.0)
    best = {int(t): float(iou[k].max()) if p_ids.size else 0.0 for k, t in enumerate(t_ids)}
    matches: dict[int, int] = {}
    used: set[int] = set()
    ks, js = np.nonzero(iou >= IOU_THRESHOLD)
    for k, j in sorted(zip(ks.tolist(), js.tolist(), strict=True), key=lambda kj: (-iou[kj], kj)):
        if int(t_ids[k]) not in matches and j not in used:
            matches[int(t_ids[k])] = int(p_ids[j])
            used.add(j)
    return matches, best


def _boundary(labels: NDArray[Any], objects: NDArray[np.bool_]) -> NDArray[np.bool_]:
    out = np.zeros(labels.shape, dtype=bool)
    dx = labels[:, 1:] != labels[:, :-1]
    dy = labels[1:, :] != labels[:-1, :]
    out[:, 1:] |= dx
    out[:, :-1] |= dx
    out[1:, :] |= dy
    out[:-1, :] |= dy
    return out & objects


def boundary_f(
    pred: NDArray[Any], truth: NDArray[Any], background: Sequence[int] = (0,), tolerance_px: float = 3.0
) -> tuple[float, float, float]:
    """Boundary (precision, recall, F) of a predicted label image against ground truth.

    Boundary pixels are where the label changes between 4-neighbours (instance side); each
    counts as right when a boundary pixel of the other image is within ``tolerance_px``
    (pixels, default 3); F = 2PR / (P + R).  Raises :class:`InvalidParameterError` for a
    negative or non-finite tolerance.
    """
    if not (np.isfinite(tolerance_px) and tolerance_px >= 0):
        raise InvalidParameterError(f"boundary tolerance_px = {tolerance_px!r}: must be a finite number >= 0 (pixels)")
    pb = _boundary(pred, pred != 0)
    tb = _boundary(truth, _objects(truth, background))
    n_p, n_t = int(np.count_nonzero(pb)), int(np.count_nonzero(tb))
    if n_p == 0 or n_t == 0:
        same = float(n_p == n_t)
        return same, same, same
    d_to_t = ndimage.distance_transform_edt(~tb)
    d_to_p = ndimage.distance_transform_edt(~pb)
    precision = float(np.count_nonzero(d_to_t[pb] <= tolerance_px)) / n_p
    recall = float(np.count_nonzero(d_to_p[tb] <= tolerance_px)) / n_t
    f = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return precision, recall, f


def score_segmentation(
    frame_id: str,
    pred: NDArray[Any],
    truth: NDArray[Any],
    background: Sequence[int] = (0,),
    *,
    tolerance_px: float = 3.0,
    merges: int = 0,
) -> FrameSegmentationScore:
    """Every metric of one frame: matches, precision, recall, boundary F, over/under-segmentation.

    Over-segmentation: a ground-truth instance that is the majority (> 50 % of the pixels) of
    two or more predicted segments.  Under-segmentation: a predicted segment holding the
    majority of two or more ground-truth instances.
    """
    pred, truth = np.asarray(pred), np.asarray(truth)
    t_ids, p_ids, table, t_size, p_size = _contingency(pred, truth, background)
    matches, best = match_segments(pred, truth, background)
    # Majority assignments: segment -> the instance holding > 50 % of it, and instance -> segment.
    over = under = 0
    if t_ids.size and p_ids.size:
        seg_major = table * 2 > p_size[None, :]  # (truth, pred): the pred is mostly this truth
        over = int(np.count_nonzero(seg_major.sum(axis=1) >= 2))
        inst_major = table * 2 > t_size[:, None]  # the truth is mostly in this pred
        under = int(np.count_nonzero(inst_major.sum(axis=0) >= 2))
    bp, br, bf = boundary_f(pred, truth, background, tolerance_px)
    return FrameSegmentationScore(
        frame_id=frame_id,
        n_truth=int(t_ids.size),
        n_predicted=int(p_ids.size),
        matched=len(matches),
        over=over,
        under=under,
        boundary_precision=bp,
        boundary_recall=br,
        boundary_f=bf,
        matches=matches,
        best_iou=best,
        merges=merges,
    )


def summarize_segmentation(
    scores: Sequence[FrameSegmentationScore],
    instance_attributes: dict[str, dict[int, dict[str, str]]] | None = None,
) -> dict[str, Any]:
    """Overall numbers: precision and recall pooled over frames, over/under/false-positive/miss
    counts, mean boundary P/R/F over frames, and (given each frame's ``{id: attributes}``)
    recall by every attribute value (e.g. by occlusion level)."""
    n_t = sum(s.n_truth for s in scores)
    n_p = sum(s.n_predicted for s in scores)
    m = sum(s.matched for s in scores)
    out: dict[str, Any] = {
        "frames": len(scores),
        "truth": n_t,
        "predicted": n_p,
        "matched": m,
        "precision": m / n_p if n_p else float(n_t == 0),
        "recall": m / n_t if n_t else 1.0,
        "false_positives": n_p - m,
        "misses": n_t - m,
        "over_segmented": sum(s.over for s in scores),
        "under_segmented": sum(s.under for s in scores),
        "merges": sum(s.merges for s in scores),
        "boundary_precision": float(np.mean([s.boundary_precision for s in scores])) if scores else 0.0,
        "boundary_recall": float(np.mean([s.boundary_recall for s in scores])) if scores else 0.0,
        "boundary_f": float(np.mean([s.boundary_f for s in scores])) if scores else 0.0,
    }
    if instance_attributes:
        by: dict[str, dict[str, list[int]]] = {}
        for s in scores:
            for iid, attrs in instance_attributes.get(s.frame_id, {}).items():
                if iid not in s.best_iou:
                    continue
                for k, v in attrs.items():
                    cell = by.setdefault(k, {}).setdefault(v, [0, 0])
                    cell[0] += int(iid in s.matches)
                    cell[1] += 1
        out["recall_by"] = {
            k: {v: {"matched": a, "truth": n, "recall": a / n} for v, (a, n) in sorted(vals.items())}
            for k, vals in sorted(by.items())
        }
    return out


@dataclass(frozen=True)
class SegmentedOutcome:
    """One frame recognized from depth alone: its records (one per classed ground-truth
    instance), its segmentation and the segmentation's score."""

    frame: DatasetFrame
    records: list[InstanceRecord]
    segmentation: Segmentation | None
    score: FrameSegmentationScore
    error: str | None = None


def _failed(frame: DatasetFrame, iid: int, reason: str, fold: str) -> InstanceRecord:
    g = frame.instances[iid]
    return InstanceRecord(
        frame_id=frame.frame_id,
        instance_id=iid,
        truth=g.class_name,
        predicted=None,
        status="failed",
        probability=None,
        reason=reason,
        attributes={**frame.attributes, **g.attributes},
        fold=fold,
    )


def evaluate_segmented_frame(
    recognizer: Recognizer,
    frame: DatasetFrame,
    params: SegmentParams | None = None,
    *,
    use_heuristics: bool | None = None,
    fold_by: str | None = None,
    tolerance_px: float = 3.0,
) -> SegmentedOutcome:
    """Segment ``frame``'s depth (``params``; its depth unit is the frame's), recognize every
    segment, and score each classed ground-truth instance by the segment matching it."""
    from dataclasses import replace

    fold = frame.attributes.get(fold_by, "") if fold_by else ""
    p = replace(params or SegmentParams(), depth_unit=frame.depth_unit)
    try:
        rec = recognizer.recognize_depth(frame.depth, frame.intrinsics, p, use_heuristics=use_heuristics)
    except FrameError as exc:  # no plane, bad frame: every instance is a miss
        empty = np.zeros(frame.labels.shape, dtype=np.int32)
        score = score_segmentation(frame.frame_id, empty, frame.labels, frame.background_ids, tolerance_px=tolerance_px)
        reason = f"[segment] {type(exc).__name__}: {exc}"
        return SegmentedOutcome(
            frame, [_failed(frame, i, reason, fold) for i in sorted(frame.instances)], None, score, str(exc)
        )
    seg, result = rec
    score = score_segmentation(
        frame.frame_id,
        seg.labels,
        frame.labels,
        frame.background_ids,
        tolerance_px=tolerance_px,
        merges=len(seg.merges),
    )
    answers = {r.instance_id: r for r in result.instances}
    records = []
    for iid in sorted(frame.instances):
        g = frame.instances[iid]
        attrs = {**frame.attributes, **g.attributes}
        pid = score.matches.get(iid)
        if pid is None:
            reason = f"[segment] no segment with IoU >= {IOU_THRESHOLD} (best {score.best_iou.get(iid, 0.0):.2f})"
            records.append(_failed(frame, iid, reason, fold))
            continue
        r = answers[pid]
        records.append(
            InstanceRecord(
                frame_id=frame.frame_id,
                instance_id=iid,
                truth=g.class_name,
                predicted=r.label if r.status == "ok" else None,
                status=r.status,
                probability=r.probability,
                reason=r.reason,
                attributes=attrs,
                fold=fold,
                time_ms=sum(r.timings_ms.values()) if r.timings_ms else None,
            )
        )
    return SegmentedOutcome(frame, records, seg, score)


def evaluate_segmented(
    recognizer: Recognizer,
    dataset: Dataset | Iterable[DatasetFrame],
    params: SegmentParams | None = None,
    *,
    use_heuristics: bool | None = None,
    fold_by: str | None = None,
    limit: int | None = None,
    tolerance_px: float = 3.0,
) -> list[SegmentedOutcome]:
    """:func:`evaluate_segmented_frame` over the first ``limit`` frames (all by default)."""
    out = []
    for k, frame in enumerate(dataset):
        if limit is not None and k >= limit:
            break
        out.append(
            evaluate_segmented_frame(
                recognizer, frame, params, use_heuristics=use_heuristics, fold_by=fold_by, tolerance_px=tolerance_px
            )
        )
    return out


SEGMENTATION_CSV_FIELDS = (
    "frame_id",
    "n_truth",
    "n_predicted",
    "matched",
    "false_positives",
    "misses",
    "over",
    "under",
    "merges",
    "precision",
    "recall",
    "boundary_precision",
    "boundary_recall",
    "boundary_f",
)


def write_segmentation_report(
    scores: Sequence[FrameSegmentationScore], summary: dict[str, Any], folder: str | Path
) -> Path:
    """``segmentation.csv`` (one row per frame) and ``segmentation.json`` (the summary and
    every frame's matches) in ``folder``; returns the JSON's path."""
    folder = Path(folder)
    check_output_path(folder, "report folder", own=REPORT_FILES)
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "segmentation.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(SEGMENTATION_CSV_FIELDS)
        for s in scores:
            row = {**asdict(s), "false_positives": s.false_positives, "misses": s.misses}
            row.update(precision=s.precision, recall=s.recall)
            w.writerow([f"{row[k]:.4f}" if isinstance(row[k], float) else row[k] for k in SEGMENTATION_CSV_FIELDS])
    doc = {
        "summary": summary,
        "frames": [
            {
                **{k: v for k, v in asdict(s).items() if k not in ("matches", "best_iou")},
                "matches": {str(k): v for k, v in s.matches.items()},
                "best_iou": {str(k): round(v, 4) for k, v in s.best_iou.items()},
            }
            for s in scores
        ],
    }
    path = folder / "segmentation.json"
    path.write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    return path
