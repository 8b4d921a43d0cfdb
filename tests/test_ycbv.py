"""thor.datasets.ycbv: YCB-Video frames in the dataset's own layout and with a class table."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scipy.io import savemat

from thor.datasets import YCBV_CLASSES, YcbvDataset, detect_layout, open_dataset
from thor.errors import DatasetError

K = np.array([[1066.778, 0.0, 312.9869], [0.0, 1067.487, 241.3109], [0.0, 0.0, 1.0]])


def _png(path: Path, arr: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(arr).save(path, format="PNG")


def _labels(shape: tuple[int, int], ids: list[int]) -> np.ndarray:
    lab = np.zeros(shape, np.uint8)
    for k, i in enumerate(ids):
        lab[2 + 12 * k : 10 + 12 * k, 10:40] = i
    return lab


def _official(root: Path, video: str = "0048", fid: str = "000001", cls: list[int] | None = None) -> Path:
    cls = [1, 5, 21] if cls is None else cls
    d = root / "data" / video
    lab = _labels((96, 128), cls)
    _png(d / f"{fid}-label.png", lab)
    _png(d / f"{fid}-depth.png", np.where(lab > 0, 9000, 12000).astype(np.uint16))
    _png(d / f"{fid}-color.png", np.zeros((96, 128, 3), np.uint8))
    savemat(
        str(d / f"{fid}-meta.mat"),
        {"cls_indexes": np.array(cls)[:, None], "factor_depth": 10000.0, "intrinsic_matrix": K},
    )
    return d


def _table(
    root: Path, classes: dict[str, dict[str, str | None]] | None = None, camera: dict[str, object] | None = None
) -> Path:
    classes = {"frame1": {"1": "mug", "2": None, "3": "banana"}} if classes is None else classes
    for name in classes:
        lab = _labels((48, 64), [1, 2, 3])
        _png(root / f"{name}-labels.png", lab.astype(np.uint16))
        _png(root / f"{name}-depth.png", np.where(lab > 0, 9000, 12000).astype(np.uint16))
    (root / "classes.json").write_text(json.dumps({"_about": "test", **classes}))
    cam = {"fx": 500.0, "fy": 500.0, "cx": 32.0, "cy": 24.0, "width": 64, "height": 48, "depth_scale": 10000.0}
    (root / "camera.json").write_text(json.dumps(cam if camera is None else camera))
    return root


def test_official_layout(tmp_path: Path) -> None:
    _official(tmp_path)
    assert detect_layout(tmp_path) == "ycbv"
    for root in (tmp_path, tmp_path / "data", tmp_path / "data" / "0048"):
        ds = open_dataset(root)
        assert isinstance(ds, YcbvDataset) and ds.frame_ids() == ["ycbv/0048/000001"]
    f = open_dataset(tmp_path).frame("ycbv/0048/000001")
    assert {k: g.class_name for k, g in f.instances.items()} == {
        1: "master_chef_can",
        5: "mustard_bottle",
        21: "foam_brick",
    }
    assert f.depth_unit == pytest.approx(1e-4) and f.depth.dtype == np.uint16
    assert (f.intrinsics.fx, f.intrinsics.cy, f.intrinsics.shape) == (K[0, 0], K[1, 2], (96, 128))
    assert f.color is not None and f.attributes == {"sequence": "0048"}
    assert open_dataset(tmp_path).classes() == sorted(["master_chef_can", "mustard_bottle", "foam_brick"])
    assert len(YCBV_CLASSES) == 21


def test_official_label_not_in_cls_indexes_is_skipped(tmp_path: Path) -> None:
    d = _official(tmp_path, cls=[2, 3])
    savemat(
        str(d / "000001-meta.mat"), {"cls_indexes": np.array([[2]]), "factor_depth": 10000.0, "intrinsic_matrix": K}
    )
    f = open_dataset(tmp_path).frame("ycbv/0048/000001")
    assert list(f.instances) == [2] and "not in cls_indexes" in f.skipped[3]


@pytest.mark.parametrize(
    "meta, problem",
    [
        ({"factor_depth": 10000.0, "intrinsic_matrix": K}, "needs cls_indexes"),
        ({"cls_indexes": np.array([[1]]), "factor_depth": 10000.0, "intrinsic_matrix": np.eye(2)}, "3x3"),
        (
            {"cls_indexes": np.array([[1]]), "factor_depth": 0.0, "intrinsic_matrix": K},
            "factor_depth 0 raw units per metre is outside",
        ),
        ({"cls_indexes": np.array([[99]]), "factor_depth": 10000.0, "intrinsic_matrix": K}, "outside 1..21"),
    ],
)
def test_official_bad_meta(tmp_path: Path, meta: dict[str, object], problem: str) -> None:
    d = _official(tmp_path)
    savemat(str(d / "000001-meta.mat"), meta)
    with pytest.raises(DatasetError, match=problem):
        open_dataset(tmp_path).frame("ycbv/0048/000001")


def test_official_meta_not_a_mat_file(tmp_path: Path) -> None:
    d = _official(tmp_path)
    (d / "000001-meta.mat").write_bytes(b"\x00garbage" * 10)
    with pytest.raises(DatasetError, match="000001-meta.mat: cannot read"):
        open_dataset(tmp_path).frame("ycbv/0048/000001")


def test_class_table_layout(tmp_path: Path) -> None:
    _table(tmp_path)
    assert detect_layout(tmp_path) == "ycbv"
    ds = open_dataset(tmp_path, classes=["mug", "banana", "bowl"])
    f = ds.frame(f"ycbv/{tmp_path.name}/frame1")
    assert {k: g.class_name for k, g in f.instances.items()} == {1: "mug", 3: "banana"}
    assert f.skipped == {2: "not a YCB object (null in classes.json)"}
    assert f.depth_unit == pytest.approx(1e-4) and f.intrinsics.fx == 500.0
    assert ds.classes() == ["banana", "mug"]


def test_class_table_unknown_class_is_an_error(tmp_path: Path) -> None:
    _table(tmp_path)
    with pytest.raises(DatasetError, match="'banana' is not one of the library's classes"):
        open_dataset(tmp_path, classes=["mug"]).frame(f"ycbv/{tmp_path.name}/frame1")


@pytest.mark.parametrize(
    "camera, problem",
    [
        ({"fx": 500.0, "fy": 500.0, "cx": 32.0, "cy": 24.0, "width": 64, "height": 48}, "needs depth_scale"),
        ({"fx": 0.0, "fy": 500.0, "cx": 32.0, "cy": 24.0, "width": 64, "height": 48, "depth_scale": 1e4}, "fx"),
        (
            {"fx": 500.0, "fy": 500.0, "cx": 32.0, "cy": 24.0, "width": 64, "height": 48, "depth_scale": "x"},
            "not a number",
        ),
        ({"fx": 500.0, "fy": 500.0, "cx": 32.0, "cy": 24.0, "width": 64, "height": 48, "depth_scale": 1e12}, "outside"),
        (
            {"fx": 500.0, "fy": 500.0, "cx": 32.0, "cy": 24.0, "width": 32, "height": 48, "depth_scale": 1e4},
            "intrinsics are",
        ),
    ],
)
def test_class_table_bad_camera(tmp_path: Path, camera: dict[str, object], problem: str) -> None:
    _table(tmp_path, camera=camera)
    with pytest.raises(DatasetError, match=problem):
        open_dataset(tmp_path).frame(f"ycbv/{tmp_path.name}/frame1")


@pytest.mark.parametrize(
    "text, problem",
    [
        ("[1, 2]", "expected a JSON object"),
        ('{"frame1": {"1": 3}}', "class name or null"),
        ("{", "cannot read"),
        ("[" * 100000, "cannot read"),
    ],
)
def test_class_table_bad_json(tmp_path: Path, text: str, problem: str) -> None:
    _table(tmp_path)
    (tmp_path / "classes.json").write_text(text)
    with pytest.raises(DatasetError, match=problem):
        open_dataset(tmp_path, kind="ycbv")


def test_class_table_frame_without_entry(tmp_path: Path) -> None:
    _table(tmp_path)
    (tmp_path / "classes.json").write_text(json.dumps({"other": {}}))
    with pytest.raises(DatasetError, match="no entry for frame 'frame1'"):
        open_dataset(tmp_path, kind="ycbv")


def test_class_table_folder_without_classes_json_has_frames_but_no_ground_truth(tmp_path: Path) -> None:
    _table(tmp_path)
    (tmp_path / "classes.json").unlink()
    assert detect_layout(tmp_path) == "ycbv"
    (f,) = open_dataset(tmp_path)
    assert f.instances == {} and set(f.skipped) == {1, 2, 3}
    assert all("no classes.json" in why and "no ground-truth class" in why for why in f.skipped.values())
    assert f.depth_unit == pytest.approx(1e-4)
    (tmp_path / "camera.json").unlink()  # neither table: not this layout
    with pytest.raises(DatasetError, match="dataset layout not recognized"):
        detect_layout(tmp_path)


def test_empty_folder_is_not_ycbv(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="no YCB-Video frames"):
        open_dataset(tmp_path, kind="ycbv")


@pytest.mark.shared_data
def test_real_ycbv_frames(realscenes_dir: Path) -> None:
    ds = open_dataset(realscenes_dir / "ycbv-demo")
    assert ds.kind == "ycbv" and len(ds) == 5
    frames = list(ds)
    assert sum(len(f.instances) for f in frames) == 21
    assert sum("null in classes.json" in r for f in frames for r in f.skipped.values()) == 2
    f = frames[0]
    assert f.depth_unit == pytest.approx(1e-4) and f.intrinsics.shape == f.depth.shape == (480, 640)
    z = f.depth[f.labels > 0].astype(np.float64) * f.depth_unit
    z = z[z > 0]
    assert 0.4 < float(np.median(z)) < 2.0  # a tabletop at arm's length, in metres


def test_cli_kind_choices_are_the_dataset_kinds() -> None:
    from thor.cli.parser import build_parser
    from thor.datasets import DATASET_KINDS

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    evaluate = sub.choices["evaluate"]  # type: ignore[index]
    kind = next(a for a in evaluate._actions if a.dest == "kind")
    assert list(kind.choices) == ["auto", *DATASET_KINDS]  # type: ignore[arg-type]


def test_official_meta_with_oversized_variables_is_refused(tmp_path: Path) -> None:
    d = _official(tmp_path)
    savemat(
        str(d / "000001-meta.mat"),
        {"cls_indexes": np.ones((5000, 1)), "factor_depth": 10000.0, "intrinsic_matrix": K},
        do_compression=True,
    )
    with pytest.raises(DatasetError, match="exceed 1000 elements"):
        open_dataset(tmp_path).frame("ycbv/0048/000001")


def test_official_meta_other_variables_are_not_read(tmp_path: Path) -> None:
    d = _official(tmp_path)
    savemat(
        str(d / "000001-meta.mat"),
        {
            "cls_indexes": np.array([[1], [5], [21]]),
            "factor_depth": 10000.0,
            "intrinsic_matrix": K,
            "vertmap": np.zeros((96, 128, 3), np.float32),
        },
        do_compression=True,
    )
    f = open_dataset(tmp_path).frame("ycbv/0048/000001")
    assert sorted(f.instances) == [1, 5, 21]
