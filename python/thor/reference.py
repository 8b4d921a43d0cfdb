"""Deprecated alias of :mod:`thor.testing.oracles` (import that instead); removed in the next release.

Importing it emits a :class:`DeprecationWarning` and re-exports the oracles unchanged.
"""

from __future__ import annotations

import warnings

from thor.testing import oracles as _oracles
from thor.testing.oracles import *  # noqa: F403  # the same functions, the same objects

__all__ = list(_oracles.__all__)

warnings.warn(
    "thor.reference is deprecated and will be removed; import thor.testing.oracles instead",
    DeprecationWarning,
    stacklevel=2,
)
