"""The Rust frame kernel behind thor.frames.extract_instances / occlusion_boundary against the
NumPy implementation it replaced (thor.testing.oracles): bit-identical points, identical boundary
flags, pixels, colours and instance sets, the same errors; and the kernel's own refusals."""

from __future__ import annotations

import math
import re
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from numpy.typing import NDArray

from thor import _tops
from thor.camera import CameraIntrinsics
from thor.errors import FrameError, InvalidParameterError
from thor.frames import FrameParams, InstanceResult, extract_instances, occlusion_boundary
from thor.testing.oracles import numpy_extract_instances, numpy_occlusion_boundary

DEPTH_TYPES = [np.uint16, np.float32, np.float64, np.uint8, np.int32, np.int64, np.uint64, np.float16, np.longdouble]
LABEL_TYPES = [np.uint8, np.uint16, np.uint32, np.uint64, np.int8, np.int16, np.int32, np.int64]


def assert_same(got: dict[int, InstanceResult], want: dict[int, InstanceResult]) -> None:
    """Same ids in the same order; per instance the same error or the same cloud, bit for bit."""
    assert list(got) == list(want)
    for inst, g in got.items():
        w = want[inst]
        assert (g.instance_id, g.stage, type(g.error), str(g.error)) == (
            w.instance_id,
            w.stage,
            type(w.error),
            str(w.error),
        )
        if w.cloud is None:
            assert g.cloud is None
            continue
        assert g.cloud is not None
        gc, wc = g.cloud, w.cloud
        assert gc.instance_id == wc.instance_id and gc.n_pixels == wc.n_pixels
        assert gc.points.dtype == np.float64 and gc.points.shape == wc.points.shape
        assert gc.points.tobytes() == wc.points.tobytes()  # bit-identical, NaN/-0.0 included
        assert gc.boundary.dtype == np.bool_ and np.array_equal(gc.boundary, wc.boundary)
        assert gc.pixels.dtype == np.intp and np.array_equal(gc.pixels, wc.pixels)
        if wc.colors is None:
            assert gc.colors is None
        else:
            assert gc.colors is not None and gc.colors.tobytes() == wc.colors.tobytes()


def camera(h: int, w: int, fx: float = 500.0, fy: float = 480.0, cx: float | None = None, cy: float | None = None):
    return CameraIntrinsics(
        fx=fx, fy=fy, cx=(w - 1) / 2 if cx is None else cx, cy=(h - 1) / 2 if cy is None else cy, width=w, height=h
    )


def both(depth: NDArray[Any], labels: NDArray[Any], intr: CameraIntrinsics, **kw: Any) -> None:
    """extract_instances and occlusion_boundary agree with the oracle on this frame."""
    assert_same(extract_instances(depth, labels, intr, **kw), numpy_extract_instances(depth, labels, intr, **kw))
    params = kw.get("params", FrameParams())
    got = occlusion_boundary(labels, depth, params)
    assert got.dtype == np.bool_
    assert np.array_equal(got, numpy_occlusion_boundary(labels, depth, params))


def depth_elements(dtype: Any) -> st.SearchStrategy[Any]:
    dt = np.dtype(dtype)
    if dt.kind in "ui":
        info = np.iinfo(dt)
        special = [0, int(info.max), int(info.min)]
        return st.one_of(st.sampled_from(special), st.integers(max(int(info.min), -5), min(int(info.max), 3000)))
    width = {2: 16, 4: 32}.get(dt.itemsize, 64)
    special = [0.0, -0.0, -1.0, math.nan, math.inf, -math.inf]
    metres = st.floats(0.0, 3000.0, width=width)
    return st.one_of(st.sampled_from(special), metres)


