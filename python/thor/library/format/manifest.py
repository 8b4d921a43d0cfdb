"""The manifest of a library folder: its schema, format version, sidecar hash and verification.

``manifest.json`` holds the format name/version, package version, creation time, the
builder's fields (params, classes, n_slices, groups, metrics, rule_codes, config, ...), the
model table and the sha256 + size of every other file; ``manifest.sha256`` holds the sha256 of
manifest.json's exact bytes (``sha256sum -c`` format).  The manifest cannot hold its own hash,
so tampering is caught in three layers: the sidecar catches any edit or truncation; the schema
is validated strictly (types, model table consistent with groups x 1..n_slices, safe relative
paths); and ``load_library(expected_params=...)`` (:func:`check_params`) catches a library
built or edited for other parameters.  :func:`verify_library` also checks every listed file
and refuses unlisted ones.  Whoever rewrites manifest and sidecar together can swap files, but
never make loading execute code: that is the trusted-type audit's job (:mod:`.models`).
"""

from __future__ import annotations

import json
import math
import os
import re
import sys
from collections.abc import Iterator, Mapping
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import sklearn
import skops

from thor._files import MAX_ZIP_BYTES, brief
from thor._io import recover_output, write_new_file
from thor.errors import LibraryFormatError, LibraryIntegrityError, LibraryParamsError
from thor.groups import GROUPS
from thor.library.format.arrays import MAX_ARRAY_FILE_BYTES, MAX_LIBRARY_ARRAY_BYTES
from thor.library.format.files import MANIFEST_HASH_NAME, MANIFEST_NAME, REBUILD, check_file, safe_relpath, sha256
from thor.library.format.models import ModelKey, key_str, model_file_name

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "FORMAT_KEYS",
    "MAX_N_SLICES",
    "MAX_CLASSES",
    "MAX_MANIFEST_BYTES",
    "MAX_FILES",
    "check_builder_manifest",
    "expected_keys",
    "write_manifest",
    "is_thor_library",
    "read_manifest",
    "manifest_fingerprint",
    "verify_library",
    "check_params",
]

FORMAT_NAME = "thor-library"
FORMAT_VERSION = 1

#: Keys the builder must supply, and their JSON types.
_BUILDER_KEYS: dict[str, tuple[type, ...]] = {
    "params": (dict,),
    "classes": (list,),
    "n_slices": (int,),
    "groups": (list,),
    "metrics": (dict,),
    "rule_codes": (dict, list),
    "config": (dict,),
}
#: Keys :func:`write_library` adds (the builder must not supply them).
FORMAT_KEYS: tuple[str, ...] = (
    "format",
    "format_version",
    "package_version",
    "created",
    "software",
    "models",
    "files",
    "sizes",
)
#: Bounds checked before anything is built from a manifest's declared counts: the most
#: slices per descriptor (the model table has ``len(groups) * n_slices`` entries; real
#: libraries use 5-40), the most classes, the largest manifest (bytes) and the most files.
MAX_N_SLICES = 1000
MAX_CLASSES = 10_000
MAX_MANIFEST_BYTES = 16 * 2**20
MAX_FILES = 10_000
_SHA256_RE = re.compile(r"[0-9a-f]{64}")


def _json_problem(obj: object, where: str) -> str | None:
    """Why ``obj`` does not survive a strict JSON round trip unchanged, or None."""
    if obj is None or isinstance(obj, (str, bool, int)):
        return None
    if isinstance(obj, float):
        return None if math.isfinite(obj) else f"{where} = {obj!r} is not a finite number"
    if isinstance(obj, list):
        for i, v in enumerate(obj):
            problem = _json_problem(v, f"{where}[{i}]")
            if problem:
                return problem
        return None
    if isinstance(obj, dict):
        for k, v in obj.items():
            if not isinstance(k, str):
                return f"{where} has a non-string key {k!r}"
            problem = _json_problem(v, f"{where}[{k!r}]")
            if problem:
                return problem
        return None
    return f"{where} is a {type(obj).__name__}, not a JSON value (dict/list/str/int/float/bool/None)"


