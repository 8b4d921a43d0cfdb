"""Box faces of normalized views: normals, clustering, primary face, areas, relation codes, model sets."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from thor._neighbourhood import (
    cov6_to_matrix,
    local_geometry,
    sym3_eigenvalues,
    sym3_smallest_eigenvector,
)
from thor.errors import DegenerateCloudError, InvalidCloudError, InvalidParameterError
from thor.faces import (
    FACE_NAMES,
    NO_FACE,
    RELATION_LABELS,
    RELATION_RANKS,
    FaceParams,
    analyze_faces,
    assign_faces,
    face_areas,
    face_relation,
    model_sets,
    point_normals,
    primary_face,
)
from thor.normalize import NormalizedView, normalize_view


def make_view(points: np.ndarray, camera: np.ndarray, direction: np.ndarray | None = None) -> NormalizedView:
    """A NormalizedView of ``points`` shifted to the first octant (camera shifted along)."""
    pts = np.asarray(points, dtype=np.float64)
    lo = pts.min(axis=0)
    pts = pts - lo
    cam = np.asarray(camera, dtype=np.float64) - lo
    if direction is None:
        direction = 0.5 * pts.max(axis=0) - cam
    d = np.asarray(direction, dtype=np.float64)
    return NormalizedView(
        points=pts,
        transform=np.eye(4),
        camera_position=cam,
        camera_direction=d / np.linalg.norm(d),
        extents=pts.max(axis=0),
        boundary=np.zeros(pts.shape[0], dtype=bool),
    )


def box_surface(ext: np.ndarray, camera: np.ndarray, h: float = 0.01) -> np.ndarray:
    """Grid samples (spacing ~h, edges included) of the faces of the box [0, ext] that
    the camera sees (the camera outside the face's plane, on its outer side)."""
    parts = []
    for a in range(3):
        u, v = [k for k in range(3) if k != a]
        for negative in (True, False):
            if not (camera[a] < 0 if negative else camera[a] > ext[a]):
                continue
            gu = np.linspace(0, ext[u], int(round(ext[u] / h)) + 1)
            gv = np.linspace(0, ext[v], int(round(ext[v] / h)) + 1)
            uu, vv = np.meshgrid(gu, gv)
            q = np.zeros((uu.size, 3))
            q[:, u], q[:, v] = uu.ravel(), vv.ravel()
            q[:, a] = 0.0 if negative else ext[a]
            parts.append(q)
    return np.unique(np.concatenate(parts), axis=0)  # shared edges once


EXT = np.array([0.5, 0.3, 0.2])
TRUE_AREAS = np.array([EXT[1] * EXT[2], EXT[0] * EXT[2], EXT[0] * EXT[1]])
#: A face may lose the grid row on a shared edge (edge points go to one face): one
#: spacing (0.01) off each of its sides, <= 5 % here.
AREA_TOL = 0.01 * np.array([EXT[1] + EXT[2], EXT[0] + EXT[2], EXT[0] + EXT[1]]) + 1e-12


@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("negative", [True, False])
def test_box_primary_face_and_areas(axis: int, negative: bool) -> None:
    # Camera mainly along one axis, tilted so that three faces are in view.
    direction = np.full(3, -0.45)
    direction[axis] = -1.0 if negative else 1.0
    camera = 0.5 * EXT + 3.0 * direction
    view = make_view(box_surface(EXT, camera), camera)
    fa = analyze_faces(view, name="box")
    assert fa.primary_axis == axis
    assert fa.primary_face == 2 * axis + int(negative)
    assert FACE_NAMES[fa.primary_face] == ("-" if negative else "+") + "xyz"[axis]
    # The other two chosen faces are the visible (negative) ones.
    for a in range(3):
        if a != axis:
            assert fa.chosen[a] == 2 * a + 1
    assert (np.abs(fa.areas - TRUE_AREAS) <= AREA_TOL).all(), fa.areas
    assert (fa.areas <= TRUE_AREAS + 1e-12).all()
    rank = {0: "min", 1: "mid", 2: "max"}[axis]  # TRUE_AREAS ascending: x < y < z
    assert fa.relation.primary_rank == rank
    assert fa.faces.dtype == np.int8 and fa.faces.shape == (view.n_points,)


def test_box_through_normalize_view_primary_is_minus_z() -> None:
    # normalize_view aligns the box of the visible surface (a hexagon in projection), not
    # the object's box, so only the primary face and non-empty faces are asserted here.
    rng = np.random.default_rng(3)
    camera = 0.5 * EXT + 3.0 * np.array([-0.4, -0.3, -1.0])
    pts = box_surface(EXT, camera)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    shift = rng.normal(size=3)
    view = normalize_view(pts @ q.T + shift, camera_position=q @ camera + shift, camera_direction=(0, 0, 1))
    fa = analyze_faces(view)
    assert view.camera_position[2] <= 0.0
    assert fa.primary_face == 5  # -z: the camera is below the normalized cloud
    assert (fa.areas > 0.04).all() and min(fa.counts) > 500


def test_primary_face_uses_the_camera_not_an_assumption() -> None:
    pts = box_surface(EXT, np.array([-1.0, -1.0, -1.0]))
    centre = 0.5 * EXT
    assert primary_face(pts, centre + [0, 0, 5.0], (0, 0, -1)) == 4  # above: +z
    assert primary_face(pts, centre + [-5.0, 0.3, 0.2], (1, 0, 0)) == 1  # -x
    # Camera inside the box: the tracked viewing direction decides.
    assert primary_face(pts, centre, (0.1, -1.0, 0.2)) == 2  # looking along -y sees +y


def test_normals_face_the_camera_and_are_accurate() -> None:
    rng = np.random.default_rng(0)
    # A sphere cap seen from below, and the camera position it must face.
    dirs = rng.normal(size=(4000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    cap = dirs[dirs[:, 2] < -0.3] * 0.4
    camera = np.array([0.05, -0.02, -2.0])
    normals = point_normals(cap, camera, radius=0.06)
    assert np.isfinite(normals).all()
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-12)
    assert (np.einsum("ij,ij->i", normals, camera - cap) > 0).all()
    # Outward sphere normals (the visible side faces the camera outside the sphere).
    true = cap / np.linalg.norm(cap, axis=1, keepdims=True)
    err = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", normals, true), -1, 1)))
    assert np.median(err) < 1.5 and err.max() < 10.0  # the worst at the cap's rim


def test_assign_faces_by_nearest_box_normal() -> None:
    normals = np.array(
        [[1, 0.2, 0.1], [-1, 0.5, 0.5], [0.1, 0.9, -0.2], [0, -1, 0], [0.3, 0.3, 0.8], [0.1, -0.2, -0.7], [np.nan] * 3]
    )
    np.testing.assert_array_equal(assign_faces(normals), [0, 1, 2, 3, 4, 5, NO_FACE])


def test_face_areas_rules() -> None:
    pts = np.array([[0.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 3.0], [1.0, 5.0, 5.0], [2.0, 5.0, 5.0]])
    faces = np.array([1, 1, 1, 3, 3], dtype=np.int8)
    areas = face_areas(pts, faces, (1, 3, 5), min_face_points=3)
    # -x: (y, z) box 2 x 3; -y: only 2 points -> 0; -z: no points -> 0.
    np.testing.assert_array_equal(areas, [6.0, 0.0, 0.0])
    with pytest.raises(InvalidParameterError, match="not a face on axis 1"):
        face_areas(pts, faces, (1, 4, 5))


# --- relation codes ---------------------------------------------------------------


def _oracle_pattern(areas: np.ndarray, p: int, tol: float) -> tuple[str, str, str]:
    def rel(a: float, b: float) -> str:
        if abs(a - b) <= tol * max(a, b):
            return "="
        return ">" if a > b else "<"

    others = sorted((areas[k] for k in range(3) if k != p), reverse=True)
    return rel(areas[p], others[0]), rel(areas[p], others[1]), rel(others[0], others[1])


def _parse(label: str) -> tuple[str, str, str]:
    a, b, c = label.split()
    return a[1], b[1], c[1]


def test_relation_code_table_is_injective_and_complete() -> None:
    assert len(RELATION_LABELS) == 11 and len(set(RELATION_LABELS)) == 11
    patterns = [_parse(lb) for lb in RELATION_LABELS]
    assert len(set(patterns)) == 11
    # An example triple reaching every code (primary axis 0).
    examples = {
        0: (10, 5, 2),
        1: (10, 3, 3.1),
        2: (10, 9.5, 3),
        3: (1.0, 0.82, 0.7),
        4: (1, 1, 1),
        5: (0.85, 1.0, 0.72),
        6: (5, 10, 2),
        7: (3, 10, 3.1),
        8: (0.78, 1.0, 0.82),
        9: (1, 5, 10),
        10: (1, 5, 5.2),
    }
    for code, areas in examples.items():
        rel = face_relation(areas, 0)
        assert rel.code == code, (areas, rel)
        assert rel.label == RELATION_LABELS[code] and rel.primary_rank == RELATION_RANKS[code]
        assert rel.similar == tuple(x == "=" for x in patterns[code])


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.floats(0.0, 10.0, allow_nan=False), min_size=3, max_size=3),
    st.integers(0, 2),
    st.floats(0.0, 0.6),
)
def test_relation_code_matches_the_pattern(areas: list[float], p: int, tol: float) -> None:
    arr = np.array(areas)
    rel = face_relation(arr, p, tol)
    # Skip triples within rounding of a similarity boundary (the two forms may differ).
    for i in range(3):
        for j in range(i + 1, 3):
            hi = max(arr[i], arr[j])
            assert_far = abs(abs(arr[i] - arr[j]) - tol * hi) > 1e-9 * max(hi, 1.0)
            if not assert_far:
                return
    assert _parse(rel.label) == _oracle_pattern(arr, p, tol)
    assert rel.primary_axis == p
    assert face_relation(arr, p, tol) == rel  # deterministic


