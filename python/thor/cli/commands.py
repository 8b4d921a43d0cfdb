"""Deprecated: the ``cmd_<name>`` functions live in their command's module
(:mod:`thor.cli.library`, :mod:`thor.cli.recognize`, ...); this module forwards to them,
with a :class:`DeprecationWarning`, for one release."""

from __future__ import annotations

import importlib
import warnings
from typing import Any

#: Old name -> the module that defines it now.
MOVED = {
    "cmd_build_library": "thor.cli.library",
    "cmd_calibrate": "thor.cli.library",
    "cmd_demo": "thor.cli.demo",
    "cmd_describe": "thor.cli.describe",
    "cmd_evaluate": "thor.cli.evaluate",
    "cmd_inspect": "thor.cli.library",
    "cmd_recognize": "thor.cli.recognize",
    "cmd_scenes": "thor.cli.scenes",
    "cmd_segment": "thor.cli.segment",
}

__all__ = sorted(MOVED)


def __getattr__(name: str) -> Any:
    if name not in MOVED:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    warnings.warn(
        f"thor.cli.commands.{name} is deprecated; import it from {MOVED[name]}", DeprecationWarning, stacklevel=2
    )
    return getattr(importlib.import_module(MOVED[name]), name)