def _manifest_bytes(manifest: Mapping[str, Any]) -> bytes:
    return (json.dumps(manifest, indent=2, sort_keys=True, allow_nan=False) + "\n").encode("utf-8")


def manifest_fingerprint(manifest: Mapping[str, Any]) -> str:
    """The sha256 of a parsed manifest's canonical bytes: it names the library's content (the
    manifest lists the sha256 of every file), whatever the manifest file's formatting."""
    return sha256(_manifest_bytes(manifest))


# --------------------------------------------------------------------------------------------
# schema


def _check_builder_fields(manifest: Mapping[str, Any], where: str) -> None:
    for key, types in _BUILDER_KEYS.items():
        if key not in manifest:
            raise LibraryFormatError(f"{where}: missing required key {key!r}; {REBUILD}")
        value = manifest[key]
        if not isinstance(value, types) or isinstance(value, bool):
            names = " or ".join(t.__name__ for t in types)
            raise LibraryFormatError(f"{where}: {key!r} is a {type(value).__name__}, expected {names}; {REBUILD}")
    classes = manifest["classes"]
    if (
        not classes
        or len(classes) > MAX_CLASSES
        or not all(isinstance(c, str) and c for c in classes)
        or len(set(classes)) != len(classes)
    ):
        raise LibraryFormatError(
            f"{where}: 'classes' = {brief(classes)} must be a non-empty list of at most {MAX_CLASSES} "
            f"distinct non-empty strings; {REBUILD}"
        )
    if not 1 <= manifest["n_slices"] <= MAX_N_SLICES:
        raise LibraryFormatError(
            f"{where}: 'n_slices' = {brief(manifest['n_slices'])} must be in 1..{MAX_N_SLICES}; {REBUILD}"
        )
    groups = manifest["groups"]
    if not groups or not all(isinstance(g, str) and g in GROUPS for g in groups) or len(set(groups)) != len(groups):
        raise LibraryFormatError(
            f"{where}: 'groups' = {brief(groups)} must be a non-empty list of distinct names from "
            f"{list(GROUPS)}; {REBUILD}"
        )


def check_builder_manifest(manifest: object, where: str) -> dict[str, Any]:
    """Check the builder's part of a manifest (``write_library``'s argument) and return it.

    Raises :class:`LibraryFormatError` unless it is a dict of plain JSON with every builder
    key of the right type and none of :data:`FORMAT_KEYS` (those are written by the format).
    """
    if not isinstance(manifest, dict):
        raise LibraryFormatError(f"{where}: manifest is a {type(manifest).__name__}, expected a dict")
    reserved = sorted(set(manifest) & set(FORMAT_KEYS))
    if reserved:
        raise LibraryFormatError(
            f"{where}: manifest keys {reserved} are written by write_library; remove them from the builder's manifest"
        )
    _check_builder_fields(manifest, f"{where}: manifest")
    problem = _json_problem(manifest, "manifest")
    if problem:
        raise LibraryFormatError(
            f"{where}: {problem}; the manifest must be plain JSON (use lists for tuples, None for missing numbers)"
        )
    return manifest


def expected_keys(manifest: Mapping[str, Any]) -> list[ModelKey]:
    """The model keys a manifest's ``groups`` and ``n_slices`` call for, in table order."""
    return [(g, n) for g in manifest["groups"] for n in range(1, manifest["n_slices"] + 1)]


