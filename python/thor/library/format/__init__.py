"""The on-disk format of a trained THOR library (the library of paper Sec. IV-C): a safe,
versioned, verified folder of a manifest, skops model files and npz array files.

- :mod:`thor.library.format.manifest` -- the manifest and its format version, sha256 of every
  file, :func:`write_library`, :func:`verify_library`, :func:`load_library`

``thor.library.format`` is the import path: the names below are re-exported here.
"""

from __future__ import annotations

from thor.library.format.manifest import (
    FORMAT_KEYS,
    FORMAT_NAME,
    FORMAT_VERSION,
    MANIFEST_HASH_NAME,
    MANIFEST_NAME,
    TRUSTED_TYPES,
    ModelKey,
    canonical_dump,
    is_thor_library,
    load_arrays,
    load_library,
    model_file_name,
    read_manifest,
    verify_library,
    write_library,
)

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "FORMAT_KEYS",
    "is_thor_library",
    "MANIFEST_NAME",
    "MANIFEST_HASH_NAME",
    "TRUSTED_TYPES",
    "ModelKey",
    "model_file_name",
    "canonical_dump",
    "write_library",
    "read_manifest",
    "verify_library",
    "load_library",
    "load_arrays",
]
