"""thor.segment (instance segmentation from depth alone), its quality metrics, ``thor segment``,
``thor recognize`` without ``--labels`` and ``thor evaluate --segment``.

Most tests use analytic tabletop frames: a table plane and axis-aligned boxes ray-cast exactly
in NumPy (no renderer), so the ground-truth masks are exact and a test frame costs ~10 ms.
The end-to-end tests use the procedural objects (:mod:`thor.synthetic.procedural`) through
``thor scenes``' generator and a small library.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

from thor.camera import CameraIntrinsics
from thor.cli import main
from thor.errors import FrameError, InvalidParameterError, SegmentationError
from thor.evaluation.segmentation import (
    boundary_f,
    match_segments,
    score_segmentation,
    summarize_segmentation,
)
from thor.frames import FrameParams, occlusion_boundary
from thor.segment import Plane, SegmentParams, segment_depth

CAM = CameraIntrinsics(fx=320.0, fy=320.0, cx=159.5, cy=119.5, width=320, height=240)


# --------------------------------------------------------------------------- analytic frames
@dataclass(frozen=True)
class Box:
    """An axis-aligned box on the table (world frame: metres, z up, table top z = 0)."""

    centre: tuple[float, float]
    size: tuple[float, float, float]


def _camera(height: float, pitch_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """World->camera rotation and the camera's world position: at (0, -d, height) looking at the origin."""
    pitch = math.radians(pitch_deg)
    d = height / math.tan(pitch)
    pos = np.array([0.0, -d, height])
    fwd = -pos / np.linalg.norm(pos)
    right = np.array([1.0, 0.0, 0.0])
    down = np.cross(fwd, right)
    return np.stack([right, down, fwd]), pos  # rows: camera x (right), y (down), z (forward)


