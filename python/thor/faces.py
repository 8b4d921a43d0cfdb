"""Box faces of a view-normalized cloud, their areas and relation, model-set choice (paper Sec. IV-D1, IV-D2).

Steps of :func:`analyze_faces` on a :class:`~thor.normalize.NormalizedView`:

1. **Normals** per point, oriented towards the camera (:func:`point_normals`).
2. **Face clustering**: each point goes to the nearest of the six axis-aligned box normals
   (:func:`assign_faces`; face ids :data:`FACE_NAMES`).
3. **Primary face**, the face in direct view of the camera (:func:`primary_face`).
4. **Other two axes**: the side with more assigned points (a tie: the side facing the camera).
5. **Face areas** in scaled units squared (:func:`face_areas`), and their **relation**: one
   of 11 codes comparing the primary's area with the other two (:func:`face_relation`).

:func:`model_sets` turns the relation (and, for a primary in the middle, the curvature flows
of :mod:`thor.curvature`) into the model sets to recognize the view with (paper Sec. IV-D2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from thor._arrays import Float64Array, col_max, col_min
from thor._neighbourhood import LocalGeometry, checked_local_geometry
from thor._validate import as_cloud, as_vector3, check_int, check_number
from thor.errors import InvalidCloudError, InvalidParameterError
from thor.normalize import NormalizedView

__all__ = [
    "FACE_NAMES",
    "NO_FACE",
    "RELATION_LABELS",
    "RELATION_RANKS",
    "FaceAnalysis",
    "FaceParams",
    "FaceRelation",
    "analyze_faces",
    "assign_faces",
    "face_areas",
    "face_id",
    "face_relation",
    "model_sets",
    "point_normals",
    "primary_face",
]

Rank = Literal["max", "mid", "min"]

#: Face names by face id (``2 * axis + negative``).
FACE_NAMES: tuple[str, ...] = ("+x", "-x", "+y", "-y", "+z", "-z")
#: Face id of a point without a reliable normal.
NO_FACE = -1

#: (P?L, P?S, L?S) per code; see the table of :func:`face_relation`.
_PATTERNS: tuple[tuple[str, str, str], ...] = (
    (">", ">", ">"),
    (">", ">", "="),
    ("=", ">", ">"),
    ("=", ">", "="),
    ("=", "=", "="),
    ("=", "=", ">"),
    ("<", ">", ">"),
    ("<", "=", ">"),
    ("<", "=", "="),
    ("<", "<", ">"),
    ("<", "<", "="),
)
_CODE_OF = {pat: code for code, pat in enumerate(_PATTERNS)}


def _rank_of(pattern: tuple[str, str, str]) -> Rank:
    larger = (pattern[0] == "<") + (pattern[1] == "<")
    smaller = (pattern[0] == ">") + (pattern[1] == ">")
    if larger == 0 and smaller > 0:
        return "max"
    if smaller == 0 and larger > 0:
        return "min"
    return "mid"


#: Readable label of each relation code (the index).
RELATION_LABELS: tuple[str, ...] = tuple(f"P{a}L P{b}S L{c}S" for a, b, c in _PATTERNS)
#: The primary's effective rank of each relation code.
RELATION_RANKS: tuple[Rank, ...] = tuple(_rank_of(p) for p in _PATTERNS)
#: The code of "all three similar".
_ALL_SIMILAR = _CODE_OF[("=", "=", "=")]


def face_id(axis: int, negative: bool) -> int:
    """Face id of the box face on ``axis`` (0, 1, 2 = x, y, z), ``negative`` side or not."""
    return 2 * axis + int(negative)


@dataclass(frozen=True)
class FaceParams:
    """Parameters of :func:`analyze_faces`.

    - ``radius``: neighbourhood ball radius, cloud units (scaled: metres x sigma_s).  The
      default 0.025 (1 cm at sigma_s = 2.5) holds ~20 points of a surface voxelized at
      4 mm (library views) and ~35 at 3 mm (test clouds).
    - ``min_neighbours``: points a ball needs (itself included) for a normal (6).
    - ``tolerance``: two areas are similar if they differ by at most this fraction of the
      larger (0.2, paper Sec. VI-A4), in [0, 1].
    - ``min_face_points``: a face with fewer assigned points has area 0 (3).
    """

    radius: float = 0.025
    min_neighbours: int = 6
    tolerance: float = 0.2
    min_face_points: int = 3

    def __post_init__(self) -> None:
        check_number("FaceParams", "radius", self.radius, lo=0, lo_open=True, unit="cloud units")
        check_int("FaceParams", "min_neighbours", self.min_neighbours, lo=3, what="a plane needs three points")
        _check_tolerance(self.tolerance, "FaceParams.tolerance")
        check_int("FaceParams", "min_face_points", self.min_face_points, lo=1)


def _check_tolerance(tolerance: float, what: str) -> None:
    if not (isinstance(tolerance, (int, float)) and math.isfinite(tolerance) and 0.0 <= tolerance <= 1.0):
        raise InvalidParameterError(f"{what}={tolerance!r} must be a fraction in [0, 1]")


@dataclass(frozen=True)
class FaceRelation:
    """The face-area relation of a view (the code table is :func:`face_relation`'s).

    - ``primary_axis``: axis (0, 1, 2 = x, y, z) of the primary face (not part of ``code``).
    - ``primary_rank``: the primary's effective rank, ``"max"``, ``"mid"`` or ``"min"``.
    - ``similar``: (P~L, P~S, L~S) -- which pairs of (primary, larger other, smaller other)
      are similar.
    - ``code``: the pattern's stable integer code (0 ... 10); ``label``: its readable form.
    """

    primary_axis: int
    primary_rank: Rank
    similar: tuple[bool, bool, bool]
    code: int
    label: str

    @property
    def all_similar(self) -> bool:
        """All three areas pairwise similar."""
        return self.code == _ALL_SIMILAR


def _relation(a: float, b: float, keep: float) -> str:
    lo, hi = (a, b) if a <= b else (b, a)
    if lo >= keep * hi:
        return "="
    return ">" if a > b else "<"


def face_relation(areas: ArrayLike, primary_axis: int, tolerance: float = 0.2) -> FaceRelation:
    """The relation of three face areas (3,) (by axis x, y, z; >= 0) given the primary's axis.

    P is the primary's area, L and S the larger and smaller other; two are similar ("=") when
    ``min >= (1 - tolerance) max`` (paper Sec. VI-A4; monotone in floating point, so no impossible
    pattern arises).  The 11 codes (:data:`RELATION_LABELS`) are all that occur for any tolerance:

    ====  ===============  ====  ==========================================
    code  label            rank  meaning
    ====  ===============  ====  ==========================================
    0     ``P>L P>S L>S``  max   primary largest, all distinct
    1     ``P>L P>S L=S``  max   primary largest, the other two similar
    2     ``P=L P>S L>S``  max   primary and L similar, both above S
    3     ``P=L P>S L=S``  max   chain P~L~S with P above S
    4     ``P=L P=S L=S``  mid   all three similar
    5     ``P=L P=S L>S``  mid   chain L~P~S with L above S (P in between)
    6     ``P<L P>S L>S``  mid   primary strictly in the middle
    7     ``P<L P=S L>S``  min   primary and S similar, both below L
    8     ``P<L P=S L=S``  min   chain L~S~P with P below L
    9     ``P<L P<S L>S``  min   primary smallest, all distinct
    10    ``P<L P<S L=S``  min   primary smallest, the other two similar
    ====  ===============  ====  ==========================================

    ``rank`` (:data:`RELATION_RANKS`): *max* if no other area is larger and dissimilar but some
    is smaller and dissimilar; *min* symmetrically; *mid* otherwise.
    """
    arr = np.asarray(areas, dtype=np.float64)
    if arr.shape != (3,) or not np.isfinite(arr).all() or (arr < 0).any():
        raise InvalidParameterError(f"face areas {areas!r} must be 3 finite numbers >= 0")
    if not (isinstance(primary_axis, (int, np.integer)) and 0 <= int(primary_axis) <= 2):
        raise InvalidParameterError(f"primary_axis={primary_axis!r} must be 0, 1 or 2 (x, y, z)")
    _check_tolerance(tolerance, "tolerance")
    p = int(primary_axis)
    keep = 1.0 - float(tolerance)
    others = [float(arr[k]) for k in range(3) if k != p]
    big, small = max(others), min(others)
    prim = float(arr[p])
    pattern = (_relation(prim, big, keep), _relation(prim, small, keep), _relation(big, small, keep))
    code = _CODE_OF[pattern]
    return FaceRelation(
        primary_axis=p,
        primary_rank=RELATION_RANKS[code],
        similar=(pattern[0] == "=", pattern[1] == "=", pattern[2] == "="),
        code=code,
        label=RELATION_LABELS[code],
    )


def model_sets(relation: FaceRelation, curvature_flows: ArrayLike | None = None) -> tuple[str, ...]:
    """Model sets to recognize a view with (paper Sec. IV-D2), from its face relation.

    All similar -> ``("front",)``; primary rank max -> ``("front", "side")``; min ->
    ``("side", "top")``, which covers "two similar and larger (smaller) than the third".  Mid ->
    by curvature flow: ``curvature_flows`` (3,) is the overall flow of the chosen faces'
    surfaces by axis (x, y, z), as :func:`thor.curvature.surface_flows` returns, needed only
    here.  The primary surface "has the least flow" if its flow is <= every other finite flow
    (NaN marks a face without enough points: no surface to compare with) -> ``("side", "top")``;
    else ``("front", "side")``.  Raises :class:`InvalidParameterError` when a mid relation comes
    without (3,) flows or with a non-finite primary flow.
    """
    if relation.all_similar:
        return ("front",)
    if relation.primary_rank == "max":
        return ("front", "side")
    if relation.primary_rank == "min":
        return ("side", "top")
    if curvature_flows is None:
        raise InvalidParameterError(
            f"model_sets: relation {relation.label!r} puts the primary face in the middle, "
            "where the choice needs curvature_flows (3,) from thor.curvature.surface_flows"
        )
    flows = np.asarray(curvature_flows, dtype=np.float64)
    if flows.shape != (3,):
        raise InvalidParameterError(
            f"model_sets: curvature_flows must have shape (3,) (one per axis x, y, z), got {flows.shape}"
        )
    p = relation.primary_axis
    if not math.isfinite(float(flows[p])):
        raise InvalidParameterError(
            f"model_sets: the primary face's curvature flow (axis {p}) is {flows[p]!r}; it must "
            "be finite (the primary face needs enough points for a flow)"
        )
    others = np.delete(flows, p)
    others = others[np.isfinite(others)]
    least = bool(others.size == 0 or flows[p] <= others.min())
    return ("side", "top") if least else ("front", "side")


def point_normals(
    points: ArrayLike,
    camera_position: ArrayLike,
    radius: float = 0.025,
    min_neighbours: int = 6,
    *,
    name: str = "cloud",
) -> Float64Array:
    """Unit normals (n, 3) of ``points`` (n, 3), oriented towards ``camera_position`` (3,).

    Per point, the smallest-eigenvalue eigenvector of the covariance of its ball neighbourhood
    (every point within ``radius``, itself included; :mod:`thor._neighbourhood`), oriented so
    that ``n . (camera - p) >= 0``.  NaN rows for points with fewer than ``min_neighbours``
    points in the ball or a collinear ball (no face: :data:`NO_FACE`).  Raises
    :class:`DegenerateCloudError` when the cloud has fewer than ``min_neighbours`` points or no
    valid point.
    """
    FaceParams(radius=radius, min_neighbours=min_neighbours)
    pts = as_cloud(points, name)
    cam = as_vector3(camera_position, "camera_position", name)
    normals: Float64Array = checked_local_geometry(pts, cam, radius, min_neighbours, name).normals.copy()
    return normals


def assign_faces(normals: ArrayLike) -> NDArray[np.int8]:
    """Face id (n,) int8 of the box normal nearest by angle to each normal (n, 3).

    The axis of the largest ``|n_a|``, on the side of the sign of ``n_a``: face id
    ``2 * axis + (1 if the normal points to -axis else 0)``, i.e. 0 = +x, 1 = -x, 2 = +y,
    3 = -y, 4 = +z, 5 = -z (:data:`FACE_NAMES`).  Rows with a NaN get :data:`NO_FACE`.
    """
    nrm = np.asarray(normals, dtype=np.float64)
    if nrm.ndim != 2 or nrm.shape[1] != 3:
        raise InvalidParameterError(f"normals must have shape (n, 3), got {nrm.shape}")
    ok: NDArray[np.bool_] = np.all(np.isfinite(nrm), axis=1)
    filled = np.where(ok[:, None], nrm, 0.0)
    axis = np.argmax(np.abs(filled), axis=1)
    comp = filled[np.arange(nrm.shape[0]), axis]
    faces: NDArray[np.int8] = (2 * axis + (comp < 0.0)).astype(np.int8)
    faces[~ok] = NO_FACE
    return faces


def primary_face(
    points: ArrayLike, camera_position: ArrayLike, camera_direction: ArrayLike, *, name: str = "cloud"
) -> int:
    """Face id of the box face in direct view of the camera.

    The line of sight ``s`` from the camera to the centre of the cloud's axis-aligned box picks
    the axis of the largest ``|s_a|`` (the main axis nearest to the viewing direction, as
    :func:`thor.synthetic.views.view_groups` assigns views), on the side facing the camera
    (``-a`` if ``s_a > 0``); with the camera below the cloud this is -z.  If the camera lies
    inside the box (no meaningful line of sight, e.g. an object-frame cloud with the default
    camera at the origin) ``camera_direction`` is used instead.  Raises
    :class:`InvalidCloudError` for an empty cloud.
    """
    pts = as_cloud(points, name)
    if pts.shape[0] == 0:
        raise InvalidCloudError(f"{name}: the cloud is empty (0 points)")
    cam = as_vector3(camera_position, "camera_position", name)
    direction = as_vector3(camera_direction, "camera_direction", name)
    return _primary(pts, cam, direction, name)[0]


def _primary(pts: Float64Array, cam: Float64Array, direction: Float64Array, name: str) -> tuple[int, Float64Array]:
    """Primary face id and the line of sight (3,) used."""
    lo, hi = col_min(pts).astype(np.float64), col_max(pts).astype(np.float64)
    centre = 0.5 * (lo + hi)
    inside = bool(((cam >= lo) & (cam <= hi)).all())
    sight = direction if inside else centre - cam
    if not np.any(sight != 0.0):
        raise InvalidParameterError(f"{name}: camera_direction is the zero vector")
    axis = int(np.argmax(np.abs(sight)))
    return face_id(axis, bool(sight[axis] > 0.0)), sight


def face_areas(
    points: ArrayLike,
    faces: ArrayLike,
    chosen: tuple[int, int, int],
    min_face_points: int = 3,
) -> Float64Array:
    """Areas (3,) by axis of the chosen faces (``chosen[a]``: a face id on axis ``a``).

    For the face on axis ``a`` with in-plane axes ``u < v``, the area of the 2-D axis-aligned
    bounding box of its assigned points' ``(u, v)`` coordinates (the points projected onto the
    face's plane; squared units of ``points``); 0 for a face with fewer than
    ``min_face_points`` points.
    """
    pts = np.asarray(points, dtype=np.float64)
    fc = np.asarray(faces)
    if fc.shape != (pts.shape[0],):
        raise InvalidParameterError(f"faces must have shape ({pts.shape[0]},), got {fc.shape}")
    out = np.zeros(3)
    for a in range(3):
        if chosen[a] // 2 != a:
            raise InvalidParameterError(f"chosen[{a}]={chosen[a]!r} is not a face on axis {a}")
        sel = pts[fc == chosen[a]]
        if sel.shape[0] < min_face_points:
            continue
        u, v = [k for k in range(3) if k != a]
        out[a] = float(np.ptp(sel[:, u]) * np.ptp(sel[:, v]))
    return out


@dataclass(frozen=True, eq=False)
class FaceAnalysis:
    """Everything :func:`analyze_faces` finds about one view (n points).

    - ``normals`` (n, 3): unit normals towards the camera (NaN rows: no valid neighbourhood).
    - ``faces`` (n,) int8: face id per point (0 ... 5, :data:`FACE_NAMES`; -1 = none).
    - ``chosen`` (3,): the face id kept on each axis x, y, z (one of them the primary).
    - ``counts`` (3,): points assigned to each chosen face.
    - ``areas`` (3,): chosen faces' areas by axis (cloud units squared).
    - ``primary_axis``: axis of the primary face; ``relation``: the areas' relation.
    - ``geometry``: the ball neighbourhoods (shared with :mod:`thor.curvature`).
    """

    normals: Float64Array = field(repr=False)
    faces: NDArray[np.int8] = field(repr=False)
    chosen: tuple[int, int, int]
    counts: tuple[int, int, int]
    areas: Float64Array
    primary_axis: int
    relation: FaceRelation
    geometry: LocalGeometry = field(repr=False)

    def __post_init__(self) -> None:
        for name in ("normals", "faces", "areas"):
            getattr(self, name).setflags(write=False)

    @property
    def primary_face(self) -> int:
        """Face id of the primary face."""
        return self.chosen[self.primary_axis]

    @property
    def chosen_names(self) -> tuple[str, str, str]:
        """Names of the chosen faces by axis, e.g. ``("-x", "+y", "-z")``."""
        return (FACE_NAMES[self.chosen[0]], FACE_NAMES[self.chosen[1]], FACE_NAMES[self.chosen[2]])


def analyze_faces(view: NormalizedView, params: FaceParams = FaceParams(), *, name: str = "view") -> FaceAnalysis:
    """Normals, face clusters, chosen faces, areas and relation of a normalized view.

    On each axis other than the primary's, the face kept is the side (+ or -) with more
    assigned points; a tie goes to the side facing the camera (``-a`` if the camera is on the
    low side of the box centre, or level with it).  ``name`` labels the input in error messages (e.g. ``"instance 3"``).
    """
    pts = as_cloud(view.points, name)
    cam = as_vector3(view.camera_position, "camera_position", name)
    direction = as_vector3(view.camera_direction, "camera_direction", name)
    geo = checked_local_geometry(pts, cam, params.radius, params.min_neighbours, name)
    faces = assign_faces(geo.normals)
    prim, sight = _primary(pts, cam, direction, name)
    p_axis = prim // 2
    per_face = np.bincount(faces[faces >= 0], minlength=6)
    chosen: list[int] = []
    for a in range(3):
        if a == p_axis:
            chosen.append(prim)
            continue
        plus, minus = int(per_face[2 * a]), int(per_face[2 * a + 1])
        if plus != minus:
            chosen.append(face_id(a, minus > plus))
        else:  # tie: the side facing the camera
            chosen.append(face_id(a, bool(sight[a] >= 0.0)))
    chosen_t = (chosen[0], chosen[1], chosen[2])
    areas = face_areas(pts, faces, chosen_t, params.min_face_points)
    relation = face_relation(areas, p_axis, params.tolerance)
    return FaceAnalysis(
        normals=geo.normals,
        faces=faces,
        chosen=chosen_t,
        counts=(int(per_face[chosen[0]]), int(per_face[chosen[1]]), int(per_face[chosen[2]])),
        areas=areas,
        primary_axis=p_axis,
        relation=relation,
        geometry=geo,
    )