def test_face_relation_rejects_bad_input() -> None:
    with pytest.raises(InvalidParameterError, match="face areas"):
        face_relation([1.0, -1.0, 2.0], 0)
    with pytest.raises(InvalidParameterError, match="face areas"):
        face_relation([1.0, np.nan, 2.0], 0)
    with pytest.raises(InvalidParameterError, match="primary_axis"):
        face_relation([1.0, 1.0, 2.0], 3)
    with pytest.raises(InvalidParameterError, match="tolerance"):
        face_relation([1.0, 1.0, 2.0], 0, tolerance=1.5)


# --- model sets (paper Sec. IV-D2) --------------------------------------------------


@pytest.mark.parametrize(
    ("areas", "expected"),
    [
        ((10, 5, 2), ("front", "side")),  # primary max
        ((1, 5, 10), ("side", "top")),  # primary min
        ((10, 9.5, 3), ("front", "side")),  # two similar larger, primary among them
        ((3, 10, 9.5), ("side", "top")),  # two similar larger, primary the third
        ((3, 3.1, 10), ("side", "top")),  # two similar smaller, primary among them
        ((10, 3, 3.1), ("front", "side")),  # two similar smaller, primary the third
        ((1, 1.05, 0.95), ("front",)),  # all similar
    ],
)
def test_model_sets_by_area(areas: tuple[float, float, float], expected: tuple[str, ...]) -> None:
    rel = face_relation(areas, 0)
    assert model_sets(rel) == expected
    assert model_sets(rel, [9.0, 1.0, 1.0]) == expected  # flows do not matter here


