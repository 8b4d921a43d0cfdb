"""Helpers of the hostile-input tests (tests/test_bounds.py, test_answers.py, test_loose_ends.py):
forging a library (a manifest and sidecar consistent with edited files) and measuring the
memory a call allocates."""

from __future__ import annotations

import hashlib
import json
import shutil
import struct
import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any


def copy_library(src: Path, dst: Path) -> Path:
    """A writable copy of the library folder ``src`` at ``dst``."""
    shutil.copytree(src, dst)
    return dst


def write_manifest(lib: Path, manifest: dict[str, Any]) -> None:
    """Write ``manifest`` as the library's manifest with a matching sidecar (a forgery that
    passes the sidecar check)."""
    text = (json.dumps(manifest, indent=2, sort_keys=True) + "\n").encode()
    (lib / "manifest.json").write_bytes(text)
    (lib / "manifest.sha256").write_text(f"{hashlib.sha256(text).hexdigest()}  manifest.json\n")


def rehash(lib: Path, edit: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Make manifest and sidecar consistent with the files again, after ``edit(manifest)``."""
    m = json.loads((lib / "manifest.json").read_text())
    if edit is not None:
        edit(m)
    for rel in m["files"]:
        if (lib / rel).is_file():
            data = (lib / rel).read_bytes()
            m["files"][rel] = hashlib.sha256(data).hexdigest()
            m["sizes"][rel] = len(data)
    for entry in m["models"].values():
        entry["sha256"] = m["files"][entry["file"]]
    write_manifest(lib, m)
    return m


def forge_declared_size(zip_bytes: bytes, member: str, declared: int) -> bytes:
    """``zip_bytes`` with the central-directory entry of ``member`` claiming ``declared``
    uncompressed bytes (what :meth:`zipfile.ZipFile.infolist` reports, before any inflating)."""
    name = member.encode()
    at = zip_bytes.rfind(b"PK\x01\x02")
    while at >= 0:
        n = struct.unpack("<H", zip_bytes[at + 28 : at + 30])[0]
        if zip_bytes[at + 46 : at + 46 + n] == name:
            return zip_bytes[: at + 24] + struct.pack("<I", declared) + zip_bytes[at + 28 :]
        at = zip_bytes.rfind(b"PK\x01\x02", 0, at)
    raise KeyError(member)


def peak_mib(call: Callable[[], Any]) -> tuple[Any, float]:
    """``(outcome, peak)``: what ``call()`` returned or the exception it raised, and the peak
    of the memory it allocated through Python and NumPy (MiB, :mod:`tracemalloc`)."""
    tracemalloc.start()
    try:
        try:
            outcome: Any = call()
        except Exception as exc:  # the caller checks which: a typed error or not
            outcome = exc
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return outcome, peak / 2**20
