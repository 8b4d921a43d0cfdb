"""Deprecated alias of :mod:`thor.parallel.cluster` (import that instead); removed in the next release.

Importing it emits a :class:`DeprecationWarning` and re-exports the public names unchanged.
"""

from __future__ import annotations

import warnings

from thor.parallel import cluster as _cluster
from thor.parallel.cluster import *  # noqa: F403  # the same public names, the same objects

__all__ = list(_cluster.__all__)

warnings.warn(
    "thor.cluster is deprecated and will be removed; import thor.parallel.cluster instead",
    DeprecationWarning,
    stacklevel=2,
)
