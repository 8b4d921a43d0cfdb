"""Camera intrinsics, depth conversion and back-projection."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from thor.camera import CameraIntrinsics, backproject, depth_to_metres
from thor.errors import FrameError, IntrinsicsError, InvalidParameterError

K = CameraIntrinsics(fx=920.458618, fy=921.8078, cx=626.486084, cy=358.848206, width=1280, height=720)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("fx", 0.0),
        ("fx", -1.0),
        ("fy", 0.0),
        ("fy", -500.0),
        ("cx", math.nan),
        ("fx", math.inf),
        ("width", 0),
        ("height", -3),
        ("width", 2.5),
    ],
)
def test_bad_intrinsics_name_field_and_value(field: str, value: float) -> None:
    kwargs = dict(fx=500.0, fy=500.0, cx=320.0, cy=240.0, width=640, height=480)
    kwargs[field] = value
    with pytest.raises(IntrinsicsError, match=field) as info:
        CameraIntrinsics(**kwargs)  # type: ignore[arg-type]
    assert repr(value) in str(info.value)


@pytest.mark.parametrize(
    "data, problem",
    [
        ({"fx": 1.0}, "missing field"),
        ({**K.to_dict(), "depth_scale": 1000.0}, "unknown field"),
        ([1, 2, 3], "expected a mapping"),
    ],
)
def test_intrinsics_from_dict_is_strict(data: object, problem: str) -> None:
    # thor's own files carry exactly the six fields; read() is the lenient reader of camera files.
    with pytest.raises(IntrinsicsError, match=problem):
        CameraIntrinsics.from_dict(data)  # type: ignore[arg-type]


def test_intrinsics_json_roundtrip_flat_and_open3d(tmp_path: Path) -> None:
    path = tmp_path / "k.json"
    assert K.save(path) == path
    assert K.to_dict() == json.loads(path.read_text()) == json.loads(K.to_json())
    assert CameraIntrinsics.read(path) == K
    assert CameraIntrinsics.from_dict(K.to_dict()) == K
    o3d_path = tmp_path / "o3d.json"
    o3d.io.write_pinhole_camera_intrinsic(str(o3d_path), K.to_open3d())
    assert CameraIntrinsics.read(o3d_path) == K
    assert CameraIntrinsics.from_open3d(K.to_open3d()) == K
    np.testing.assert_array_equal(K.matrix, K.to_open3d().intrinsic_matrix)


def test_intrinsics_json_errors(tmp_path: Path) -> None:
    with pytest.raises(IntrinsicsError, match="missing key"):
        CameraIntrinsics.read({"fx": 1.0, "fy": 1.0})
    with pytest.raises(IntrinsicsError, match="does not exist"):
        CameraIntrinsics.read(tmp_path / "nope.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(IntrinsicsError, match="not valid JSON"):
        CameraIntrinsics.read(bad)
    with pytest.raises(IntrinsicsError, match="fx"):
        CameraIntrinsics.read({"width": 4, "height": 4, "intrinsic_matrix": [0, 0, 0, 0, 1, 0, 2, 2, 1]})


def test_real_camera_json(realscenes_dir: Path) -> None:
    k = CameraIntrinsics.read(realscenes_dir / "ycbv-demo" / "camera.json")
    assert (k.width, k.height) == (640, 480)
    assert k.fx == pytest.approx(1066.778)


def test_depth_to_metres_units_range_and_invalid() -> None:
    raw = np.array([[0, 250, 300], [2500, 2600, 65535]], dtype=np.uint16)
    m = depth_to_metres(raw, depth_unit=0.001, depth_range=(0.26, 2.5))
    expected = np.array([[np.nan, np.nan, 0.3], [2.5, np.nan, np.nan]])
    np.testing.assert_array_equal(np.isnan(m), np.isnan(expected))
    np.testing.assert_allclose(m[~np.isnan(m)], expected[~np.isnan(expected)])
    assert m.dtype == np.float64
    f = depth_to_metres(np.array([[np.nan, -1.0, 0.7]]), depth_unit=1.0, depth_range=None)
    assert np.isnan(f[0, 0]) and np.isnan(f[0, 1]) and f[0, 2] == 0.7
    scaled = depth_to_metres(np.array([[10000]], dtype=np.uint16), depth_unit=1e-4, depth_range=None)
    assert scaled[0, 0] == pytest.approx(1.0)
    with pytest.raises(InvalidParameterError, match="depth_unit"):
        depth_to_metres(raw, depth_unit=0.0)
    with pytest.raises(InvalidParameterError, match="depth_range"):
        depth_to_metres(raw, depth_range=(1.0, 0.5))
    with pytest.raises(FrameError, match="2-D"):
        depth_to_metres(np.zeros((2, 2, 2)))


def test_backproject_matches_open3d() -> None:
    rng = np.random.default_rng(0)
    k = CameraIntrinsics(fx=600.0, fy=610.0, cx=319.3, cy=241.7, width=640, height=480)
    raw = rng.integers(0, 3000, size=(480, 640)).astype(np.uint16)
    raw[rng.random(raw.shape) < 0.2] = 0
    points, pixels = backproject(depth_to_metres(raw, 0.001, None), k)
    cloud = o3d.geometry.PointCloud.create_from_depth_image(
        o3d.geometry.Image(raw), k.to_open3d(), depth_scale=1000.0, depth_trunc=1e6
    )
    reference = np.asarray(cloud.points)
    assert points.shape == reference.shape
    np.testing.assert_allclose(points, reference, atol=1e-6)  # Open3D computes in float32
    assert np.all(np.diff(pixels) > 0)
    assert np.all(raw.reshape(-1)[pixels] > 0)


@settings(max_examples=50, deadline=None)
@given(
    row=st.integers(0, 719),
    col=st.integers(0, 1279),
    z=st.floats(0.1, 5.0),
)
def test_backproject_reprojects_to_its_pixel(row: int, col: int, z: float) -> None:
    depth = np.full(K.shape, np.nan)
    depth[row, col] = z
    points, pixels = backproject(depth, K)
    assert pixels.tolist() == [row * K.width + col]
    uvw = K.matrix @ points[0]
    np.testing.assert_allclose(uvw[:2] / uvw[2], [col, row], atol=1e-9)
    assert points[0, 2] == z


def test_backproject_mask_and_shape_errors() -> None:
    depth = np.ones(K.shape)
    mask = np.zeros(K.shape, dtype=bool)
    mask[10, 20] = True
    points, pixels = backproject(depth, K, mask)
    assert pixels.tolist() == [10 * 1280 + 20] and points.shape == (1, 3)
    with pytest.raises(FrameError, match="intrinsics"):
        backproject(np.ones((480, 640)), K)
    with pytest.raises(FrameError, match="mask shape"):
        backproject(depth, K, np.ones((2, 2), dtype=bool))
    with pytest.raises(FrameError, match="bool"):
        backproject(depth, K, np.ones(K.shape, dtype=np.uint8))


def test_scaled_intrinsics_keep_rays() -> None:
    half = K.scaled(0.5)
    assert (half.width, half.height) == (640, 360)
    # The ray through the centre of full-res pixel block (2r..2r+1, 2c..2c+1) is the ray
    # through half-res pixel (r, c).
    ray_full = np.linalg.solve(K.matrix, [2 * 7 + 0.5, 2 * 5 + 0.5, 1.0])
    ray_half = np.linalg.solve(half.matrix, [7.0, 5.0, 1.0])
    np.testing.assert_allclose(ray_full, ray_half, atol=1e-12)
    with pytest.raises(InvalidParameterError):
        K.scaled(0.0)


def test_read_depth_unit(tmp_path: Path) -> None:
    from thor.camera import read_depth_unit

    path = tmp_path / "cam.json"
    path.write_text(json.dumps({**K.to_dict(), "depth_scale": 10000.0}))
    assert read_depth_unit(path) == pytest.approx(1e-4)
    K.save(path)
    assert read_depth_unit(path) is None  # no depth_scale: the caller's default applies
    for bad, problem in (("x", "not a number"), (0.0, "outside"), (1e9, "outside"), (True, "not a number")):
        path.write_text(json.dumps({**K.to_dict(), "depth_scale": bad}))
        with pytest.raises(IntrinsicsError, match=problem):
            read_depth_unit(path)
    path.write_text("[" * 100000)
    with pytest.raises(IntrinsicsError, match="cannot read"):
        read_depth_unit(path)


@pytest.mark.shared_data
def test_real_camera_depth_scale(realscenes_dir: Path) -> None:
    from thor.camera import read_depth_unit

    assert read_depth_unit(realscenes_dir / "ycbv-demo" / "camera.json") == pytest.approx(1e-4)


def test_from_matrix_is_the_inverse_of_matrix() -> None:
    assert CameraIntrinsics.from_matrix(K.matrix, K.width, K.height) == K
    with pytest.raises(IntrinsicsError, match="3x3"):
        CameraIntrinsics.from_matrix(np.eye(2), K.width, K.height)
    with pytest.raises(IntrinsicsError, match="fx"):
        CameraIntrinsics.from_matrix(np.diag([0.0, 500.0, 1.0]), K.width, K.height)


ROS1_ECHO = """header:
  seq: 12
  stamp:
    secs: 1700000000
    nsecs: 5
  frame_id: "camera_color_optical_frame"