def _validate_manifest(manifest: object, where: str) -> dict[str, Any]:
    """Strict schema check of a parsed manifest (format keys already checked)."""
    if not isinstance(manifest, dict):
        raise LibraryFormatError(f"{where}: top level is a {type(manifest).__name__}, expected an object; {REBUILD}")
    _check_builder_fields(manifest, where)
    for key, types in (
        ("package_version", str),
        ("created", str),
        ("software", dict),
        ("models", dict),
        ("files", dict),
        ("sizes", dict),
    ):
        if not isinstance(manifest.get(key), types):
            raise LibraryFormatError(f"{where}: {key!r} missing or not a {types.__name__}; {REBUILD}")
    files: dict[str, Any] = manifest["files"]
    sizes: dict[str, Any] = manifest["sizes"]
    if len(files) > MAX_FILES:
        raise LibraryFormatError(f"{where}: lists {len(files)} files, more than {MAX_FILES}; {REBUILD}")
    for rel, digest in files.items():
        safe_relpath(rel, where)
        if not (isinstance(digest, str) and _SHA256_RE.fullmatch(digest)):
            raise LibraryFormatError(
                f"{where}: files[{brief(rel)}] = {brief(digest)} is not a sha256 hex digest; {REBUILD}"
            )
    if set(sizes) != set(files) or not all(
        isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in sizes.values()
    ):
        raise LibraryFormatError(
            f"{where}: 'sizes' must give a non-negative byte count for exactly the files in 'files'; {REBUILD}"
        )
    _check_listed_sizes(sizes, {e.get("file") for e in manifest["models"].values() if isinstance(e, dict)}, where)
    expected = {key_str(k): model_file_name(k) for k in expected_keys(manifest)}
    models: dict[str, Any] = manifest["models"]
    if set(models) != set(expected):
        missing = sorted(set(expected) - set(models))
        extra = sorted(set(models) - set(expected))
        raise LibraryFormatError(
            f"{where}: model table does not match groups {manifest['groups']} x n_slices "
            f"1..{manifest['n_slices']} (missing {missing}, unexpected {extra}); {REBUILD}"
        )
    for key_s, entry in models.items():
        if not (isinstance(entry, dict) and set(entry) == {"file", "sha256"}):
            raise LibraryFormatError(
                f"{where}: models[{key_s!r}] = {brief(entry)}: expected {{'file': ..., 'sha256': ...}}; {REBUILD}"
            )
        if entry["file"] != expected[key_s]:
            raise LibraryFormatError(
                f"{where}: models[{key_s!r}] file is {entry['file']!r}, expected {expected[key_s]!r}; {REBUILD}"
            )
        if files.get(entry["file"]) != entry["sha256"]:
            raise LibraryFormatError(
                f"{where}: models[{key_s!r}] sha256 disagrees with files[{entry['file']!r}]; {REBUILD}"
            )
    return manifest


def _check_listed_sizes(sizes: Mapping[str, int], model_files: set[Any], where: str) -> None:
    """Refuse listed sizes beyond what loading reads (before any file is read): a model file
    over :data:`~thor._files.MAX_ZIP_BYTES`, an array file over ``MAX_ARRAY_FILE_BYTES``, or
    array files over ``MAX_LIBRARY_ARRAY_BYTES`` in all (:mod:`thor.library.format.arrays`)."""
    arrays = 0
    for rel, size in sizes.items():
        limit = MAX_ZIP_BYTES if rel in model_files else MAX_ARRAY_FILE_BYTES
        arrays += 0 if rel in model_files else size
        if size > limit:
            raise LibraryIntegrityError(
                f"{where}: lists {rel!r} with {size} bytes, more than the {limit} such a file may have; {REBUILD}"
            )
    if arrays > MAX_LIBRARY_ARRAY_BYTES:
        raise LibraryIntegrityError(
            f"{where}: lists {arrays} bytes of array files, more than the {MAX_LIBRARY_ARRAY_BYTES} a library's "
            f"array files may hold in all; {REBUILD}"
        )


# --------------------------------------------------------------------------------------------
# writing


def write_manifest(
    folder: Path,
    manifest: Mapping[str, Any],
    table: dict[str, dict[str, str]],
    files: dict[str, str],
    sizes: dict[str, int],
    where: str,
) -> None:
    """Complete the builder's ``manifest`` with :data:`FORMAT_KEYS` (the model ``table``, the
    sha256 ``files`` and byte ``sizes`` of the files already in ``folder``), validate it, and
    write ``manifest.json`` and its sidecar ``manifest.sha256`` into ``folder``."""
    full = dict(manifest)
    full.update(
        format=FORMAT_NAME,
        format_version=FORMAT_VERSION,
        package_version=_package_version(),
        created=datetime.now(timezone.utc).isoformat(timespec="seconds"),
        software={
            "python": sys.version.split()[0],
            "numpy": np.__version__,
            "scikit-learn": sklearn.__version__,
            "skops": skops.__version__,
        },
        models=table,
        files=files,
        sizes=sizes,
    )
    _validate_manifest(full, f"{where}: manifest")
    text = _manifest_bytes(full)
    write_new_file(folder / MANIFEST_NAME, text)
    write_new_file(folder / MANIFEST_HASH_NAME, f"{sha256(text)}  {MANIFEST_NAME}\n".encode("ascii"))


