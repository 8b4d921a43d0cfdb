"""Embedded default objects: a deterministic procedural set of household-like meshes.

Twelve classes with the sizes of real objects (metres), built from revolved profiles,
boxes, cylinders and ellipsoids; no randomness, so every call returns identical meshes.
Each mesh rests on the plane z = 0 and is centred on the z axis (its bounding box centre
has x = y = 0).  Single-part objects are watertight volumes; composite objects (mug,
hammer, spoon, screwdriver) are unions of watertight parts that interpenetrate (every
edge is shared by two faces, but the parts are not boolean-merged, which needs an extra
dependency).  That is all a ray caster needs.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import cast

import numpy as np

from thor._extras import requires
from thor.errors import MeshError

with requires("train", "the procedural objects (thor.synthetic.procedural)"):
    import trimesh
    from trimesh.creation import box as _box
    from trimesh.creation import cylinder as _cylinder
    from trimesh.creation import icosphere as _icosphere
    from trimesh.creation import revolve as _revolve

__all__ = ["CLASS_NAMES", "default_objects", "make_object"]

_SECTIONS = 64  # angular sections of revolved shapes


def _revolved(profile_rz: list[tuple[float, float]]) -> trimesh.Trimesh:
    """Revolve a closed (r, z) profile that starts and ends on the axis (r = 0)."""
    prof = np.asarray(profile_rz, dtype=np.float64)
    mesh = _revolve(prof, sections=_SECTIONS)
    mesh.merge_vertices()
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def _rest_and_centre(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    lo, hi = mesh.bounds
    mesh.apply_translation([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    return mesh


def _concat(parts: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    # concatenate is annotated -> Geometry; a list of Trimesh parts concatenates to a Trimesh.
    return cast(trimesh.Trimesh, trimesh.util.concatenate(parts))


def _half_torus(major: float, minor: float, n_major: int = 24, n_minor: int = 16) -> trimesh.Trimesh:
    """Closed half torus in the x-z plane (x >= 0), ends capped at x = 0, z = +-major."""
    u = np.linspace(-np.pi / 2, np.pi / 2, n_major + 1)
    v = np.linspace(0.0, 2 * np.pi, n_minor, endpoint=False)
    uu, vv = np.meshgrid(u, v, indexing="ij")  # (n_major+1, n_minor)
    rho = major + minor * np.cos(vv)
    verts = np.stack([rho * np.cos(uu), minor * np.sin(vv), rho * np.sin(uu)], axis=-1)
    verts = verts.reshape(-1, 3)
    i = np.arange(n_major)[:, None]
    j = np.arange(n_minor)[None, :]
    a = i * n_minor + j
    b = i * n_minor + (j + 1) % n_minor
    c = a + n_minor
    d = b + n_minor
    side = np.concatenate([np.stack([a, b, d], -1), np.stack([a, d, c], -1)]).reshape(-1, 3)
    c0, c1 = len(verts), len(verts) + 1
    centres = np.array([[0.0, 0.0, -major], [0.0, 0.0, major]])
    ring0 = np.arange(n_minor)
    ring1 = n_major * n_minor + ring0
    cap0 = np.stack([np.full(n_minor, c0), np.roll(ring0, -1), ring0], -1)
    cap1 = np.stack([np.full(n_minor, c1), ring1, np.roll(ring1, -1)], -1)
    mesh = trimesh.Trimesh(np.vstack([verts, centres]), np.vstack([side, cap0, cap1]), process=True)
    trimesh.repair.fix_normals(mesh)
    return mesh


def _cracker_box() -> trimesh.Trimesh:
    # YCB cracker box: 16 x 6 x 21 cm.
    mesh: trimesh.Trimesh = _box(extents=[0.16, 0.06, 0.21])
    return mesh


def _soup_can() -> trimesh.Trimesh:
    # Tomato soup can: diameter 6.7 cm, height 10.1 cm, with rims.
    r, h, rim = 0.0335, 0.101, 0.0015
    return _revolved([(0, 0), (r - rim, 0), (r, 0.004), (r, h - 0.004), (r - rim, h), (0, h)])


def _bottle() -> trimesh.Trimesh:
    # Bottle 20 cm: body radius 3.5 cm, shoulder, neck radius 1.3 cm, cap.
    return _revolved(
        [
            (0, 0),
            (0.032, 0),
            (0.035, 0.004),
            (0.035, 0.13),
            (0.030, 0.150),
            (0.016, 0.170),
            (0.013, 0.178),
            (0.013, 0.188),
            (0.015, 0.189),
            (0.015, 0.200),
            (0, 0.200),
        ]
    )


def _mug() -> trimesh.Trimesh:
    # Mug: outer radius 4 cm, height 8.5 cm, 4 mm wall, 6 mm base, C-shaped handle.
    r, h, t, tb = 0.040, 0.085, 0.004, 0.006
    body = _revolved([(0, 0), (r, 0), (r, h), (r - t, h), (r - t, tb), (0, tb)])
    # Handle: half a torus (tube radius 5 mm) in the x-z plane, its ends sunk 2 mm into
    # the wall.
    handle = _half_torus(major=0.026, minor=0.005)
    handle.apply_translation([r - 0.002, 0, h / 2])
    return _concat([body, handle])


def _bowl() -> trimesh.Trimesh:
    # Bowl: rim diameter 16 cm, height 5.5 cm, 4 mm wall, 8 mm thick base.
    a = np.linspace(0.0, np.pi / 2, 13)
    s, c = np.sin(a), np.cos(a)
    outer = list(zip(0.035 + 0.045 * s, 0.055 * (1 - c), strict=True))
    inner = list(zip(0.031 + 0.045 * s, 0.008 + 0.047 * (1 - c), strict=True))[::-1]
    return _revolved([(0.0, 0.0), *outer, *inner, (0.0, 0.008)])


def _plate() -> trimesh.Trimesh:
    # Dinner plate: diameter 26 cm, height 2 cm, raised rim.
    return _revolved(
        [
            (0, 0),
            (0.085, 0),
            (0.09, 0.004),
            (0.13, 0.018),
            (0.13, 0.020),
            (0.125, 0.020),
            (0.088, 0.008),
            (0, 0.006),
        ]
    )


def _tennis_ball() -> trimesh.Trimesh:
    # Tennis ball: diameter 6.7 cm.
    mesh: trimesh.Trimesh = _icosphere(subdivisions=4, radius=0.0335)
    return mesh


def _foam_brick() -> trimesh.Trimesh:
    # YCB foam brick: 5 x 7.5 x 5 cm.
    mesh: trimesh.Trimesh = _box(extents=[0.075, 0.05, 0.05])
    return mesh


def _hammer() -> trimesh.Trimesh:
    # Claw-hammer-like: 33 cm handle (radius 1.3 cm) along x, 10 cm head along y.
    handle = _cylinder(radius=0.013, height=0.31, sections=32)
    handle.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    head = _box(extents=[0.03, 0.10, 0.03])
    head.apply_translation([0.155 + 0.005, 0.0, 0.0])
    return _concat([handle, head])


def _spoon() -> trimesh.Trimesh:
    # Table spoon: 12 cm handle, 5 x 3.5 cm bowl, 2 cm tall.
    handle = _box(extents=[0.12, 0.012, 0.004])
    handle.apply_translation([-0.06, 0.0, 0.008])
    bowl = _icosphere(subdivisions=3, radius=1.0)
    bowl.apply_scale([0.026, 0.0175, 0.008])
    bowl.apply_translation([0.02, 0.0, 0.008])
    return _concat([handle, bowl])


def _screwdriver() -> trimesh.Trimesh:
    # Screwdriver: 10 cm handle (radius 1.5 cm) and 10 cm shaft (radius 3 mm) along x.
    handle = _cylinder(radius=0.015, height=0.10, sections=24)
    handle.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    shaft = _cylinder(radius=0.003, height=0.105, sections=16)
    shaft.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    shaft.apply_translation([0.1, 0.0, 0.0])
    return _concat([handle, shaft])


def _pitcher() -> trimesh.Trimesh:
    # Pitcher body: 24 cm tall, radius 7 cm at the base narrowing to 5.5 cm at the mouth.
    return _revolved(
        [
            (0, 0),
            (0.068, 0),
            (0.072, 0.01),
            (0.072, 0.14),
            (0.06, 0.22),
            (0.058, 0.24),
            (0.054, 0.24),
            (0.056, 0.22),
            (0.067, 0.14),
            (0.067, 0.008),
            (0, 0.008),
        ]
    )


_BUILDERS: dict[str, Callable[[], trimesh.Trimesh]] = {
    "cracker_box": _cracker_box,
    "soup_can": _soup_can,
    "bottle": _bottle,
    "mug": _mug,
    "bowl": _bowl,
    "plate": _plate,
    "tennis_ball": _tennis_ball,
    "foam_brick": _foam_brick,
    "hammer": _hammer,
    "spoon": _spoon,
    "screwdriver": _screwdriver,
    "pitcher": _pitcher,
}

#: The embedded classes, in a fixed order.
CLASS_NAMES: tuple[str, ...] = tuple(_BUILDERS)


def make_object(name: str) -> trimesh.Trimesh:
    """One embedded object as a trimesh in metres, resting on z = 0, centred in x-y."""
    try:
        builder = _BUILDERS[name]
    except KeyError:
        raise MeshError(f"no embedded object named {name!r}; available: {', '.join(CLASS_NAMES)}") from None
    mesh = _rest_and_centre(builder())
    mesh.metadata["thor_source"] = f"procedural:{name}"
    return mesh


def default_objects(names: tuple[str, ...] | list[str] | None = None) -> dict[str, trimesh.Trimesh]:
    """Class name -> embedded mesh, for all :data:`CLASS_NAMES` or the given subset."""
    return {n: make_object(n) for n in (CLASS_NAMES if names is None else names)}
