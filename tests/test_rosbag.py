"""Robot recordings in and out (issue 31): recordings written here by rosbags' own writers
(ROS 1 bag, ROS 2 sqlite3 and MCAP; every depth encoding) from procedural scene frames, read
back and recognized with the answers of the PNG path; the results MCAP read back with rosbags
message by message; the .rrd read back by rerun-sdk's reader; bad recordings as one-line
typed errors."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip("rosbags", reason="the 'ros' extra (rosbags) is not installed")

from _library import CLASSES  # noqa: E402
from _recordings import (  # noqa: E402
    CAMERA_FRAME,
    COLOR,
    DEPTH,
    ENCODINGS,
    INFO,
    KINDS,
    LABELS,
    PERIOD_NS,
    T0_NS,
    SourceFrame,
    recording_path,
    storage_file,
    write_recording,
)
from thor.datasets import RecordingDataset, open_dataset, open_recording  # noqa: E402
from thor.datasets.ros_messages import decode_depth, encode_compressed_depth  # noqa: E402
from thor.datasets.ros_pairing import NearestPairing  # noqa: E402
from thor.errors import RecordingError  # noqa: E402
from thor.frames import FrameParams  # noqa: E402
from thor.library import Library  # noqa: E402
from thor.recognize import Recognizer, RecognizerParams  # noqa: E402
from thor.synthetic.procedural import make_object  # noqa: E402
from thor.synthetic.scenes import LOWER_CAMERA, SceneParams, generate_scenes  # noqa: E402
from thor.synthetic.views import DEFAULT_INTRINSICS  # noqa: E402

#: vision_msgs/msg/Detection3DArray's RIHS01 hash as ROS 2 (Jazzy) reports it.
DETECTION3DARRAY_RIHS01 = "RIHS01_793f5eab9595ac1c0da07873cc859db42eae51f0ee76056db8562515d830e018"
LOSSLESS = ("16UC1", "mono16", "compressedDepth-16UC1")


class Scenes:
    """Two procedural scene frames (320x240), as thor-scene PNGs and as recordable frames."""

    def __init__(self, root: Path) -> None:
        params = SceneParams(
            n_objects=(2, 3), intrinsics=DEFAULT_INTRINSICS.scaled(0.5), cameras=(LOWER_CAMERA,), noise=None
        )
        self.folder = root / "scenes"
        generate_scenes({n: make_object(n) for n in CLASSES}, self.folder, 2, seed=11, params=params)
        self.truth = list(open_dataset(self.folder, "thor"))
        self.frames = [
            SourceFrame(f.depth, f.depth_unit, f.labels, _colour(f.labels), f.intrinsics) for f in self.truth
        ]


def _colour(labels: np.ndarray) -> np.ndarray:
    lab = labels.astype(np.int64)
    return (np.stack([lab * 60, lab * 30, 255 - lab * 40], axis=-1) % 256).astype(np.uint8)


@pytest.fixture(scope="module")
def scenes(tmp_path_factory: pytest.TempPathFactory) -> Scenes:
    return Scenes(tmp_path_factory.mktemp("rosbag"))


def _answers(result: Any) -> list[tuple[Any, ...]]:
    return [(r.instance_id, r.status, r.label, r.probability, r.novelty, r.n_slices) for r in result.instances]


@pytest.fixture(scope="module")
def reference(scenes: Scenes, small_library: Library) -> list[list[tuple[Any, ...]]]:
    """The PNG path's answers: the scene folder read by open_dataset, recognized."""
    rec = Recognizer(small_library, RecognizerParams(max_workers=1))
    out = []
    for f in scenes.truth:
        fp = FrameParams(depth_unit=f.depth_unit, background_ids=f.background_ids)
        out.append(_answers(rec.recognize_frame(f.depth, f.labels, f.intrinsics, frame_params=fp)))
    return out