def _package_version() -> str:
    # the extension, not the package: ``import thor`` would make the library format depend on
    # the package's lazy exports, the recognizer among them (an import circle)
    from thor._tops import __version__

    return str(__version__)


# --------------------------------------------------------------------------------------------
# reading


def is_thor_library(path: Path) -> bool:
    """Whether ``path`` is a directory whose manifest names this format (any version)."""
    manifest_path = path / MANIFEST_NAME
    if not (path.is_dir() and not path.is_symlink() and manifest_path.is_file()):
        return False
    try:
        if manifest_path.stat().st_size > MAX_MANIFEST_BYTES:
            return False
        data = json.loads(manifest_path.read_bytes())
    except (OSError, ValueError, RecursionError):
        return False
    return isinstance(data, dict) and data.get("format") == FORMAT_NAME


def _read_manifest_bytes(root: Path) -> bytes:
    manifest_path = root / MANIFEST_NAME
    if not root.is_dir():
        raise LibraryFormatError(
            f"{root}: no library directory here (expected a directory holding {MANIFEST_NAME}); "
            f"check the path or {REBUILD}"
        )
    try:
        size = manifest_path.stat().st_size
        if size > MAX_MANIFEST_BYTES:
            raise LibraryFormatError(
                f"{manifest_path}: {size} bytes, more than the {MAX_MANIFEST_BYTES} a manifest may have; {REBUILD}"
            )
        return manifest_path.read_bytes()
    except FileNotFoundError as exc:
        raise LibraryFormatError(f"{manifest_path}: missing; {root} is not a complete thor library; {REBUILD}") from exc
    except OSError as exc:
        raise LibraryFormatError(f"{manifest_path}: cannot be read ({exc}); {REBUILD}") from exc


def _parse_manifest(data: bytes, manifest_path: Path) -> dict[str, Any]:
    def _reject_constant(name: str) -> None:
        raise ValueError(f"non-standard JSON constant {name}")

    try:
        parsed = json.loads(data.decode("utf-8"), parse_constant=_reject_constant)
    except RecursionError:
        raise LibraryFormatError(f"{manifest_path}: nested too deeply; {REBUILD}") from None
    except (UnicodeDecodeError, ValueError) as exc:
        raise LibraryFormatError(
            f"{manifest_path}: not valid JSON ({exc}); the file is damaged or truncated; {REBUILD}"
        ) from exc
    if not isinstance(parsed, dict):
        raise LibraryFormatError(
            f"{manifest_path}: top level is a {type(parsed).__name__}, expected an object; {REBUILD}"
        )
    fmt = parsed.get("format")
    if fmt != FORMAT_NAME:
        raise LibraryFormatError(
            f"{manifest_path}: format is {fmt!r}, expected {FORMAT_NAME!r}; this is not a thor library; {REBUILD}"
        )
    version = parsed.get("format_version")
    if not isinstance(version, int) or isinstance(version, bool):
        raise LibraryFormatError(
            f"{manifest_path}: format_version is {version!r}, expected the integer {FORMAT_VERSION}; {REBUILD}"
        )
    if version > FORMAT_VERSION:
        raise LibraryFormatError(
            f"{manifest_path}: format_version {version} is newer than this thor supports "
            f"({FORMAT_VERSION}); upgrade thor or {REBUILD} with this version"
        )
    if version < FORMAT_VERSION:
        raise LibraryFormatError(
            f"{manifest_path}: format_version {version} is older than this thor reads ({FORMAT_VERSION}); {REBUILD}"
        )
    return _validate_manifest(parsed, str(manifest_path))


