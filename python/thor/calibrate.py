"""Calibrating a library on held-out scenes: the workflow behind ``thor calibrate``.

:func:`calibrate_library` renders scenes of the library's meshes with seeds of their own
(:class:`CalibrationParams`; never the seeds an evaluation uses), reads every known instance
through the instance-view chain (:func:`thor.frames.process_instance`) and a
:class:`~thor.recognize.Recognizer` (:meth:`~thor.recognize.Recognizer.evidence`,
:meth:`~thor.recognize.Recognizer.decide`), fits the model groups' temperatures by the
negative log-likelihood of the true class (Guo et al., ICML 2017) and the open-set operating
point, and stores the :class:`~thor.library.calibration.Calibration` record in the library's
manifest (atomic, checksummed; the array files are kept).  Needs the ``train`` extra.
The record and its maths are :mod:`thor.library.calibration`; the measurements behind the
defaults are in ``docs/decisions.md`` ("Calibration and the open-set score").
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from thor._validate import check_bool, check_int, check_number
from thor.errors import CalibrationError, InvalidParameterError
from thor.frames import FrameParams, extract_instances, process_instance
from thor.groups import GROUPS
from thor.library.calibration import (
    MAX_REFERENCE,
    Calibration,
    ReliabilityBins,
    combined_rank,
    expected_calibration_error,
    fit_temperature,
    reliability_bins,
)
from thor.library.format import FORMAT_KEYS, write_library
from thor.library.load import Library
from thor.recognize import Evidence, Recognizer, RecognizerParams

if TYPE_CHECKING:
    import trimesh

    from thor.synthetic.scenes import SceneParams

__all__ = ["CalibrationParams", "CalibrationReport", "calibrate_library", "calibrate_library_report"]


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
            shared by the groups, fitted on all their instances (stored for each group).
        recognizer: how instances are read and recognized (``None``: ``RecognizerParams()``;
            run in this process whatever its ``max_workers``, without open-set rejection).
        coverage: the fraction of the known calibration instances the stored novelty
            thresholds accept (0.95).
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
class CalibrationReport:
    """What :func:`calibrate_library_report` stored (``calibration``) and the reliability
    bins (15) of the answers on its scenes ``before`` and ``after`` the temperatures."""

    calibration: Calibration
    before: ReliabilityBins
    after: ReliabilityBins


@dataclass(frozen=True)
class _Instance:
    truth: int  # library class index
    evidence: Evidence
    logits: dict[str, tuple[NDArray[np.float64], NDArray[np.intp]]]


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
    *,
    before_store: Callable[[CalibrationReport], object] | None = None,
) -> CalibrationReport:
    """:func:`calibrate_library`, also returning the reliability bins before and after.

    ``before_store(report)`` is called once the calibration is fitted and before the library
    is rewritten (e.g. to draw the reliability diagram): an error it raises propagates and
    leaves the library as it was."""
    lib = Library.load(path)
    rp = replace(
        params.recognizer or RecognizerParams(), max_workers=1, max_novelty=None, reject_below=None, novelty="support"
    )
    rec = Recognizer(lib, rp)
    data = _scene_instances(rec, meshes, params)
    temps, counts = _temperatures(data, params.per_group)
    if not temps:
        raise CalibrationError(
            f"library {path}: the calibration scenes (seeds {list(params.seeds)}) show no instance its models "
            "can score; give the library's own meshes, or more scenes (n_scenes)"
        )
    before, after = [], []
    support, distance = [], []
    for d in data:
        plain = rec.decide(d.evidence, temperatures={}, novelty_kind="support")
        scaled = rec.decide(d.evidence, temperatures=temps, novelty_kind="support")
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
        scores["combined"] = [combined_rank(*refs, a, b) for a, b in zip(support, distance, strict=True)]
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
    report = CalibrationReport(
        calibration=cal,
        before=reliability_bins([p for p, _ in before], [c for _, c in before]),
        after=reliability_bins([p for p, _ in after], [c for _, c in after]),
    )
    if before_store is not None:
        before_store(report)
    manifest = {k: v for k, v in lib.manifest.items() if k not in FORMAT_KEYS}
    manifest["calibration"] = cal.to_dict()
    write_library(path, manifest, lib.models_, overwrite=True, arrays=lib.arrays_)
    return report


def _scene_instances(
    rec: Recognizer, meshes: Mapping[str, trimesh.Trimesh] | str | Path | None, params: CalibrationParams
) -> list[_Instance]:
    """Every instance of a library class in the calibration scenes that the chain and the
    recognizer's evidence stages can read, with its group logits."""
    from thor.synthetic.procedural import default_objects
    from thor.synthetic.scene_format import read_frame
    from thor.synthetic.scenes import SceneParams, generate_scenes

    lib = rec.library
    objects = default_objects(lib.classes_) if meshes is None else meshes
    scene_params = params.scenes or SceneParams(n_objects=(4, 6), region_m=(0.9, 0.6))
    index = {c: i for i, c in enumerate(lib.classes_)}
    data: list[_Instance] = []
    with tempfile.TemporaryDirectory(prefix="thor-calibrate-") as tmp:
        for seed in params.seeds:
            folder = Path(tmp) / f"seed-{seed}"
            for json_path in generate_scenes(objects, folder, n=params.n_scenes, seed=seed, params=scene_params):
                frame = read_frame(json_path)
                fp = FrameParams(depth_unit=frame.depth_unit)
                for iid, extracted in extract_instances(frame.depth, frame.labels, frame.intrinsics, params=fp).items():
                    truth = frame.instances[iid].class_name
                    if truth not in index:
                        continue  # not a library class: nothing to calibrate, so not processed either
                    res = process_instance(extracted, rec.params.preprocess)
                    if res.view is None:
                        continue  # an instance recognition would fail on: nothing to calibrate
                    try:
                        ev = rec.evidence(res.view, iid, use_heuristics=params.use_heuristics)
                    except ValueError:  # a view the descriptor or face analysis cannot read: likewise
                        continue
                    scored = {g: lib.logits(g, ev.n, ev.x.reshape(1, -1)) for g in ev.groups}
                    logits = {g: (s[0][0], s[1]) for g, s in scored.items() if s is not None}
                    data.append(_Instance(truth=index[truth], evidence=ev, logits=logits))
    return data


