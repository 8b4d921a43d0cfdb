"""Library building: samples, determinism, resume, atomicity, loading, bad input."""

from __future__ import annotations

import hashlib
import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

import thor.library.tasks as build_tasks
from thor.errors import CacheMismatchError, InvalidParameterError, LibraryInputError, LibraryIntegrityError, MeshError
from thor.library import Library, LibraryConfig, build_library
from thor.library.build import stack_slices
from thor.library.classifiers import ClassifierConfig, make_classifier
from thor.library.config import PAPER_TRAINSET, TrainsetConfig
from thor.library.forward import compile_forward
from thor.library.trainset import object_samples
from thor.synthetic.procedural import make_object
from thor.synthetic.sensor import SensorNoise

# A small but real configuration: 20-degree views, a small MLP.
SMALL = LibraryConfig(
    trainset=TrainsetConfig(view_step_deg=20.0, polar_min_deg=20.0, polar_max_deg=160.0),
    classifier=ClassifierConfig(hidden_layers=(64,), max_epochs=60, patience=8),
    heldout_fraction=0.2,
    n_jobs=1,
)
CLASSES = ("cracker_box", "soup_can", "plate")


@pytest.fixture(scope="module")
def meshes() -> dict[str, trimesh.Trimesh]:
    return {n: make_object(n) for n in CLASSES}


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory, meshes: dict[str, trimesh.Trimesh]) -> tuple[Path, Path, object]:
    root = tmp_path_factory.mktemp("lib")
    report = build_library(meshes, root / "lib", SMALL, cache_dir=root / "cache", progress=False)
    return root, root / "lib", report


def test_stack_slices_pads_missing_slices() -> None:
    images = np.arange(2 * 3 * 2, dtype=np.float32).reshape(2, 3, 2) + 1
    n_slices = np.array([1, 3], dtype=np.int16)
    x = stack_slices(images, n_slices, 4, pad_value=-1.0)
    assert x.shape == (2, 8)
    np.testing.assert_array_equal(x[0], [1, 2, -1, -1, -1, -1, -1, -1])
    np.testing.assert_array_equal(x[1], [7, 8, 9, 10, 11, 12, -1, -1])
    np.testing.assert_array_equal(stack_slices(images, n_slices, 1, 0.0), [[1, 2], [7, 8]])


def test_library_builds_reloads_and_predicts_heldout_views(built: tuple[Path, Path, object]) -> None:
    _, path, report = built
    lib = Library.load(path)
    assert lib.classes_ == sorted(CLASSES)
    assert set(lib.models_) == {(g, n) for g in ("front", "side", "top") for n in range(1, lib.n_slices_ + 1)}
    m = lib.manifest["metrics"]
    assert set(m) == {f"{g}/{n}" for g in ("front", "side", "top") for n in range(1, lib.n_slices_ + 1)}
    full = [m[f"{g}/{lib.n_slices_}"]["heldout_accuracy"] for g in ("front", "side", "top")]
    assert min(full) > 0.85, full  # three very different shapes; chance is 1/3
    # Rule codes come from the data: every class has at least one, all non-negative ints.
    assert set(lib.rule_codes_) == set(CLASSES)
    assert all(codes and min(codes) >= 0 for codes in lib.rule_codes_.values())
    assert report.stage_seconds["total"] > 0 and report.peak_rss_mib > 0  # type: ignore[attr-defined]


def test_prediction_matches_the_stored_model(
    built: tuple[Path, Path, object], meshes: dict[str, trimesh.Trimesh]
) -> None:
    _, path, _ = built
    lib = Library.load(path)
    samples = object_samples(meshes["plate"], range(0, SMALL.trainset.n_views, 7), SMALL.trainset)
    x = stack_slices(samples.images, samples.n_slices, lib.n_slices_, lib.params_.pad_value)
    proba = lib.predict_proba("front", lib.n_slices_, x)
    assert proba.shape == (samples.n_samples, 3)
    np.testing.assert_allclose(proba.sum(axis=1), 1.0, atol=1e-6)
    assert np.mean(np.array(lib.classes_)[proba.argmax(axis=1)] == "plate") > 0.8