@st.composite
def frames(draw: st.DrawFn) -> tuple[NDArray[Any], NDArray[Any], CameraIntrinsics, dict[str, Any]]:
    h, w = draw(st.integers(1, 9)), draw(st.integers(1, 9))
    d_type = draw(st.sampled_from(DEPTH_TYPES))
    l_type = draw(st.sampled_from(LABEL_TYPES))
    info = np.iinfo(l_type)
    pool = draw(
        st.lists(
            st.one_of(
                st.integers(int(info.min), int(info.max)), st.sampled_from([0, 1, 2, int(info.max), int(info.min)])
            ),
            min_size=1,
            max_size=5,
        )
    )
    labels = draw(hnp.arrays(l_type, (h, w), elements=st.sampled_from(pool)))
    depth = draw(hnp.arrays(d_type, (h, w), elements=depth_elements(d_type)))
    unit = draw(st.sampled_from([0.001, 1.0, 1e-4, 0.01]))
    depth_range = draw(st.sampled_from([(0.26, 2.5), None, (0.0, 1.0), (0.5, math.inf)]))
    background = draw(st.sampled_from([(0,), (0, 1), (), (-1,), (2**70, 0), (int(info.max),)]))
    margin = draw(st.sampled_from([0.0, 0.05, 1.0]))
    params = FrameParams(depth_unit=unit, depth_range=depth_range, background_ids=background, occlusion_margin=margin)
    fx, fy = draw(st.floats(1.0, 1e4)), draw(st.floats(1.0, 1e4))
    cx, cy = draw(st.floats(-100.0, w + 100.0)), draw(st.floats(-100.0, h + 100.0))
    intr = CameraIntrinsics(fx=fx, fy=fy, cx=cx, cy=cy, width=w, height=h)
    kw: dict[str, Any] = {"params": params}
    color_type = draw(st.sampled_from([None, np.uint8, np.float32, np.float64, np.float16, np.longdouble]))
    if color_type is not None:
        width = 16 if color_type is np.float16 else 32
        elements = st.integers(0, 255) if color_type is np.uint8 else st.floats(0.0, 1.0, width=width)
        kw["color"] = draw(hnp.arrays(color_type, (h, w, 3), elements=elements))
    if draw(st.booleans()):
        ids = draw(st.lists(st.sampled_from(pool + [7, 12345]), max_size=4))
        kw["instance_ids"] = [i for i in ids if i not in params.background_ids]
    return depth, labels, intr, kw


@settings(max_examples=300, deadline=None)
@given(frame=frames())
def test_kernel_matches_numpy_oracle(
    frame: tuple[NDArray[Any], NDArray[Any], CameraIntrinsics, dict[str, Any]],
) -> None:
    depth, labels, intr, kw = frame
    both(depth, labels, intr, **kw)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), shape=st.tuples(st.integers(20, 90), st.integers(20, 120)))
def test_kernel_matches_oracle_on_blob_frames(seed: int, shape: tuple[int, int]) -> None:
    """Larger frames of overlapping rectangles (long label runs, real occlusions) with holes."""
    rng = np.random.default_rng(seed)
    h, w = shape
    labels = np.zeros(shape, dtype=np.uint16)
    depth = np.full(shape, 1500, dtype=np.uint16)
    for k in range(1, int(rng.integers(1, 8))):
        r0, c0 = int(rng.integers(0, h)), int(rng.integers(0, w))
        r1, c1 = r0 + int(rng.integers(1, h)), c0 + int(rng.integers(1, w))
        z = rng.integers(300, 1400)
        region = (slice(r0, r1), slice(c0, c1))
        nearer = depth[region] > z
        labels[region] = np.where(nearer, k, labels[region])
        depth[region] = np.where(nearer, z + rng.integers(0, 40, nearer.shape), depth[region])
    depth[rng.random(shape) < 0.05] = 0
    intr = camera(h, w, cx=float(rng.uniform(0, w)), cy=float(rng.uniform(0, h)))
    both(depth, labels, intr)
    both(depth.astype(np.float32) * 0.001, labels.astype(np.int64), intr, params=FrameParams(depth_unit=1.0))
    both(depth, labels, intr, params=FrameParams(occlusion_margin=0.02, background_ids=(0, 3)))


# -- edge cases --------------------------------------------------------------------------------


def test_all_background_and_empty_label_maps() -> None:
    depth = np.full((4, 5), 800, dtype=np.uint16)
    labels = np.zeros((4, 5), dtype=np.uint8)
    assert extract_instances(depth, labels, camera(4, 5)) == {}
    both(depth, labels, camera(4, 5))
    both(depth, labels, camera(4, 5), instance_ids=[3])  # requested but absent: an error result
    empty = np.zeros((0, 5), dtype=np.uint8)
    with pytest.raises(FrameError, match="empty"):
        occlusion_boundary(empty, np.zeros((0, 5), dtype=np.uint16))


