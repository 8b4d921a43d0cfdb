"""Bounded reads (issue 27, part 3): camera files.

Each bound is tried at 10x (refused before the data is read or inflated, with the memory that
costs measured by :mod:`tracemalloc`) and at its edge; a hypothesis fuzz target feeds the
camera-file readers arbitrary bytes and arbitrary JSON: every outcome is a valid camera or a
typed thor error.
"""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from _forge import peak_mib
from thor.camera import MAX_CAMERA_FILE_BYTES, MAX_CAMERA_YAML_NODES, CameraIntrinsics, read_depth_unit
from thor.errors import IntrinsicsError, ThorError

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
