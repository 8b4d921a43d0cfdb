"""Dataset readers (UW-IS Occluded, OCID, thor scenes) on small fixtures written in each
layout: attributes, class mapping and skips, PCD reading and intrinsics fitting,
auto-detection, lazy reading, and every bad-input error."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from thor.camera import CameraIntrinsics
from thor.datasets import (
    UWIS_INTRINSICS,
    UWIS_NO_MESH,
    UWIS_TO_YCB,
    UWIS_VIDEOS,
    DatasetFrame,
    OcidDataset,
    ThorSceneDataset,
    UwisDataset,
    detect_layout,
    fit_intrinsics,
    open_dataset,
    read_pcd,
    uwis_video_attributes,
)
from thor.datasets.pcd import _lzf_decompress
from thor.errors import DatasetError, InvalidParameterError

YCB_CLASSES = [
    "potted_meat_can", "phillips_screwdriver", "padlock", "mug", "tomato_soup_can",
    "mustard_bottle", "bowl", "foam_brick", "scissors", "bleach_cleanser", "tennis_ball",
    "spoon", "pitcher_base", "large_clamp", "plate", "hammer", "gelatin_box",
]  # fmt: skip


def _png(path: Path, arr: np.ndarray, mode: str | None = None) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    im = Image.fromarray(arr) if mode is None else Image.fromarray(arr).convert(mode)
    im.save(path, format="PNG")
    return path


# --------------------------------------------------------------------------- UW-IS fixtures
def _uwis_labels(h: int, w: int) -> np.ndarray:
    lab = np.zeros((h, w), np.uint8)
    lab[h // 8 : h // 4, w // 8 : w // 4] = 1
    lab[h // 2 : h // 2 + h // 8, w // 2 : w // 2 + w // 8] = 2
    lab[3 * h // 4 :, : w // 8] = 3
    lab[: h // 16, -w // 16 :] = 4
    return lab


UWIS_POSES = {
    "mug": {"label": 1, "pose": [[1.0, 0, 0, 0.1], [0, 1.0, 0, 0], [0, 0, 1.0, 0.8]]},
    "screw_driver": {"label": 2, "pose": [0.0, 0.0, 0.7, 0, 0, 0, 1]},
    "ice_cream": {"label": 3, "pose": [0.0, 0.0, 0.7, 0, 0, 0, 1]},
    "clamp": {"label": 9, "pose": [0.0, 0.0, 0.7, 0, 0, 0, 1]},  # not visible in this frame
}


def _uwis_frame(
    images: Path,
    fid: str,
    shape: tuple[int, int] = (720, 1280),
    poses: dict[str, Any] | None = None,
    rgb: bool = True,
) -> None:
    h, w = shape
    lab = _uwis_labels(h, w)
    depth = np.where(lab > 0, 700, 900).astype(np.uint16)
    _png(images / f"{fid}_depth.png", depth)
    _png(images / f"{fid}_labels.png", lab)
    if rgb:
        _png(images / f"{fid}_rgb.png", np.full((h, w, 3), 120, np.uint8))
    (images / f"{fid}_poses.yaml").write_text(yaml.safe_dump(UWIS_POSES if poses is None else poses))


@pytest.fixture()
def uwis_root(tmp_path: Path) -> Path:
    root = tmp_path / "UW-IS-Occluded"
    _uwis_frame(root / "0041" / "images", "000001")
    _uwis_frame(root / "0041" / "images", "000002", rgb=False)
    _uwis_frame(root / "182" / "images", "000010")
    _uwis_frame(root / "5" / "images", "000003")  # a video outside the evaluation table
    return root


# --------------------------------------------------------------------------- UW-IS
@pytest.mark.parametrize(
    ("video", "occlusion", "lighting", "category"),
    [
        (41, "none", "1", "kitchen"),
        (182, "high", "1", "kitchen"),
        (218, "high", "2", "food"),
        (200, "high", "2", "tools"),
        (32, "none", "1", "food"),
        (189, "low", "1", "tools"),
        (71, "low", "2", "kitchen"),
        (204, "none", "2", "kitchen"),
        (84, "high", "2", "food"),
    ],
)
def test_uwis_video_table(video: int, occlusion: str, lighting: str, category: str) -> None:
    a = uwis_video_attributes(video)
    assert (a["occlusion"], a["lighting"], a["category"]) == (occlusion, lighting, category)
    assert a["sequence"] == str(video)


def test_uwis_table_has_72_videos_and_environment_split() -> None:
    assert len(UWIS_VIDEOS) == 72  # 6 (level, lighting) rows x 3 categories x 4 videos
    assert uwis_video_attributes(166)["environment"] == "warehouse"
    assert uwis_video_attributes(167)["environment"] == "lounge"
    assert uwis_video_attributes(1)["environment"] == "warehouse"
    outside = uwis_video_attributes(5)
    assert outside == {"environment": "warehouse", "sequence": "5"}


def test_uwis_alias_table() -> None:
    assert UWIS_TO_YCB == {
        "screw_driver": "phillips_screwdriver",
        "tomato_soup": "tomato_soup_can",
        "clamp": "large_clamp",
    }
    assert set(UWIS_NO_MESH) == {"ice_cream", "hot_sauce", "chips_can"}


def test_uwis_reads_frames_with_aliases_skips_and_attributes(uwis_root: Path) -> None:
    ds = open_dataset(uwis_root, classes=YCB_CLASSES)
    assert isinstance(ds, UwisDataset) and ds.kind == "uwis" and ds.root == uwis_root
    assert ds.frame_ids() == [
        "uwis/5/000003",
        "uwis/0041/000001",
        "uwis/0041/000002",
        "uwis/182/000010",
    ]
    assert len(ds) == 4
    f = ds.frame("uwis/0041/000001")
    assert isinstance(f, DatasetFrame)
    assert f.depth.dtype == np.uint16 and f.depth.shape == (720, 1280)
    assert f.depth_unit == 1e-3 and f.intrinsics == UWIS_INTRINSICS
    assert f.labels.shape == (720, 1280) and np.issubdtype(f.labels.dtype, np.integer)
    assert f.color is not None and f.color.shape == (720, 1280, 3) and f.color.dtype == np.uint8
    assert f.background_ids == (0,)
    assert {k: g.class_name for k, g in f.instances.items()} == {1: "mug", 2: "phillips_screwdriver"}
    assert all(g.attributes == {"occlusion": "none"} for g in f.instances.values())
    assert f.instances[1].instance_id == 1
    assert f.skipped == {3: "class ice_cream has no mesh", 4: "label 4 has no entry in 000001_poses.yaml"}
    assert 9 not in f.instances and 9 not in f.skipped  # clamp is not in view
    assert f.attributes == {
        "environment": "warehouse",
        "sequence": "41",
        "occlusion": "none",
        "lighting": "1",
        "category": "kitchen",
    }
    assert ds.frame("uwis/0041/000002").color is None
    g = ds.frame("uwis/182/000010")
    assert g.attributes["environment"] == "lounge" and g.attributes["occlusion"] == "high"
    assert all(x.attributes == {"occlusion": "high"} for x in g.instances.values())
    h = ds.frame("uwis/5/000003")
    assert h.attributes == {"environment": "warehouse", "sequence": "5"}
    assert all(x.attributes == {} for x in h.instances.values())
    assert ds.classes() == ["large_clamp", "mug", "phillips_screwdriver"]
    assert set(ds.attribute_names()) >= {"environment", "occlusion", "lighting", "category"}
    assert [fr.frame_id for fr in ds] == ds.frame_ids()


def test_uwis_without_library_classes_still_skips_meshless_objects(uwis_root: Path) -> None:
    f = open_dataset(uwis_root, "uwis").frame("uwis/0041/000001")
    assert f.instances[2].class_name == "phillips_screwdriver"
    assert 3 in f.skipped and 3 not in f.instances


def test_uwis_meshless_class_is_kept_when_the_library_has_it(uwis_root: Path) -> None:
    ds = open_dataset(uwis_root, classes=[*YCB_CLASSES, "ice_cream"])
    f = ds.frame("uwis/0041/000001")
    assert f.instances[3].class_name == "ice_cream" and 3 not in f.skipped


def test_uwis_unknown_class_names_file_name_and_expected(uwis_root: Path) -> None:
    ds = open_dataset(uwis_root, classes=["mug", "bowl"])
    with pytest.raises(DatasetError) as err:
        ds.frame("uwis/0041/000001")
    msg = str(err.value)
    assert "000001_poses.yaml" in msg and "'phillips_screwdriver'" in msg
    assert "screw_driver" in msg and "['bowl', 'mug']" in msg and "\n" not in msg


def test_uwis_root_may_be_one_video_folder(uwis_root: Path) -> None:
    ds = open_dataset(uwis_root / "182")
    assert ds.kind == "uwis" and ds.frame_ids() == ["uwis/182/000010"]
    assert ds.frame("uwis/182/000010").attributes["category"] == "kitchen"


def test_uwis_image_size_must_match_the_fixed_camera(tmp_path: Path) -> None:
    root = tmp_path / "uwis"
    _uwis_frame(root / "41" / "images", "000001", shape=(48, 64))
    ds = open_dataset(root)
    with pytest.raises(DatasetError, match=r"000001_depth\.png.*64x48.*1280x720"):
        ds.frame("uwis/41/000001")
    ok = CameraIntrinsics(fx=46.0, fy=46.1, cx=31.3, cy=23.9, width=64, height=48)
    f = open_dataset(root, intrinsics=ok).frame("uwis/41/000001")
    assert f.intrinsics == ok and set(f.instances) == {1, 2}


def test_uwis_mismatched_image_sizes_name_both_files(tmp_path: Path) -> None:
    images = tmp_path / "uwis" / "41" / "images"
    _uwis_frame(images, "000001")
    _png(images / "000001_rgb.png", np.zeros((360, 640, 3), np.uint8))
    with pytest.raises(DatasetError) as err:
        open_dataset(tmp_path / "uwis").frame("uwis/41/000001")
    msg = str(err.value)
    assert "000001_depth.png" in msg and "000001_rgb.png" in msg
    assert "(720, 1280)" in msg and "(360, 640)" in msg


def test_uwis_labels_must_be_integer(tmp_path: Path) -> None:
    images = tmp_path / "uwis" / "41" / "images"
    _uwis_frame(images, "000001")
    _png(images / "000001_labels.png", np.zeros((720, 1280, 3), np.uint8))  # colour labels
    ds = open_dataset(tmp_path / "uwis")
    with pytest.raises(DatasetError, match=r"000001_labels\.png.*single-channel integer"):
        ds.frame("uwis/41/000001")
    # a float image (TIFF content under the PNG name: Pillow goes by content)
    Image.fromarray(np.zeros((720, 1280), np.float32)).save(images / "000001_labels.png", format="TIFF")
    with pytest.raises(DatasetError, match=r"000001_labels\.png.*float32"):
        ds.frame("uwis/41/000001")


def test_uwis_depth_must_be_16_bit(tmp_path: Path) -> None:
    images = tmp_path / "uwis" / "41" / "images"
    _uwis_frame(images, "000001")
    _png(images / "000001_depth.png", np.zeros((720, 1280), np.uint8))
    with pytest.raises(DatasetError, match=r"000001_depth\.png.*16-bit"):
        open_dataset(tmp_path / "uwis").frame("uwis/41/000001")


def test_uwis_unreadable_image_names_the_file(tmp_path: Path) -> None:
    images = tmp_path / "uwis" / "41" / "images"
    _uwis_frame(images, "000001")
    (images / "000001_labels.png").write_bytes(b"not a png at all")
    with pytest.raises(DatasetError, match=r"000001_labels\.png: cannot read the labels image"):
        open_dataset(tmp_path / "uwis").frame("uwis/41/000001")


def test_uwis_bad_yaml(tmp_path: Path) -> None:
    images = tmp_path / "uwis" / "41" / "images"
    _uwis_frame(images, "000001")
    ds = open_dataset(tmp_path / "uwis")
    (images / "000001_poses.yaml").write_text("mug: {label: 1, pose: [1, 2\n  bad: : :\n")
    with pytest.raises(DatasetError, match=r"000001_poses\.yaml: .*not valid YAML") as err:
        ds.frame("uwis/41/000001")
    assert "\n" not in str(err.value)
    (images / "000001_poses.yaml").write_text(yaml.safe_dump({"mug": {"pose": [0, 0, 0]}}))
    with pytest.raises(DatasetError, match=r"000001_poses\.yaml: object 'mug' has no integer 'label'"):
        ds.frame("uwis/41/000001")
    (images / "000001_poses.yaml").write_text("- just\n- a list\n")
    with pytest.raises(DatasetError, match=r"000001_poses\.yaml: expected a YAML mapping"):
        ds.frame("uwis/41/000001")
    (images / "000001_poses.yaml").write_text(yaml.safe_dump({"mug": {"label": 1}, "bowl": {"label": 1}}))
    with pytest.raises(DatasetError, match=r"share label 1"):
        ds.frame("uwis/41/000001")


def test_uwis_missing_companion_file(tmp_path: Path) -> None:
    images = tmp_path / "uwis" / "41" / "images"
    _uwis_frame(images, "000001")
    (images / "000001_labels.png").unlink()
    with pytest.raises(DatasetError, match=r"000001_labels\.png is missing \(found 000001_depth\.png"):
        open_dataset(tmp_path / "uwis")
    _uwis_frame(images, "000001")
    (images / "000001_poses.yaml").unlink()
    with pytest.raises(DatasetError, match=r"000001_poses\.yaml is missing"):
        open_dataset(tmp_path / "uwis")


def test_uwis_no_frames_and_bad_video_name(tmp_path: Path) -> None:
    (tmp_path / "uwis" / "41" / "images").mkdir(parents=True)
    with pytest.raises(DatasetError, match=r"no UW-IS frames found under .*uwis"):
        open_dataset(tmp_path / "uwis")
    _uwis_frame(tmp_path / "uwis" / "kitchen" / "images", "000001")
    with pytest.raises(DatasetError, match=r"kitchen: UW-IS video folder name has no trailing video number"):
        open_dataset(tmp_path / "uwis")


def test_frames_are_read_lazily(uwis_root: Path) -> None:
    ds = open_dataset(uwis_root)
    (uwis_root / "182" / "images" / "000010_depth.png").write_bytes(b"broken later")
    it = iter(ds)
    first = next(it)  # other frames are untouched until asked for
    assert first.frame_id == "uwis/5/000003"
    assert next(it).frame_id == "uwis/0041/000001"
    next(it)
    with pytest.raises(DatasetError, match=r"000010_depth\.png"):
        next(it)


def test_unknown_frame_id(uwis_root: Path) -> None:
    with pytest.raises(DatasetError, match=r"no frame 'uwis/1/1'.*4 frames"):
        open_dataset(uwis_root).frame("uwis/1/1")


def test_frame_params_carry_unit_and_background(uwis_root: Path) -> None:
    f = open_dataset(uwis_root).frame("uwis/0041/000001")
    p = f.frame_params(depth_range=None)
    assert p.depth_unit == 1e-3 and p.background_ids == (0,) and p.depth_range is None


# --------------------------------------------------------------------------- PCD / OCID
OCID_K = CameraIntrinsics(fx=55.3, fy=54.1, cx=31.7, cy=23.2, width=64, height=48)


def _cloud(k: CameraIntrinsics, z0: float = 0.9) -> np.ndarray:
    """Organized cloud (H, W, 3) of a tilted plane seen through ``k``, some NaN pixels."""
    v, u = np.mgrid[0 : k.height, 0 : k.width].astype(np.float64)
    z = z0 + 0.004 * v + 0.001 * u
    xyz = np.stack([(u - k.cx) * z / k.fx, (v - k.cy) * z / k.fy, z], axis=-1)
    xyz[:5, :7] = np.nan
    xyz[20, 30] = np.nan
    return xyz


def _lzf_literal(data: bytes) -> bytes:
    """A valid LZF stream of literal runs only (32 bytes at most per run)."""
    out = bytearray()
    for i in range(0, len(data), 32):
        chunk = data[i : i + 32]
        out.append(len(chunk) - 1)
        out += chunk
    return bytes(out)


def _write_pcd(path: Path, xyz: np.ndarray, data: str = "binary", dtype: str = "<f4") -> Path:
    """Write x y z rgb (rgb packed as a float, as PCL does) and an unused count-2 field."""
    h, w, _ = xyz.shape
    n = h * w
    flat = xyz.reshape(n, 3)
    rgb = np.full(n, 0x00FF8040, "<u4").view("<f4")
    size = np.dtype(dtype).itemsize
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
        f"FIELDS x y z rgb _\nSIZE {size} {size} {size} 4 1\nTYPE F F F F U\nCOUNT 1 1 1 1 2\n"
        f"WIDTH {w}\nHEIGHT {h}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n"
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    if data == "ascii":
        lines = [
            f"{x!r} {y!r} {z!r} {c!r} 0 7"
            for (x, y, z), c in zip(flat.tolist(), rgb.astype(np.float64).tolist(), strict=True)
        ]
        body = ("\n".join(lines) + "\n").encode()
    else:
        cols = [flat[:, 0].astype(dtype), flat[:, 1].astype(dtype), flat[:, 2].astype(dtype), rgb]
        pad = np.zeros((n, 2), np.uint8)
        if data == "binary":
            rec = np.zeros(n, dtype=[("x", dtype), ("y", dtype), ("z", dtype), ("rgb", "<f4"), ("_", "u1", (2,))])
            rec["x"], rec["y"], rec["z"], rec["rgb"], rec["_"] = *cols, pad
            body = rec.tobytes()
        else:
            raw = b"".join(c.tobytes() for c in cols) + pad.tobytes()
            comp = _lzf_literal(raw)
            body = np.array([len(comp), len(raw)], "<u4").tobytes() + comp
    path.write_bytes(header.encode() + body)
    return path


def _ocid_seq(seq_dir: Path, k: CameraIntrinsics, n_frames: int, table: bool, pcd: str | None = "binary") -> None:
    h, w = k.height, k.width
    for i in range(n_frames):
        stem = f"result_2018-08-20-09-3{i}-00"
        lab = np.ones((h, w), np.uint8)
        lab[:4] = 0
        if table:
            lab[h // 2 :] = 2
        for obj in range(i):  # objects are added one per frame: ids 3, 4, ...
            lab[10 + 8 * obj : 16 + 8 * obj, 10:20] = 3 + obj
        _png(seq_dir / "label" / f"{stem}.png", lab, mode="P")
        _png(seq_dir / "depth" / f"{stem}.png", np.full((h, w), 850, np.uint16))
        _png(seq_dir / "rgb" / f"{stem}.png", np.full((h, w, 3), 200, np.uint8))
        if pcd is not None:
            _write_pcd(seq_dir / "pcd" / f"{stem}.pcd", _cloud(k), data=pcd)


@pytest.fixture()
def ocid_root(tmp_path: Path) -> Path:
    root = tmp_path / "OCID-dataset"
    _ocid_seq(root / "ARID20" / "table" / "top" / "seq08", OCID_K, 3, table=True)
    _ocid_seq(root / "YCB10" / "floor" / "bottom" / "cuboid" / "seq04", OCID_K, 2, table=False, pcd="ascii")
    (root / "classes.csv").write_text(
        "sequence,label,class\n"
        "# ARID20 table top\n"
        "ARID20/table/top/seq08,3,mug\n"
        "ARID20/table/top/seq08,4,bowl\n"
        "\n"
        "YCB10/floor/bottom/cuboid/seq04,3,cracker_box\n"
    )
    return root


@pytest.mark.parametrize("data", ["ascii", "binary", "binary_compressed"])
def test_read_pcd_variants(tmp_path: Path, data: str) -> None:
    xyz = _cloud(OCID_K)
    got = read_pcd(_write_pcd(tmp_path / f"c_{data}.pcd", xyz, data=data))
    assert got.shape == (48, 64, 3) and got.dtype == np.float64
    assert np.array_equal(np.isnan(got), np.isnan(xyz))
    tol = 0 if data == "ascii" else 1e-7
    np.testing.assert_allclose(got[~np.isnan(got)], xyz[~np.isnan(xyz)], rtol=tol, atol=0)


@pytest.mark.parametrize(
    ("data", "dtype"), [("ascii", "<f8"), ("binary", "<f8"), ("binary", "<f4"), ("binary_compressed", "<f4")]
)
def test_intrinsics_fitted_from_organized_pcd(tmp_path: Path, data: str, dtype: str) -> None:
    k = fit_intrinsics(read_pcd(_write_pcd(tmp_path / "c.pcd", _cloud(OCID_K), data=data, dtype=dtype)))
    assert (k.width, k.height) == (64, 48)
    for name in ("fx", "fy", "cx", "cy"):
        assert getattr(k, name) == pytest.approx(getattr(OCID_K, name), abs=1e-6), name


def test_intrinsics_fit_at_ocid_size_from_float32(tmp_path: Path) -> None:
    real = CameraIntrinsics(fx=574.0527, fy=574.0527, cx=319.5, cy=239.5, width=640, height=480)
    k = fit_intrinsics(read_pcd(_write_pcd(tmp_path / "c.pcd", _cloud(real), data="binary")))
    for name in ("fx", "fy", "cx", "cy"):
        assert getattr(k, name) == pytest.approx(getattr(real, name), rel=1e-6), name


@settings(max_examples=25, deadline=None)
@given(
    fx=st.floats(20, 2000),
    fy=st.floats(20, 2000),
    cx=st.floats(-10, 70),
    cy=st.floats(-10, 50),
    z0=st.floats(0.2, 5.0),
)
def test_fit_intrinsics_recovers_any_pinhole(fx: float, fy: float, cx: float, cy: float, z0: float) -> None:
    truth = CameraIntrinsics(fx=fx, fy=fy, cx=cx, cy=cy, width=64, height=48)
    k = fit_intrinsics(_cloud(truth, z0))
    for name in ("fx", "fy", "cx", "cy"):
        assert getattr(k, name) == pytest.approx(getattr(truth, name), rel=1e-9, abs=1e-9)


def test_fit_intrinsics_rejects_bad_clouds() -> None:
    xyz = _cloud(OCID_K)
    with pytest.raises(DatasetError, match="not positive"):
        fit_intrinsics(xyz * np.array([-1.0, 1.0, 1.0]), source="flipped.pcd")
    noisy = xyz + np.random.default_rng(0).normal(0, 0.01, xyz.shape)
    with pytest.raises(DatasetError, match=r"noisy\.pcd: pinhole fit residual"):
        fit_intrinsics(noisy, source="noisy.pcd")
    empty = np.full_like(xyz, np.nan)
    with pytest.raises(DatasetError, match="0 valid points"):
        fit_intrinsics(empty)


def test_lzf_back_references() -> None:
    # literal "abc", then a back-reference of 6 bytes at distance 3 (overlapping copy)
    assert _lzf_decompress(bytes([2]) + b"abc" + bytes([0x80, 2]), 9) == b"abcabcabc"
    # long back-reference (length byte): 7 + 3 + 2 = 12 bytes at distance 1
    assert _lzf_decompress(bytes([0]) + b"z" + bytes([0xE0, 3, 0]), 13) == b"z" * 13
    with pytest.raises(ValueError, match="out of range"):
        _lzf_decompress(bytes([0x80, 9]), 4)


def test_pcd_errors(tmp_path: Path) -> None:
    good = _write_pcd(tmp_path / "a.pcd", _cloud(OCID_K))
    text = good.read_bytes()
    (tmp_path / "noz.pcd").write_bytes(text.replace(b"FIELDS x y z", b"FIELDS x y w"))
    with pytest.raises(DatasetError, match=r"noz\.pcd: PCD has fields .* lacks \['z'\]"):
        read_pcd(tmp_path / "noz.pcd")
    (tmp_path / "flat.pcd").write_bytes(text.replace(b"WIDTH 64\nHEIGHT 48", b"WIDTH 3072\nHEIGHT 1"))
    with pytest.raises(DatasetError, match=r"flat\.pcd: PCD is not organized"):
        read_pcd(tmp_path / "flat.pcd")
    (tmp_path / "short.pcd").write_bytes(text[:-100])
    with pytest.raises(DatasetError, match=r"short\.pcd: PCD binary data holds"):
        read_pcd(tmp_path / "short.pcd")
    (tmp_path / "nodata.pcd").write_bytes(b"VERSION 0.7\nFIELDS x y z\n")
    with pytest.raises(DatasetError, match=r"nodata\.pcd: PCD header has no DATA line"):
        read_pcd(tmp_path / "nodata.pcd")
    (tmp_path / "kind.pcd").write_bytes(text.replace(b"DATA binary", b"DATA packed"))
    with pytest.raises(DatasetError, match=r"kind\.pcd: PCD DATA 'packed'"):
        read_pcd(tmp_path / "kind.pcd")


def test_ocid_reads_sequences_with_class_map(ocid_root: Path) -> None:
    ds = open_dataset(ocid_root)
    assert isinstance(ds, OcidDataset) and ds.kind == "ocid"
    ids = ds.frame_ids()
    assert len(ds) == 5 and ids[0] == "ocid/ARID20/table/top/seq08/result_2018-08-20-09-30-00"
    table = [ds.frame(i) for i in ids[:3]]
    assert [sorted(f.instances) for f in table] == [[], [3], [3, 4]]
    f = table[2]
    assert {k: g.class_name for k, g in f.instances.items()} == {3: "mug", 4: "bowl"}
    assert f.background_ids == (0, 1, 2) and f.skipped == {}
    assert f.attributes == {"dataset": "ARID20", "location": "table", "camera": "upper", "sequence": "seq08"}
    assert f.depth.dtype == np.uint16 and f.depth_unit == 1e-3
    assert f.color is not None and f.color.shape == (48, 64, 3)
    for name in ("fx", "fy", "cx", "cy"):
        assert getattr(f.intrinsics, name) == pytest.approx(getattr(OCID_K, name), abs=1e-5)
    floor = ds.frame(ids[4])
    assert floor.background_ids == (0, 1)
    assert floor.attributes == {
        "dataset": "YCB10",
        "location": "floor",
        "camera": "lower",
        "subset": "cuboid",
        "sequence": "seq04",
    }
    assert floor.instances[3].class_name == "cracker_box"
    assert floor.intrinsics.fx == pytest.approx(OCID_K.fx, abs=1e-9)  # ASCII float64 cloud
    assert ds.classes() == ["bowl", "cracker_box", "mug"]
    assert "camera" in ds.attribute_names()


def test_ocid_label_without_a_map_row_is_skipped(ocid_root: Path) -> None:
    (ocid_root / "classes.csv").write_text(
        "sequence,label,class\nARID20/table/top/seq08,3,mug\nYCB10/floor/bottom/cuboid/seq04,3,bowl\n"
    )
    f = open_dataset(ocid_root).frame("ocid/ARID20/table/top/seq08/result_2018-08-20-09-32-00")
    assert set(f.instances) == {3}
    assert f.skipped == {4: "label 4 of ARID20/table/top/seq08 has no row in classes.csv"}


def test_ocid_class_map_elsewhere_and_intrinsics_override(ocid_root: Path, tmp_path: Path) -> None:
    moved = tmp_path / "my_map.csv"
    shutil.move(ocid_root / "classes.csv", moved)
    shutil.rmtree(ocid_root / "ARID20" / "table" / "top" / "seq08" / "pcd")
    with pytest.raises(DatasetError, match=r"classes\.csv not found.*class_map=.*sequence,label,class"):
        open_dataset(ocid_root)
    ds = open_dataset(ocid_root, "ocid", class_map=moved)
    with pytest.raises(DatasetError, match=r"seq08/pcd has no \.pcd files.*intrinsics="):
        ds.frame(ds.frame_ids()[0])
    ds = open_dataset(ocid_root, class_map=moved, intrinsics=OCID_K)
    assert ds.frame(ds.frame_ids()[0]).intrinsics == OCID_K
    wrong = OCID_K.scaled(2.0)
    with pytest.raises(DatasetError, match=r"\.png: image is 64x48 but the given intrinsics are 128x96"):
        open_dataset(ocid_root, class_map=moved, intrinsics=wrong).frame(ds.frame_ids()[0])


def test_ocid_unknown_class(ocid_root: Path) -> None:
    ds = open_dataset(ocid_root, classes=["mug", "cracker_box"])
    with pytest.raises(
        DatasetError, match=r"classes\.csv: class 'bowl' is not one of the library's classes \['cracker_box', 'mug'\]"
    ):
        ds.frame(ds.frame_ids()[2])
    with pytest.raises(DatasetError, match="'bowl'"):
        ds.classes()


def test_ocid_class_map_errors(ocid_root: Path) -> None:
    m = ocid_root / "classes.csv"
    m.write_text("seq,id,name\nARID20/table/top/seq08,3,mug\n")
    with pytest.raises(
        DatasetError, match=r"classes\.csv:1: header .* expected a CSV with header 'sequence,label,class'"
    ):
        open_dataset(ocid_root)
    m.write_text("sequence,label,class\nARID20/table/top/seq08,three,mug\n")
    with pytest.raises(DatasetError, match=r"classes\.csv:2: label 'three' is not an integer"):
        open_dataset(ocid_root)
    m.write_text("sequence,label,class\nARID20/table/top/seq08,3\n")
    with pytest.raises(DatasetError, match=r"classes\.csv:2: row .* 3 non-empty fields"):
        open_dataset(ocid_root)
    m.write_text("sequence,label,class\nARID20/table/top/seq08,3,mug\nARID20/table/top/seq08,3,bowl\n")
    with pytest.raises(DatasetError, match=r"classes\.csv:3: .* is both 'mug' and 'bowl'"):
        open_dataset(ocid_root)
    m.write_text("sequence,label,class\nARID20/table/top/seq08,3,mug\n")
    with pytest.raises(DatasetError, match=r"no rows for sequence\(s\) \['YCB10/floor/bottom/cuboid/seq04'\]"):
        open_dataset(ocid_root)


def test_ocid_missing_companion_and_mismatched_sizes(ocid_root: Path) -> None:
    seq = ocid_root / "ARID20" / "table" / "top" / "seq08"
    stem = "result_2018-08-20-09-31-00"
    _png(seq / "rgb" / f"{stem}.png", np.zeros((24, 32, 3), np.uint8))
    ds = open_dataset(ocid_root)
    with pytest.raises(DatasetError) as err:
        ds.frame(f"ocid/ARID20/table/top/seq08/{stem}")
    msg = str(err.value)
    assert f"depth/{stem}.png" in msg and f"rgb/{stem}.png" in msg and "(48, 64)" in msg and "(24, 32)" in msg
    (seq / "label" / f"{stem}.png").unlink()
    with pytest.raises(DatasetError, match=rf"label/{stem}\.png is missing \(found depth/{stem}\.png"):
        open_dataset(ocid_root)


def test_ocid_no_frames(tmp_path: Path) -> None:
    (tmp_path / "ocid" / "ARID20" / "floor" / "top" / "seq01" / "depth").mkdir(parents=True)
    with pytest.raises(DatasetError, match=r"no OCID frames found under .*ocid"):
        open_dataset(tmp_path / "ocid")


# --------------------------------------------------------------------------- thor scenes
@pytest.fixture(scope="module")
def thor_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from thor.synthetic.scenes import LOWER_CAMERA, SceneParams, generate_scenes
    from thor.synthetic.views import DEFAULT_INTRINSICS

    root = tmp_path_factory.mktemp("thor_scenes")
    params = SceneParams(n_objects=(3, 4), intrinsics=DEFAULT_INTRINSICS.scaled(0.25), noise=None)
    generate_scenes(None, root, 1, seed=3, params=params)
    params1 = SceneParams(n_objects=(2, 2), intrinsics=DEFAULT_INTRINSICS.scaled(0.25), cameras=(LOWER_CAMERA,))
    generate_scenes(None, root / "other", 1, seed=4, params=params1)
    return root


def test_thor_round_trip(thor_root: Path) -> None:
    from thor.synthetic.scene_format import list_frames, read_frame

    ds = open_dataset(thor_root)
    assert isinstance(ds, ThorSceneDataset) and ds.kind == "thor"
    # Named with the folder, so frames of two seed folders never share an id.
    assert ds.frame_ids() == [f"thor/{thor_root.name}/0000_lower", f"thor/{thor_root.name}/0000_upper"]
    assert open_dataset(thor_root / "other").frame_ids() == ["thor/other/0000_lower"]
    names: set[str] = set()
    for path, f in zip(list_frames(thor_root), ds, strict=True):
        sf = read_frame(path)
        present = set(np.unique(sf.labels).tolist()) - {0}
        assert set(f.instances) == present and present
        for k, g in f.instances.items():
            info = sf.instances[k]
            assert g.class_name == info.class_name and g.instance_id == k
            assert g.attributes == {"occlusion": info.occlusion, "truncated": "yes" if info.truncated else "no"}
        names |= {sf.instances[k].class_name for k in sf.instances}
        assert np.array_equal(f.depth, sf.depth) and np.array_equal(f.labels, sf.labels)
        assert f.depth_unit == sf.depth_unit == 1e-3 and f.intrinsics == sf.intrinsics
        assert f.attributes == {"camera": sf.camera, "seed": "3"}
        assert f.background_ids == (0,) and f.color is None and f.skipped == {}
    assert ds.classes() == sorted(names)
    assert set(ds.attribute_names()) == {"camera", "occlusion", "seed", "truncated"}


def test_thor_unknown_class_and_bad_metadata(thor_root: Path, tmp_path: Path) -> None:
    ds = open_dataset(thor_root, classes=["nothing"])
    with pytest.raises(
        DatasetError, match=r"0000_lower\.json: class '\w+' is not one of the library's classes \['nothing'\]"
    ):
        ds.frame(f"thor/{thor_root.name}/0000_lower")
    root = tmp_path / "scenes"
    shutil.copytree(thor_root / "other", root)
    (root / "0000_lower_labels.png").unlink()
    with pytest.raises(DatasetError, match=r"0000_lower_labels\.png \(named in .*0000_lower\.json\) does not exist"):
        open_dataset(root).frame("thor/scenes/0000_lower")


def test_thor_mismatched_image_size(thor_root: Path, tmp_path: Path) -> None:
    root = tmp_path / "scenes"
    shutil.copytree(thor_root / "other", root)
    _png(root / "0000_lower_labels.png", np.zeros((10, 10), np.uint8))
    with pytest.raises(DatasetError, match=r"0000_lower_labels\.png: image shape \(10, 10\) differs"):
        open_dataset(root, "thor").frame("thor/scenes/0000_lower")


def test_thor_no_frames_and_parameters(tmp_path: Path, thor_root: Path) -> None:
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match=r"no thor scene frames found in .*empty"):
        open_dataset(tmp_path / "empty", "thor")
    with pytest.raises(InvalidParameterError, match="own intrinsics"):
        open_dataset(thor_root, intrinsics=OCID_K)
    with pytest.raises(InvalidParameterError, match="class_map is for OCID only"):
        open_dataset(thor_root, class_map=tmp_path / "x.csv")


# --------------------------------------------------------------------------- detection
def test_auto_detection(uwis_root: Path, ocid_root: Path, thor_root: Path) -> None:
    assert detect_layout(uwis_root) == "uwis"
    assert detect_layout(ocid_root) == "ocid"
    assert detect_layout(thor_root) == "thor"


def test_open_dataset_bad_paths_and_kinds(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match=r"dataset path .*nowhere does not exist"):
        open_dataset(tmp_path / "nowhere")
    (tmp_path / "file.txt").write_text("x")
    with pytest.raises(DatasetError, match=r"file\.txt is a file"):
        open_dataset(tmp_path / "file.txt")
    (tmp_path / "junk" / "stuff").mkdir(parents=True)
    (tmp_path / "junk" / "notes.json").write_text('{"hello": 1}')
    with pytest.raises(DatasetError) as err:
        open_dataset(tmp_path / "junk")
    msg = str(err.value)
    assert "junk: dataset layout not recognized" in msg and "\n" not in msg
    assert "uwis: <video>/images/" in msg and "ocid: seq*/" in msg and "thor: <id>.json" in msg
    assert "ycbv: data/<video>/" in msg
    with pytest.raises(InvalidParameterError, match="kind='linemod'"):
        open_dataset(tmp_path / "junk", "linemod")