def test_one_pixel_image() -> None:
    for lab, z in ((1, 700), (0, 700), (1, 0), (5, 3000)):
        depth = np.array([[z]], dtype=np.uint16)
        labels = np.array([[lab]], dtype=np.uint8)
        both(depth, labels, camera(1, 1))
    res = extract_instances(np.array([[700]], dtype=np.uint16), np.array([[1]], dtype=np.uint8), camera(1, 1))
    cloud = res[1].cloud
    assert cloud is not None and cloud.boundary.tolist() == [True]  # a border pixel


def test_instances_only_on_the_border() -> None:
    labels = np.zeros((6, 7), dtype=np.int32)
    labels[0, :] = 1
    labels[:, -1] = 2
    labels[-1, 2:5] = 3
    depth = np.full((6, 7), 900, dtype=np.uint16)
    depth[0, 3] = 0
    both(depth, labels, camera(6, 7))
    res = extract_instances(depth, labels, camera(6, 7))
    assert all(r.cloud is not None and r.cloud.boundary.all() for r in res.values())


def test_nan_and_inf_depth_in_float_images() -> None:
    labels = np.array([[0, 0, 0, 0], [0, 1, 2, 0], [0, 1, 2, 0], [0, 0, 0, 0]], dtype=np.uint8)
    for dtype in (np.float32, np.float64):
        depth = np.full((4, 4), 0.9, dtype=dtype)
        depth[1, 1] = np.nan
        depth[2, 2] = np.inf
        depth[1, 2] = -np.inf
        for depth_range in ((0.26, 2.5), None):
            params = FrameParams(depth_unit=1.0, depth_range=depth_range)
            both(depth, labels, camera(4, 4), params=params)
            res = extract_instances(depth, labels, camera(4, 4), params=params)
            assert res[1].cloud is not None and res[1].cloud.pixels.tolist() == [9]
            assert res[1].cloud.n_pixels == 2
            assert res[2].error is not None  # -inf and +inf: no finite valid depth


def test_huge_and_negative_labels() -> None:
    u64 = np.array([[2**64 - 1, 0, 2**63], [2**64 - 1, 2**63, 5]], dtype=np.uint64)
    i64 = np.array([[-(2**63), -1, 0], [2**63 - 1, -1, -(2**63)]], dtype=np.int64)
    i8 = np.array([[-128, -1, 0], [127, -1, 1]], dtype=np.int8)
    depth = np.array([[500, 600, 700], [800, 900, 1000]], dtype=np.uint16)
    for labels in (u64, i64, i8):
        for background in ((0,), (-1, 0), (2**64 - 1,), (-(2**63),), ()):
            both(depth, labels, camera(2, 3), params=FrameParams(background_ids=background))
    res = extract_instances(depth, u64, camera(2, 3))
    assert list(res) == [5, 2**63, 2**64 - 1]
    res = extract_instances(depth, i64, camera(2, 3), params=FrameParams(background_ids=()))
    assert list(res) == [-(2**63), -1, 0, 2**63 - 1]


def test_strided_and_byte_swapped_inputs() -> None:
    rng = np.random.default_rng(3)
    depth = rng.integers(0, 2000, (10, 12)).astype(np.uint16)
    labels = rng.integers(0, 4, (10, 12)).astype(np.int32)
    color = rng.integers(0, 256, (10, 12, 3)).astype(np.uint8)
    both(depth.T, labels.T, camera(12, 10))  # Fortran-ordered views
    both(depth.T, labels.T, camera(12, 10), color=color.transpose(1, 0, 2))
    both(depth, labels, camera(10, 12), color=(color / 255.0).astype(">f8"))
    both(depth[::2, ::3], labels[::2, ::3], camera(5, 4), color=color[::2, ::3])
    both(depth[::2, ::3], labels[::2, ::3], camera(5, 4))
    both(depth.astype(">u2"), labels.astype(">i4"), camera(10, 12))
    both(depth.astype(">f8") * 0.001, labels.astype(">u8"), camera(10, 12), params=FrameParams(depth_unit=1.0))


def _unaligned(a: np.ndarray) -> np.ndarray:
    """A C-contiguous copy of ``a`` whose data starts one byte into a buffer (not aligned)."""
    buf = bytearray(a.nbytes + 1)
    out = np.frombuffer(buf, dtype=a.dtype, count=a.size, offset=1).reshape(a.shape)
    out[...] = a
    return out


