"""``tree_digest``: what a folder holds, to assert that a command changed nothing in it."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any


def tree_digest(root: Path) -> dict[str, Any]:
    """Every entry under ``root`` by relative path: a regular file's sha256, a symlink's
    target, ``"dir"``, or ``"special"`` (a FIFO, a socket, a device); symlinks are never
    followed."""
    out: dict[str, Any] = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            rel = str(p.relative_to(root))
            if p.is_symlink():
                out[rel] = ("link", os.readlink(p))
            elif p.is_dir():
                out[rel] = "dir"
            elif p.is_file():
                out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
            else:
                out[rel] = "special"
    return out
