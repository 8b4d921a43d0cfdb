"""Loading object meshes (OBJ/PLY/STL/GLB) in metres, and mesh folders in the YCB layouts.

A *mesh set* maps a class name to a :class:`trimesh.Trimesh` in metres.  Folders are read
in any of these layouts (mixed layouts in one folder are fine)::

    <root>/<name>/google_16k/textured.obj     (YCB as downloaded; also nontextured.ply)
    <root>/<name>/textured.obj                (YCB flattened one level)
    <root>/<name>.ply | .obj | .stl | .glb    (flat, one file per object)

The class name is the folder name (first two layouts) or the file stem (flat layout), with
the YCB numeric prefix (``"006_mustard_bottle"`` -> ``"mustard_bottle"``) removed unless
``strip_numeric_prefix=False``.
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from thor._extras import requires
from thor._files import check_mesh_header
from thor.errors import MeshError, MeshScaleWarning

with requires("train", "reading meshes (thor.synthetic.meshes)"):
    import trimesh

__all__ = [
    "MESH_SUFFIXES",
    "MeshEntry",
    "MeshScaleLimits",
    "check_metric_scale",
    "class_name",
    "find_meshes",
    "load_mesh",
    "load_mesh_set",
]

#: File suffixes :func:`load_mesh` accepts (lower case).
MESH_SUFFIXES: tuple[str, ...] = (".obj", ".ply", ".stl", ".glb", ".gltf", ".off")

# Inside a YCB object folder, the files tried in this order.
_YCB_CANDIDATES: tuple[str, ...] = (
    "google_16k/textured.obj",
    "google_16k/nontextured.ply",
    "google_16k/nontextured.stl",
    "textured.obj",
    "nontextured.ply",
    "nontextured.stl",
)

_NUMERIC_PREFIX = re.compile(r"^\d{3}_")


@dataclass(frozen=True)
class MeshScaleLimits:
    """Plausible largest extent of a household object in metres.

    A mesh whose largest axis-aligned extent is outside ``[min_extent_m, max_extent_m]``
    is probably not in metres (a 20 cm object in millimetres has extent 200).
    """

    min_extent_m: float = 0.005
    max_extent_m: float = 2.0


@dataclass(frozen=True)
class MeshEntry:
    """One mesh found in a folder: its class name and file path."""

    name: str
    path: Path


def class_name(path: str | Path, *, strip_numeric_prefix: bool = True) -> str:
    """Class name of a mesh file: the YCB object folder's name or the file stem."""
    p = Path(path)
    if p.name in {"textured.obj", "nontextured.ply", "nontextured.stl"}:
        parent = p.parent
        if parent.name == "google_16k":
            parent = parent.parent
        name = parent.name
    else:
        name = p.stem
    if strip_numeric_prefix:
        name = _NUMERIC_PREFIX.sub("", name)
    return name


def check_metric_scale(mesh: trimesh.Trimesh, source: str, limits: MeshScaleLimits = MeshScaleLimits()) -> None:
    """Warn (:class:`MeshScaleWarning`) if the mesh's largest extent is implausible in metres."""
    extent = float(np.max(mesh.extents))
    if extent > limits.max_extent_m:
        warnings.warn(
            f"mesh {source}: largest extent {extent:.4g} exceeds {limits.max_extent_m} m, so it "
            f"is probably not in metres (millimetres would mean {extent / 1000:.4g} m); scale "
            "it, e.g. mesh.apply_scale(0.001), or pass scale=0.001 to load_mesh",
            MeshScaleWarning,
            stacklevel=3,
        )
    elif extent < limits.min_extent_m:
        warnings.warn(
            f"mesh {source}: largest extent {extent:.4g} is below {limits.min_extent_m} m, so it "
            "is probably not in metres; scale it with mesh.apply_scale(...) or load_mesh(scale=...)",
            MeshScaleWarning,
            stacklevel=3,
        )