def test_unaligned_inputs() -> None:
    # What a Dask worker receives: arrays deserialized from a network frame at any offset.
    rng = np.random.default_rng(4)
    depth = rng.integers(0, 2000, (10, 12)).astype(np.uint16)
    labels = rng.integers(0, 4, (10, 12)).astype(np.int32)
    color = rng.random((10, 12, 3))
    d, lab, c = _unaligned(depth), _unaligned(labels), _unaligned(color)
    assert not (d.flags.aligned or lab.flags.aligned or c.flags.aligned) and d.flags.c_contiguous
    both(d, lab, camera(10, 12), color=c)


# -- bad input: the same typed errors as the NumPy implementation ---------------------------------


def _bad_frames() -> list[tuple[str, tuple[Any, ...], dict[str, Any]]]:
    depth = np.full((4, 5), 800, dtype=np.uint16)
    labels = np.ones((4, 5), dtype=np.uint8)
    k = camera(4, 5)
    return [
        ("labels shape", (depth, labels[:, :4], k), {}),
        ("intrinsics shape", (depth[:3], labels[:3], k), {}),
        ("3-D depth", (depth[None], labels[None], k), {}),
        ("float labels", (depth, labels.astype(np.float64), k), {}),
        ("bool labels", (depth, labels.astype(bool), k), {}),
        ("complex depth", (depth.astype(np.complex128), labels, k), {}),
        ("object depth", (depth.astype(object), labels, k), {}),
        ("colour shape", (depth, labels, k, np.zeros((4, 5), dtype=np.uint8)), {}),
        ("colour dtype", (depth, labels, k, np.zeros((4, 5, 3), dtype=np.int32)), {}),
        ("background instance", (depth, labels, k), {"instance_ids": [0, 1]}),
    ]


@pytest.mark.parametrize(("case", "args", "kw"), _bad_frames(), ids=[c[0] for c in _bad_frames()])
def test_bad_frames_raise_the_oracles_errors(case: str, args: tuple[Any, ...], kw: dict[str, Any]) -> None:
    with pytest.raises((FrameError, InvalidParameterError)) as want:
        numpy_extract_instances(*args, **kw)
    with pytest.raises(want.type, match="^" + re.escape(str(want.value)) + "$"):
        extract_instances(*args, **kw)


def test_occlusion_boundary_refuses_non_numeric_images() -> None:
    depth = np.full((3, 3), 800, dtype=np.uint16)
    labels = np.ones((3, 3), dtype=np.uint8)
    with pytest.raises(FrameError, match="label map dtype float64 must be an integer type"):
        occlusion_boundary(labels.astype(np.float64), depth)
    with pytest.raises(FrameError, match="depth image dtype complex128 is neither integer nor float"):
        occlusion_boundary(labels, depth.astype(np.complex128))
    with pytest.raises(FrameError, match="must be equal and 2-D"):
        occlusion_boundary(labels[None], depth[None])


# -- the kernel's own refusals (thor._tops called directly) -----------------------------------------

KW = {"depth_unit": 0.001, "depth_min": 0.26, "depth_max": 2.5, "occlusion_margin": 0.0}
CAM = {"fx": 500.0, "fy": 500.0, "cx": 2.0, "cy": 1.5}


def _kernel(depth: Any, labels: Any, background: Any, **kw: Any) -> Any:
    return _tops.extract_instances(depth, labels, background, **{**CAM, **KW, **kw})


