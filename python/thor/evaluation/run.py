"""Evaluation runs: a :class:`~thor.recognize.Recognizer` over a dataset's frames (paper Sec. VI).

``evaluate_dataset(recognizer, open_dataset("scenes/"))`` recognizes every frame of a
:class:`~thor.datasets.Dataset` and returns one :class:`~thor.evaluation.records.InstanceRecord` per
ground-truth instance, with the frame's and the instance's attributes for the breakdowns;
:func:`thor.evaluation.summary.summarize` and :func:`thor.evaluation.report.write_report` turn them into numbers
and a report folder.  Nothing is dropped: an instance the recognizer fails on, and every
instance of a frame the recognizer refuses (a :class:`~thor.errors.FrameError`), is a
failed record with its reason -- a wrong answer.  Problems with the dataset's files are
:class:`~thor.errors.DatasetError` and stop the run.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

from tqdm.auto import tqdm

from thor.datasets import Dataset, DatasetFrame
from thor.errors import FrameError
from thor.evaluation.records import InstanceRecord, records_from_recognition
from thor.recognize import FrameRecognition, Recognizer

if TYPE_CHECKING:
    from distributed import Client

__all__ = ["FrameOutcome", "evaluate_dataset", "evaluate_frame"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FrameOutcome:
    """One evaluated frame: its records, and the recognition (``None`` if refused)."""

    frame: DatasetFrame
    records: list[InstanceRecord]
    recognition: FrameRecognition | None


def evaluate_frame(
    recognizer: Recognizer,
    frame: DatasetFrame,
    *,
    use_heuristics: bool | None = None,
    fold_by: str | None = None,
) -> FrameOutcome:
    """Recognize the ground-truth instances of ``frame`` and make their records.

    ``fold_by``: the frame attribute whose value is each record's fold (mean ± std is
    taken over folds); ``None`` puts every record in one fold.
    """
    truth = {i: g.class_name for i, g in frame.instances.items()}
    per_instance = {i: g.attributes for i, g in frame.instances.items()}
    fold = frame.attributes.get(fold_by, "") if fold_by else ""
    if not truth:
        return FrameOutcome(frame, [], None)
    params = frame.frame_params(
        depth_range=recognizer.params.frame.depth_range,
        occlusion_margin=recognizer.params.frame.occlusion_margin,
    )
    try:
        result = recognizer.recognize_frame(
            frame.depth,
            frame.labels,
            frame.intrinsics,
            frame.color,
            instance_ids=sorted(truth),
            use_heuristics=use_heuristics,
            frame_params=params,
        )
    except FrameError as exc:  # the frame is refused: each of its instances is a wrong answer
        log.warning("frame %s refused: %s", frame.frame_id, exc)
        records = [
            InstanceRecord(
                frame_id=frame.frame_id,
                instance_id=i,
                truth=c,
                predicted=None,
                status="failed",
                probability=None,
                reason=f"[frame] FrameError: {exc}",
                attributes={**frame.attributes, **per_instance[i]},
                fold=fold,
            )
            for i, c in sorted(truth.items())
        ]
        return FrameOutcome(frame, records, None)
    records = records_from_recognition(
        frame.frame_id,
        result,
        truth,
        attributes=frame.attributes,
        instance_attributes=per_instance,
        fold=fold,
    )
    return FrameOutcome(frame, records, result)


def _frame_records(
    recognizer: Recognizer, frame: DatasetFrame, use_heuristics: bool | None, fold_by: str | None
) -> list[InstanceRecord]:
    """One frame's records (a cluster task: the recognizer arrives once per worker)."""
    return evaluate_frame(recognizer, frame, use_heuristics=use_heuristics, fold_by=fold_by).records


def evaluate_dataset(
    recognizer: Recognizer,
    dataset: Dataset | Iterable[DatasetFrame],
    *,
    use_heuristics: bool | None = None,
    fold_by: str | None = None,
    limit: int | None = None,
    progress: bool = True,
    desc: str = "recognize",
    scheduler: str | Client | None = None,
) -> list[InstanceRecord]:
    """Records of every ground-truth instance of the first ``limit`` frames (all by
    default) of ``dataset``; see :func:`evaluate_frame`.  Shows a progress bar.

    ``scheduler`` (:mod:`thor.parallel.cluster`: ``"local:N"``, a scheduler address or a
    ``distributed.Client``) recognizes the frames on a Dask cluster instead: this process
    reads each frame and sends it to a worker (at most 2 per worker in flight), every worker
    holds one single-process copy of the recognizer, and the records come back in frame order
    -- the same records as a local run but for their measured ``time_ms``."""
    total = len(dataset) if isinstance(dataset, Dataset) else None
    if limit is not None and total is not None:
        total = min(total, limit)

    def frames() -> Iterator[DatasetFrame]:
        for k, frame in enumerate(dataset):
            if limit is not None and k >= limit:
                return
            yield frame

    records: list[InstanceRecord] = []
    if scheduler is not None:
        from thor.parallel.cluster import DaskRunner, Task, connect

        with connect(scheduler, progress=progress) as client:
            runner = DaskRunner(client)
            serial = Recognizer(recognizer.library, replace(recognizer.params, max_workers=1))
            handle = client.scatter(serial, broadcast=True, hash=False)
            tasks = (
                Task("frame", f"frame {frame.frame_id}", _frame_records, (handle, frame, use_heuristics, fold_by))
                for frame in frames()
            )
            for part in runner.run(
                tasks, total=total, desc=desc, unit="frame", progress=progress, window=2 * runner.n_workers
            ):
                records += part
        return records
    bar = tqdm(frames(), total=total, desc=desc, unit="frame", disable=not progress, leave=False)
    for frame in bar:
        records += evaluate_frame(recognizer, frame, use_heuristics=use_heuristics, fold_by=fold_by).records
    bar.close()
    return records
