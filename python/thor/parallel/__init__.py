"""Process management: batch tasks on local processes or a Dask cluster, the recognizer's
worker pool, and workers that end with their owner.

- :mod:`thor.parallel.cluster` -- :class:`Task`, :class:`LocalRunner`, :class:`DaskRunner`,
  :func:`connect` (``--scheduler``), task timings and peak memory
- :mod:`thor.parallel.pool`    -- :class:`WorkerPool`: a zygote process that forks the
  recognizer's workers and never imports the caller's script
- :mod:`thor.parallel.workers` -- :func:`exit_with_parent`, :func:`peak_rss_mib`

The names below load on first use: ``python -m thor.parallel.pool`` (the zygote) and
``import thor`` import nothing else of this package.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from thor._lazy import lazy_exports

if TYPE_CHECKING:
    from thor.parallel.cluster import (
        DaskRunner,
        LocalRunner,
        Runner,
        Task,
        TaskStats,
        connect,
        parse_scheduler,
        worker_peaks,
    )
    from thor.parallel.pool import WorkerPool
    from thor.parallel.workers import exit_with_parent, peak_rss_mib

__all__ = [
    "DaskRunner",
    "LocalRunner",
    "Runner",
    "Task",
    "TaskStats",
    "WorkerPool",
    "connect",
    "exit_with_parent",
    "parse_scheduler",
    "peak_rss_mib",
    "worker_peaks",
]

__getattr__, __dir__ = lazy_exports(
    __name__,
    {
        **dict.fromkeys(
            ["DaskRunner", "LocalRunner", "Runner", "Task", "TaskStats", "connect", "parse_scheduler", "worker_peaks"],
            "thor.parallel.cluster",
        ),
        "WorkerPool": "thor.parallel.pool",
        "exit_with_parent": "thor.parallel.workers",
        "peak_rss_mib": "thor.parallel.workers",
    },
    __all__,
)
