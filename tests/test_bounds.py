"""Bounded reads (issue 27, part 3): camera files, a library's array files, the segmentation
pixel budget, and the support-plane sampling of a patterned depth image.

Each bound is tried at 10x (refused before the data is read or inflated, with the memory that
costs measured by :mod:`tracemalloc`) and at its edge; a hypothesis fuzz target feeds the
camera-file readers arbitrary bytes and arbitrary JSON: every outcome is a valid camera or a
typed thor error.
"""

from __future__ import annotations

import io
import json
import math
import shutil
import tempfile
import warnings
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from _forge import copy_library, forge_declared_size, peak_mib, rehash, write_manifest
from thor.camera import MAX_CAMERA_FILE_BYTES, MAX_CAMERA_YAML_NODES, CameraIntrinsics, read_depth_unit
from thor.errors import IntrinsicsError, LibraryIntegrityError, SegmentationError, ThorError
from thor.library import Library
from thor.library.format import arrays as arrays_module
from thor.library.format.arrays import MAX_ARRAY_FILE_BYTES, MAX_LIBRARY_ARRAY_BYTES
from thor.segment import MAX_SEGMENT_PIXELS, SegmentParams, segment_depth
from thor.segment.plane import sample_grid

# --------------------------------------------------------------------------- camera files
#: Hostile camera documents of about ``n`` bytes (the memory bombs of issue 27).
BOMBS = {
    "nested lists.json": lambda n: "[" * (n // 2) + "]" * (n // 2),
    "empty objects.json": lambda n: "[" + ",".join(["{}"] * (n // 3 - 1)) + "]",
    "floats.json": lambda n: "[" + ",".join(["1.5e300"] * (n // 8 - 1)) + "]",
    "block list.yaml": lambda n: "- 1\n" * (n // 4),
    "flow objects.yml": lambda n: "[" + ",".join(["{}"] * (n // 3 - 1)) + "]",
}


@pytest.mark.parametrize("name", sorted(BOMBS))
def test_a_camera_file_of_ten_times_the_bound_is_refused_unread(name: str, tmp_path: Path) -> None:
    path = tmp_path / name
    path.write_text(BOMBS[name](10 * MAX_CAMERA_FILE_BYTES))
    assert path.stat().st_size >= 9 * MAX_CAMERA_FILE_BYTES
    for read in (CameraIntrinsics.read, read_depth_unit):
        outcome, peak = peak_mib(lambda: read(path))  # noqa: B023 (called at once)
        assert isinstance(outcome, IntrinsicsError), outcome
        assert f"more than the {MAX_CAMERA_FILE_BYTES - 1} bytes" in str(outcome) and str(path) in str(outcome)
        assert peak < 1.0, f"{peak:.1f} MiB allocated for a file that is never read"


@pytest.mark.parametrize("name", ["empty objects.json", "block list.yaml"])  # the costliest of each kind
def test_a_camera_file_just_under_the_bound_costs_bounded_memory(name: str, tmp_path: Path) -> None:
    path = tmp_path / name
    text = BOMBS[name](MAX_CAMERA_FILE_BYTES - 64)
    path.write_text(text)
    assert path.stat().st_size < MAX_CAMERA_FILE_BYTES
    outcome, peak = peak_mib(lambda: CameraIntrinsics.read(path))
    assert isinstance(outcome, IntrinsicsError), outcome
    assert peak < 64.0, f"{peak:.1f} MiB to refuse a {len(text)}-byte camera file"
    if name.endswith((".yaml", ".yml")):
        assert f"more than {MAX_CAMERA_YAML_NODES} nodes" in str(outcome)


#: Numbers a hand-edited or hostile camera file holds: huge integers, subnormals, NaN, ...
NUMBERS = st.one_of(
    st.integers(min_value=-(10**400), max_value=10**400),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, 1, 320, 640, 480, 615.5, 1e-320, 1e308, -0.0]),
)
VALUES = st.one_of(NUMBERS, st.booleans(), st.none(), st.text(max_size=4), st.lists(NUMBERS, max_size=10))
CAMERA_KEYS = ["fx", "fy", "cx", "cy", "width", "height", "depth_scale", "K", "k", "intrinsic_matrix"]
CAMERA_KEYS += ["camera_matrix", "image_width", "image_height"]
CAMERA_DOCS = st.dictionaries(
    st.sampled_from(CAMERA_KEYS),
    st.one_of(VALUES, st.lists(NUMBERS, min_size=9, max_size=9), st.fixed_dictionaries({"data": VALUES})),
)
JSON_DOCS = st.recursive(
    st.one_of(NUMBERS, st.booleans(), st.none(), st.text(max_size=6)),
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=4), inner, max_size=4)),
    max_leaves=20,
)


def _valid_or_typed(call: Any) -> str:
    """Run a camera reader: its answer must be a checked camera (or a depth unit), its
    error a thor error -- never any other exception."""
    try:
        out = call()
    except ThorError:
        return "typed"
    if isinstance(out, CameraIntrinsics):
        assert all(math.isfinite(v) for v in (out.fx, out.fy, out.cx, out.cy)) and out.fx > 0 and out.fy > 0
        assert isinstance(out.width, int) and isinstance(out.height, int) and out.width > 0 and out.height > 0
    else:
        assert out is None or (isinstance(out, float) and 1e-6 <= out <= 1.0), out
    return "ok"


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(doc=st.one_of(CAMERA_DOCS, JSON_DOCS), suffix=st.sampled_from([".json", ".yaml"]))
def test_fuzz_camera_readers_with_arbitrary_json(doc: Any, suffix: str) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"camera{suffix}"
        try:
            text = json.dumps(doc)  # JSON is YAML too, but for NaN / Infinity and huge numbers
        except ValueError:  # an integer of more digits than Python prints
            return
        path.write_text(text)
        _valid_or_typed(lambda: CameraIntrinsics.read(path))
        _valid_or_typed(lambda: read_depth_unit(path))
    if isinstance(doc, dict):
        _valid_or_typed(lambda: CameraIntrinsics.read(doc))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.binary(max_size=300), suffix=st.sampled_from([".json", ".yml", ".txt"]))
def test_fuzz_camera_readers_with_arbitrary_bytes(data: bytes, suffix: str) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"camera{suffix}"
        path.write_bytes(data)
        _valid_or_typed(lambda: CameraIntrinsics.read(path))
        _valid_or_typed(lambda: read_depth_unit(path))


# --------------------------------------------------------------------------- library array files
@pytest.fixture()
def lib_copy(small_library: Library, tmp_path: Path) -> Path:
    return copy_library(small_library.path, tmp_path / "lib")


def _first_array_file(lib: Path) -> str:
    m = json.loads((lib / "manifest.json").read_text())
    return next(rel for rel in sorted(m["files"]) if rel.endswith(".npz"))


def _npy(shape: tuple[int, ...], data: bytes, descr: str = "<f4") -> bytes:
    buf = io.BytesIO()
    header = repr({"descr": descr, "fortran_order": False, "shape": shape}).encode()
    header += b" " * (63 - (10 + len(header)) % 64) + b"\n"
    buf.write(b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header + data)
    return buf.getvalue()


def _npz(members: list[tuple[str, bytes]], compression: int = zipfile.ZIP_STORED) -> bytes:
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", compression) as z, warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "Duplicate name": the forgery of one case
        for name, data in members:
            z.writestr(name, data)
    return out.getvalue()


def _load(lib: Path) -> tuple[Any, float]:
    return peak_mib(lambda: Library.load(lib))


def _array_cases() -> dict[str, tuple[Any, str]]:
    """Forged array files: (the file's bytes from the original's, the phrase of the error)."""
    ten = 10 * MAX_ARRAY_FILE_BYTES
    return {
        # a member whose zip entry declares 10x the per-file bound (inflating would stop there)
        "member declares 10x": (
            lambda orig: forge_declared_size(
                _npz([("means.npy", b"x" * 4096)], zipfile.ZIP_DEFLATED), "means.npy", ten
            ),
            "declare",
        ),
        # a .npy header claiming 10x the bound, in a small stored member
        "npy header declares 10x": (
            lambda orig: _npz([("means.npy", _npy((ten // 4,), b"\0" * 64))]),
            "header declares",
        ),
        # a header that disagrees with the member's size
        "npy header disagrees": (lambda orig: _npz([("means.npy", _npy((1000,), b"\0" * 64))]), "holds 64 bytes"),
        "object dtype": (lambda orig: _npz([("means.npy", _npy((2,), b"\0" * 16, "|O"))]), "Python objects"),
        "member not an array": (lambda orig: _npz([("evil.pkl", b"\x80\x04N.")]), "not a distinct"),
        "duplicate member": (lambda orig: _npz([("means.npy", orig), ("means.npy", orig)]), "not a distinct"),
    }


@pytest.mark.parametrize("case", sorted(_array_cases()))
def test_forged_array_files_are_refused_before_inflating(lib_copy: Path, case: str) -> None:
    make, phrase = _array_cases()[case]
    rel = _first_array_file(lib_copy)
    with zipfile.ZipFile(lib_copy / rel) as z:
        orig = z.read("means.npy")
    (lib_copy / rel).write_bytes(make(orig))
    rehash(lib_copy)
    outcome, peak = _load(lib_copy)
    assert isinstance(outcome, LibraryIntegrityError), outcome
    assert phrase in str(outcome) and rel in str(outcome)
    assert peak < 200.0, f"{peak:.0f} MiB to refuse {case}"  # the library itself: ~20 MiB


@pytest.mark.parametrize(
    ("listed", "phrase"),
    [
        ({"novelty/huge.npz": 10 * MAX_ARRAY_FILE_BYTES}, "such a file may have"),
        ({f"novelty/x{k:02d}.npz": MAX_ARRAY_FILE_BYTES for k in range(80)}, "in all"),  # 10x the total
        ({"models/extra.npz": 10 * MAX_ARRAY_FILE_BYTES}, "such a file may have"),
    ],
)
def test_listed_sizes_beyond_the_bounds_are_refused_before_any_file_is_read(
    lib_copy: Path, listed: dict[str, int], phrase: str
) -> None:
    m = json.loads((lib_copy / "manifest.json").read_text())
    for rel, size in listed.items():  # the files need not exist: nothing is read
        m["files"][rel], m["sizes"][rel] = "0" * 64, size
    write_manifest(lib_copy, m)
    outcome, peak = _load(lib_copy)
    assert isinstance(outcome, LibraryIntegrityError), outcome
    assert phrase in str(outcome) and peak < 20.0


def test_the_declared_total_of_all_array_files_is_bounded(lib_copy: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # 18 files of 17 KiB: a total bound of 40 KiB is passed at the third file, before it is read
    monkeypatch.setattr(arrays_module, "MAX_LIBRARY_ARRAY_BYTES", 40_000)
    outcome, _ = _load(lib_copy)
    assert isinstance(outcome, LibraryIntegrityError) and "40000 in all" in str(outcome), outcome
    monkeypatch.undo()
    assert Library.load(lib_copy).novelty_  # the real bounds hold the real library
    assert MAX_LIBRARY_ARRAY_BYTES >= 8 * MAX_ARRAY_FILE_BYTES


# --------------------------------------------------------------------------- segmentation budget
@pytest.mark.parametrize("factor", [10.0, 1.0 + 1e-6])
def test_a_frame_over_the_segmentation_budget_is_refused_up_front(factor: float) -> None:
    side = math.ceil(math.sqrt(MAX_SEGMENT_PIXELS * factor))
    intr = CameraIntrinsics(fx=side, fy=side, cx=side / 2, cy=side / 2, width=side, height=side)
    depth = np.broadcast_to(np.uint16(800), (side, side))  # a constant 10x frame in no memory
    outcome, peak = peak_mib(lambda: segment_depth(depth, intr))
    assert isinstance(outcome, SegmentationError), outcome
    assert f"larger than the {MAX_SEGMENT_PIXELS}" in str(outcome) and "pass the labels" in str(outcome)
    assert peak < 1.0


# --------------------------------------------------------------------------- patterned depth
CAM = CameraIntrinsics(fx=300.0, fy=300.0, cx=79.5, cy=59.5, width=160, height=120)


def _table(depth_m: float = 0.8) -> np.ndarray:
    """A table seen from above at ``depth_m``, tilted 20 degrees (mm)."""
    rows = (np.arange(CAM.height) - CAM.cy) / CAM.fy
    z = depth_m / (1.0 - math.tan(math.radians(20)) * rows)  # plane y tan20 + z = d
    return np.repeat((z * 1000)[:, None], CAM.width, axis=1).astype(np.uint16)


@settings(max_examples=25, deadline=None)
@given(
    cell=st.integers(1, 8),
    phase=st.integers(0, 1),
    stride=st.integers(1, 8),
    seed=st.integers(0, 2**32),
)
def test_a_checkerboard_of_missing_depth_still_has_a_support_plane(
    cell: int, phase: int, stride: int, seed: int
) -> None:
    depth = _table()
    r, c = np.indices(depth.shape)
    depth[((r // cell + c // cell) % 2) == phase] = 0  # half the pixels without depth, in squares
    params = SegmentParams(plane_stride=stride, random_state=seed)
    seg = segment_depth(depth, CAM, params)
    assert seg.plane.inliers >= 10
    assert abs(seg.plane.offset - 0.8 * math.cos(math.radians(20))) < 0.01
    rows, cols = sample_grid(depth.shape, params)
    assert rows.max() < depth.shape[0] and cols.max() < depth.shape[1]
    assert np.array_equal(sample_grid(depth.shape, params)[0], rows)  # fixed by the seed


def test_sample_grid_covers_each_stride_cell_once() -> None:
    params = SegmentParams(plane_stride=4)
    rows, cols = sample_grid((10, 13), params)
    assert rows.shape == cols.shape == (3, 4)
    assert (rows // 4 == np.arange(3)[:, None]).all() and (cols // 4 == np.arange(4)[None, :]).all()
    assert len({(int(a) % 4, int(b) % 4) for a, b in zip(rows.ravel(), cols.ravel(), strict=True)}) > 1


def test_no_depth_at_all_is_still_refused_with_the_count() -> None:
    with pytest.raises(SegmentationError, match="only 0 sampled pixels"):
        segment_depth(np.zeros((CAM.height, CAM.width), np.uint16), CAM)


def test_the_bounds_fit_real_libraries(small_library: Library, tmp_path: Path) -> None:
    shutil.copytree(small_library.path, tmp_path / "lib")
    sizes = json.loads((tmp_path / "lib" / "manifest.json").read_text())["sizes"]
    arrays = [s for rel, s in sizes.items() if rel.endswith(".npz")]
    assert arrays and max(arrays) * 1000 < MAX_ARRAY_FILE_BYTES  # 17 KiB files, 64 MiB bound
    assert isinstance(Library.load(tmp_path / "lib"), Library)
