"""thor.evaluation: evaluation records -> numbers -> report folder (metric of paper Sec. VI)."""

from __future__ import annotations

import csv
import html
import json
import math
import random
from pathlib import Path

import matplotlib
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from thor.errors import InvalidParameterError
from thor.evaluation.records import CSV_FIELDS, InstanceRecord, read_instances_csv, records_from_recognition
from thor.evaluation.report import format_table, write_report
from thor.evaluation.summary import EvaluationSummary, mean_per_class_accuracy, summarize

REASON_A = "DegenerateCloudError: instance 4: 12 points < 50 after outlier removal"
REASON_B = "FrameError: depth & labels differ in shape"


def rec(
    truth: str,
    predicted: str | None,
    status: str = "ok",
    *,
    frame: str = "f0",
    iid: int = 1,
    fold: str = "",
    reason: str | None = None,
    time_ms: float | None = None,
    **attributes: str,
) -> InstanceRecord:
    return InstanceRecord(
        frame_id=frame,
        instance_id=iid,
        truth=truth,
        predicted=predicted,
        status=status,
        probability=0.9 if status == "ok" else None,
        reason=reason,
        attributes=attributes,
        fold=fold,
        time_ms=time_ms,
    )


def tiny() -> list[InstanceRecord]:
    """3 classes, unequal counts: a 3/4 (one failed), b 1/2 (one unknown), c 0/1."""
    return [
        rec("a", "a", iid=1, occlusion="none", camera="lower", time_ms=10.0),
        rec("a", "a", iid=2, occlusion="none", camera="upper", time_ms=20.0),
        rec("a", "a", iid=3, occlusion="high", camera="lower", time_ms=30.0),
        rec("a", None, "failed", iid=4, reason=REASON_A, occlusion="high", camera="upper"),
        rec("b", "b", iid=5, occlusion="none", camera="lower", time_ms=40.0),
        rec("b", None, "unknown", iid=6, occlusion="high", camera="lower", time_ms=50.0),
        rec("c", "a", iid=7, occlusion="high", camera="upper", time_ms=60.0),
    ]


def three_folds() -> list[InstanceRecord]:
    """Per-fold mean per-class accuracy: 0.75, 0.5, 1.0."""
    return [
        rec("a", "a", fold="0", iid=1, camera="lower"),
        rec("a", "b", fold="0", iid=2, camera="upper"),
        rec("b", "b", fold="0", iid=3, camera="lower"),
        rec("a", "a", fold="1", iid=1, camera="lower"),
        rec("b", None, "failed", fold="1", iid=2, reason=REASON_B, camera="lower"),
        rec("a", "a", fold="2", iid=1, camera="upper"),
        rec("b", "b", fold="2", iid=2, camera="upper"),
    ]


# ------------------------------------------------------------------ numbers


def test_mean_per_class_differs_from_instance_accuracy() -> None:
    records = tiny()
    expected = (3 / 4 + 1 / 2 + 0 / 1) / 3
    assert mean_per_class_accuracy(records) == pytest.approx(expected, abs=1e-15)
    s = summarize(records)
    assert s.accuracy.pooled == pytest.approx(expected, abs=1e-15)
    assert s.accuracy.mean == s.accuracy.pooled
    assert (s.accuracy.std, s.accuracy.n_folds, s.n_folds) == (0.0, 1, 1)
    assert s.instance_accuracy == pytest.approx(4 / 7)
    assert (s.n_instances, s.n_correct, s.n_failed, s.n_unknown) == (7, 4, 1, 1)
    per = {c.name: (c.n, c.n_correct, c.n_unknown, c.n_failed, c.accuracy) for c in s.per_class}
    assert per == {"a": (4, 3, 0, 1, 0.75), "b": (2, 1, 1, 0, 0.5), "c": (1, 0, 0, 0, 0.0)}


def test_failed_and_unknown_count_as_wrong_never_dropped() -> None:
    ok = [rec("a", "a", iid=1), rec("b", "b", iid=2)]
    assert mean_per_class_accuracy(ok) == 1.0
    failed = [*ok, rec("a", None, "failed", iid=3, reason="boom")]
    unknown = [*ok, rec("a", None, "unknown", iid=3)]
    assert mean_per_class_accuracy(failed) == pytest.approx((1 / 2 + 1) / 2)
    assert mean_per_class_accuracy(unknown) == pytest.approx((1 / 2 + 1) / 2)
    only_failed = [rec("a", None, "failed", reason="boom")]
    assert mean_per_class_accuracy(only_failed) == 0.0
    assert not rec("a", None, "failed", reason="x").correct
    assert not rec("a", None, "unknown").correct
    assert not rec("a", "b").correct and rec("a", "a").correct