def _open(path: Path, **kw: Any) -> RecordingDataset:
    return open_recording(path, depth_topic=DEPTH, color_topic=COLOR, labels_topic=LABELS, **kw)


# --------------------------------------------------------------------------- reading
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("encoding", ENCODINGS)
def test_every_format_and_encoding_reads_back_the_frames(
    scenes: Scenes, tmp_path: Path, kind: str, encoding: str
) -> None:
    path = write_recording(recording_path(tmp_path, kind), scenes.frames, kind=kind, encoding=encoding)
    targets = [path] if kind == "ros1" else [path, storage_file(path)]  # a ROS 2 bag: the folder or its file
    for target in targets:
        ds = _open(target)
        frames = list(ds)
        assert len(frames) == len(ds) == 2 and ds.stats["frames"] == 2
        for k, (got, src) in enumerate(zip(frames, scenes.frames, strict=True)):
            assert got.stamp_ns == T0_NS + k * PERIOD_NS and got.frame_id == f"1700000000.{k * PERIOD_NS:09d}"
            assert got.camera_frame == CAMERA_FRAME and got.index == k and got.log_time_ns == got.stamp_ns
            assert got.intrinsics == src.intrinsics
            assert np.array_equal(got.labels, src.labels) and np.array_equal(got.color, src.color)
            if encoding in LOSSLESS:
                assert got.depth.dtype == np.uint16 and np.array_equal(got.depth, src.depth)
                assert got.depth_unit == 0.001
            else:
                z = src.depth * src.depth_unit
                assert got.depth.dtype == np.float32 and got.depth_unit == 1.0
                assert np.array_equal(np.isnan(got.depth), src.depth == 0)
                ok = src.depth > 0
                tol = 1e-6 if encoding == "32FC1" else z[ok] ** 2 / (100 * 101) + 1e-6  # the quantization step
                assert (np.abs(got.depth[ok] - z[ok]) <= tol).all()


@pytest.mark.parametrize(
    ("kind", "encoding"), [(k, "16UC1") for k in KINDS] + [("mcap", e) for e in ENCODINGS if e != "16UC1"]
)
def test_recognized_as_the_png_path(
    scenes: Scenes, small_library: Library, reference: Any, tmp_path: Path, kind: str, encoding: str
) -> None:
    path = write_recording(recording_path(tmp_path, kind), scenes.frames, kind=kind, encoding=encoding)
    rec = Recognizer(small_library, RecognizerParams(max_workers=1))
    got = []
    for f in _open(path):
        fp = FrameParams(depth_unit=f.depth_unit, background_ids=f.background_ids)
        got.append(_answers(rec.recognize_frame(f.depth, f.labels, f.intrinsics, f.color, frame_params=fp)))
    if encoding in LOSSLESS:
        assert got == reference
    else:  # metres as float32 (and quantized inverse depth): the same answers, probabilities to rounding
        assert [[a[:3] for a in fr] for fr in got] == [[a[:3] for a in fr] for fr in reference]
        for fr, ref in zip(got, reference, strict=True):
            for a, b in zip(fr, ref, strict=True):
                assert a[3] == pytest.approx(b[3], abs=0.02)