def test_model_sets_middle_uses_curvature_flow() -> None:
    rel = face_relation((5, 10, 2), 0)
    assert rel.primary_rank == "mid"
    assert model_sets(rel, [0.1, 0.5, 0.3]) == ("side", "top")  # primary least
    assert model_sets(rel, [0.4, 0.5, 0.3]) == ("front", "side")
    assert model_sets(rel, [0.3, 0.5, 0.3]) == ("side", "top")  # a tie counts as least
    assert model_sets(rel, [0.4, np.nan, 0.5]) == ("side", "top")  # NaN: no surface
    with pytest.raises(InvalidParameterError, match="needs curvature_flows"):
        model_sets(rel)
    with pytest.raises(InvalidParameterError, match="primary face's curvature flow"):
        model_sets(rel, [np.nan, 0.5, 0.3])
    with pytest.raises(InvalidParameterError, match="shape"):
        model_sets(rel, [0.1, 0.2])
    # The chain with the primary similar to both ends is a middle case too.
    chain = face_relation((0.85, 1.0, 0.72), 0)
    assert chain.code == 5 and model_sets(chain, [0.0, 1.0, 1.0]) == ("side", "top")


def test_model_set_names_are_the_library_groups() -> None:
    from thor.groups import GROUPS

    for areas in [(10, 5, 2), (1, 5, 10), (1, 1, 1)]:
        assert set(model_sets(face_relation(areas, 0))) <= set(GROUPS)