def test_compiled_forward_pass_equals_predict_proba_on_every_model(
    built: tuple[Path, Path, object], meshes: dict[str, trimesh.Trimesh]
) -> None:
    _, path, _ = built
    lib = Library.load(path)
    samples = object_samples(meshes["soup_can"], range(0, SMALL.trainset.n_views, 5), SMALL.trainset)
    rng = np.random.default_rng(0)
    for (group, n), model in sorted(lib.models_.items()):
        forward = compile_forward(model)
        assert forward is not None, (group, n)
        x = stack_slices(samples.images, samples.n_slices, n, lib.params_.pad_value).astype(np.float32)
        x = np.vstack([x, rng.random((4, x.shape[1]), dtype=np.float32)])  # off-distribution rows too
        np.testing.assert_allclose(forward.predict_proba(x), model.predict_proba(x), rtol=0, atol=1e-6)
        expected = np.zeros((x.shape[0], len(lib.classes_)))
        expected[:, model.classes_.astype(int)] = model.predict_proba(x)
        np.testing.assert_allclose(lib.predict_proba(group, n, x), expected, rtol=0, atol=1e-6)
    with pytest.raises(InvalidParameterError, match="NaN/inf"):
        lib.predict_proba("front", 1, np.full((1, lib.params_.pi_size), np.nan))


def test_compiled_forward_pass_of_two_class_and_other_pipelines() -> None:
    rng = np.random.default_rng(1)
    x = rng.random((60, 12), dtype=np.float32)
    x[:, 3] = 0.5  # a constant column for the VarianceThreshold to remove
    y = (x[:, 0] > 0.5).astype(int)
    config = ClassifierConfig(hidden_layers=(8, 4), batch_size=16, max_epochs=500, patience=5)
    binary = make_classifier(config, random_state=0).fit(x, y)
    forward = compile_forward(binary)
    assert forward is not None and forward.logistic and forward.support is not None and 3 not in forward.support
    np.testing.assert_allclose(forward.predict_proba(x), binary.predict_proba(x), rtol=0, atol=1e-6)
    svm = make_classifier(ClassifierConfig(kind="svm", calibration_cv=2), random_state=0).fit(x.astype(np.float64), y)
    assert compile_forward(svm) is None


def test_samples_do_not_depend_on_worker_count(meshes: dict[str, trimesh.Trimesh]) -> None:
    cfg = SMALL.trainset
    whole = object_samples(meshes["soup_can"], range(cfg.n_views), cfg)
    from thor.library.trainset import ObjectSamples, view_chunks

    split = ObjectSamples.concatenate(
        [object_samples(meshes["soup_can"], ch, cfg) for ch in view_chunks(cfg.n_views, 3)]
    )
    np.testing.assert_array_equal(whole.images, split.images)
    np.testing.assert_array_equal(whole.n_slices, split.n_slices)
    np.testing.assert_array_equal(whole.groups, split.groups)


def test_rebuild_resumes_from_the_cache(built: tuple[Path, Path, object], meshes: dict[str, trimesh.Trimesh]) -> None:
    root, _, _ = built
    again = build_library(meshes, root / "lib2", SMALL, cache_dir=root / "cache", progress=False)
    assert sorted(again.cached_objects) == sorted(CLASSES)


def test_interrupted_build_leaves_no_library_and_resumes(
    tmp_path: Path, meshes: dict[str, trimesh.Trimesh], monkeypatch: pytest.MonkeyPatch
) -> None:
    real = build_tasks._samples_task

    def crash_on_second_object(payload: build_tasks.MeshPayload, *args: object) -> object:
        if payload.name == "plate":
            raise KeyboardInterrupt("simulated crash")
        return real(payload, *args)

    monkeypatch.setattr(build_tasks, "_samples_task", crash_on_second_object)
    with pytest.raises(KeyboardInterrupt):
        build_library(meshes, tmp_path / "lib", SMALL, cache_dir=tmp_path / "cache", progress=False)
    assert not (tmp_path / "lib").exists()
    assert [p.name for p in sorted((tmp_path / "cache").glob("*.npz"))] == ["cracker_box.npz"]
    monkeypatch.setattr(build_tasks, "_samples_task", real)
    report = build_library(meshes, tmp_path / "lib", SMALL, cache_dir=tmp_path / "cache", progress=False)
    assert report.cached_objects == ["cracker_box"]
    assert Library.load(tmp_path / "lib").classes_ == sorted(CLASSES)


