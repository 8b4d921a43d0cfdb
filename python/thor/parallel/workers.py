"""Worker processes that end when the process that started them dies; their peak memory.

:func:`exit_with_parent` starts (once per process) a daemon watchdog thread that ends the
worker with exit code 70 as soon as the pool's owner is gone; every worker of thor's pools
(joblib/loky, :mod:`thor.parallel.pool`) calls it from its first task or its initializer.
:func:`peak_rss_mib` reads the peak resident memory of this process (and its children).
POSIX only.  Why a watchdog thread and not ``PR_SET_PDEATHSIG``: docs/decisions.md.
"""

from __future__ import annotations

import os
import resource
import threading
import time

__all__ = ["FDS_PER_WORKER", "exit_with_parent", "max_workers", "peak_rss_mib", "usable_cpus"]

#: Open files the owner of a pool spends per worker process (two pipes while it starts).
FDS_PER_WORKER = 4
#: Open files the owner keeps for itself (its stdio, the library's files, imports).
_FDS_RESERVED = 64

_WATCHING: int | None = None  # the owner pid this process watches, once started


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


def _forget_watch() -> None:
    """In a forked child: the watchdog thread did not survive the fork, so none runs yet."""
    global _WATCHING
    _WATCHING = None


os.register_at_fork(after_in_child=_forget_watch)


def exit_with_parent(owner_pid: int, poll_s: float = 0.5) -> None:
    """Start (once per process) a daemon thread that ends this process with exit code 70
    as soon as ``owner_pid`` -- the pool's owner, passed from there so that an owner that
    already died is noticed too -- is gone.  A no-op in the owner itself."""
    global _WATCHING
    if _WATCHING is not None or owner_pid == os.getpid():
        return
    _WATCHING = owner_pid
    direct = os.getppid() == owner_pid  # then a change of parent is the exact signal

    def watch() -> None:
        while True:
            if (os.getppid() != owner_pid) if direct else not _alive(owner_pid):
                os._exit(70)
            time.sleep(poll_s)

    threading.Thread(target=watch, name="thor-exit-with-parent", daemon=True).start()


def peak_rss_mib(children: bool = False) -> float:
    """Peak resident memory (MiB) of this process, or of it and its finished children."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    if children:
        peak = max(peak, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
    return peak / 1024.0


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity mask; ``os.cpu_count`` where there is none)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def max_workers() -> int:
    """The most worker processes a command starts on this machine: ``max(2, usable_cpus())``
    (a process per CPU; more only add memory and contention -- 2 keeps a two-worker default
    valid on one CPU), and never more than the open-file limit (``RLIMIT_NOFILE``) leaves for
    :data:`FDS_PER_WORKER` each."""
    return max(1, min(max(2, usable_cpus()), fd_workers()))


def fd_workers() -> int:
    """The most workers whose pipes fit the soft open-file limit (``RLIMIT_NOFILE``)."""
    soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft == resource.RLIM_INFINITY:
        return 1 << 20
    return max(1, (int(soft) - _FDS_RESERVED) // FDS_PER_WORKER)