def read_manifest(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Parse ``manifest.json`` of the library at ``path`` and check its format name, version
    and schema (checksums are :func:`verify_library`'s job)."""
    root = Path(path)
    recover_output(root)
    return _parse_manifest(_read_manifest_bytes(root), root / MANIFEST_NAME)


def _check_manifest_hash(root: Path, data: bytes) -> None:
    sidecar = root / MANIFEST_HASH_NAME
    try:
        line = sidecar.read_text(encoding="ascii")
    except FileNotFoundError as exc:
        raise LibraryIntegrityError(f"{sidecar}: missing; cannot verify {MANIFEST_NAME}; {REBUILD}") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise LibraryIntegrityError(f"{sidecar}: cannot be read ({exc}); {REBUILD}") from exc
    fields = line.split()
    if len(fields) != 2 or fields[1] != MANIFEST_NAME or not _SHA256_RE.fullmatch(fields[0]):
        raise LibraryIntegrityError(
            f"{sidecar}: expected one line '<sha256>  {MANIFEST_NAME}', got {line[:120]!r}; {REBUILD}"
        )
    actual = sha256(data)
    if actual != fields[0]:
        raise LibraryIntegrityError(
            f"{root / MANIFEST_NAME}: sha256 {actual} does not match {fields[0]} recorded in "
            f"{MANIFEST_HASH_NAME}; the manifest was edited, damaged or truncated after writing; "
            f"{REBUILD}"
        )


def _walk_files(root: Path) -> Iterator[str]:
    for dirpath, dirnames, filenames in os.walk(root):
        rel_dir = Path(dirpath).relative_to(root)
        for name in filenames + [d for d in dirnames if (Path(dirpath) / d).is_symlink()]:
            yield (rel_dir / name).as_posix()


def verify_library(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Check the manifest (sidecar hash, format, version, schema) and the size and sha256 of
    every listed file, and that no file is missing or unlisted; return the manifest."""
    root = Path(path)
    recover_output(root)
    data = _read_manifest_bytes(root)
    _check_manifest_hash(root, data)
    manifest = _parse_manifest(data, root / MANIFEST_NAME)
    for rel, digest in manifest["files"].items():
        check_file(root, rel, digest, manifest["sizes"][rel])
    listed = set(manifest["files"]) | {MANIFEST_NAME, MANIFEST_HASH_NAME}
    unlisted = sorted(set(_walk_files(root)) - listed)
    if unlisted:
        raise LibraryIntegrityError(
            f"{root}: files not listed in the manifest: {unlisted}; something was added after "
            f"writing (remove them or {REBUILD})"
        )
    return manifest


def _param_diff(expected: object, actual: object, prefix: str = "") -> list[str]:
    if isinstance(expected, dict) and isinstance(actual, dict):
        out: list[str] = []
        for key in sorted(set(expected) | set(actual), key=str):
            name = f"{prefix}.{key}" if prefix else str(key)
            if key not in expected or key not in actual:
                out.append(name)
            else:
                out.extend(_param_diff(expected[key], actual[key], name))
        return out
    return [] if expected == actual else [prefix or "<params>"]


def check_params(manifest: dict[str, Any], expected_params: dict[str, Any], manifest_path: Path) -> None:
    # Compare in JSON form: the manifest went through JSON (tuples are lists there).
    try:
        wanted = json.loads(json.dumps(expected_params, allow_nan=False))
    except (TypeError, ValueError) as exc:
        raise LibraryParamsError(
            f"expected_params is not plain JSON ({exc}); pass e.g. TopsParams().to_dict()"
        ) from exc
    differing = _param_diff(wanted, manifest["params"])
    if differing:
        details = "; ".join(
            f"{k}: library {_lookup(manifest['params'], k)!r}, expected {_lookup(wanted, k)!r}" for k in differing[:10]
        )
        raise LibraryParamsError(
            f"{manifest_path}: library parameters differ from the expected ones in "
            f"{differing} ({details}); {REBUILD} with these parameters or use matching ones"
        )


def _lookup(params: object, dotted: str) -> object:
    value = params
    for part in dotted.split("."):
        if not isinstance(value, dict) or part not in value:
            return "<absent>"
        value = value[part]
    return value
