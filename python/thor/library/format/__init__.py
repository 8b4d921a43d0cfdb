"""The on-disk format of a trained THOR library (the library of paper Sec. IV-C; the format is
this package's own): a safe, versioned, verified folder, one module per kind of file.

- :mod:`thor.library.format.manifest` -- ``manifest.json`` + sidecar: schema, format version, verification
- :mod:`thor.library.format.models`   -- skops model files: canonical bytes, the trusted-type audit
- :mod:`thor.library.format.arrays`   -- npz array files beside the models
- :mod:`thor.library.format.files`    -- what every file shares: sha256/size/path checks, the stable zip
- :mod:`thor.library.format.folder`   -- :func:`write_library` (atomic), :func:`load_library` (verified)

Layout of a folder: ``manifest.json``, ``manifest.sha256``, ``models/front_03.skops`` (one per
(group, n_slices) model), optional ``<folder>/<name>.npz`` (e.g. ``novelty/front_03.npz``).
Import from ``thor.library.format``: the names below are re-exported here.
"""

from __future__ import annotations

from thor.library.format.arrays import load_arrays
from thor.library.format.files import MANIFEST_HASH_NAME, MANIFEST_NAME
from thor.library.format.folder import load_library, write_library
from thor.library.format.manifest import (
    FORMAT_KEYS,
    FORMAT_NAME,
    FORMAT_VERSION,
    is_thor_library,
    manifest_fingerprint,
    read_manifest,
    verify_library,
)
from thor.library.format.models import TRUSTED_TYPES, ModelKey, canonical_dump, model_file_name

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
    "manifest_fingerprint",
    "verify_library",
    "load_library",
    "load_arrays",
]
