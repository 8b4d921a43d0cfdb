"""Test-time recognition: flip, slice-count choice, model sets, open set, failures."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from _library import CLASSES, box_view
from thor.errors import FrameError, InvalidParameterError, LibraryChangedError
from thor.groups import GROUPS
from thor.library import Library
from thor.normalize import NormalizedView
from thor.recognize import Recognizer, RecognizerParams, occluded_end_is_low
from thor.synthetic.procedural import make_object
from thor.synthetic.scene_format import read_frame
from thor.synthetic.scenes import SceneParams, generate_scenes


@pytest.fixture(scope="module")
def library(small_library: Library) -> Library:
    return small_library


def test_occluded_end_detection() -> None:
    assert occluded_end_is_low(box_view(boundary_at="low"))
    assert not occluded_end_is_low(box_view(boundary_at="high"))
    assert not occluded_end_is_low(box_view())


def test_flip_and_slice_count_choice(library: Library) -> None:
    rec = Recognizer(library, RecognizerParams(max_workers=1))
    low = rec.recognize_view(box_view(boundary_at="low"))
    assert low.occluded and low.flipped
    high = rec.recognize_view(box_view(boundary_at="high"))
    assert high.occluded and not high.flipped
    # Occluded: the models of the cloud's own slice count; unoccluded: Ns with padding.
    assert high.n_slices is not None and high.n_slices <= library.n_slices_
    free = rec.recognize_view(box_view())
    assert not free.occluded and not free.flipped and free.n_slices == library.n_slices_
    short = rec.recognize_view(box_view(boundary_at="high", size=(0.1, 0.08, 0.02)))
    assert short.n_slices is not None and short.n_slices < library.n_slices_


def test_heuristics_switch_and_result_fields(library: Library) -> None:
    rec = Recognizer(library, RecognizerParams(max_workers=1))
    view = box_view()
    with_h = rec.recognize_view(view)
    without = rec.recognize_view(view, use_heuristics=False)
    assert without.groups == list(GROUPS)
    assert set(with_h.groups) <= set(GROUPS) and 1 <= len(with_h.groups) <= 2
    assert with_h.status == "ok" and with_h.label in CLASSES
    assert with_h.top_k[0] == (with_h.label, with_h.probability)
    assert [p for _, p in with_h.top_k] == sorted((p for _, p in with_h.top_k), reverse=True)
    assert set(with_h.predictions) == set(with_h.groups)
    assert {"descriptor", "faces", "classify"} <= set(with_h.timings_ms)


def test_product_decision_combines_the_selected_groups(library: Library) -> None:
    view = box_view()
    plain = Recognizer(library, RecognizerParams(max_workers=1, use_heuristics=False))
    prod = Recognizer(library, RecognizerParams(max_workers=1, use_heuristics=False, decision="product"))
    a, b = plain.recognize_view(view), prod.recognize_view(view)
    assert b.status == "ok" and b.label in CLASSES and 0 < b.probability <= 1
    assert sum(p for _, p in b.top_k) <= 1 + 1e-9 and b.top_k[0] == (b.label, b.probability)
    assert set(b.groups) == set(GROUPS) and b.predictions == a.predictions  # same models, another rule
    if len({lbl for lbl, _ in a.predictions.values()}) == 1:  # unanimous groups: both rules agree
        assert a.label == b.label


def test_open_set_rejection(library: Library) -> None:
    strict = Recognizer(library, RecognizerParams(reject_below=0.999999, max_workers=1))
    r = strict.recognize_view(box_view(size=(0.3, 0.3, 0.3)))
    assert r.status == "unknown" and r.label is None and r.top_k
    assert Recognizer(library, RecognizerParams(max_workers=1)).recognize_view(box_view()).status == "ok"
    with pytest.raises(InvalidParameterError, match="reject_below"):
        RecognizerParams(reject_below=1.5)


def test_size_check_excludes_classes_no_training_view_fits(library: Library) -> None:
    ext = library.view_extents_
    assert ext is not None and ext.extents.shape[1] == 3 and set(ext.owner.tolist()) == set(range(len(CLASSES)))
    assert (np.diff(ext.extents, axis=1) <= 0).all()  # largest first
    on = Recognizer(library, RecognizerParams(max_workers=1, use_heuristics=False))
    off = Recognizer(library, RecognizerParams(max_workers=1, use_heuristics=False, size_check=False))
    smallest = int(np.argmin(ext.extents[:, 0]))
    tiny = box_view(size=tuple(float(v) * library.params_.sigma_s for v in ext.extents[smallest]))
    fits = ext.plausible(tiny.extents / library.params_.sigma_s, False, 0.15, 0.005)
    assert fits[ext.owner[smallest]]
    r = on.recognize_view(tiny)
    assert r.size_excluded == len(CLASSES) - int(fits.sum()) and fits[library.classes_.index(r.label)]
    assert off.recognize_view(tiny).size_excluded is None
    # a view larger than every object: no class fits, so none is excluded and the answer is the unchecked one
    giant = box_view(size=(0.5, 0.45, 0.4))  # 20 x 18 x 16 cm
    assert not ext.plausible(giant.extents / library.params_.sigma_s, False, 0.15, 0.005).any()
    g_on, g_off = on.recognize_view(giant), off.recognize_view(giant)
    assert g_on.size_excluded is None and (g_on.label, g_on.probability) == (g_off.label, g_off.probability)


def test_view_extents_plausibility_rules() -> None:
    from thor.library.load import ViewExtents

    ve = ViewExtents(np.array([[0.20, 0.10, 0.05], [0.10, 0.08, 0.02]]), np.array([0, 1]), 3)
    # exactly a training view: plausible for its class only; class 2 has no view at all
    np.testing.assert_array_equal(ve.plausible(np.array([0.05, 0.2, 0.1]), False, 0.0, 0.0), [True, False, False])
    # longer than the diagonal of every view of a class is implausible even when occluded
    np.testing.assert_array_equal(ve.plausible(np.array([0.15, 0.09, 0.03]), True, 0.0, 0.0), [True, False, False])
    # but a part may have a longer box than the whole view, up to its diagonal
    np.testing.assert_array_equal(ve.plausible(np.array([0.125, 0.01, 0.01]), True, 0.0, 0.0), [True, True, False])
    # smaller than a view: plausible only when occluded (a part of the object)
    np.testing.assert_array_equal(ve.plausible(np.array([0.06, 0.05, 0.01]), True, 0.0, 0.0), [True, True, False])
    np.testing.assert_array_equal(ve.plausible(np.array([0.06, 0.05, 0.01]), False, 0.0, 0.0), [False, False, False])
    # 10 % + 1 cm of slack admits a view 5 % larger than a training view, of that class only
    np.testing.assert_array_equal(ve.plausible(np.array([0.21, 0.1, 0.05]), False, 0.1, 0.01), [True, False, False])


@settings(max_examples=60, deadline=None)
@given(
    views=arrays(np.float64, (6, 3), elements=st.floats(0.005, 0.5)),
    obs=arrays(np.float64, 3, elements=st.floats(0.001, 0.6)),
    tol=st.floats(0.0, 0.5),
    margin=st.floats(0.0, 0.02),
    shrink=st.floats(0.0, 1.0),
)
def test_view_extents_plausibility_properties(views, obs, tol, margin, shrink) -> None:  # type: ignore[no-untyped-def]
    from thor.library.load import ViewExtents

    v = -np.sort(-views, axis=1)
    ve = ViewExtents(v, np.array([0, 0, 1, 1, 2, 2]), 3)
    free, occ = ve.plausible(obs, False, tol, margin), ve.plausible(obs, True, tol, margin)
    assert (occ | ~free).all()  # occlusion only ever admits more classes
    assert (ve.plausible(obs, True, tol + 0.1, margin + 0.01) | ~occ).all()  # more slack admits more
    assert ve.plausible(v[3], False, 0.0, 0.0)[1]  # every training view fits its own class
    assert ve.plausible(v[3] * shrink, True, 0.0, 0.0)[1]  # and so does any part of it, when occluded
    assert (ve.plausible(obs[::-1], True, tol, margin) == occ).all()  # the axis order does not matter


def test_frame_recognition_reports_every_instance(library: Library, tmp_path: Path) -> None:
    meshes = {n: make_object(n) for n in CLASSES}
    (path,) = generate_scenes(
        meshes, tmp_path, n=1, seed=3, params=SceneParams(n_objects=(3, 3), cameras=SceneParams().cameras[:1])
    )
    frame = read_frame(path)
    labels = frame.labels.copy()
    # A tiny extra instance (2 pixels) must come back as a failure with its reason.
    labels[0, :2] = 99
    depth = frame.depth.copy()
    depth[0, :2] = 800
    result = Recognizer(library, RecognizerParams(max_workers=1)).recognize_frame(depth, labels, frame.intrinsics)
    ids = [r.instance_id for r in result.instances]
    assert ids == sorted(set(np.unique(labels)) - {0})
    failed = {r.instance_id: r for r in result.instances if r.status == "failed"}
    assert 99 in failed and failed[99].reason and failed[99].stage
    ok = [r for r in result.instances if r.status == "ok"]
    assert ok and all(r.label in CLASSES for r in ok)
    doc = json.loads(result.to_json())
    assert len(doc["instances"]) == len(ids) and doc["total_ms"] > 0
    with pytest.raises(FrameError):
        Recognizer(library).recognize_frame(depth[:-1], labels, frame.intrinsics)


def test_scale_mismatch_is_refused(library: Library) -> None:
    from thor.preprocess import PreprocessParams

    other = PreprocessParams(voxel_size=0.003, outlier_radius=None, outlier_min_neighbours=1, sigma_s=1.0)
    rec = Recognizer(library, RecognizerParams(preprocess=other))
    with pytest.raises(InvalidParameterError, match="sigma_s"):
        rec.recognize_frame(np.zeros((4, 4), np.uint16), np.zeros((4, 4), np.uint8), library_intrinsics())


def library_intrinsics():  # a small valid camera for the refusal test
    from thor.camera import CameraIntrinsics

    return CameraIntrinsics(fx=10.0, fy=10.0, cx=2.0, cy=2.0, width=4, height=4)


@pytest.fixture(scope="module")
def scene_frame(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    meshes = {n: make_object(n) for n in CLASSES}
    out = tmp_path_factory.mktemp("recscene")
    (path,) = generate_scenes(
        meshes, out, n=1, seed=4, params=SceneParams(n_objects=(3, 3), cameras=SceneParams().cameras[:1])
    )
    return read_frame(path)


def _answers(result):  # type: ignore[no-untyped-def]
    return [(r.instance_id, r.status, r.label, r.probability, r.groups, r.n_slices) for r in result.instances]


@pytest.mark.parametrize("executor", ["process", "thread"])
def test_parallel_executors_give_the_serial_answers(library: Library, scene_frame, executor: str) -> None:  # type: ignore[no-untyped-def]
    f = scene_frame
    serial = Recognizer(library, RecognizerParams(max_workers=1)).recognize_frame(f.depth, f.labels, f.intrinsics)
    with Recognizer(library, RecognizerParams(max_workers=2, executor=executor)) as rec:  # type: ignore[arg-type]
        first = rec.recognize_frame(f.depth, f.labels, f.intrinsics)
        second = rec.recognize_frame(f.depth, f.labels, f.intrinsics)  # the same pool serves again
    assert len(serial.instances) == 3
    assert _answers(first) == _answers(serial) == _answers(second)


def test_the_worker_start_up_is_reported_once_and_not_in_the_first_frame(library: Library, scene_frame) -> None:  # type: ignore[no-untyped-def]
    f = scene_frame
    with Recognizer(library, RecognizerParams(max_workers=2)) as rec:
        assert rec.startup_ms_ is None
        t = time.perf_counter()
        first = rec.recognize_frame(f.depth, f.labels, f.intrinsics)
        wall_ms = (time.perf_counter() - t) * 1e3
        assert rec.startup_ms_ is not None and rec.startup_ms_ > 0
        # both clocks lie inside the call, one after the other: the frame's excludes the start-up
        assert first.total_ms + rec.startup_ms_ <= wall_ms
        startup = rec.startup_ms_
        rec.recognize_frame(f.depth, f.labels, f.intrinsics)
        assert rec.startup_ms_ == startup  # the running pool is not started again


def test_requested_ids_absent_from_the_labels_are_a_frame_error(library: Library, scene_frame) -> None:  # type: ignore[no-untyped-def]
    f = scene_frame
    rec = Recognizer(library)
    present = sorted(set(np.unique(f.labels).tolist()) - {0})
    assert [
        r.instance_id for r in rec.recognize_frame(f.depth, f.labels, f.intrinsics, instance_ids=present[:1]).instances
    ] == present[:1]
    with pytest.raises(FrameError, match=r"instance ids \[77\] do not occur in the label map"):
        rec.recognize_frame(f.depth, f.labels, f.intrinsics, instance_ids=[present[0], 77])


def test_a_library_broken_after_loading_starts_no_worker(library: Library, scene_frame, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    import shutil

    copy = tmp_path / "lib"
    shutil.copytree(library.path, copy)
    moved = Library.load(copy)
    (copy / "manifest.json").write_text("{}")  # the workers would load a broken library
    f = scene_frame
    # The recognizer checks the folder against the library it loaded before a pool starts
    # (issue 27: one server, one library), so no worker ever loads the broken one.
    with Recognizer(moved, RecognizerParams(max_workers=2)) as rec:
        with pytest.raises(LibraryChangedError, match="can no longer be read.*load the library again"):
            rec.recognize_frame(f.depth, f.labels, f.intrinsics)


def test_recognizer_params_are_validated() -> None:
    for kwargs in (
        {"executor": "fork"},
        {"blas_threads": 0},
        {"max_workers": 0},
        {"top_k": 0},
        {"reject_below": 1.5},
        {"decision": "vote"},
        {"size_check": 1},
        {"use_heuristics": "yes"},
        {"size_tolerance": 1.0},
        {"size_tolerance": -0.1},
        {"size_margin_m": float("nan")},
    ):
        with pytest.raises(InvalidParameterError):
            RecognizerParams(**kwargs)  # type: ignore[arg-type]


def _visible_box(ext: tuple[float, float, float], h: float = 0.01) -> NormalizedView:
    """The three faces of the box [0, ext] (scaled units) seen by a camera below and
    off the -x, -y corner, as a normalized view (no occlusion)."""
    e = np.asarray(ext)
    cam = 0.5 * e + 3.0 * np.array([-0.2, -0.15, -1.0])
    parts = []
    for a in range(3):
        u, v = [k for k in range(3) if k != a]
        gu, gv = np.meshgrid(
            np.linspace(0, e[u], int(round(e[u] / h)) + 1), np.linspace(0, e[v], int(round(e[v] / h)) + 1)
        )
        q = np.zeros((gu.size, 3))
        q[:, u], q[:, v] = gu.ravel(), gv.ravel()
        parts.append(q)  # the face at coordinate 0 of axis a: the one facing this camera
    pts = np.unique(np.concatenate(parts), axis=0)
    d = 0.5 * e - cam
    return NormalizedView(
        points=pts,
        transform=np.eye(4),
        camera_position=cam,
        camera_direction=d / np.linalg.norm(d),
        extents=pts.max(axis=0),
        boundary=np.zeros(pts.shape[0], dtype=bool),
    )


@pytest.mark.parametrize(
    ("ext", "rank", "expected"),
    [
        ((0.5, 0.4, 0.1), "max", ("front", "side")),  # primary (-z, 0.5 x 0.4) the largest face
        ((0.2, 0.1, 0.5), "min", ("side", "top")),  # primary the smallest
        ((0.3, 0.3, 0.3), "all", ("front",)),  # all faces similar
        ((0.5, 0.1, 0.3), "mid", None),  # primary in the middle: the curvature flow decides
    ],
)
def test_each_model_set_rule_on_constructed_boxes(library: Library, ext, rank, expected) -> None:  # type: ignore[no-untyped-def]
    from thor.curvature import surface_flows
    from thor.faces import analyze_faces, model_sets

    view = _visible_box(ext)
    analysis = analyze_faces(view)
    assert analysis.primary_axis == 2
    assert ("all" if analysis.relation.all_similar else analysis.relation.primary_rank) == rank
    if expected is None:
        expected = model_sets(analysis.relation, surface_flows(view, analysis))
    rec = Recognizer(library)
    r = rec.recognize_view(view)
    assert r.status == "ok" and tuple(r.groups) == expected
    assert set(r.predictions) == set(expected)
    assert tuple(rec.recognize_view(view, use_heuristics=False).groups) == GROUPS