def test_classes_argument_orders_and_keeps_nan_out() -> None:
    records = tiny()
    s = summarize(records, classes=["c", "b", "a", "d"])
    assert s.classes == ["c", "b", "a", "d"]
    assert s.accuracy.pooled == pytest.approx((0.75 + 0.5 + 0) / 3)  # d has no records: not in the mean
    d = s.per_class[-1]
    assert (d.name, d.n, d.accuracy) == ("d", 0, None)
    assert s.confusion.rows == ["c", "b", "a", "d"]
    assert s.confusion.columns == ["c", "b", "a", "d", "unknown", "failed"]
    assert s.confusion.counts[-1] == [0] * 6
    assert "NaN" not in s.to_json()
    with pytest.raises(InvalidParameterError, match=r"not in classes.*\['c'\]"):
        summarize(records, classes=["a", "b"])


def test_confusion_matrix_counts() -> None:
    s = summarize(tiny())
    assert s.confusion.columns == ["a", "b", "c", "unknown", "failed"]
    assert s.confusion.counts == [
        [3, 0, 0, 0, 1],
        [0, 1, 0, 1, 0],
        [1, 0, 0, 0, 0],
    ]
    assert sum(map(sum, s.confusion.counts)) == s.n_instances


def test_mean_std_over_three_folds_equals_numpy() -> None:
    records = three_folds()
    s = summarize(records)
    per_fold = [mean_per_class_accuracy([r for r in records if r.fold == f]) for f in ("0", "1", "2")]
    assert per_fold == [0.75, 0.5, 1.0]
    assert s.folds == ["0", "1", "2"]
    assert s.accuracy.per_fold == {"0": 0.75, "1": 0.5, "2": 1.0}
    assert s.accuracy.mean == pytest.approx(float(np.mean(per_fold)), abs=1e-15)
    assert s.accuracy.std == pytest.approx(float(np.std(per_fold)), abs=1e-15)  # ddof=0
    assert s.accuracy.n_folds == 3
    assert s.accuracy.pooled == pytest.approx((3 / 4 + 2 / 3) / 2)


def test_breakdown_by_two_attributes() -> None:
    s = summarize(tiny(), value_order={"occlusion": ["none", "low", "high"]})
    assert list(s.breakdowns) == ["camera", "occlusion"]
    occ = {v.value: v for v in s.breakdowns["occlusion"]}
    assert [v.value for v in s.breakdowns["occlusion"]] == ["none", "high"]  # "low" absent
    # none: a 2/2, b 1/1 -> 1.0 ; high: a 1/2 (one failed), b 0/1 (unknown), c 0/1 -> 1/6
    assert (occ["none"].n, occ["none"].accuracy.mean) == (3, 1.0)
    assert occ["high"].n == 4
    assert occ["high"].accuracy.mean == pytest.approx((1 / 2 + 0 + 0) / 3)
    assert (occ["high"].n_failed, occ["high"].n_unknown) == (1, 1)
    cam = {v.value: v for v in s.breakdowns["camera"]}
    # lower: a 2/2, b 1/2 -> 0.75 ; upper: a 1/2, c 0/1 -> 0.25
    assert (cam["lower"].n, cam["upper"].n) == (4, 3)
    assert cam["lower"].accuracy.mean == pytest.approx(0.75)
    assert cam["upper"].accuracy.mean == pytest.approx(0.25)
    assert s.missing == {"camera": 0, "occlusion": 0}


def test_breakdown_over_folds_and_missing_attribute() -> None:
    records = [*three_folds(), rec("a", "a", fold="2", iid=3)]  # no camera attribute
    s = summarize(records)
    assert s.missing == {"camera": 1}
    cam = {v.value: v for v in s.breakdowns["camera"]}
    # lower: fold0 a 1/1 b 1/1 -> 1 ; fold1 a 1/1 b 0/1 -> .5 ; fold 2: none
    assert cam["lower"].accuracy.per_fold == {"0": 1.0, "1": 0.5}
    assert cam["lower"].accuracy.n_folds == 2
    assert cam["lower"].accuracy.std == pytest.approx(float(np.std([1.0, 0.5])))
    # upper: fold0 a 0/1 -> 0 ; fold2 a 1/1 b 1/1 -> 1
    assert cam["upper"].accuracy.per_fold == {"0": 0.0, "2": 1.0}
    assert cam["upper"].accuracy.mean == 0.5


