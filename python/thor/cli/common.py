"""What the command modules share: checked readers of the files users pass, the parameter
objects of the shared option groups (:mod:`thor.cli.options`), output helpers."""

from __future__ import annotations

import argparse
import io
import json
import logging
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from thor._extras import requires
from thor._files import check_mesh_header, read_npy, read_text
from thor._io import recover_output
from thor.errors import CommandError, InputFileError, UsageError

__all__ = [
    "given",
    "json_text",
    "load_library",
    "log",
    "mesh_source",
    "print_json",
    "progress",
    "read_cloud",
    "read_image",
    "recognizer_params",
    "segment_params",
]

log = logging.getLogger("thor.cli")


def given(**values: Any) -> dict[str, Any]:
    """The options given: ``values`` without the ``None`` ones, whose parser default ``None``
    means "the config's default" (:func:`thor.cli.options.config_default`)."""
    return {k: v for k, v in values.items() if v is not None}


def read_image(path: Path, kind: str) -> NDArray[Any]:
    """A ``kind`` ("depth", "label" or "colour") image from a PNG (thor.datasets' checked
    readers) or a .npy array, named in errors."""
    from thor.datasets import read_color_image, read_depth_image, read_label_image  # 0.1 s

    what = {"depth": "depth image", "label": "label image", "colour": "colour image"}[kind]
    if not path.is_file():
        raise CommandError(f"{what} {path}: no such file")
    if path.suffix.lower() == ".npy":
        image = read_npy(path, what)
        if image.dtype.kind not in "biuf":
            raise InputFileError(f"{what} {path}: dtype {image.dtype}; expected a numeric image")
        return image
    read = {"depth": read_depth_image, "label": read_label_image, "colour": read_color_image}[kind]
    return read(path)


def read_cloud(path: Path) -> NDArray[np.float64]:
    """(n, 3) points from .npy, .txt/.xyz/.csv (first three columns) or .ply/.pcd (Open3D)."""
    if not path.is_file():
        raise CommandError(f"cloud {path}: no such file")
    suffix = path.suffix.lower()
    try:
        if suffix == ".npy":
            pts = read_npy(path, "cloud")
            if pts.dtype.kind not in "iuf":
                raise InputFileError(f"cloud {path}: dtype {pts.dtype}; expected real numbers")
        elif suffix in (".txt", ".xyz", ".csv"):
            pts = np.loadtxt(
                io.StringIO(read_text(path, "cloud")), delimiter="," if suffix == ".csv" else None, ndmin=2
            )
        elif suffix in (".ply", ".pcd"):
            with requires("train", f"reading cloud {path} ({suffix})"):
                import open3d as o3d

            check_mesh_header(path, "cloud")  # declared counts vs file size, before Open3D allocates

            # The stub says os.PathLike only; the binding takes str too (open3d 0.19's only takes str).
            pts = np.asarray(o3d.io.read_point_cloud(str(path)).points)  # type: ignore[arg-type]
        else:
            raise CommandError(f"cloud {path}: unknown format {suffix!r}; use .npy, .txt/.xyz/.csv, .ply or .pcd")
    except (OSError, ValueError) as exc:
        raise CommandError(f"cloud {path}: cannot be read ({' '.join(str(exc).split())})") from exc
    if pts.ndim != 2 or pts.shape[1] < 3 or pts.shape[0] == 0:
        raise CommandError(f"cloud {path}: expected n x 3 coordinates (metres), got an array of shape {pts.shape}")
    return np.ascontiguousarray(pts[:, :3], dtype=np.float64)


def load_library(path: Path) -> Any:
    """The :class:`~thor.library.Library` at ``path``; a missing folder says how to build one."""
    from thor.library import Library  # scikit-learn, skops

    recover_output(path)  # a replacement interrupted between its renames leaves no folder at ``path``
    if not path.exists():
        raise CommandError(f"library {path}: no such folder; build one with `thor build-library MESHES -o {path}`")
    return Library.load(path)


def recognizer_params(args: argparse.Namespace) -> Any:
    """The RecognizerParams of the options ``recognize`` and ``serve`` share
    (:func:`thor.cli.options.add_recognition_options`)."""
    from thor.recognize import RecognizerParams  # scikit-learn

    return RecognizerParams(
        use_heuristics=not args.no_heuristics,
        size_check=not args.no_size_check,
        reject_below=args.reject_below,
        max_novelty=args.max_novelty,
        **given(top_k=args.top_k, max_workers=args.workers),
    )


def json_text(doc: Any, indent: int | None = None) -> str:
    """``doc`` as strict JSON (RFC 8259: no NaN or Infinity, which strict parsers in Go, Rust
    or C++ reject; NumPy scalars as numbers, paths and other objects as their ``str``), or
    :class:`CommandError` naming where the first non-finite number is -- nothing is written then."""
    try:
        return json.dumps(doc, indent=indent, default=_plain, allow_nan=False)
    except ValueError:
        raise CommandError(
            f"the answer holds a non-finite number at {_non_finite(doc, 'answer')}, which JSON cannot carry; "
            "this is a bug or a damaged library: report it with the input"
        ) from None


def _plain(obj: Any) -> Any:
    return obj.item() if isinstance(obj, np.generic) else str(obj)


def _non_finite(doc: Any, where: str) -> str:
    """The place of the first NaN or infinity in ``doc`` (e.g. ``answer.instances[2].distance``)."""
    if isinstance(doc, float) and not math.isfinite(doc):
        return where
    items = doc.items() if isinstance(doc, dict) else enumerate(doc) if isinstance(doc, (list, tuple)) else ()
    for key, value in items:
        found = _non_finite(value, f"{where}.{key}" if isinstance(key, str) else f"{where}[{key}]")
        if found:
            return found
    return ""


def print_json(doc: Any) -> None:
    """``doc`` as indented strict JSON on stdout (:func:`json_text`)."""
    text = json_text(doc, indent=1)
    sys.stdout.write(text + "\n")


def progress() -> bool:
    """Progress bars only on a terminal: piped or logged stderr stays the one error line."""
    return sys.stderr.isatty()


def mesh_source(args: argparse.Namespace) -> Path | None:
    """The MESHES of :func:`thor.cli.options.add_mesh_source`, ``None`` for ``--procedural``;
    raises :class:`~thor.errors.UsageError` for both or neither."""
    if args.procedural == (args.meshes is not None):
        raise UsageError("give a MESHES folder or --procedural (the embedded objects), not both or neither")
    meshes: Path | None = args.meshes
    if meshes is None:
        return None
    if not meshes.exists():
        raise CommandError(f"meshes {meshes}: no such file or folder")
    return meshes


def segment_params(args: argparse.Namespace, depth_unit: float) -> Any:
    """The SegmentParams of the segmentation options (:func:`thor.cli.options.add_segment_options`)."""
    from thor.segment import SegmentParams  # SciPy

    return SegmentParams(
        depth_unit=depth_unit,
        max_pixels=args.max_pixels,
        merge=args.merge,
        **given(
            min_pixels=args.min_pixels,
            plane_threshold_m=args.plane_threshold,
            min_height_m=args.min_height,
            max_height_m=args.max_height,
            random_state=args.seed,
        ),
    )