def render(
    boxes: list[Box], height: float = 0.6, pitch_deg: float = 50.0, cam: CameraIntrinsics = CAM
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Depth (uint16 mm), labels (0 table/none, 1..K boxes) and the table plane's true
    camera-frame coefficients, by exact ray casting."""
    rot, pos = _camera(height, pitch_deg)
    u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    rays_c = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u, dtype=float)], axis=-1)
    rays_w = rays_c @ rot  # camera -> world directions (z_cam = 1 per unit ray)
    best_t = np.full(u.shape, np.inf)
    labels = np.zeros(u.shape, dtype=np.uint16)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_table = -pos[2] / rays_w[..., 2]
        hit = rays_w[..., 2] < 0
        x, y = pos[0] + t_table * rays_w[..., 0], pos[1] + t_table * rays_w[..., 1]
        hit &= (np.abs(x) < 0.8) & (np.abs(y) < 0.8)
        best_t = np.where(hit, t_table, best_t)
        for k, b in enumerate(boxes, start=1):
            lo = np.array([b.centre[0] - b.size[0] / 2, b.centre[1] - b.size[1] / 2, 0.0])
            hi = np.array([b.centre[0] + b.size[0] / 2, b.centre[1] + b.size[1] / 2, b.size[2]])
            t1 = (lo - pos) / rays_w
            t2 = (hi - pos) / rays_w
            tmin = np.nanmax(np.minimum(t1, t2), axis=-1)
            tmax = np.nanmin(np.maximum(t1, t2), axis=-1)
            inside = (tmax >= tmin) & (tmin > 0) & (tmin < best_t)
            best_t = np.where(inside, tmin, best_t)
            labels[inside] = k
    depth = np.where(np.isfinite(best_t), np.round(best_t * 1000.0), 0).astype(np.uint16)  # z_cam = t
    up_cam = rot @ np.array([0.0, 0.0, 1.0])  # the table normal in the camera frame
    return depth, labels, np.array([*up_cam, height])  # the camera is `height` above the table


THREE = [
    Box((-0.15, 0.0), (0.08, 0.08, 0.12)),
    Box((0.0, 0.05), (0.06, 0.1, 0.08)),
    Box((0.16, -0.02), (0.1, 0.06, 0.15)),
]


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.count_nonzero(a & b)) / max(int(np.count_nonzero(a | b)), 1)


# --------------------------------------------------------------------------- segmentation
def test_separated_boxes_are_found_with_the_table_plane() -> None:
    depth, truth, plane = render(THREE)
    seg = segment_depth(depth, CAM)
    assert seg.n_instances == 3
    matches, best = match_segments(seg.labels, truth)
    assert sorted(matches) == [1, 2, 3] and min(best.values()) > 0.85
    assert float(np.dot(seg.plane.normal, plane[:3])) > 0.999  # the true table normal, oriented to the camera
    assert seg.plane.offset == pytest.approx(0.6, abs=0.005)  # the camera is 0.6 m above the table
    assert set(np.unique(seg.labels)) == {0, 1, 2, 3}
    assert seg.labels.dtype == np.int32 and seg.labels.shape == depth.shape


def test_a_given_plane_gives_the_fitted_planes_result() -> None:
    depth, _, _ = render(THREE)
    fitted = segment_depth(depth, CAM)
    given_plane = Plane.from_coefficients([*fitted.plane.normal, fitted.plane.offset])
    again = segment_depth(depth, CAM, plane=given_plane)
    np.testing.assert_array_equal(fitted.labels, again.labels)
    flipped = Plane.from_coefficients([-c for c in fitted.plane.coefficients()])  # oriented to the camera
    assert flipped.normal == pytest.approx(fitted.plane.normal) and flipped.offset == pytest.approx(fitted.plane.offset)


def test_an_occluded_box_is_its_own_segment_and_flagged_occluded() -> None:
    # A tall box in front of (nearer the camera than) a wide one: a depth jump separates them.
    boxes = [Box((0.0, 0.1), (0.2, 0.06, 0.1)), Box((0.0, -0.05), (0.06, 0.06, 0.2))]
    depth, truth, _ = render(boxes)
    seg = segment_depth(depth, CAM)
    matches, best = match_segments(seg.labels, truth)
    assert sorted(matches) == [1, 2], best
    far, near = matches[1], matches[2]
    flags = occlusion_boundary(seg.labels, depth, FrameParams())
    assert flags[seg.labels == far].any()  # the far box touches its occluder: flagged as thor.frames flags it
    interior = seg.labels == near
    assert not flags[interior & (truth == 2)][5:-5].all()


def test_touching_boxes_are_split_at_the_concave_crease_unless_their_faces_are_coplanar() -> None:
    # A low box touching the front of a tall one: one continuous surface with a concave crease,
    # and the tall box's base is hidden (it is occluded, so it is not dropped as floating).
    boxes = [Box((0.0, -0.04), (0.1, 0.08, 0.06)), Box((0.0, 0.04), (0.08, 0.08, 0.16))]
    depth, truth, _ = render(boxes, pitch_deg=50.0)
    seg = segment_depth(depth, CAM)
    matches, best = match_segments(seg.labels, truth)
    assert sorted(matches) == [1, 2] and min(best.values()) > 0.9
    assert seg.dropped["floating"] == 0
    without = segment_depth(depth, CAM, SegmentParams(crease_m=0.0))
    assert score_segmentation("f", without.labels, truth).under == 1
    # Side by side with their front faces in one plane: one flat surface to depth alone (the documented limit).
    boxes = [Box((-0.04, 0.0), (0.08, 0.08, 0.08)), Box((0.04, 0.0), (0.08, 0.08, 0.16))]
    depth, truth, _ = render(boxes, pitch_deg=70.0)
    seg = segment_depth(depth, CAM)
    assert seg.n_instances == 1 and score_segmentation("f", seg.labels, truth).under == 1


def test_a_box_split_by_an_occluder_is_merged_and_reported() -> None:
    # A long low box behind a narrow tall one: its two visible ends are one object.
    boxes = [Box((0.0, 0.08), (0.34, 0.06, 0.08)), Box((0.0, -0.06), (0.05, 0.05, 0.22))]
    depth, truth, _ = render(boxes, pitch_deg=35.0)
    split = segment_depth(depth, CAM)  # merging is off by default
    assert split.n_instances == 3 and split.merges == []
    on = SegmentParams(merge=True)
    seg = segment_depth(depth, CAM, on)
    assert seg.n_instances == 2
    (m,) = seg.merges
    assert len(m.parts) == 2
    matches, best = match_segments(seg.labels, truth)
    assert matches.get(1) == m.into and best[1] > 0.9
    refused = segment_depth(depth, CAM, on, accept_merge=lambda labels, a, b: False)
    np.testing.assert_array_equal(refused.labels, split.labels)
    seen: list[tuple[tuple[int, ...], int, int]] = []

    def accept(labels: np.ndarray, a: int, b: int) -> bool:
        seen.append((labels.shape, a, b))
        return bool((labels == a).any() and (labels == b).any())

    accepted = segment_depth(depth, CAM, on, accept_merge=accept)
    assert [s[0] for s in seen] == [depth.shape]  # the check sees the whole frame, both parts in it
    np.testing.assert_array_equal(accepted.labels, seg.labels)


def test_size_limits_and_the_height_band_drop_segments() -> None:
    depth, _, _ = render(THREE)
    sizes = np.bincount(segment_depth(depth, CAM).labels.reshape(-1))[1:]
    small = segment_depth(depth, CAM, SegmentParams(min_pixels=int(sizes.min()) + 1))
    assert small.n_instances == 2 and small.dropped["small"] >= 1
    big = segment_depth(depth, CAM, SegmentParams(max_pixels=int(sizes.max()) - 1))
    assert big.n_instances == 2 and big.dropped["large"] == 1
    low = segment_depth(depth, CAM, SegmentParams(max_height_m=0.05, max_base_height_m=None))
    assert low.n_instances == 3  # the band cuts every box at 5 cm; their bases remain
    high = segment_depth(depth, CAM, SegmentParams(min_height_m=0.13))
    assert high.n_instances == 0 or high.dropped["floating"] >= 1  # only the tallest top: it does not rest on the table


def test_nothing_on_the_table_gives_an_empty_label_image() -> None:
    depth, _, _ = render([])
    seg = segment_depth(depth, CAM)
    assert seg.n_instances == 0 and not seg.labels.any()


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    xs=st.lists(st.floats(-0.25, 0.25), min_size=1, max_size=4),
    seed=st.integers(0, 2**31),
    min_pixels=st.integers(1, 400),
)
def test_labels_are_consecutive_sized_and_on_valid_depth(xs: list[float], seed: int, min_pixels: int) -> None:
    boxes = [Box((x, 0.05 * (k % 2)), (0.05, 0.05, 0.05 + 0.03 * k)) for k, x in enumerate(xs)]
    depth, _, _ = render(boxes)
    params = SegmentParams(random_state=seed, min_pixels=min_pixels)
    seg = segment_depth(depth, CAM, params)
    ids = np.unique(seg.labels)
    assert list(ids[ids > 0]) == list(range(1, seg.n_instances + 1))
    sizes = np.bincount(seg.labels.reshape(-1))[1:]
    assert (sizes >= min_pixels).all()
    assert not seg.labels[depth == 0].any()  # never a pixel without depth
    again = segment_depth(depth, CAM, params)
    np.testing.assert_array_equal(seg.labels, again.labels)  # deterministic given random_state


def test_float_depth_in_metres_equals_the_uint16_millimetres() -> None:
    depth, _, _ = render(THREE)
    a = segment_depth(depth, CAM)
    b = segment_depth(depth.astype(np.float64) / 1000.0, CAM, SegmentParams(depth_unit=1.0))
    np.testing.assert_array_equal(a.labels, b.labels)


# --------------------------------------------------------------------------- bad inputs
@pytest.mark.parametrize(
    "field",
    [
        {"depth_unit": 0},
        {"depth_range": (2.0, 1.0)},
        {"plane_stride": 0},
        {"plane_points": 5},
        {"plane_iterations": 0},
        {"plane_threshold_m": 0.0},
        {"plane_min_inliers": 1.5},
        {"up": (0.0, 0.0, 0.0)},
        {"up": (1.0, float("nan"), 0.0)},
        {"max_tilt_deg": 120.0},
        {"random_state": -1},
        {"min_height_m": -0.01},
        {"max_height_m": 0.005},
        {"jump_m": 0.0, "jump_rel": 0.0},
        {"jump_rel": "0.02"},
        {"crease_m": -1.0},
        {"crease_px": 0},
        {"max_base_height_m": float("inf")},
        {"on_support": 2.0},
        {"min_pixels": 0},
        {"max_pixels": 10, "min_pixels": 20},
        {"merge": 1},
        {"merge_height_m": -0.1},
        {"merge_gap_m": 5.0},
    ],
)
def test_bad_parameters_are_refused_naming_the_field(field: dict[str, Any]) -> None:
    with pytest.raises(InvalidParameterError, match=r"SegmentParams|depth_unit|depth_range"):
        SegmentParams(**field)


@pytest.mark.parametrize("coefficients", [[0, 0, 0, 1], [0, 1, 0], [0, 1, 0, 0], [0, 1, float("inf"), 1], "abcd"])
def test_bad_plane_coefficients_are_refused(coefficients: Any) -> None:
    with pytest.raises(InvalidParameterError, match="plane"):
        Plane.from_coefficients(coefficients)


def test_frames_that_cannot_be_segmented_raise_typed_errors() -> None:
    depth, _, _ = render(THREE)
    with pytest.raises(SegmentationError, match="valid depth"):
        segment_depth(np.zeros_like(depth), CAM)
    with pytest.raises(SegmentationError, match="within 5"):  # no plane is near "forward"
        segment_depth(depth, CAM, SegmentParams(up=(0.0, 0.0, 1.0), max_tilt_deg=5.0, plane_iterations=5))
    noise = np.random.default_rng(0).integers(300, 2500, depth.shape).astype(np.uint16)
    with pytest.raises(SegmentationError, match="plane_min_inliers"):
        segment_depth(noise, CAM)
    with pytest.raises(FrameError, match="intrinsics"):
        segment_depth(depth[:-1], CAM)
    with pytest.raises(FrameError, match="2-D"):
        segment_depth(depth[None], CAM)
    with pytest.raises(FrameError, match="dtype"):
        segment_depth(depth.astype(str), CAM)
    assert issubclass(SegmentationError, FrameError)  # a recognizer's frame refusal, as for bad masks


def test_an_up_direction_keeps_only_planes_near_it() -> None:
    depth, _, plane = render(THREE)
    seg = segment_depth(depth, CAM, SegmentParams(up=tuple(plane[:3]), max_tilt_deg=10.0))
    assert seg.n_instances == 3


# --------------------------------------------------------------------------- metrics
def _blocks() -> np.ndarray:
    truth = np.zeros((40, 60), dtype=np.int32)
    truth[5:20, 5:20] = 1
    truth[5:20, 30:50] = 2
    truth[25:35, 10:40] = 3
    return truth


def test_perfect_segmentation_scores_one() -> None:
    truth = _blocks()
    s = score_segmentation("f", truth * 7, truth)  # ids need not agree
    assert (s.precision, s.recall, s.over, s.under, s.boundary_f) == (1.0, 1.0, 0, 0, 1.0)
    assert s.matches == {1: 7, 2: 14, 3: 21}


def test_split_merge_and_false_positive_are_counted() -> None:
    truth = _blocks()
    truth[25:35, 40:45] = 3  # instance 3: 350 px, instance 2: 300 px
    pred = np.zeros_like(truth)
    pred[5:20, 5:10] = 1  # instance 1 cut in three thirds (IoU 1/3 each): over-segmented, missed
    pred[5:20, 10:15] = 2
    pred[5:20, 15:20] = 5
    pred[5:20, 30:50] = 3
    pred[25:35, 10:45] = 3  # instances 2 and 3 in one segment: under-segmentation; 3 matches (IoU 0.54)
    pred[0:3, 55:60] = 4  # nothing there: a false positive
    s = score_segmentation("f", pred, truth)
    assert s.matches == {3: 3}
    assert (s.over, s.under, s.n_predicted, s.false_positives, s.misses) == (1, 1, 5, 4, 2)
    assert s.precision == pytest.approx(1 / 5) and s.recall == pytest.approx(1 / 3)
    summary = summarize_segmentation([s], {"f": {1: {"occlusion": "none"}, 3: {"occlusion": "low"}}})
    assert summary["over_segmented"] == 1 and summary["under_segmented"] == 1
    assert summary["recall_by"]["occlusion"] == {
        "low": {"matched": 1, "truth": 1, "recall": 1.0},
        "none": {"matched": 0, "truth": 1, "recall": 0.0},
    }


def test_a_tie_at_the_threshold_matches_one_to_one() -> None:
    truth = _blocks()
    pred = np.zeros_like(truth)
    pred[(truth == 2) | (truth == 3)] = 1  # 300 + 300 px: IoU exactly 0.5 with each
    matches, best = match_segments(pred, truth)
    assert best[2] == best[3] == 0.5 and matches == {2: 1}


def test_the_iou_threshold_is_inclusive() -> None:
    truth = np.zeros((10, 10), dtype=np.int32)
    truth[:, :4] = 1
    pred = np.zeros_like(truth)
    pred[:, :2] = 1  # IoU exactly 0.5
    matches, best = match_segments(pred, truth)
    assert best[1] == 0.5 and matches == {1: 1}
    pred[0, 0] = 0
    assert match_segments(pred, truth)[0] == {}


def test_background_ids_of_the_ground_truth_are_not_objects() -> None:
    truth = _blocks()
    truth[truth == 0] = 255
    s = score_segmentation("f", np.where(truth == 255, 0, truth), truth, background=(255,))
    assert s.n_truth == 3 and s.recall == 1.0


@settings(max_examples=30, deadline=None)
@given(perm=st.permutations([1, 2, 3, 4]), shift=st.integers(0, 6))
def test_scores_do_not_depend_on_the_predicted_ids(perm: list[int], shift: int) -> None:
    truth = _blocks()
    pred = np.roll(truth, shift, axis=1)
    relabelled = np.zeros_like(pred)
    for old, new in zip([1, 2, 3], perm[:3], strict=True):
        relabelled[pred == old] = new
    a, b = score_segmentation("f", pred, truth), score_segmentation("f", relabelled, truth)
    assert (a.matched, a.over, a.under, a.boundary_f) == (b.matched, b.over, b.under, b.boundary_f)
    assert 0.0 <= a.boundary_f <= 1.0


def test_boundary_f_tolerance_and_bad_inputs() -> None:
    truth = _blocks()
    shifted = np.roll(truth, 2, axis=0)
    assert boundary_f(shifted, truth, tolerance_px=0)[2] < 0.5
    assert boundary_f(shifted, truth, tolerance_px=2)[2] == 1.0
    with pytest.raises(InvalidParameterError, match="tolerance"):
        boundary_f(truth, truth, tolerance_px=-1)
    with pytest.raises(FrameError, match="equal"):
        score_segmentation("f", truth[:-1], truth)


# --------------------------------------------------------------------------- command line
@pytest.fixture()
def frame_files(tmp_path: Path) -> dict[str, Path]:
    depth, truth, _ = render(THREE)
    Image.fromarray(depth).save(tmp_path / "d.png")
    np.save(tmp_path / "truth.npy", truth)
    CAM.save(tmp_path / "cam.json")
    return {"depth": tmp_path / "d.png", "cam": tmp_path / "cam.json", "truth": tmp_path / "truth.npy"}


def test_thor_segment_writes_the_label_png_and_overlay(
    frame_files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, ov = tmp_path / "labels.png", tmp_path / "overlay.png"
    argv = ["segment", "--depth", str(frame_files["depth"]), "--intrinsics", str(frame_files["cam"]), "-o", str(out)]
    assert main([*argv, "--overlay", str(ov), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    labels = np.asarray(Image.open(out))
    assert labels.dtype == np.uint16 and doc["n_instances"] == 3 == int(labels.max())
    assert sorted(match_segments(labels, np.load(frame_files["truth"]))[0]) == [1, 2, 3]
    assert np.asarray(Image.open(ov)).shape == (240, 320, 3)
    assert set(doc) >= {"plane", "merges", "dropped", "timings_ms"}
    assert main([*argv, "--merge"]) == 0
    assert "3 instances written" in capsys.readouterr().out


def test_thor_segment_errors_are_one_line(
    frame_files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    base = ["segment", "--intrinsics", str(frame_files["cam"])]
    with pytest.raises(SystemExit) as exit_:
        main([*base, "--depth", str(tmp_path / "missing.png"), "-o", str(tmp_path / "l.png")])
    assert exit_.value.code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing.png: no such file" in err[0]
    with pytest.raises(SystemExit) as exit_:
        main([*base, "--depth", str(frame_files["depth"]), "-o", str(tmp_path / "l.jpg")])
    assert exit_.value.code == 2 and "16-bit PNG" in capsys.readouterr().err
    np.save(tmp_path / "zero.npy", np.zeros((240, 320), dtype=np.uint16))
    with pytest.raises(SystemExit) as exit_:
        main([*base, "--depth", str(tmp_path / "zero.npy"), "-o", str(tmp_path / "l.png")])
    err = capsys.readouterr().err.strip().splitlines()
    assert exit_.value.code == 1 and len(err) == 1 and "valid depth" in err[0]
    assert not (tmp_path / "l.png").exists()


# --------------------------------------------------------------------------- with a library
@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A 3-class procedural library and a 2-frame procedural scene folder."""
    from thor.library import LibraryConfig, build_library
    from thor.library.classifiers import ClassifierConfig
    from thor.library.config import TrainsetConfig
    from thor.synthetic.procedural import make_object
    from thor.synthetic.scenes import SceneParams, generate_scenes

    root = tmp_path_factory.mktemp("segment")
    meshes = {n: make_object(n) for n in ("cracker_box", "soup_can", "bottle")}
    config = LibraryConfig(
        trainset=TrainsetConfig(view_step_deg=45.0, polar_min_deg=30.0, polar_max_deg=150.0),
        classifier=ClassifierConfig(hidden_layers=(32,), max_epochs=20, patience=4),
        n_jobs=1,
    )
    build_library(meshes, root / "lib", config, progress=False)
    generate_scenes(meshes, root / "scenes", n=1, seed=5, params=SceneParams(n_objects=(3, 3)))
    return root / "lib", root / "scenes"


def test_recognize_depth_segments_then_recognizes(tiny: tuple[Path, Path]) -> None:
    from thor.datasets import open_dataset
    from thor.library import Library
    from thor.recognize import Recognizer

    lib = Library.load(tiny[0])
    frame = next(iter(open_dataset(tiny[1], "thor", classes=lib.classes_)))
    rec = Recognizer(lib)
    seg, result = rec.recognize_depth(frame.depth, frame.intrinsics, SegmentParams(depth_unit=frame.depth_unit))
    assert [r.instance_id for r in result.instances] == list(range(1, seg.n_instances + 1))
    assert seg.n_instances >= 2 and "segment" in result.timings_ms
    # the frame's total is the frame's: segmentation, extraction and the instances
    assert result.total_ms >= result.timings_ms["segment"] + result.timings_ms["extract"]
    matches, _ = match_segments(seg.labels, frame.labels, frame.background_ids)
    assert len(matches) >= 2


def test_thor_recognize_without_labels_and_evaluate_segment(
    tiny: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from thor.synthetic.scene_format import read_frame

    lib, scenes = tiny
    frame = read_frame(sorted(scenes.glob("*.json"))[0])
    np.save(tmp_path / "d.npy", frame.depth)
    frame.intrinsics.save(tmp_path / "cam.json")
    argv = ["recognize", str(lib), "--depth", str(tmp_path / "d.npy"), "--intrinsics", str(tmp_path / "cam.json")]
    assert main([*argv, "--overlay", str(tmp_path / "o.png")]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["segmentation"]["n_instances"] == len(doc["instances"]) >= 2
    assert (tmp_path / "o.png").is_file()
    assert main([*argv, "--depth", str(tmp_path / "d.npy")]) == 0  # two frames: one JSON line each
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2 and all("segmentation" in json.loads(line) for line in lines)

    pytest.importorskip("matplotlib")
    report = tmp_path / "report"
    assert main(["evaluate", str(lib), str(scenes), "--segment", "-o", str(report), "--workers", "1", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    seg = doc["segmentation"]
    assert seg["frames"] == 2 and seg["truth"] == 6 and 0 <= seg["precision"] <= 1
    assert {"over_segmented", "under_segmented", "boundary_f", "false_positives", "recall_by"} <= set(seg)
    rows = (report / "segmentation.csv").read_text().strip().splitlines()
    assert len(rows) == 3 and rows[0].startswith("frame_id,")
    instances = (report / "instances.csv").read_text().strip().splitlines()
    assert len(instances) == 1 + 6  # every ground-truth instance has a record, matched or not
    assert json.loads((report / "segmentation.json").read_text())["summary"]["truth"] == 6


def test_unmatched_truth_is_a_failed_record(tiny: tuple[Path, Path]) -> None:
    from thor.datasets import open_dataset
    from thor.evaluation.segmentation import evaluate_segmented_frame
    from thor.library import Library
    from thor.recognize import Recognizer

    lib = Library.load(tiny[0])
    frame = next(iter(open_dataset(tiny[1], "thor", classes=lib.classes_)))
    rec = Recognizer(lib)
    # Nothing passes the size limit: every instance is a miss, reported, not dropped.
    out = evaluate_segmented_frame(rec, frame, SegmentParams(min_pixels=10**7))
    assert len(out.records) == len(frame.instances)
    assert all(r.status == "failed" and "IoU" in (r.reason or "") for r in out.records)
    # A frame whose depth cannot be segmented: every instance fails with the reason.
    blank = replace(frame, depth=np.zeros_like(frame.depth))
    out = evaluate_segmented_frame(rec, blank)
    assert out.segmentation is None and all("SegmentationError" in (r.reason or "") for r in out.records)