height: 480
width: 640
distortion_model: "plumb_bob"
D: [0.0, 0.0, 0.0, 0.0, 0.0]
K: [615.5, 0.0, 320.25, 0.0, 616.0, 240.75, 0.0, 0.0, 1.0]
R: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
P: [615.5, 0.0, 320.25, 0.0, 0.0, 616.0, 240.75, 0.0, 0.0, 0.0, 1.0, 0.0]
binning_x: 0
binning_y: 0
roi:
  x_offset: 0
  y_offset: 0
  height: 0
  width: 0
  do_rectify: False
---
"""

ROS2_ECHO = ROS1_ECHO.replace("\nD:", "\nd:").replace("\nK:", "\nk:").replace("\nR:", "\nr:").replace("\nP:", "\np:")

CALIBRATION_FILE = """image_width: 640
image_height: 480
camera_name: realsense
camera_matrix:
  rows: 3
  cols: 3
  data: [615.5, 0, 320.25, 0, 616, 240.75, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0, 0, 0, 0, 0]
"""

K_LINE = "K: [615.5, 0.0, 320.25, 0.0, 616.0, 240.75, 0.0, 0.0, 1.0]"
ROS_K = CameraIntrinsics(fx=615.5, fy=616.0, cx=320.25, cy=240.75, width=640, height=480)


@pytest.mark.parametrize(
    ("text", "name"), [(ROS1_ECHO, "echo.yaml"), (ROS2_ECHO, "echo2.yml"), (CALIBRATION_FILE, "calib.yaml")]
)
def test_ros_camera_info_yaml(text: str, name: str, tmp_path: Path) -> None:
    from thor.camera import read_depth_unit

    path = tmp_path / name
    path.write_text(text)
    assert CameraIntrinsics.read(path) == ROS_K
    assert read_depth_unit(path) is None  # CameraInfo states no depth scale


@pytest.mark.parametrize(
    ("change", "problem"),
    [
        ((K_LINE, "K: [615.5, 0.0, 320.25]"), "9 numbers"),
        ((K_LINE, "K: [0, 0, 0, 0, 0, 0, 0, 0, 0]"), "pinhole"),
        ((K_LINE, "K: [6000000000.0, 0, 320, 0, 6000000000.0, 240, 0, 0, 1]"), "fx"),
        (("K: [615.5, 0.0, 320.25", "K: [yes, 0.0, 320.25"), "9 numbers"),
        (("\nwidth: 640", "\nwide: 640"), r"missing key\(s\) \['width'\]"),
        (("\n---\n", "\n---\nheight: 2\n"), "single document"),
        (("height: 480", "height: [480"), "not valid YAML"),
    ],
)
def test_ros_camera_info_errors_name_the_field(change: tuple[str, str], problem: str, tmp_path: Path) -> None:
    path = tmp_path / "camera_info.yaml"
    path.write_text(ROS1_ECHO.replace(*change))
    with pytest.raises(IntrinsicsError, match=problem):
        CameraIntrinsics.read(path)


def test_a_yaml_list_is_not_a_camera(tmp_path: Path) -> None:
    path = tmp_path / "list.yaml"
    path.write_text("- 1\n- 2\n")
    with pytest.raises(IntrinsicsError, match="expected a mapping of camera fields, got list"):
        CameraIntrinsics.read(path)