def test_window_every_and_tolerance(scenes: Scenes, tmp_path: Path) -> None:
    frames = scenes.frames * 3  # 6 frames, 100 ms apart
    period = 100_000_000
    off = write_recording(
        tmp_path / "off", frames, kind="mcap", period_ns=period, color_offset_ns=15_000_000, labels_offset_ns=30_000_000
    )
    ds = _open(off)
    # colour 15 ms late is within 20 ms; labels 30 ms late are not: every frame is skipped
    assert list(ds) == [] and (ds.stats["frames"], ds.stats["no_labels"], ds.stats["no_color"]) == (0, 6, 0)
    wide = list(_open(off, tolerance_ms=31.0))
    assert len(wide) == 6 and all(f.color is not None for f in wide)
    assert all(np.array_equal(f.labels, s.labels) for f, s in zip(wide, frames, strict=True))
    tight = open_recording(off, depth_topic=DEPTH, color_topic=COLOR, tolerance_ms=10.0)
    assert [f.color for f in tight] == [None] * 6 and tight.stats["no_color"] == 6
    # depth messages at 0, 100, ..., 500 ms; [150, 550) ms holds 4 of them, every 2nd is read
    sel = open_recording(off, depth_topic=DEPTH, start=0.15, end=0.55, every=2)
    assert [f.index for f in sel] == [0, 2] and len(sel) == 2
    assert [f.stamp_ns for f in sel] == [T0_NS + 2 * period, T0_NS + 4 * period]
    assert all(not f.has_labels and not f.labels.any() for f in sel)
    ids = sel.frame_ids()
    assert ids == [f"1700000000.{2 * period:09d}", f"1700000000.{4 * period:09d}"]
    assert sel.frame(ids[1]).index == 2
    with pytest.raises(RecordingError, match="no frame '1.5'"):
        sel.frame("1.5")


def test_reading_holds_a_bounded_number_of_messages(tmp_path: Path) -> None:
    from thor.camera import CameraIntrinsics

    intr = CameraIntrinsics(fx=10.0, fy=10.0, cx=4.0, cy=4.0, width=8, height=8)
    rng = np.random.default_rng(1)
    tiny = SourceFrame(rng.integers(300, 900, (8, 8)).astype(np.uint16), 0.001, np.ones((8, 8), np.uint8), None, intr)
    held = []
    for n in (300, 3000):
        path = write_recording(tmp_path / f"long{n}", [tiny] * n, kind="mcap", color=False, period_ns=10_000_000)
        ds = open_recording(path, depth_topic=DEPTH, labels_topic=LABELS)
        assert sum(1 for _ in ds) == n
        held.append(ds.stats["max_buffered"])
    # messages held at once: those within the 20 ms tolerance (10 ms apart), not growing with the recording
    assert held[0] == held[1] <= 2 * (20 // 10 + 2)


# --------------------------------------------------------------------------- pairing
@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.integers(0, 40), min_size=1, max_size=30),
    st.lists(st.tuples(st.integers(0, 40), st.integers(-3, 3)), max_size=30),
    st.integers(0, 6),
)
def test_pairing_is_the_nearest_stamp_within_the_tolerance(gaps: list[int], partner: list[Any], tol: int) -> None:
    primaries = list(np.cumsum(gaps))
    p_stamps = list(np.cumsum([g for g, _ in partner]))
    # Log times jitter around the stamps (lag -3..3), but one topic's messages arrive in the
    # order they were sent (one publisher, one connection): stamps increase along a topic in
    # log order, which the streaming pairing relies on (thor.datasets.ros_pairing).
    logs = list(np.maximum.accumulate([s + lag for s, (_, lag) in zip(p_stamps, partner, strict=True)]))
    stream = [(s, "d", s) for s in primaries] + [(t, "c", s) for t, s in zip(logs, p_stamps, strict=True)]
    stream.sort(key=lambda e: (e[0], e[1]))  # log order
    pairing = NearestPairing(["c"], tolerance_ns=tol, lag_ns=10_000)
    out = []
    for log, topic, stamp in stream:
        if topic == "d":
            out += pairing.add_primary(stamp, log, stamp)
        else:
            out += pairing.add_partner("c", stamp, log, stamp)
    out += pairing.finish()
    expect = []
    for s in primaries:
        near = [c for c in p_stamps if abs(c - s) <= tol]
        expect.append(min(near, key=lambda c: (abs(c - s), c)) if near else None)
    assert [p.value for p in out] == primaries
    assert [p.partners["c"] for p in out] == expect


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0.25, 9.875, width=32), min_size=1, max_size=64))
def test_compressed_depth_32fc1_round_trip_is_within_the_quantization(z: list[float]) -> None:
    depth = np.array(z + [0.0, np.nan], dtype=np.float32).reshape(1, -1)
    fmt, payload = encode_compressed_depth(depth)

    class Msg:
        format, data = fmt, np.frombuffer(payload, np.uint8)

    got, unit = decode_depth(Msg(), "sensor_msgs/msg/CompressedImage", "test")
    assert unit == 1.0 and np.isnan(got[0, -2:]).all()
    zz = depth[0, :-2].astype(np.float64)
    assert (np.abs(got[0, :-2] - zz) <= 0.5 * zz**2 / (100 * 101) * 1.01 + 1e-6).all()