# --- neighbourhood helper --------------------------------------------------------


def test_neighbourhood_covariances_match_a_brute_force_oracle() -> None:
    rng = np.random.default_rng(5)
    pts = rng.random((300, 3)) * [0.3, 0.2, 0.05]
    r = 0.05
    geo = local_geometry(pts, np.array([0.1, 0.1, -1.0]), r, 4)
    d2 = ((pts[:, None, :] - pts[None, :, :]) ** 2).sum(-1)
    for i in range(0, 300, 7):
        nb = pts[d2[i] <= r * r]
        assert geo.counts[i] == nb.shape[0]
        cov = np.cov(nb.T, bias=True)
        np.testing.assert_allclose(geo.eigenvalues[i], np.linalg.eigvalsh(cov), rtol=1e-7, atol=1e-14)
        if geo.valid[i]:
            true_n = np.linalg.eigh(cov)[1][:, 0]
            assert abs(abs(geo.normals[i] @ true_n) - 1.0) < 1e-8


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-3, 3, allow_nan=False), min_size=9, max_size=9), st.integers(0, 3))
def test_closed_form_eigen_matches_lapack(vals: list[float], degenerate: int) -> None:
    m = np.array(vals).reshape(3, 3)
    a = m @ m.T
    if degenerate == 1:  # rank 1
        a = np.outer(m[0], m[0])
    elif degenerate == 2:  # isotropic
        a = np.eye(3) * abs(vals[0])
    c6 = np.array([[a[0, 0], a[0, 1], a[0, 2], a[1, 1], a[1, 2], a[2, 2]]])
    np.testing.assert_array_equal(cov6_to_matrix(c6)[0], a)
    lam = sym3_eigenvalues(c6)[0]
    ref = np.linalg.eigvalsh(a)
    scale = max(np.abs(ref).max(), 1e-300)
    assert (np.diff(lam) >= 0).all()
    np.testing.assert_allclose(lam, ref, atol=1e-7 * scale)
    if ref[1] - ref[0] > 1e-3 * scale:  # a simple smallest eigenvalue: a defined vector
        v = sym3_smallest_eigenvector(c6, lam[:1])[0]
        assert np.linalg.norm(a @ v - lam[0] * v) <= 1e-6 * scale


# --- degenerate input -----------------------------------------------------------