def _temperatures(data: Sequence[_Instance], per_group: bool) -> tuple[dict[str, float], dict[str, int]]:
    """The fitted temperature of each group that saw a scorable instance (one shared by the
    groups unless ``per_group``) and the number of instances each was fitted on."""
    counts: dict[str, int] = {}
    usable: dict[str, list[tuple[NDArray[np.float64], int]]] = {}
    for g in GROUPS:
        rows = [(d.logits[g][0], np.flatnonzero(d.logits[g][1] == d.truth)) for d in data if g in d.logits]
        if any(k.size for _, k in rows):
            usable[g] = [(z, int(k[0])) for z, k in rows if k.size]
            counts[g] = len(usable[g])
    if per_group:
        return {g: fit_temperature([z for z, _ in u], [k for _, k in u]) for g, u in usable.items()}, counts
    if not usable:
        return {}, counts
    pooled = [row for u in usable.values() for row in u]
    shared = fit_temperature([z for z, _ in pooled], [k for _, k in pooled])
    return {g: shared for g in usable}, counts


def _thin(values: Sequence[float]) -> tuple[float, ...]:
    """``values`` sorted, at most :data:`~thor.library.calibration.MAX_REFERENCE` of them
    (evenly spaced order statistics)."""
    v = np.sort(np.asarray(values, dtype=np.float64))
    if v.size > MAX_REFERENCE:
        v = v[np.linspace(0, v.size - 1, MAX_REFERENCE).round().astype(np.intp)]
    return tuple(float(x) for x in v)