def test_cache_made_with_other_parameters_is_refused(
    built: tuple[Path, Path, object], meshes: dict[str, trimesh.Trimesh]
) -> None:
    root, _, _ = built
    other = LibraryConfig(
        trainset=TrainsetConfig(view_step_deg=45.0, polar_min_deg=20.0, polar_max_deg=160.0),
        classifier=SMALL.classifier,
        n_jobs=1,
    )
    with pytest.raises(CacheMismatchError, match=r"other training-set parameters \(differing: \['view_step_deg'\]\)"):
        build_library(meshes, root / "lib3", other, cache_dir=root / "cache", progress=False)


def test_cached_samples_of_another_mesh_are_refused(
    built: tuple[Path, Path, object], meshes: dict[str, trimesh.Trimesh]
) -> None:
    root, _, _ = built
    changed = dict(meshes)
    changed["plate"] = make_object("bowl")
    with pytest.raises(CacheMismatchError, match=r"plate.npz are of another mesh"):
        build_library(changed, root / "lib4", SMALL, cache_dir=root / "cache", progress=False)


def test_view_extents_are_recorded_for_the_size_check(built: tuple[Path, Path, object]) -> None:
    from thor.library.build import view_extents_mm
    from thor.library.trainset import load_samples

    root, path, _ = built
    lib = Library.load(path)
    samples, _ = load_samples(root / "cache" / "plate.npz")
    assert samples.extents.shape == (samples.n_samples, 3) and (np.diff(samples.extents, axis=1) <= 0).all()
    for v in np.unique(samples.view):  # mirror copies of a view share its box
        assert (samples.extents[samples.view == v] == samples.extents[samples.view == v][0]).all()
    rows = lib.manifest["view_extents_mm"]["plate"]
    assert rows == view_extents_mm(samples.extents) and len(rows) <= np.unique(samples.view).size
    assert lib.view_extents_ is not None
    mine = lib.view_extents_.extents[lib.view_extents_.owner == lib.classes_.index("plate")]
    np.testing.assert_allclose(mine, np.array(rows) / 1000.0)
    # a plate is about as wide as the mesh's largest extent in every view that sees it whole
    assert abs(mine[:, 0].max() - make_object("plate").extents.max()) < 0.02


def test_sample_caches_of_an_older_thor_are_refused_with_the_fix(
    built: tuple[Path, Path, object], tmp_path: Path
) -> None:
    from thor.library.trainset import load_samples

    root, _, _ = built
    with np.load(root / "cache" / "plate.npz") as z:
        arrays = {k: z[k] for k in z.files if k != "extents"}
    old = tmp_path / "plate.npz"
    np.savez_compressed(old, **arrays)
    with pytest.raises(CacheMismatchError, match=r"older thor, without view extents; delete .*plate.npz"):
        load_samples(old)
    arrays["extents"] = np.full((arrays["images"].shape[0], 3), np.nan, dtype=np.float32)
    np.savez_compressed(old, **arrays)
    with pytest.raises(CacheMismatchError, match="extents hold negative, NaN"):
        load_samples(old)