def test_times_and_failures() -> None:
    s = summarize(tiny())
    times = [10.0, 20.0, 30.0, 40.0, 50.0, 60.0]
    assert s.time is not None
    assert s.time.n == 6
    assert s.time.median_ms == pytest.approx(float(np.median(times)))
    assert s.time.p95_ms == pytest.approx(float(np.percentile(times, 95)))
    assert summarize([rec("a", "a")]).time is None
    assert [(f.frame_id, f.instance_id, f.truth, f.reason) for f in s.failures] == [("f0", 4, "a", REASON_A)]


def test_summary_json_round_trip() -> None:
    s = summarize(three_folds())
    d = json.loads(s.to_json())
    assert d["accuracy"]["n_folds"] == 3
    assert EvaluationSummary.from_json(s.to_json()) == s
    with pytest.raises(InvalidParameterError, match="not an evaluation summary"):
        EvaluationSummary.from_dict({"n_instances": 1})


def test_format_table() -> None:
    text = format_table(summarize(tiny()))
    assert "41.7 ± 0.0 % (1 fold; pooled 41.7 %)" in text
    for word in ("class", "a", "b", "c", "by camera", "by occlusion", "lower", "upper", "none", "high", "75.0"):
        assert word in text
    assert "1 failed" in text


# ------------------------------------------------------------------ errors


def test_no_records_is_a_clear_error() -> None:
    with pytest.raises(InvalidParameterError, match="no records to evaluate"):
        mean_per_class_accuracy([])
    with pytest.raises(InvalidParameterError, match="no records to evaluate"):
        summarize([])


@pytest.mark.parametrize("truth", ["", "   "])
def test_empty_truth_is_a_clear_error(truth: str) -> None:
    with pytest.raises(InvalidParameterError, match="truth = .*ground-truth class must be a non-empty string"):
        rec(truth, "a")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"status": "maybe"}, "status = 'maybe'"),
        ({"status": "failed"}, "must have predicted=None"),
        ({"predicted": None}, "needs the predicted class"),
        ({"predicted": "unknown"}, "reserved"),
        ({"probability": 1.5}, "probability"),
        ({"time_ms": float("nan")}, "time_ms"),
        ({"attributes": {"camera position": "low"}}, "attribute key"),
        ({"attributes": {"truth": "x"}}, "is a record field"),
        ({"attributes": {"camera": ""}}, "non-empty strings"),
        ({"instance_id": 1.5}, "instance_id must be an integer"),
    ],
)
def test_invalid_records(kwargs: dict[str, object], match: str) -> None:
    base: dict[str, object] = {"frame_id": "f", "instance_id": 1, "truth": "a", "predicted": "a", "status": "ok"}
    with pytest.raises(InvalidParameterError, match=match):
        InstanceRecord(**{**base, **kwargs})  # type: ignore[arg-type]


def test_write_report_checks_its_records(tmp_path: Path) -> None:
    s = summarize(tiny())
    with pytest.raises(InvalidParameterError, match="7"):
        write_report(s, tiny()[:3], tmp_path / "r")
    with pytest.raises(InvalidParameterError, match="no records"):
        write_report(s, [], tmp_path / "r")


# ------------------------------------------------------------------ recognition -> records


def test_records_from_recognition() -> None:
    from thor.recognize import FrameRecognition, InstanceRecognition

    fr = FrameRecognition(
        instances=[
            InstanceRecognition(1, "ok", label="a", probability=0.8, timings_ms={"preprocess": 1.0, "classify": 2.0}),
            InstanceRecognition(2, "failed", reason="DegenerateCloudError: 3 points", stage="preprocess"),
            InstanceRecognition(3, "unknown", probability=0.2, top_k=[("b", 0.2)]),
        ],
        total_ms=5.0,
    )
    truth = {1: "a", 2: "b", 3: "b", 4: "c"}
    out = records_from_recognition(
        "s1", fr, truth, attributes={"camera": "lower"}, instance_attributes={2: {"occlusion": "high"}}, fold="7"
    )
    assert [(r.instance_id, r.status, r.predicted, r.correct) for r in out] == [
        (1, "ok", "a", True),
        (2, "failed", None, False),
        (3, "unknown", None, False),
        (4, "failed", None, False),  # in the ground truth, missing from the result: never dropped
    ]
    assert out[0].time_ms == 3.0 and out[0].fold == "7"
    assert out[1].reason == "[preprocess] DegenerateCloudError: 3 points"
    assert out[1].attributes == {"camera": "lower", "occlusion": "high"}
    assert out[3].reason is not None and "missing" in out[3].reason
    with pytest.raises(InvalidParameterError, match="no ground truth"):
        records_from_recognition("s1", fr, {1: "a"})