def test_degenerate_and_invalid_inputs_raise_typed_errors() -> None:
    few = make_view(np.random.default_rng(0).random((4, 3)), np.array([0.5, 0.5, -2.0]))
    with pytest.raises(DegenerateCloudError, match="instance 7: 4 points"):
        analyze_faces(few, name="instance 7")
    sparse = make_view(np.random.default_rng(0).random((50, 3)) * 10, np.array([5.0, 5.0, -20.0]))
    with pytest.raises(DegenerateCloudError, match="too sparse for this radius"):
        analyze_faces(sparse, name="sparse")
    pts = box_surface(EXT, np.array([-1.0, -1.0, -1.0]))
    bad = pts.copy()
    bad[3, 1] = np.nan
    view = make_view(pts, np.array([0.2, 0.1, -2.0]))
    nan_view = NormalizedView(
        points=bad,
        transform=np.eye(4),
        camera_position=view.camera_position,
        camera_direction=view.camera_direction,
        extents=view.extents,
        boundary=view.boundary,
    )
    with pytest.raises(InvalidCloudError, match="obj: 1 of .* NaN"):
        analyze_faces(nan_view, name="obj")
    with pytest.raises(InvalidCloudError, match="shape"):
        point_normals(np.zeros((10, 2)), (0, 0, 0), name="flat")
    with pytest.raises(InvalidParameterError, match="camera_position"):
        point_normals(pts, (0, np.inf, 0))
    for kwargs in (
        {"radius": 0.0},
        {"radius": math.nan},
        {"min_neighbours": 2},
        {"tolerance": -0.1},
        {"min_face_points": 0},
    ):
        with pytest.raises(InvalidParameterError, match="FaceParams"):
            FaceParams(**kwargs)  # type: ignore[arg-type]


def test_analysis_arrays_are_read_only() -> None:
    camera = 0.5 * EXT + 3.0 * np.array([-0.4, -0.3, -1.0])
    fa = analyze_faces(make_view(box_surface(EXT, camera), camera))
    for arr in (fa.faces, fa.normals, fa.areas):
        with pytest.raises(ValueError):
            arr[0] = 0


# --- real YCB views ---------------------------------------------------------------


@pytest.mark.shared_data
def test_ycb_cracker_box_views(ycb_dir) -> None:  # type: ignore[no-untyped-def]
    from thor.preprocess import voxel_downsample
    from thor.synthetic.meshes import load_mesh
    from thor.synthetic.render import iter_views
    from thor.synthetic.views import ViewSphere, main_view_axes, sphere_angles

    mesh = load_mesh(ycb_dir / "cracker_box.ply")
    axes = main_view_axes(mesh)
    polar, azimuth = sphere_angles(ViewSphere())
    dirs = np.column_stack([np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), np.cos(polar)])
    index = {g: int(np.argmax(np.abs(dirs[:, k]))) for g, k in axes.items()}
    for view in iter_views(mesh, indices=list(index.values())):
        pts, _, _ = voxel_downsample(view.points, 0.004)
        nv = normalize_view(pts * 2.5, camera_position=(0, 0, 0), camera_direction=(0, 0, 1))
        fa = analyze_faces(nv, name=f"cracker_box view {view.index}")
        ok = np.isfinite(fa.normals).all(axis=1)
        assert ok.mean() > 0.95  # grazing-angle rims are sparse
        assert (np.einsum("ij,ij->i", fa.normals[ok], nv.camera_position - nv.points[ok]) >= 0).all()
        # The primary face's points face the camera squarely: their mean normal is the
        # box normal the line of sight picked.
        prim = fa.faces == fa.primary_face
        assert prim.sum() > 100 and fa.areas[fa.primary_axis] > 0
        mean_n = fa.normals[prim].mean(axis=0)
        assert int(np.argmax(np.abs(mean_n))) == fa.primary_axis
        if view.index == index["front"]:
            # Looking at the largest face: the primary face has the largest area.
            assert fa.primary_face == 5 and fa.relation.primary_rank == "max"
            assert model_sets(fa.relation) == ("front", "side")
            np.testing.assert_allclose(fa.areas[2], 2.5**2 * 0.164 * 0.213, rtol=0.1)