def test_kernel_refuses_malformed_arrays() -> None:
    depth = np.full((4, 5), 800, dtype=np.uint16)
    labels = np.ones((4, 5), dtype=np.uint8)
    bg = np.zeros(1, dtype=np.uint8)
    cases: list[tuple[tuple[Any, Any, Any], str]] = [
        ((depth.astype(np.int32), labels, bg), "depth must be a 2-D uint16, float32 or float64 array"),
        ((depth[0], labels[0], bg), "depth must be a 2-D"),
        ((depth, labels.astype(np.int8), bg), "labels must be a 2-D uint8"),
        ((depth, labels.astype(np.float64), bg), "labels must be a 2-D uint8"),
        ((depth, labels, bg.astype(np.int64)), "background must be a 1-D array of the label map's dtype"),
        ((depth, labels, [0]), "background must be a 1-D array"),
        ((depth, labels[:, :4], bg), r"label map shape \[4, 4\] differs from depth image shape \[4, 5\]"),
        ((depth.T, labels.T, bg), "depth must be C-contiguous"),
        ((depth, np.asfortranarray(labels), bg), "labels must be C-contiguous"),
        ((depth[:0], labels[:0], bg), "frame: image size 5x0 .* is empty"),
    ]
    for args, message in cases:
        with pytest.raises(FrameError, match=message):
            _kernel(*args)
        with pytest.raises(FrameError, match=message):
            _tops.occlusion_boundary(*args, **KW)


def test_kernel_refuses_malformed_colour_images() -> None:
    depth = np.full((4, 5), 800, dtype=np.uint16)
    labels = np.ones((4, 5), dtype=np.uint8)
    bg = np.zeros(1, dtype=np.uint8)
    color = np.zeros((4, 5, 3), dtype=np.uint8)
    cases: list[tuple[Any, str]] = [
        (color.astype(np.int32), "color must be a 3-D .H, W, 3. uint8, float32 or float64 array"),
        (color[..., 0], "color must be a 3-D"),
        (color[:, :4], r"colour image shape \[4, 4, 3\] must be \[4, 5, 3\]"),
        (np.zeros((4, 5, 4), dtype=np.float32), r"colour image shape \[4, 5, 4\]"),
        (np.asfortranarray(color), "color must be C-contiguous"),
    ]
    for bad, message in cases:
        with pytest.raises(FrameError, match=message):
            _kernel(depth, labels, bg, color=bad)
    *_, clouds = _kernel(depth, labels, bg, color=np.full((4, 5, 3), 51, dtype=np.uint8))
    assert clouds[0][3].tolist() == [[0.2, 0.2, 0.2]] * 20


@pytest.mark.parametrize(
    ("name", "value", "message"),
    [
        ("fx", 0.0, "fx = 0.0: focal length must be a finite number of pixels > 0"),
        ("fy", math.nan, "fy = NaN: focal length"),
        ("cx", math.inf, "cx = inf: principal point must be a finite number"),
        ("cy", -math.inf, "cy = -inf: principal point"),
        ("depth_unit", 0.0, "depth_unit = 0.0: must be a finite number of metres per raw unit > 0"),
        ("depth_unit", math.inf, "depth_unit = inf"),
        ("depth_min", -0.1, "depth_min = -0.1: must be a finite depth >= 0 metres"),
        ("depth_min", math.nan, "depth_min = NaN"),
        ("depth_max", 0.26, "depth_max = 0.26: must be > depth_min"),
        ("depth_max", math.nan, "depth_max = NaN"),
        ("occlusion_margin", -1.0, "occlusion_margin = -1.0: must be >= 0 metres"),
        ("occlusion_margin", math.nan, "occlusion_margin = NaN"),
    ],
)
def test_kernel_refuses_bad_parameters(name: str, value: float, message: str) -> None:
    depth = np.full((4, 5), 800, dtype=np.uint16)
    labels = np.ones((4, 5), dtype=np.uint8)
    bg = np.zeros(1, dtype=np.uint8)
    with pytest.raises(InvalidParameterError, match="^" + message):
        _kernel(depth, labels, bg, **{name: value})
    if name in KW:
        with pytest.raises(InvalidParameterError, match="^" + message):
            _tops.occlusion_boundary(depth, labels, bg, **{**KW, name: value})


def test_kernel_accepts_unbounded_range_and_margin() -> None:
    depth = np.array([[800.0, 900.0], [math.inf, 1e300]])
    labels = np.array([[1, 2], [1, 2]], dtype=np.int64)
    ids, n_pixels, clouds = _kernel(
        depth, labels, np.zeros(1, dtype=np.int64), depth_max=math.inf, occlusion_margin=math.inf, depth_unit=1.0
    )
    assert ids.dtype == np.int64 and ids.tolist() == [1, 2] and n_pixels.tolist() == [2, 2]
    assert [c[2].tolist() for c in clouds] == [[0], [1, 3]]  # +inf depth is valid but not finite: dropped