# ------------------------------------------------------------------ report folder


def _synthetic(n_classes: int = 17, seed: int = 0) -> list[InstanceRecord]:
    rng = random.Random(seed)
    classes = [f"{i:03d}_object_{i}" for i in range(n_classes)]
    out = []
    for fold in ("1000", "1001", "1002"):
        for f in range(12):
            for i in range(1, 6):
                t = rng.choice(classes)
                u = rng.random()
                occ = rng.choice(["none", "low", "high"])
                if u < 0.06:
                    r = rec(
                        t,
                        None,
                        "failed",
                        frame=f"s{f}",
                        iid=i,
                        fold=fold,
                        reason=f"DegenerateCloudError: s{f}/{i}/{fold}: {rng.randint(1, 40)} points < 50",
                        occlusion=occ,
                        camera=rng.choice(["lower", "upper"]),
                    )
                elif u < 0.1:
                    r = rec(t, None, "unknown", frame=f"s{f}", iid=i, fold=fold, occlusion=occ, camera="lower")
                else:
                    p = t if rng.random() < (0.9 if occ != "high" else 0.4) else rng.choice(classes)
                    r = rec(
                        t,
                        p,
                        frame=f"s{f}",
                        iid=i,
                        fold=fold,
                        time_ms=rng.uniform(50, 300),
                        occlusion=occ,
                        camera=rng.choice(["lower", "upper"]),
                    )
                out.append(r)
    return out


def _check_png(path: Path, min_size: int = 200) -> None:
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with Image.open(path) as im:
        assert im.format == "PNG"
        assert min(im.size) >= min_size
        rgb = im.convert("RGB")
        extrema = rgb.getextrema()
        assert any(lo != hi for lo, hi in extrema), f"{path.name} is a single colour"
        assert len(rgb.getcolors(maxcolors=1 << 20) or []) > 10


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, EvaluationSummary, list[InstanceRecord]]:
    records = _synthetic()
    s = summarize(records, value_order={"occlusion": ["none", "low", "high"]})
    out = tmp_path_factory.mktemp("report") / "nested" / "out"
    backend = matplotlib.get_backend()
    (out / "accuracy_by_stale.png").parent.mkdir(parents=True)
    (out / "accuracy_by_stale.png").write_bytes(b"old")
    md = write_report(s, records, out, title="THOR test <eval>")
    assert matplotlib.get_backend() == backend  # no global backend switch
    assert md == out / "summary.md"
    return out, s, records


def test_report_files(report: tuple[Path, EvaluationSummary, list[InstanceRecord]]) -> None:
    out, s, _ = report
    names = {p.name for p in out.iterdir()}
    assert names == {
        "confusion.png",
        "accuracy_by_camera.png",
        "accuracy_by_occlusion.png",
        "reliability.png",
        "instances.csv",
        "summary.json",
        "summary.md",
        "summary.html",
    }
    _check_png(out / "confusion.png", min_size=600)  # 17 classes: big enough to read
    _check_png(out / "accuracy_by_camera.png")
    _check_png(out / "accuracy_by_occlusion.png")
    _check_png(out / "reliability.png")
    doc = json.loads((out / "summary.json").read_text())
    assert (
        doc["calibration"]["n_answers"] == sum(r.status == "ok" for r in report[2]) and doc["calibration"]["ece"] >= 0
    )
    assert EvaluationSummary.from_json((out / "summary.json").read_text()) == s


def test_report_csv_round_trip(report: tuple[Path, EvaluationSummary, list[InstanceRecord]]) -> None:
    out, _, records = report
    with (out / "instances.csv").open(newline="") as fh:
        reader = csv.DictReader(fh)
        rows = list(reader)
        assert reader.fieldnames == [*CSV_FIELDS, "camera", "occlusion"]
    assert len(rows) == len(records)
    assert sum(r["correct"] == "1" for r in rows) == sum(r.correct for r in records)
    assert {r["status"] for r in rows} == {"ok", "unknown", "failed"}
    key = lambda r: (r.fold, r.frame_id, r.instance_id)  # noqa: E731
    back = read_instances_csv(out / "instances.csv")
    assert sorted(back, key=key) == sorted(records, key=key)
    assert summarize(back) == summarize(records)