# --------------------------------------------------------------------------- command line
def _cli(capsys: pytest.CaptureFixture[str], *args: object) -> tuple[int, str, str]:
    from thor.cli import main

    try:
        code = main([str(a) for a in args])
    except SystemExit as exc:
        code = int(exc.code or 0)
    out = capsys.readouterr()
    return code, out.out, out.err


def _bag_args(path: Path, *extra: object) -> list[object]:
    return ["--bag", path, "--depth-topic", DEPTH, *extra]


def test_cli_results_mcap_and_rerun_recording(
    scenes: Scenes, small_library: Library, reference: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from rosbags.highlevel import AnyReader

    bag = write_recording(tmp_path / "rec.bag", scenes.frames, kind="ros1")
    out, rrd = tmp_path / "results.mcap", tmp_path / "view.rrd"
    extra = ["--labels-topic", LABELS, "--color-topic", COLOR, "--out", out, "--rerun", rrd, "--workers", 1]
    code, stdout, err = _cli(capsys, "recognize", small_library.path, *_bag_args(bag, *extra))
    assert code == 0, err
    lines = [json.loads(line) for line in stdout.splitlines()]
    assert [d["stamp_ns"] for d in lines] == [T0_NS, T0_NS + PERIOD_NS]
    assert [[(i["instance_id"], i["status"], i["label"], i["probability"]) for i in d["instances"]] for d in lines] == [
        [a[:4] for a in fr] for fr in reference
    ]
    with AnyReader([out]) as reader:
        topics = {t: (i.msgtype, i.msgcount) for t, i in reader.topics.items()}
        assert topics == {
            "/thor/detections": ("vision_msgs/msg/Detection3DArray", 2),
            "/thor/results": ("std_msgs/msg/String", 2),
        }
        # the schema the file embeds is vision_msgs' own: it hashes as ROS 2 does
        assert reader.typestore.hash_rihs01("vision_msgs/msg/Detection3DArray") == DETECTION3DARRAY_RIHS01
        msgs = [(c.topic, t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages()]
    dets = [(t, m) for topic, t, m in msgs if topic == "/thor/detections"]
    docs = [(t, json.loads(m.data)) for topic, t, m in msgs if topic == "/thor/results"]
    for (t, m), (t2, doc), line, src in zip(dets, docs, lines, scenes.frames, strict=True):
        stamp = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
        assert t == t2 == stamp == line["stamp_ns"] == doc["stamp_ns"] and m.header.frame_id == CAMERA_FRAME
        assert doc["format"] == "thor-results" and doc["frame_id"] == CAMERA_FRAME and doc["frame"] == line["frame"]
        by_id = {i["instance_id"]: i for i in line["instances"]}
        assert [i["instance_id"] for i in doc["instances"]] == sorted(by_id)
        for d in m.detections:
            inst, answer = int(d.id), by_id[int(d.id)]
            hyp = [(h.hypothesis.class_id, h.hypothesis.score) for h in d.results]
            if answer["status"] == "ok":
                assert hyp == [tuple(p) for p in answer["top_k"]] and hyp[0] == (answer["label"], answer["probability"])
            j = next(i for i in doc["instances"] if i["instance_id"] == inst)
            assert [d.bbox.size.x, d.bbox.size.y, d.bbox.size.z] == j["extents"]
            assert [d.results[0].pose.pose.position.x, d.results[0].pose.pose.position.y] == j["centroid"][:2]
            # the box is the camera-frame box of the instance's own pixels: centre at its depth
            v, u = np.nonzero(src.labels == inst)
            assert j["pixels"] == v.size and j["box"] == [u.min(), v.min(), u.max(), v.max()]
            z = src.depth[src.labels == inst] * src.depth_unit
            assert z[z > 0].min() - 0.01 <= d.bbox.center.position.z <= z.max() + 0.01
    rr_chunk = pytest.importorskip("rerun.chunk", reason="the 'rerun' extra (rerun-sdk) is not installed")
    chunks = list(rr_chunk.RrdReader(rrd).stream())
    rows: dict[str, int] = {}
    for c in chunks:
        if "stamp" in c.timeline_names:
            rows[c.entity_path] = rows.get(c.entity_path, 0) + c.num_rows
    for entity in ("depth", "rgb", "segmentation"):
        assert rows[f"/camera/image/{entity}"] >= 2
    assert rows["/camera/instances"] == rows["/camera/cloud"] == 2


def test_cli_segments_a_recording_without_labels_as_the_png_path(
    scenes: Scenes, small_library: Library, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from PIL import Image

    src = scenes.frames[0]
    bag = write_recording(tmp_path / "rec", scenes.frames[:1], kind="sqlite3")
    Image.fromarray(src.depth).save(tmp_path / "d.png")
    src.intrinsics.save(tmp_path / "cam.json")
    args = ["--workers", 1, "--seed", 3]
    code, png_out, err = _cli(
        capsys,
        "recognize",
        small_library.path,
        "--depth",
        tmp_path / "d.png",
        "--intrinsics",
        tmp_path / "cam.json",
        *args,
    )
    assert code == 0, err
    code, bag_out, err = _cli(capsys, "recognize", small_library.path, *_bag_args(bag, *args))
    assert code == 0, err
    png_doc, bag_doc = json.loads(png_out), json.loads(bag_out)

    def strip(doc: dict[str, Any]) -> Any:
        return [(i["instance_id"], i["status"], i["label"], i["probability"]) for i in doc["instances"]]

    assert strip(bag_doc) == strip(png_doc) and bag_doc["segmentation"]["n_instances"] >= 1


def test_cli_evaluate_a_recording_as_the_folder(
    scenes: Scenes, small_library: Library, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # one label id per class across the recording, as a robot's ground truth names them
    ids = {c: k + 1 for k, c in enumerate(CLASSES)}
    frames = []
    for f, src in zip(scenes.truth, scenes.frames, strict=True):
        lab = np.zeros_like(f.labels)
        for i, g in f.instances.items():
            lab[f.labels == i] = ids[g.class_name]
        frames.append(SourceFrame(src.depth, src.depth_unit, lab, src.color, src.intrinsics))
    bag = write_recording(tmp_path / "rec", frames, kind="mcap")
    classes = tmp_path / "classes.json"
    classes.write_text(json.dumps({"_about": "label id -> class", **{str(v): c for c, v in ids.items()}, "9": None}))
    docs = []
    keys = ("n_instances", "n_correct", "n_failed", "n_unknown", "classes", "accuracy", "per_class", "confusion")
    for source in ([scenes.folder], _bag_args(bag, "--labels-topic", LABELS, "--classes", classes)):
        report = tmp_path / f"report{len(docs)}"
        code, out, err = _cli(capsys, "evaluate", small_library.path, *source, "-o", report, "--json", "--workers", 1)
        assert code == 0, err
        docs.append({k: json.loads(out)["heuristics"][k] for k in keys})  # the folder's breakdowns are its own
    assert docs[0] == docs[1] and docs[0]["n_instances"] == sum(len(f.instances) for f in scenes.truth)


def test_serve_answers_a_bag_request(scenes: Scenes, small_library: Library, tmp_path: Path) -> None:
    bag = write_recording(tmp_path / "rec", scenes.frames, kind="mcap")
    requests = [
        {"id": 1, "bag": str(bag), "depth_topic": DEPTH, "labels_topic": LABELS, "color_topic": COLOR},
        {"id": 2, "bag": str(bag), "depth_topic": "/nope"},
        {"id": 3, "bag": str(bag), "depth_topic": DEPTH, "every": "2"},
        {"id": 4, "bag": str(bag), "depth_topic": DEPTH, "depth": "d.png", "instance_ids": [1]},
    ]
    r = subprocess.run(
        [sys.executable, "-m", "thor", "serve", str(small_library.path), "--workers", "1"],
        input="".join(json.dumps(q) + "\n" for q in requests),
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert r.returncode == 0, r.stderr
    lines = [json.loads(line) for line in r.stdout.splitlines()]
    assert [d["id"] for d in lines] == [1, 1, 2, 3, 4]
    assert [d["frame"] for d in lines[:2]] == ["1700000000.000000000", f"1700000000.{PERIOD_NS:09d}"]
    assert all(i["status"] in ("ok", "unknown", "failed") for d in lines[:2] for i in d["instances"])
    assert lines[2]["error_type"] == "RecordingError" and "no depth topic '/nope'" in lines[2]["error"]
    assert DEPTH in lines[2]["error"] and "pass --depth-topic one of them" in lines[2]["error"]
    assert lines[3]["error"].startswith("request key 'every': expected a finite number")
    assert [d["error"] for d in lines[4:]] == [
        "request keys ['depth', 'instance_ids'] do not apply to a \"bag\": it names its topics"
    ]


# --------------------------------------------------------------------------- bad input
@pytest.fixture(scope="module")
def one_bag(scenes: Scenes, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_recording(tmp_path_factory.mktemp("one") / "rec.bag", scenes.frames[:1], kind="ros1")


def _recognize_error(capsys: pytest.CaptureFixture[str], lib: Path, *args: object) -> str:
    code, out, err = _cli(capsys, "recognize", lib, *args)
    assert code == 1 and out == "" and len(err.strip().splitlines()) == 1, err
    return err


@pytest.mark.parametrize("kind", KINDS)
def test_a_truncated_recording_is_one_line_naming_the_file_and_the_repair(
    scenes: Scenes, small_library: Library, tmp_path: Path, capsys: pytest.CaptureFixture[str], kind: str
) -> None:
    path = write_recording(recording_path(tmp_path, kind), scenes.frames, kind=kind)
    file = path if kind == "ros1" else storage_file(path)
    data = file.read_bytes()
    file.write_bytes(data[: len(data) * 9 // 10])
    err = _recognize_error(capsys, small_library.path, *_bag_args(path))
    assert "RecordingError" not in err and f"{path}: cannot be read as a ROS recording" in err
    assert {"ros1": "rosbag reindex", "sqlite3": "ros2 bag reindex", "mcap": "mcap recover"}[kind] in err


def test_missing_topic_lists_the_topics(
    one_bag: Path, small_library: Library, capsys: pytest.CaptureFixture[str]
) -> None:
    err = _recognize_error(capsys, small_library.path, "--bag", one_bag, "--depth-topic", "/camera/depth")
    assert "no depth topic '/camera/depth'; the recording has" in err
    for topic in (DEPTH, INFO, COLOR, LABELS):
        assert topic in err
    err = _recognize_error(capsys, small_library.path, *_bag_args(one_bag, "--labels-topic", INFO))
    assert f"labels topic '{INFO}' carries sensor_msgs/msg/CameraInfo" in err


def test_unknown_encodings_are_refused(tmp_path: Path) -> None:
    from _recordings import _Writer, header, image

    intr = DEFAULT_INTRINSICS.scaled(0.1)
    for name, encoding, msgtype, make in (
        ("bayer", "bayer_rggb8", "sensor_msgs/msg/Image", "image"),
        ("rvl", "16UC1; compressedDepth rvl", "sensor_msgs/msg/CompressedImage", "compressed"),
    ):
        path = tmp_path / name
        with _Writer(path, "mcap") as w:
            hdr = header(w.ts, T0_NS, CAMERA_FRAME, "mcap")
            if make == "image":
                msg = image(w.ts, np.zeros(intr.shape, np.uint8), encoding, hdr)
            else:
                msg = w.ts.types[msgtype](header=hdr, format=encoding, data=np.zeros(20, np.uint8))
            w.write(DEPTH, msgtype, T0_NS, msg)
        with pytest.raises(RecordingError) as exc:
            list(open_recording(path, depth_topic=DEPTH, intrinsics=intr))
        text = str(exc.value)
        assert str(path) in text and DEPTH in text
        if name == "bayer":
            assert "depth encoding 'bayer_rggb8' is not supported; thor reads 16UC1, mono16, 32FC1" in text
        else:
            assert "compressedDepth codec 'rvl'" in text and "format=png" in text


def test_no_camera_info_needs_intrinsics(scenes: Scenes, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write_recording(tmp_path / "rec", scenes.frames[:1], kind="mcap", info=False)
    with pytest.raises(RecordingError, match="no CameraInfo messages on the recording.*pass --intrinsics"):
        open_recording(path, depth_topic=DEPTH)
    f = next(iter(open_recording(path, depth_topic=DEPTH, intrinsics=scenes.frames[0].intrinsics)))
    assert f.intrinsics == scenes.frames[0].intrinsics
    wrong = scenes.frames[0].intrinsics.scaled(0.5)
    with pytest.raises(RecordingError, match="depth image is 320x240 but the intrinsics are for 160x120"):
        list(open_recording(path, depth_topic=DEPTH, intrinsics=wrong))


def test_usage_errors(
    one_bag: Path, small_library: Library, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    lib = small_library.path
    for args, message in (
        (["--bag", one_bag], "--bag needs --depth-topic"),
        ([*_bag_args(one_bag), "--out", tmp_path / "r.bag"], "expected a .mcap file name"),
        ([*_bag_args(one_bag), "--depth", tmp_path / "d.png"], "--bag reads the frames of a recording"),
        (["--depth-topic", DEPTH], "--depth-topic apply to a recording: add --bag REC"),
    ):
        code, _, err = _cli(capsys, "recognize", lib, *args)
        assert code == 2 and message in err, err
    code, _, err = _cli(capsys, "evaluate", lib, *_bag_args(one_bag), "-o", tmp_path / "r")
    assert code == 2 and "--bag needs --labels-topic (instance masks) and --classes" in err
    (tmp_path / "file.txt").write_text("")
    code, out, err = _cli(capsys, "recognize", lib, *_bag_args(one_bag, "--out", tmp_path / "file.txt" / "r.mcap"))
    assert code == 1 and out == "" and "--out file" in err and "file.txt is not a folder" in err
    folder = tmp_path / "plain"
    folder.mkdir()
    with pytest.raises(RecordingError, match="a folder without metadata.yaml is not a ROS 2 bag"):
        open_recording(folder, depth_topic=DEPTH)


def test_the_cli_tolerance_default_is_the_readers() -> None:
    from thor.cli.recording import TOLERANCE_MS
    from thor.datasets.rosbag import DEFAULT_TOLERANCE_MS

    assert TOLERANCE_MS == DEFAULT_TOLERANCE_MS


def test_a_missing_extra_is_named(monkeypatch: pytest.MonkeyPatch, one_bag: Path) -> None:
    from thor.errors import MissingExtraError

    monkeypatch.setitem(sys.modules, "rosbags", None)  # import rosbags now fails as if not installed
    with pytest.raises(MissingExtraError, match=r"install the 'ros' extra: pip install 'thor-tops\[ros\]'"):
        open_recording(one_bag, depth_topic=DEPTH)


BLOCKER = """
import importlib.abc, sys

class _Blocked(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {name!r} (blocked by the test)", name=name)
        return None

sys.meta_path.insert(0, _Blocked())
from thor.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.parametrize(
    ("blocked", "option", "extra"), [("rosbags", [], "ros"), ("rerun", ["--rerun", "v.rrd"], "rerun")]
)
def test_the_cli_names_a_missing_extra(
    one_bag: Path, small_library: Library, tmp_path: Path, blocked: str, option: list[str], extra: str
) -> None:
    code = f"BLOCKED = {{{blocked!r}}}\n" + BLOCKER
    args = ["recognize", str(small_library.path), "--bag", str(one_bag), "--depth-topic", DEPTH, *option]
    r = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert r.returncode == 1 and r.stdout == "", r.stderr
    assert f"install the {extra!r} extra: pip install 'thor-tops[{extra}]'" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "v.rrd").exists()


def test_outputs_never_land_on_the_inputs(
    scenes: Scenes, small_library: Library, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import hashlib

    rec = write_recording(tmp_path / "rec", scenes.frames[:1], kind="mcap")  # a ROS 2 bag folder
    (bare,) = rec.glob("*.mcap")

    def digest() -> list[tuple[str, str]]:
        return [(p.name, hashlib.sha256(p.read_bytes()).hexdigest()) for p in sorted(rec.iterdir())]

    before = digest()
    lib = small_library.path
    for extra, phrase in (
        (["--out", bare], "input"),  # a file of the recording
        (["--out", rec / "results.mcap"], "input"),  # inside the recording's folder
        (["--out", lib / "r.mcap"], "library"),
        (["--rerun", lib / "r.rrd"], "library"),
    ):
        code, out, err = _cli(capsys, "recognize", lib, *_bag_args(rec, *extra))
        assert code == 1 and out == "" and len(err.strip().splitlines()) == 1 and phrase in err, err
    assert digest() == before
    assert not (lib / "r.mcap").exists() and not (lib / "r.rrd").exists()


def test_outputs_are_not_left_half_written(one_bag: Path, small_library: Library, tmp_path: Path) -> None:
    from thor.outputs.mcap import ResultsWriter

    target = tmp_path / "r.mcap"
    with pytest.raises(RuntimeError, match="stop"), ResultsWriter(target) as w:
        assert w.frames == 0
        raise RuntimeError("stop")
    assert list(tmp_path.iterdir()) == []  # neither the file nor its temporary folder


# --------------------------------------------------------------------------- real frames
@pytest.mark.shared_data
def test_real_ycbv_frames_in_a_bag_are_recognized_as_the_folder(
    realscenes_dir: Path, small_library: Library, tmp_path: Path
) -> None:
    folder = open_dataset(realscenes_dir / "ycbv-demo")
    truth = list(folder)
    frames = [SourceFrame(f.depth, f.depth_unit, f.labels, f.color, f.intrinsics) for f in truth]
    bag = write_recording(tmp_path / "ycbv", frames, kind="mcap", encoding="compressedDepth-16UC1")
    ds = _open(bag, depth_unit=truth[0].depth_unit, background_ids=truth[0].background_ids)

    def answers(items: Iterator[Any]) -> list[Any]:
        with Recognizer(small_library, RecognizerParams(max_workers=2)) as rec:
            out = []
            for f in items:
                fp = FrameParams(depth_unit=f.depth_unit, background_ids=f.background_ids)
                out.append(_answers(rec.recognize_frame(f.depth, f.labels, f.intrinsics, f.color, frame_params=fp)))
            return out

    got = answers(iter(ds))
    assert len(got) == 5 and got == answers(iter(truth))
