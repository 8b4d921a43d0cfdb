"""thor.figures: the TOPS describe figure and the recognition overlay."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray
from PIL import Image

from thor import _tops
from thor.descriptor import align, diagrams, strip_table
from thor.errors import FrameError, GridRangeError, InvalidCloudError, InvalidParameterError
from thor.figures import (
    FAILED_COLOUR,
    UNKNOWN_COLOUR,
    depth_to_rgb,
    describe_figure,
    overlay_labels,
    save_describe_figure,
    save_overlay,
    tops_slicing,
)
from thor.normalize import normalize_view
from thor.params import TopsParams
from thor.recognize import FrameRecognition, InstanceRecognition
from thor.testing.oracles import numpy_diagrams

#: No tilt: the aligned cloud is the input moved to the first octant, so a box of height
#: h spans exactly floor(h / sigma1) + 1 slices.
FLAT = TopsParams(alpha=0.0)


def box_surface(size: tuple[float, float, float], n: int = 1500, seed: int = 0) -> NDArray[np.float64]:
    """Points on five faces of an axis-aligned box (open top), corners included so the
    extents are exact: (n + 8, 3), scaled units."""
    rng = np.random.default_rng(seed)
    lx, ly, lz = size
    p = rng.random((n, 3)) * [lx, ly, lz]
    face = rng.integers(0, 5, n)
    p[face == 0, 2] = 0.0
    p[face == 1, 1] = 0.0
    p[face == 2, 1] = ly
    p[face == 3, 0] = 0.0
    p[face == 4, 0] = lx
    corners = np.array([[x, y, z] for x in (0, lx) for y in (0, ly) for z in (0, lz)], dtype=np.float64)
    return np.vstack([p, corners])


def mug_surface(n: int = 3000, seed: int = 1) -> NDArray[np.float64]:
    """A mug-like open cylinder with a handle ring, camera-frame pose (z away from the
    camera at the origin), scaled units."""
    rng = np.random.default_rng(seed)
    t, h = rng.random(n) * 2 * math.pi, rng.random(n) * 0.25
    body = np.stack([0.1 * np.cos(t), 0.1 * np.sin(t), h], axis=1)
    u, v = rng.random(n // 4) * math.pi, rng.random(n // 4) * 2 * math.pi
    handle = np.stack(
        [0.1 + (0.06 + 0.01 * np.cos(v)) * np.sin(u), 0.01 * np.sin(v), 0.125 + (0.06 + 0.01 * np.cos(v)) * np.cos(u)],
        axis=1,
    )
    cloud = np.vstack([body, handle])
    c, s = math.cos(0.6), math.sin(0.6)
    tilt = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    return cloud @ tilt.T + [0.0, 0.0, 2.0]


def panel_labels(fig: object, kind: str) -> list[str]:
    return sorted(
        (ax.get_label() for ax in fig.axes if ax.get_label().endswith(f"-{kind}")),  # type: ignore[attr-defined]
        key=lambda s: int(s[len("slice") : s.index("-")]),
    )


# --------------------------------------------------------------------------- slicing


@pytest.mark.parametrize("k", [1, 3, 8])
def test_slicing_matches_the_core_slice_count_and_diagrams(k: int) -> None:
    cloud = box_surface((0.3, 0.2, (k - 0.5) * FLAT.sigma1))
    s = tops_slicing(cloud, FLAT)
    dgms = diagrams(cloud, FLAT)
    assert s.n_slices == len(dgms) == k
    for sl, d in zip(s.slices, dgms, strict=True):
        np.testing.assert_array_equal(sl.expected_diagram(), d)  # the same core, the same bits


@pytest.mark.parametrize(
    ("cloud_of", "params"),
    [
        (lambda: box_surface((0.3, 0.2, 0.75)), FLAT),
        (lambda: normalize_view(mug_surface()).points, TopsParams()),
        (lambda: np.random.default_rng(5).random((2000, 3)) * [0.4, 0.3, 0.6], TopsParams(sigma1=0.07, sigma2=0.03)),
    ],
)
def test_core_strip_points_match_the_numpy_reference(cloud_of: object, params: TopsParams) -> None:
    cloud = cloud_of()  # type: ignore[operator]
    t = strip_table(cloud, params)
    ref = numpy_diagrams(cloud, params)
    assert t.n_slices == len(ref) == len(diagrams(cloud, params))
    for got, want in zip(t.diagrams(), ref, strict=True):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    # The slicing itself, against the floor rule on the core's aligned cloud.
    np.testing.assert_array_equal(t.aligned, align(cloud, params))
    np.testing.assert_array_equal(t.point_slice, np.floor(t.aligned[:, 2] / params.sigma1))
    np.testing.assert_array_equal(t.point_strip, np.floor(t.aligned[:, 0] / params.sigma2))
    cells = np.unique(np.stack([t.point_slice, t.point_strip], axis=1), axis=0)
    np.testing.assert_array_equal(np.stack([t.slice, t.strip], axis=1), cells)  # sorted by (i, j)
    np.testing.assert_array_equal(t.offsets, np.searchsorted(t.slice, np.arange(t.n_slices + 1)))
    for k, (i, j) in enumerate(cells):
        y = t.aligned[(t.point_slice == i) & (t.point_strip == j), 1]
        assert t.n_points[k] == y.size
        np.testing.assert_array_equal(t.origins[k], [(j + 1) * params.sigma2, y.min()])
        np.testing.assert_array_equal(t.terminations[k], [(j + 1) * params.sigma2, y.max()])


def test_strip_table_rejects_what_the_descriptor_rejects() -> None:
    with pytest.raises(InvalidCloudError, match="empty"):
        strip_table(np.zeros((0, 3)))
    with pytest.raises(InvalidCloudError, match="NaN"):
        strip_table(np.array([[0.0, np.nan, 0.0]]))
    with pytest.raises(InvalidCloudError, match=r"\(n, 3\)"):
        strip_table(np.zeros((4, 2)))
    with pytest.raises(InvalidParameterError, match="sigma1"):
        _tops.strip_table(np.zeros((2, 3)), sigma1=0.0)  # TopsParams itself rejects it earlier


@pytest.mark.parametrize(
    "cloud_of", [lambda: normalize_view(mug_surface()).points, lambda: box_surface((0.5, 0.3, 0.2))]
)
def test_origin_and_termination_points_give_the_diagram(cloud_of: object) -> None:
    cloud = cloud_of()  # type: ignore[operator]
    params = TopsParams()  # the default 45-degree tilt: slices cut across the object
    s = tops_slicing(cloud, params)
    dgms = diagrams(cloud, params, method="union_find")
    assert s.n_slices == len(dgms) >= 2
    assert sum(sl.n_points for sl in s.slices) == cloud.shape[0]
    for sl, d in zip(s.slices, dgms, strict=True):
        # One pair per non-empty strip, all finite (the essential T component is dropped),
        # birth = the strips' x' = (j + 1) sigma2, persistence = t_y - o_y.
        assert d.shape == (sl.strips.size, 2)
        assert np.isfinite(d).all()
        np.testing.assert_allclose(d[:, 0], (sl.strips + 1) * params.sigma2, rtol=0, atol=1e-12)
        np.testing.assert_allclose(d[:, 1] - d[:, 0], sl.terminations[:, 1] - sl.origins[:, 1], rtol=0, atol=1e-12)
        # Every point lies in its slice and strip, between its strip's o and t.
        x, y = sl.points[:, 0], sl.points[:, 1]
        assert np.all(np.floor(x / params.sigma2) == sl.strip)
        pos = np.searchsorted(sl.strips, sl.strip)
        assert np.all(sl.origins[pos, 1] <= y) and np.all(y <= sl.terminations[pos, 1])


def test_empty_middle_slice_is_kept() -> None:
    low = box_surface((0.3, 0.2, 0.05), n=300)
    high = box_surface((0.3, 0.2, 0.05), n=300, seed=3) + [0.0, 0.0, 0.2]
    cloud = np.vstack([low, high])
    s = tops_slicing(cloud, FLAT)
    assert [sl.n_points > 0 for sl in s.slices] == [True, False, True]
    assert s.slices[1].origins.shape == (0, 2)
    fig = describe_figure(cloud, FLAT, normalized=True)
    assert len(panel_labels(fig, "points")) == 3
    empty = next(ax for ax in fig.axes if ax.get_label() == "slice1-points")
    assert any(t.get_text() == "empty slice" for t in empty.texts)


# --------------------------------------------------------------------------- describe figure


@pytest.mark.parametrize("k", [1, 3, 8])
def test_figure_has_one_panel_per_slice(k: int) -> None:
    cloud = box_surface((0.3, 0.2, (k - 0.5) * FLAT.sigma1), n=600)
    fig = describe_figure(cloud, FLAT, normalized=True, title="box")
    want = [f"slice{i}-{{}}" for i in range(k)]
    for kind in ("points", "diagram", "image"):
        assert panel_labels(fig, kind) == [w.format(kind) for w in want]
    # Points panels show the o/t points: one of each per strip of the slice.
    s = tops_slicing(cloud, FLAT)
    for i, sl in enumerate(s.slices):
        ax = next(a for a in fig.axes if a.get_label() == f"slice{i}-points")
        offsets = [c.get_offsets() for c in ax.collections if c.get_label() in ("origin o", "termination t")]
        assert [len(o) for o in offsets] == [sl.strips.size, sl.strips.size]
        np.testing.assert_allclose(offsets[0], sl.origins)
        im = next(a for a in fig.axes if a.get_label() == f"slice{i}-image").images[0]
        assert tuple(im.get_extent()) == (*FLAT.pi_birth_range, *FLAT.pi_pers_range)
    assert "box" in fig.get_suptitle()


def test_max_slices_and_cols_limit_the_panels() -> None:
    cloud = box_surface((0.3, 0.2, 5.5 * FLAT.sigma1), n=600)
    fig = describe_figure(cloud, FLAT, normalized=True, max_slices=2)
    assert panel_labels(fig, "points") == ["slice0-points", "slice1-points"]
    with pytest.raises(InvalidParameterError, match="cols"):
        describe_figure(cloud, FLAT, normalized=True, cols=0)
    with pytest.raises(InvalidParameterError, match="max_slices"):
        describe_figure(cloud, FLAT, normalized=True, max_slices=0)


def test_unnormalized_cloud_is_normalized_first() -> None:
    raw = mug_surface()
    view = normalize_view(raw)
    n = len(diagrams(view.points))
    a = describe_figure(raw)
    b = describe_figure(view)
    assert len(panel_labels(a, "points")) == len(panel_labels(b, "points")) == n
    side_a = next(ax for ax in a.axes if ax.get_label() == "overview-side").collections[0].get_offsets()
    side_b = next(ax for ax in b.axes if ax.get_label() == "overview-side").collections[0].get_offsets()
    np.testing.assert_array_equal(side_a, side_b)


def test_too_wide_object_is_reported_not_dropped() -> None:
    with pytest.raises(GridRangeError, match="pi_birth_range"):
        describe_figure(box_surface((1.2, 0.2, 0.1), n=300), FLAT, normalized=True)


def test_saved_figure_is_a_real_png(tmp_path: Path) -> None:
    out = save_describe_figure(normalize_view(mug_surface()), tmp_path / "mug.png", title="mug", dpi=60)
    assert out == tmp_path / "mug.png" and out.stat().st_size > 0
    with Image.open(out) as im:
        assert im.format == "PNG"
        arr = np.asarray(im.convert("RGB"))
    assert arr.shape[0] > 200 and arr.shape[1] > 400
    assert len(np.unique(arr.reshape(-1, 3), axis=0)) > 50


# --------------------------------------------------------------------------- overlay


H, W = 120, 160


def frame() -> tuple[NDArray[np.uint8], NDArray[np.int32]]:
    """A mid-grey image with two big square instances (1, 2) and background 0."""
    image = np.full((H, W, 3), 100, dtype=np.uint8)
    labels = np.zeros((H, W), dtype=np.int32)
    labels[10:70, 10:80] = 1
    labels[60:110, 90:150] = 2
    return image, labels


MUG = InstanceRecognition(1, "ok", label="mug", probability=0.87)
FAILED = InstanceRecognition(2, "failed", reason="too few points", stage="normalize")
COLOURS = {"mug": (0, 200, 0)}


def test_overlay_tints_masks_and_keeps_the_rest() -> None:
    image, labels = frame()
    before = image.copy()
    out = overlay_labels(image, labels, [MUG, FAILED], COLOURS, alpha=0.5)
    assert out.shape == (H, W, 3) and out.dtype == np.uint8
    np.testing.assert_array_equal(image, before)  # input untouched
    np.testing.assert_array_equal(out[labels == 0], image[labels == 0])
    # Inside mask 1, away from its outline and its label: half grey, half green.
    np.testing.assert_array_equal(out[15, 15], [50, 150, 50])
    np.testing.assert_array_equal(out[10, 40], [0, 200, 0])  # outline in full colour
    red = np.round(0.5 * 100 + 0.5 * np.asarray(FAILED_COLOUR))
    np.testing.assert_array_equal(out[105, 95], red)


def test_overlay_writes_the_label_at_the_centroid() -> None:
    image, labels = frame()
    out = overlay_labels(image, labels, [MUG], COLOURS, alpha=0.5)
    cy, cx = 39, 44  # centroid of mask 1
    win = out[cy - 6 : cy + 7, cx - 20 : cx + 21].reshape(-1, 3).astype(int)
    assert (win.min(axis=1) > 200).sum() >= 20  # white (anti-aliased) text
    assert (win == 20).all(axis=1).sum() >= 20  # on the dark box
    tint_only = np.array([50, 150, 50])
    assert not (out[cy - 6 : cy + 7, cx - 20 : cx + 21] == tint_only).all()


@pytest.mark.parametrize(
    ("result", "text", "colour"),
    [
        (FAILED, "failed", FAILED_COLOUR),
        (InstanceRecognition(2, "unknown", top_k=[("mug", 0.2)]), "unknown", UNKNOWN_COLOUR),
    ],
)
def test_failed_and_unknown_are_drawn_as_such(
    result: InstanceRecognition, text: str, colour: tuple[int, int, int]
) -> None:
    image, labels = frame()
    got = overlay_labels(image, labels, [result])
    # Same picture as an instance whose class is literally named so, in that colour.
    same = InstanceRecognition(2, "ok", label=text, probability=None)
    want = overlay_labels(image, labels, [same], {text: colour})
    np.testing.assert_array_equal(got, want)
    other = overlay_labels(image, labels, [InstanceRecognition(2, "ok", label="mug", probability=0.5)], {"mug": colour})
    assert not np.array_equal(got, other)  # the text differs


def test_frame_recognition_list_and_missing_instances() -> None:
    image, labels = frame()
    ghost = InstanceRecognition(7, "ok", label="ghost", probability=1.0)  # no pixels
    a = overlay_labels(image, labels, FrameRecognition([MUG, FAILED, ghost], total_ms=1.0), COLOURS)
    b = overlay_labels(image, labels, [MUG, FAILED], COLOURS)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(overlay_labels(image, labels, []), image)
    grey = overlay_labels(image[:, :, 0], labels, [MUG], COLOURS)  # (H, W) grey input
    np.testing.assert_array_equal(grey, overlay_labels(image, labels, [MUG], COLOURS))


def test_overlay_rejects_mismatched_frames() -> None:
    image, labels = frame()
    with pytest.raises(FrameError, match=r"label map shape \(120, 159\) differs from image shape \(120, 160\)"):
        overlay_labels(image, labels[:, 1:], [MUG])
    with pytest.raises(FrameError, match="uint8"):
        overlay_labels(image.astype(np.float32) / 255, labels, [MUG])
    with pytest.raises(FrameError, match="integer"):
        overlay_labels(image, labels.astype(np.float64), [MUG])
    with pytest.raises(FrameError, match=r"\(H, W, 3\)"):
        overlay_labels(np.zeros((H, W, 4), np.uint8), labels, [MUG])
    with pytest.raises(TypeError, match="InstanceRecognition"):
        overlay_labels(image, labels, [{"instance_id": 1}])  # type: ignore[list-item]


def test_depth_to_rgb_and_save_overlay(tmp_path: Path) -> None:
    depth = np.tile(np.linspace(500, 1500, W, dtype=np.float64), (H, 1)).astype(np.uint16)
    depth[:, :5] = 0
    grey = depth_to_rgb(depth)
    assert grey.shape == (H, W, 3) and grey.dtype == np.uint8
    assert (grey[:, :5] == 0).all()  # invalid is black
    assert grey[0, 10, 0] > grey[0, 150, 0] > 0  # near bright, far dark but visible
    assert (grey[..., 0] == grey[..., 2]).all()
    with pytest.raises(FrameError, match="2-D"):
        depth_to_rgb(np.zeros((H, W, 3)))
    with pytest.raises(InvalidParameterError, match="depth_range"):
        depth_to_rgb(depth, (2.0, 1.0))
    _, labels = frame()
    path = save_overlay(grey, labels, [MUG, FAILED], tmp_path / "overlay.png")
    with Image.open(path) as im:
        assert im.format == "PNG"
        np.testing.assert_array_equal(np.asarray(im), overlay_labels(grey, labels, [MUG, FAILED]))


def test_overlay_palette_is_tab10_without_red_and_grey() -> None:
    from matplotlib import colormaps

    from thor.figures.overlay import _CLASS_PALETTE

    tab10 = [tuple(round(c * 255) for c in colormaps["tab10"](i)[:3]) for i in (0, 1, 2, 4, 5, 6, 8, 9)]
    assert list(_CLASS_PALETTE) == tab10


def test_overlay_does_not_import_matplotlib() -> None:
    import subprocess
    import sys

    code = "import sys, thor.figures.overlay; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    assert out.stdout.strip() == "False"