def test_report_md_html_name_every_failure(report: tuple[Path, EvaluationSummary, list[InstanceRecord]]) -> None:
    out, s, records = report
    md = (out / "summary.md").read_text()
    page = (out / "summary.html").read_text()
    failed = [r for r in records if r.status == "failed"]
    assert failed and len(s.failures) == len(failed)
    for r in failed:
        assert r.reason is not None
        assert r.reason in md
        assert html.escape(r.reason) in page
    acc = f"{100 * s.accuracy.mean:.1f} ± {100 * s.accuracy.std:.1f} % (3 folds"
    for text in (md, page):
        assert acc in text
        for img in ("confusion.png", "accuracy_by_camera.png", "accuracy_by_occlusion.png"):
            assert img in text
        for c in s.classes:
            assert c in text
    assert "<eval>" not in page and "THOR test &lt;eval&gt;" in page
    assert md.startswith("# THOR test <eval>")


def test_report_overwrites(tmp_path: Path) -> None:
    records = tiny()
    s = summarize(records)
    write_report(s, records, tmp_path, title="first")
    write_report(s, records, tmp_path, title="second")
    assert "second" in (tmp_path / "summary.md").read_text()
    assert "first" not in (tmp_path / "summary.html").read_text()
    _check_png(tmp_path / "confusion.png")


def test_report_without_attributes(tmp_path: Path) -> None:
    records = [rec("a", "a", iid=1), rec("b", None, "failed", iid=2, reason="x | y")]
    write_report(summarize(records), records, tmp_path)
    assert sorted(p.name for p in tmp_path.glob("*.png")) == ["confusion.png", "reliability.png"]
    assert "x \\| y" in (tmp_path / "summary.md").read_text()


# ------------------------------------------------------------------ properties

_record = st.builds(
    lambda t, p, status, fold, occ, iid: rec(
        t,
        p if status == "ok" else None,
        status,
        iid=iid,
        fold=fold,
        reason="r" if status == "failed" else None,
        occlusion=occ,
    ),
    st.sampled_from("abcd"),
    st.sampled_from("abcd"),
    st.sampled_from(["ok", "ok", "ok", "unknown", "failed"]),
    st.sampled_from(["0", "1", "2"]),
    st.sampled_from(["none", "low", "high"]),
    st.integers(0, 5),
)


@settings(max_examples=60, deadline=None)
@given(st.lists(_record, min_size=1, max_size=30), st.randoms(use_true_random=False))
def test_property_bounds_and_permutation_invariance(records: list[InstanceRecord], rnd: random.Random) -> None:
    s = summarize(records)
    for x in (s.accuracy.mean, s.accuracy.pooled, s.instance_accuracy, *s.accuracy.per_fold.values()):
        assert 0.0 <= x <= 1.0
    assert 0.0 <= s.accuracy.std <= 0.5
    assert all(0.0 <= v.accuracy.mean <= 1.0 for rows in s.breakdowns.values() for v in rows)
    assert not any(math.isnan(x) for x in (s.accuracy.mean, s.accuracy.std, s.accuracy.pooled))
    shuffled = list(records)
    rnd.shuffle(shuffled)
    assert summarize(shuffled).to_dict() == s.to_dict()
    assert mean_per_class_accuracy(shuffled) == mean_per_class_accuracy(records)


def test_write_report_shows_extra_figures(tmp_path: Path) -> None:
    from PIL import Image

    records = tiny()
    s = summarize(records)
    Image.new("RGB", (8, 8), (200, 10, 10)).save(tmp_path / "overlay.png")
    md = write_report(s, records, tmp_path, figures={"Labels on a frame": "overlay.png"})
    assert "## Labels on a frame" in md.read_text() and "![Labels on a frame](overlay.png)" in md.read_text()
    assert "<img src='overlay.png' alt='Labels on a frame'>" in (tmp_path / "summary.html").read_text()
    for bad in ("missing.png", "../overlay.png"):
        with pytest.raises(InvalidParameterError, match="must be the name of a file in"):
            write_report(s, records, tmp_path, figures={"x": bad})
