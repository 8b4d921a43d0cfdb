"""Benchmark: open-set recognition -- known-vs-unknown separation of the novelty score.

    python benches/bench_openset.py [--seeds 0 1 2] [--exclude 3] [--scenes 6] [--work DIR]
        [--quick] [--json OUT]

Per seed ``s``: ``--exclude`` of the 12 procedural classes (``thor.synthetic.procedural``),
drawn with ``numpy.random.default_rng(s)``, are left out of a library built from the others
(``thor.library.DEMO_QUICK_CONFIG`` with ``--quick``, else ``DEMO_CONFIG``, both with
``random_state = s``); then ``--scenes`` scenes of all 12 classes (``SceneParams(n_objects=(4,
6), region_m=(0.9, 0.6))``, the demo's configuration, both robot cameras, sensor noise on,
scene seed ``5000 + s``, never used for building) are recognized with the heuristics.  Every
instance whose class was excluded is an *unknown*; failed instances are left out of the
scores (they are rejected anyway).

Printed per score (higher = more likely unknown) as mean ± std over seeds: AUROC of
known-vs-unknown, the accuracy on known instances with no rejection, and the accuracy on
the accepted known instances at the threshold that accepts 95 % of the known ones, with the
fraction of unknowns that threshold still accepts; and the area under the risk-coverage
curve (AURC: mean error on the accepted known instances over all coverages).  Scores:
``1 - probability`` (the softmax baseline, ``reject_below``), the support ``novelty``
(``RecognizerParams(novelty="support")``), ``-energy``, the disagreement of the selected
groups, the Mahalanobis ``distance`` of :mod:`thor.library.novelty` and the ``combined``
novelty (its rank and the support's among the known calibration instances).  Then the stored
operating point: ``max_novelty="calibrated"`` (the combined threshold
:func:`thor.calibrate.calibrate_library` fitted to keep 95 % of the known
calibration instances) -- the fraction of known test instances it accepts, their accuracy and
the fraction of unknowns it accepts.  Each library is calibrated on ``--cal-scenes`` scenes of
seed ``9000 + s`` (recalibrated when its calibration is of another size or version;
``--per-group``: one temperature per model group).  The per-instance cost of the support
novelty and of the distance with the combination (beside the classify stage they share) are
timed in isolation (medians of 2000 calls, three groups).  With ``--report DIR`` the
reliability diagram (15 bins, known instances, before/after the temperature scaling) is
written to ``DIR/reliability.png``.

Measured (seeds 0, 1, 2; 8 scenes x 2 cameras each; 240 instances, 177 known, 63 unknown;
24 calibration scenes; 2 cores shared; ``python benches/bench_openset.py --scenes 8 --report
report/``):

=====================  ==============  ================  ===================  ==============
score                  AUROC           acc. no reject.   acc. @95 % known     unknowns kept
=====================  ==============  ================  ===================  ==============
1 - probability (raw)  0.802 ± 0.027   0.923 ± 0.055     0.942 ± 0.041        0.857 ± 0.090
novelty (raw)          0.831 ± 0.016   0.923 ± 0.055     0.942 ± 0.045        0.830 ± 0.064
novelty (calibrated)   0.830 ± 0.014   0.923 ± 0.055     0.942 ± 0.045        0.844 ± 0.044
disagreement           0.834 ± 0.018   0.923 ± 0.055     0.948 ± 0.038        0.690 ± 0.139
-energy                0.804 ± 0.056   0.923 ± 0.055     0.948 ± 0.038        0.872 ± 0.072
distance (Mahalanobis) 0.722 ± 0.085   0.923 ± 0.055     0.919 ± 0.057        0.729 ± 0.309
combined (ranks)       0.889 ± 0.015   0.923 ± 0.055     0.930 ± 0.053        0.489 ± 0.152
=====================  ==============  ================  ===================  ==============

AURC (known): 0.007 for the probability and the support novelty, 0.027 for the combined
novelty.  The stored threshold accepted 96.6 ± 1.4 % of the known test instances (92.5 % of
them right) and 60 ± 20 % of the unknowns.  ECE of the known answers 0.075 ± 0.006
uncalibrated, 0.073 ± 0.017 with the shared temperature (pooled over the seeds 0.039 ->
0.042; with 6 calibration scenes 0.062 ± 0.041, pooled 0.045).  Costs: support novelty 4.4 us,
distance + combination 45 us per instance.  The issue's goals met: cost (<= 0.5 ms); not
met: AUROC >= 0.90 (0.889), ECE <= 0.05, +5 points at 95 % coverage (+0.7 for the combined
score, +1.9 for the support novelty).  The YCB measurements are in
:mod:`thor.library.calibration`.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from thor.calibrate import CalibrationParams, calibrate_library
from thor.library import DEMO_CONFIG, DEMO_QUICK_CONFIG, Library, build_library
from thor.library.calibration import reliability_bins
from thor.recognize import Recognizer, RecognizerParams
from thor.recognize.decision import support_novelty
from thor.synthetic.procedural import CLASS_NAMES, default_objects
from thor.synthetic.scene_format import read_frame
from thor.synthetic.scenes import SceneParams, generate_scenes


def auroc(scores_known: np.ndarray, scores_unknown: np.ndarray) -> float:
    """P(score of an unknown > score of a known), ties counted half (Mann-Whitney U)."""
    k = np.asarray(scores_known, dtype=float)[:, None]
    u = np.asarray(scores_unknown, dtype=float)[None, :]
    return float(((u > k).sum() + 0.5 * (u == k).sum()) / (k.size * u.size))


def at_coverage(score: np.ndarray, correct: np.ndarray, known: np.ndarray, coverage: float) -> tuple[float, float]:
    """Accuracy on accepted known instances and fraction of unknowns accepted, at the
    threshold accepting ``coverage`` of the known instances (accept: score <= threshold)."""
    thr = float(np.quantile(score[known], coverage, method="higher"))
    acc = score <= thr
    return float(correct[known & acc].mean()), float(acc[~known].mean()) if (~known).any() else float("nan")


def aurc(score: np.ndarray, correct: np.ndarray) -> float:
    """Mean error of the accepted instances over every coverage (known instances only)."""
    order = np.argsort(score, kind="stable")
    err = np.cumsum(~correct[order]) / np.arange(1, order.size + 1)
    return float(err.mean())


def run_seed(
    seed: int, n_exclude: int, n_scenes: int, work: Path, quick: bool, cal_scenes: int, per_group: bool
) -> list[dict[str, Any]]:
    rng = np.random.default_rng(seed)
    excluded = sorted(rng.choice(list(CLASS_NAMES), size=n_exclude, replace=False).tolist())
    known = [c for c in CLASS_NAMES if c not in excluded]
    config = DEMO_QUICK_CONFIG if quick else DEMO_CONFIG
    config = replace(config, n_jobs=2, random_state=seed)
    lib_dir = work / f"lib-{seed}{'-quick' if quick else ''}"
    if not (lib_dir / "manifest.json").is_file():
        t = time.perf_counter()
        cache = work / f"cache-{seed}{'-quick' if quick else ''}"
        build_library(default_objects(known), lib_dir, config, cache_dir=cache, overwrite=True, progress=False)
        print(f"seed {seed}: library without {excluded} built in {time.perf_counter() - t:.0f} s", flush=True)
    lib = Library.load(lib_dir)
    cal0 = lib.calibration_
    if cal0 is None or cal0.version < 2 or cal0.n_scenes != cal_scenes or cal0.seeds != (9000 + seed,):
        t = time.perf_counter()
        cal = calibrate_library(
            lib_dir,
            default_objects(known),
            CalibrationParams(seeds=(9000 + seed,), n_scenes=cal_scenes, per_group=per_group),
        )
        print(
            f"seed {seed}: calibrated on {cal.n_instances} instances in {time.perf_counter() - t:.0f} s: "
            f"T = { {g: round(v, 3) for g, v in cal.temperatures.items()} }, in-sample ECE {cal.ece_before:.3f} -> "
            f"{cal.ece_after:.3f}",
            flush=True,
        )
        lib = Library.load(lib_dir)
    scene_dir = work / f"scenes-{seed}-{n_scenes}"
    if not scene_dir.is_dir():
        generate_scenes(
            None, scene_dir, n=n_scenes, seed=5000 + seed, params=SceneParams(n_objects=(4, 6), region_m=(0.9, 0.6))
        )
    rows: list[dict[str, Any]] = []
    raw = Recognizer(lib, RecognizerParams(max_workers=1, calibrated=False))
    rec = Recognizer(lib, RecognizerParams(max_workers=1, novelty="support"))
    comb = Recognizer(lib, RecognizerParams(max_workers=1, max_novelty="calibrated"))
    assert comb.novelty_kind_ == "combined", "the library has no Mahalanobis statistics: rebuild it"
    for path in sorted(scene_dir.glob("*.json")):
        frame = read_frame(path)
        plain = raw.recognize_frame(frame.depth, frame.labels, frame.intrinsics).instances
        result = rec.recognize_frame(frame.depth, frame.labels, frame.intrinsics)
        combined = comb.recognize_frame(frame.depth, frame.labels, frame.intrinsics).instances
        for r, u, c in zip(result.instances, plain, combined, strict=True):
            truth = frame.instances[r.instance_id].class_name
            rows.append(
                {
                    "seed": seed,
                    "truth": truth,
                    "known": truth in known,
                    "status": r.status,
                    "label": r.label,
                    "probability": r.probability,
                    "novelty": r.novelty,
                    "label_raw": u.label,
                    "probability_raw": u.probability,
                    "novelty_raw": u.novelty,
                    "energy": r.energy,
                    "distance": r.distance,
                    "combined": c.novelty,
                    "status_calibrated_threshold": c.status,
                    "agree": len({lab for lab, _ in r.predictions.values()}),
                    "n_groups": len(r.groups),
                }
            )
    return rows


def distance_cost_us(lib_dir: Path, n: int = 2000) -> float:
    """Median microseconds of the Mahalanobis distances of three groups' models (one hidden
    vector each) and their combination, beside the forward pass they share."""
    lib = Library.load(lib_dir)
    cal = lib.calibration_
    assert cal is not None and lib.novelty_
    ns = lib.n_slices_
    stats = [lib.novelty_[(g, ns)] for g in ("front", "side", "top")]
    rng = np.random.default_rng(0)
    hidden = [rng.random((1, s.dim)).astype(np.float32) for s in stats]
    times = []
    for _ in range(n):
        t = time.perf_counter()
        d = float(np.mean([float(s.distance(h)[0]) for s, h in zip(stats, hidden, strict=True)]))
        cal.combined(0.2, d)
        times.append(time.perf_counter() - t)
    return 1e6 * float(np.median(times))


def novelty_cost_us(n: int = 2000) -> float:
    """Median microseconds of :func:`thor.recognize.decision.support_novelty` on three 12-class groups."""
    rng = np.random.default_rng(0)
    probas = {g: rng.dirichlet(np.ones(12)) for g in ("front", "side", "top")}
    groups = list(probas)
    times = []
    for _ in range(n):
        t = time.perf_counter()
        support_novelty(probas, groups, 3)
        times.append(time.perf_counter() - t)
    return 1e6 * float(np.median(times))


def summarize(rows: list[dict[str, Any]], seeds: list[int], report: Path | None) -> None:
    scores: dict[str, Callable[[dict[str, Any]], float]] = {
        "1 - probability (raw)": lambda r: 1.0 - float(r["probability_raw"]),
        "novelty (raw)": lambda r: float(r["novelty_raw"]),
        "1 - probability": lambda r: 1.0 - float(r["probability"]),
        "novelty": lambda r: float(r["novelty"]),
        "-energy": lambda r: -float(r["energy"]),
        "distance (Mahalanobis)": lambda r: float(r["distance"]),
        "combined (ranks)": lambda r: float(r["combined"]),
        "disagreement": lambda r: (int(r["agree"]) - 1) / max(1, int(r["n_groups"])) + 1e-3 * float(r["novelty"]),
    }
    table: dict[str, dict[str, list[float]]] = {name: {} for name in scores}
    ece: dict[str, list[float]] = {"raw": [], "calibrated": []}
    for seed in seeds:
        rs = [r for r in rows if r["seed"] == seed and r["status"] != "failed"]
        known = np.array([bool(r["known"]) for r in rs])
        for kind, suffix in (("raw", "_raw"), ("calibrated", "")):
            conf = [float(r["probability" + suffix]) for r in rs if r["known"]]
            ok = [r["label" + suffix] == r["truth"] for r in rs if r["known"]]
            ece[kind].append(reliability_bins(conf, ok, 15).ece)
        for name, fn in scores.items():
            suffix = "_raw" if "raw" in name else ""
            correct = np.array([r["label" + suffix] == r["truth"] for r in rs])
            s = np.array([fn(r) for r in rs])
            acc95, unk95 = at_coverage(s, correct, known, 0.95)
            m = table[name]
            for key, value in (
                ("AUROC", auroc(s[known], s[~known])),
                ("acc (no rejection)", float(correct[known].mean())),
                ("acc @95% known", acc95),
                ("unknowns accepted @95%", unk95),
                ("AURC (known)", aurc(s[known], correct[known])),
            ):
                m.setdefault(key, []).append(value)
    stored: dict[str, list[float]] = {}
    for seed in seeds:
        rs = [r for r in rows if r["seed"] == seed and r["status"] != "failed"]
        kn = [r for r in rs if r["known"]]
        acc = [r for r in kn if r["status_calibrated_threshold"] == "ok"]
        unk = [r for r in rs if not r["known"]]
        for key, value in (
            ("known accepted", len(acc) / max(1, len(kn))),
            ("acc on accepted known", float(np.mean([r["label"] == r["truth"] for r in acc])) if acc else float("nan")),
            ("unknowns accepted", float(np.mean([r["status_calibrated_threshold"] == "ok" for r in unk]))),
        ):
            stored.setdefault(key, []).append(value)
    n_known = sum(bool(r["known"]) for r in rows)
    print(f"{len(rows)} instances ({n_known} known, {len(rows) - n_known} unknown) over seeds {seeds}")
    for name, m in table.items():
        print(f"{name:>16}: " + "; ".join(f"{k} {np.mean(v):.3f} ± {np.std(v):.3f}" for k, v in m.items()))
    print(
        "ECE (15 bins, known instances): "
        + "; ".join(f"{k} {np.mean(v):.3f} ± {np.std(v):.3f}" for k, v in ece.items())
    )
    print(
        "stored threshold (max_novelty='calibrated', combined novelty, fitted at 95 % of the known calibration "
        "instances): " + "; ".join(f"{k} {np.mean(v):.3f} ± {np.std(v):.3f}" for k, v in stored.items())
    )
    print(f"novelty cost: {novelty_cost_us():.1f} us per instance (median)")
    if report is not None:
        save_reliability([r for r in rows if r["known"] and r["status"] != "failed"], report / "reliability.png")


def save_reliability(rows: list[dict[str, Any]], path: Path) -> None:
    """Reliability diagram (15 bins) of the known instances of every seed, before and after."""
    from thor.figures.reliability import save_reliability_figure

    path.parent.mkdir(parents=True, exist_ok=True)
    panels = {
        title: reliability_bins(
            [float(r["probability" + suffix]) for r in rows], [r["label" + suffix] == r["truth"] for r in rows], 15
        )
        for title, suffix in (("uncalibrated", "_raw"), ("temperature-scaled", ""))
    }
    save_reliability_figure(panels, path, title="open-set benchmark: known instances, all seeds")
    print(f"wrote {path}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--exclude", type=int, default=3)
    ap.add_argument("--scenes", type=int, default=6)
    ap.add_argument("--work", type=Path, default=Path("/tmp/thor-bench-openset"))
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--cal-scenes", type=int, default=24, help="calibration scenes (seed 9000 + s)")
    ap.add_argument("--per-group", action="store_true", help="one temperature per model group")
    ap.add_argument("--report", type=Path, default=None, help="folder for reliability.png")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    for seed in args.seeds:
        rows += run_seed(seed, args.exclude, args.scenes, args.work, args.quick, args.cal_scenes, args.per_group)
    if args.json is not None:
        args.json.write_text(json.dumps(rows))
    summarize(rows, args.seeds, args.report)
    quick = "-quick" if args.quick else ""
    cost = distance_cost_us(args.work / f"lib-{args.seeds[0]}{quick}")
    print(f"distance + combination cost: {cost:.1f} us per instance")


if __name__ == "__main__":
    main()