def test_tampered_library_is_refused(built: tuple[Path, Path, object], tmp_path: Path) -> None:
    _, path, _ = built
    copy = tmp_path / "lib"
    shutil.copytree(path, copy)
    victim = next(p for p in sorted((copy / "models").iterdir()) if p.suffix == ".skops")
    data = bytearray(victim.read_bytes())
    data[len(data) // 2] ^= 0xFF
    victim.write_bytes(bytes(data))
    with pytest.raises(LibraryIntegrityError, match=victim.name):
        Library.load(copy)


def test_bad_inputs(tmp_path: Path, meshes: dict[str, trimesh.Trimesh]) -> None:
    with pytest.raises(LibraryInputError, match="at least two classes"):
        build_library({"plate": meshes["plate"]}, tmp_path / "a", SMALL, progress=False)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(MeshError, match="empty"):
        build_library(empty, tmp_path / "b", SMALL, progress=False)
    dup = tmp_path / "dup"
    (dup / "mug").mkdir(parents=True)
    make_object("mug").export(dup / "mug" / "textured.obj")
    make_object("mug").export(dup / "mug.ply")
    with pytest.raises(MeshError, match="mug"):
        build_library(dup, tmp_path / "c", SMALL, progress=False)
    # A mesh far too small to see: every view is skipped, and the build names it.
    speck = trimesh.creation.box(extents=(1e-4, 1e-4, 1e-4))
    with pytest.raises(MeshError, match="speck"):
        build_library(
            {"speck": speck, "plate": meshes["plate"]}, tmp_path / "d", SMALL, cache_dir=tmp_path / "cc", progress=False
        )


def test_expensive_builds_warn_with_the_estimate(
    built: tuple[Path, Path, object], meshes: dict[str, trimesh.Trimesh]
) -> None:
    from thor.errors import LibraryCostWarning
    from thor.library import estimate_build_seconds

    mlp = estimate_build_seconds(17, LibraryConfig(trainset=TrainsetConfig(view_step_deg=10.0)))
    svm = estimate_build_seconds(
        17, LibraryConfig(trainset=TrainsetConfig(view_step_deg=10.0), classifier=ClassifierConfig(kind="svm"))
    )
    assert 0 < mlp < svm  # an SVM library of this size costs more than an MLP one
    paper = estimate_build_seconds(17, LibraryConfig(trainset=replace(PAPER_TRAINSET, view_step_deg=10.0)))
    assert paper < mlp  # views through the sensor model and outlier removal cost more to make
    root, _, _ = built
    stingy = LibraryConfig(
        trainset=TrainsetConfig(view_step_deg=45.0, polar_min_deg=20.0, polar_max_deg=160.0),
        classifier=SMALL.classifier,
        n_jobs=1,
        max_build_seconds=1e-3,
    )
    # It warns before any work; the mismatched cache then stops the build straight away.
    with pytest.warns(LibraryCostWarning, match=r"estimated build time .* exceeds max_build_seconds"):
        with pytest.raises(CacheMismatchError):
            build_library(meshes, root / "lib5", stingy, cache_dir=root / "cache", progress=False)


# --------------------------------------------------------------------------- train as you test
NOISY = TrainsetConfig(
    view_step_deg=45.0,
    polar_min_deg=45.0,
    polar_max_deg=135.0,
    voxel_size=0.003,
    noise=SensorNoise(),
    distance_range_m=(0.5, 1.4),
    outlier_removal=True,
    random_state=3,
)


def test_noisy_samples_are_seeded_per_view(meshes: dict[str, trimesh.Trimesh]) -> None:
    mesh = meshes["soup_can"]
    n = NOISY.n_views
    whole = object_samples(mesh, range(n), NOISY)
    parts = [object_samples(mesh, r, NOISY) for r in (range(0, n // 2), range(n // 2, n))]
    joined = type(whole).concatenate(parts)
    assert np.array_equal(whole.images, joined.images) and np.array_equal(whole.view, joined.view)
    ideal = object_samples(mesh, range(n), replace(NOISY, noise=None))
    assert not np.array_equal(ideal.images, whole.images[: ideal.images.shape[0]])
    other_seed = object_samples(mesh, range(n), replace(NOISY, random_state=4))
    assert not np.array_equal(other_seed.images[:4], whole.images[:4])


def test_occluded_copies_are_cut_flagged_and_flipped_as_at_test_time(meshes: dict[str, trimesh.Trimesh]) -> None:
    from thor.normalize import occluded_end_is_low

    cfg = replace(NOISY, occluded_copies=2, visible_range=(0.5, 0.8))
    s = object_samples(meshes["cracker_box"], range(cfg.n_views), cfg)
    whole = object_samples(meshes["cracker_box"], range(cfg.n_views), replace(cfg, occluded_copies=0))
    # whole views are unchanged by adding copies (their draws are independent)
    assert np.array_equal(s.images[~s.occluded][:, : whole.images.shape[1]], whole.images[:, : s.images.shape[1]])
    assert np.array_equal(s.view[~s.occluded], whole.view)
    occ = s.occluded
    assert occ.any() and occ.sum() <= 2 * 2 * cfg.n_views  # two copies, two mirrors each
    assert set(np.unique(s.mirror[occ]).tolist()) <= {0, 2}  # never a mirror that moves the occluded end first
    assert (s.relation[occ] == -1).all()  # rule codes come from whole views only
    # a copy is part of its view: its box is never longer than the view's diagonal (noise aside),
    # although it can be longer than the view's box (a box cut on the diagonal)
    for v in np.unique(s.view[occ]):
        diagonal = float(np.linalg.norm(s.extents[~occ & (s.view == v)][0]))
        assert (s.extents[occ & (s.view == v), 0] <= diagonal * 1.05 + 0.003).all()
    # and the recognizer would not flip it again: its occluded end is already the high-x end
    from thor.library.trainset import _occluded_copy

    pre = cfg.preprocess()
    from thor.synthetic.render import MeshRaycaster, render_view

    rv = render_view(
        MeshRaycaster(meshes["cracker_box"]), 0, cfg.sphere(), cfg.intrinsics, nthreads=1, distance_m=0.8, noise=None
    )
    ov = _occluded_copy(rv.points, rv.pixels, cfg, pre, 0, 0)
    assert ov is not None and ov.boundary.any() and not occluded_end_is_low(ov)


def test_model_n_learns_whole_views_and_the_occluded_copies_of_n_slices(
    meshes: dict[str, trimesh.Trimesh], tmp_path: Path
) -> None:
    from thor.library.build import heldout_masks
    from thor.library.trainset import load_samples

    cfg = replace(SMALL, trainset=replace(NOISY, occluded_copies=1), heldout_fraction=0.25)
    build_library(meshes, tmp_path / "lib", cfg, cache_dir=tmp_path / "cache", progress=False)
    lib = Library.load(tmp_path / "lib")
    samples = {n: load_samples(tmp_path / "cache" / f"{n}.npz")[0] for n in CLASSES}
    held = heldout_masks(samples, cfg)
    assert any(s.occluded.any() for s in samples.values())
    for gi, g in enumerate(("front", "side", "top")):
        for n in range(1, lib.n_slices_ + 1):
            m = lib.manifest["metrics"][f"{g}/{n}"]
            train = sum(
                int(np.sum(s.groups[:, gi] & ~held[c] & (~s.occluded | (s.n_slices == n)))) for c, s in samples.items()
            )
            whole = sum(int(np.sum(s.groups[:, gi] & held[c] & ~s.occluded)) for c, s in samples.items())
            occ = sum(
                int(np.sum(s.groups[:, gi] & held[c] & s.occluded & (s.n_slices == n))) for c, s in samples.items()
            )
            assert (m["n_train"], m["n_heldout"], m["n_heldout_occluded"]) == (train, whole, occ)
    # the manifest's view extents come from whole views only
    for c, s in samples.items():
        assert len(lib.manifest["view_extents_mm"][c]) <= np.unique(s.view[~s.occluded]).size


@settings(max_examples=50, deadline=None)
@given(
    side=st.integers(3, 40),
    seed=st.integers(0, 2**32 - 1),
    lo=st.floats(0.05, 1.0),
    span=st.floats(0.0, 1.0),
)
def test_occluder_cut_keeps_the_asked_fraction_and_flags_the_cut(side: int, seed: int, lo: float, span: float) -> None:
    from thor.library.trainset import occluder_cut

    hi = min(1.0, lo + span)
    rows, cols = np.mgrid[5 : 5 + side, 7 : 7 + side]
    pixels = (rows * 640 + cols).ravel()
    kept, edge = occluder_cut(pixels, 640, np.random.default_rng(seed), (lo, hi))
    n = pixels.size
    assert lo * n - side - 1 <= kept.sum() <= hi * n + side + 1  # within one edge line of the drawn fraction
    assert not (edge & ~kept).any()
    grid = np.zeros((side, side), dtype=bool)
    grid[rows.ravel() - 5, cols.ravel() - 7] = kept
    covered = ~grid
    pad = np.pad(covered, 1)
    near = pad[:-2, 1:-1] | pad[2:, 1:-1] | pad[1:-1, :-2] | pad[1:-1, 2:]
    np.testing.assert_array_equal(edge, (grid & near).ravel())  # exactly the kept pixels next to the occluder
    if kept.sum() < n:
        assert edge.any()


def test_trainset_config_round_trip_and_old_manifests() -> None:
    assert TrainsetConfig.from_dict(NOISY.to_dict()) == NOISY
    assert TrainsetConfig.from_dict(TrainsetConfig().to_dict()) == TrainsetConfig()
    old = PAPER_TRAINSET.to_dict()
    added = ("noise", "distance_range_m", "outlier_removal", "random_state", "occluded_copies", "visible_range")
    for name in (*added, "component_filter"):
        del old[name]  # a manifest written before these fields existed: built the paper's way
    assert TrainsetConfig.from_dict(old) == PAPER_TRAINSET
    # and a cache stamp of then keeps its digest: the added fields count only when they differ
    legacy = hashlib.sha256(json.dumps(old, sort_keys=True).encode()).hexdigest()
    assert PAPER_TRAINSET.digest() == legacy != TrainsetConfig().digest()
    assert NOISY.digest() != replace(NOISY, noise=None).digest()
    assert NOISY.preprocess().outlier_radius is not None and PAPER_TRAINSET.preprocess().outlier_radius is None
    assert TrainsetConfig().noise is not None and TrainsetConfig().preprocess().outlier_radius is not None
    # the main-pieces step: on by default (3 voxels), off the paper's way and in libraries built before it
    assert TrainsetConfig().preprocess().component_radius == pytest.approx(3 * TrainsetConfig().voxel_size)
    assert PAPER_TRAINSET.preprocess().component_radius is None
    before = {k: v for k, v in TrainsetConfig().to_dict().items() if k != "component_filter"}
    assert TrainsetConfig.from_dict(before) == replace(TrainsetConfig(), component_filter=False)
    assert replace(TrainsetConfig(), component_filter=False).digest() != TrainsetConfig().digest()


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"distance_range_m": (1.0, 0.5)}, "distance_range_m"),
        ({"distance_range_m": (0.0, 0.5)}, "distance_range_m"),
        ({"distance_range_m": "far"}, "distance_range_m"),
        ({"outlier_removal": "yes"}, "outlier_removal"),
        ({"component_filter": 1}, "component_filter"),
        ({"random_state": -1}, "random_state"),
        ({"occluded_copies": -1}, "occluded_copies"),
        ({"occluded_copies": 17}, "occluded_copies"),
        ({"occluded_copies": 1.0}, "occluded_copies"),
        ({"visible_range": (0.0, 0.5)}, "visible_range"),
        ({"visible_range": (0.5, 1.5)}, "visible_range"),
        ({"visible_range": (0.9, 0.4)}, "visible_range"),
        ({"visible_range": 0.5}, "visible_range"),
    ],
)
def test_trainset_config_bad_values(kwargs: dict[str, object], field: str) -> None:
    from thor.errors import InvalidParameterError

    with pytest.raises(InvalidParameterError, match=f"TrainsetConfig.{field}"):
        TrainsetConfig(**kwargs)  # type: ignore[arg-type]


def test_a_view_that_preprocessing_empties_is_skipped_with_the_reason(
    meshes: dict[str, trimesh.Trimesh], monkeypatch: pytest.MonkeyPatch
) -> None:
    # As in the demo: outlier removal left none of a far view's 73 points; the build goes on.
    import thor.library.trainset as trainset_mod
    from thor.errors import InvalidCloudError

    real = trainset_mod.preprocess_cloud

    def emptied_view_1(points, params, boundary=None, name="cloud"):  # type: ignore[no-untyped-def]
        if name == "view 1":
            raise InvalidCloudError("view 1: radius outlier removal removed all 73 points")
        return real(points, params, boundary, name=name)

    monkeypatch.setattr(trainset_mod, "preprocess_cloud", emptied_view_1)
    samples = object_samples(meshes["soup_can"], range(3), NOISY)
    assert samples.skipped == {1: "view 1: radius outlier removal removed all 73 points"}
    assert 1 not in set(samples.view.tolist()) and {0, 2} <= set(samples.view.tolist())