def load_mesh(
    path: str | Path,
    *,
    scale: float = 1.0,
    limits: MeshScaleLimits | None = MeshScaleLimits(),
) -> trimesh.Trimesh:
    """Load one mesh file as a single triangle mesh in metres.

    ``scale`` multiplies the coordinates (0.001 for a file in millimetres).  Scenes (GLB,
    multi-object OBJ) are flattened into one mesh with their transforms applied.  Raises
    :class:`MeshError` for a missing, unreadable or empty file; warns with
    :class:`MeshScaleWarning` when the size is implausible in metres (``limits=None``
    disables the check).
    """
    p = Path(path)
    if not p.is_file():
        raise MeshError(f"mesh file {p} does not exist or is not a file; pass an existing mesh path")
    if p.suffix.lower() not in MESH_SUFFIXES:
        raise MeshError(f"mesh file {p} has suffix {p.suffix!r}; supported suffixes are {', '.join(MESH_SUFFIXES)}")
    if not np.isfinite(scale) or scale <= 0:
        raise MeshError(f"scale for mesh {p} must be a positive finite number, got {scale!r}")
    kwargs: dict[str, Any] = {}  # loader-specific options, forwarded through trimesh.load's **kwargs
    if p.suffix.lower() == ".obj":
        kwargs["skip_materials"] = True  # textures are not needed for depth
    check_mesh_header(p, "mesh file", error=MeshError)  # declared counts vs file size, before trimesh allocates
    try:
        loaded = trimesh.load(p, force="mesh", process=True, **kwargs)
    except Exception as exc:  # trimesh raises many unrelated types for corrupt files
        raise MeshError(f"mesh file {p} could not be read: {type(exc).__name__}: {exc}") from exc
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshError(
            f"mesh file {p} did not load as a triangle mesh (got {type(loaded).__name__}); "
            "point clouds and empty scenes are not meshes"
        )
    if len(loaded.faces) == 0 or len(loaded.vertices) < 3:
        raise MeshError(f"mesh file {p} has no triangles; export the object with its faces")
    if not np.all(np.isfinite(loaded.vertices)):
        raise MeshError(f"mesh file {p} has NaN or infinite vertex coordinates")
    mesh = loaded
    if scale != 1.0:
        mesh.apply_scale(scale)
    if float(np.max(mesh.extents)) <= 0.0:
        raise MeshError(f"mesh file {p} is degenerate: all vertices coincide")
    if limits is not None:
        check_metric_scale(mesh, str(p), limits)
    mesh.metadata["thor_source"] = str(p)
    return mesh


def find_meshes(root: str | Path, *, strip_numeric_prefix: bool = True) -> list[MeshEntry]:
    """Meshes under ``root`` in the YCB layouts (module docstring), sorted by class name.

    Raises :class:`MeshError` if ``root`` is not a folder, holds no mesh, or two meshes
    give the same class name.
    """
    r = Path(root)
    if not r.is_dir():
        raise MeshError(f"mesh folder {r} does not exist or is not a folder")
    found: dict[str, Path] = {}

    def add(path: Path) -> None:
        name = class_name(path, strip_numeric_prefix=strip_numeric_prefix)
        if name in found:
            raise MeshError(
                f"mesh folder {r}: class name {name!r} is given by both {found[name]} and "
                f"{path}; remove one or rename it"
            )
        found[name] = path

    for child in sorted(r.iterdir()):
        if child.is_dir():
            for cand in _YCB_CANDIDATES:
                if (child / cand).is_file():
                    add(child / cand)
                    break
        elif child.is_file() and child.suffix.lower() in MESH_SUFFIXES:
            add(child)
    if not found:
        raise MeshError(
            f"mesh folder {r} holds no mesh: expected <name>/google_16k/textured.obj, "
            f"<name>/textured.obj or <name>.ply/.obj/.stl/.glb"
        )
    return [MeshEntry(n, found[n]) for n in sorted(found)]


def load_mesh_set(
    source: str | Path | Iterable[str | Path] | Mapping[str, trimesh.Trimesh],
    *,
    names: Iterable[str] | None = None,
    strip_numeric_prefix: bool = True,
    limits: MeshScaleLimits | None = MeshScaleLimits(),
) -> dict[str, trimesh.Trimesh]:
    """Class name -> mesh in metres, from a folder (:func:`find_meshes`), one mesh file (its
    class named by :func:`class_name`), a list of files, or a ready mapping.

    ``names`` keeps only those classes (a missing name raises :class:`MeshError`).
    """
    if isinstance(source, Mapping):
        meshes = {str(k): v for k, v in source.items()}
        for k, v in meshes.items():
            if not isinstance(v, trimesh.Trimesh) or len(v.faces) == 0:
                raise MeshError(f"mesh for class {k!r} is not a non-empty trimesh.Trimesh")
    else:
        if isinstance(source, (str, Path)) and Path(source).is_file():  # one mesh file: one class
            p = Path(source)
            entries = [MeshEntry(class_name(p, strip_numeric_prefix=strip_numeric_prefix), p)]
        elif isinstance(source, (str, Path)):
            entries = find_meshes(source, strip_numeric_prefix=strip_numeric_prefix)
        else:
            entries = []
            seen: dict[str, Path] = {}
            for item in source:
                p = Path(item)
                n = class_name(p, strip_numeric_prefix=strip_numeric_prefix)
                if n in seen:
                    raise MeshError(f"class name {n!r} is given by both {seen[n]} and {p}")
                seen[n] = p
                entries.append(MeshEntry(n, p))
        if names is not None:
            wanted = list(names)
            have = {e.name for e in entries}
            missing = [n for n in wanted if n not in have]
            if missing:
                raise MeshError(f"classes {missing} not found among the meshes; available: {sorted(have)}")
            entries = [e for e in entries if e.name in set(wanted)]
        return {e.name: load_mesh(e.path, limits=limits) for e in entries}
    if names is not None:
        wanted = list(names)
        missing = [n for n in wanted if n not in meshes]
        if missing:
            raise MeshError(f"classes {missing} not found; available: {sorted(meshes)}")
        meshes = {n: meshes[n] for n in wanted}
    return meshes
