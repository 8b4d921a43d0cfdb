"""Batch work -- library builds, evaluations -- on this machine's processes or on a Dask cluster.

A run is a list of independent :class:`Task` objects.  :class:`LocalRunner` runs them in
``n_jobs`` joblib worker processes; :class:`DaskRunner` submits them to a Dask
``distributed`` scheduler reached through :func:`connect` (``--scheduler local:N`` starts a
``LocalCluster`` of N single-threaded workers, ``tcp://HOST:8786`` uses a running one;
workers need ``thor-tops[train,cluster]``).  Both run every task with one BLAS thread, so a
result does not depend on where it ran, and yield results in task order.

Raises: a task that raises fails the run with the error's own type and the task's label
prefixed (the other tasks are cancelled; Dask does not retry it); a task whose Dask worker
dies ``allowed-failures`` times (3) is a :class:`~thor.errors.WorkerError` naming it; an
unreachable or cancelled cluster is a :class:`~thor.errors.ClusterError`.  Windowing, the
bit-identity claim and the local workers' settings: docs/decisions.md.
"""

from __future__ import annotations

import ipaddress
import logging
import os
import re
import socket
import sys
import time
import uuid
import warnings
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

from threadpoolctl import threadpool_limits
from tqdm.auto import tqdm

from thor._extras import requires
from thor.errors import ClusterError, ThorError, WorkerError
from thor.parallel.workers import exit_with_parent, peak_rss_mib

if TYPE_CHECKING:
    from distributed import Client

__all__ = [
    "DaskRunner",
    "LocalRunner",
    "Runner",
    "Task",
    "TaskStats",
    "connect",
    "parse_scheduler",
    "worker_peaks",
]

log = logging.getLogger(__name__)

#: ``local:N`` (a LocalCluster of N worker processes) or a scheduler URL.
_LOCAL = re.compile(r"local:(\d+)")
_URL = re.compile(r"([a-z][a-z0-9+.-]*)://(\S+)")
#: The transports a scheduler address may name: TCP, TLS (with Dask's certificates
#: configured) and websockets.  ``inproc://`` reaches a scheduler inside the same process only,
#: ``ucx://`` needs the optional ucx-py transport.
SCHEMES = ("tcp", "tls", "ws", "wss")
#: A host name (DNS: labels of 1-63 letters, digits or hyphens, at most 253 characters).
_HOSTNAME = re.compile(
    r"(?=.{1,253}$)[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?(?:\.[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*\.?"
)


@dataclass(frozen=True)
class Task:
    """One unit of work: ``fn(*args)``, shown and reported as ``label``; ``kind`` groups tasks
    in the timing report (``"samples"``, ``"model"``, ``"frame"``)."""

    kind: str
    label: str
    fn: Callable[..., Any]
    args: tuple[Any, ...]


@dataclass(frozen=True)
class TaskStats:
    """Where and how long one task ran: wall seconds inside the task, the worker process
    (``host:pid``) and that process's peak resident memory (MiB) when the task ended."""

    kind: str
    label: str
    seconds: float
    worker: str
    peak_rss_mib: float

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form."""
        return {
            "kind": self.kind,
            "label": self.label,
            "seconds": self.seconds,
            "worker": self.worker,
            "peak_rss_mib": self.peak_rss_mib,
        }


def _call(
    fn: Callable[..., Any], args: tuple[Any, ...], kind: str, label: str, owner_pid: int | None
) -> tuple[Any, TaskStats]:
    """Run one task, ``fn(*args)``, with one BLAS thread: (its result, where and how long it
    ran).  The arguments come apart, not as a :class:`Task`: Dask replaces the futures (shared
    data) inside a tuple of arguments, not inside other objects."""
    if owner_pid is not None:
        exit_with_parent(owner_pid)  # a killed local run takes its joblib workers with it
    t = time.perf_counter()
    with threadpool_limits(1):
        result = fn(*args)
    seconds = time.perf_counter() - t
    return result, TaskStats(kind, label, seconds, f"{socket.gethostname()}:{os.getpid()}", peak_rss_mib())


def _relabel(exc: BaseException, label: str) -> BaseException:
    """``exc`` with the task's label in front of its message, keeping thor's error types."""
    if isinstance(exc, ThorError):
        try:
            new = type(exc)(f"{label}: {exc}")
        except TypeError:  # a constructor that takes other arguments: keep the error as it is
            return exc
        return new
    return WorkerError(f"{label}: {type(exc).__name__}: {exc}")


class Runner(Protocol):
    """Runs tasks and yields their results in task order (see the module docstring)."""

    n_workers: int
    stats: list[TaskStats]

    def run(
        self, tasks: Iterable[Task], *, total: int | None, desc: str, unit: str, progress: bool, window: int | None
    ) -> Iterator[Any]: ...

    def share(self, obj: Any) -> Any:
        """A handle to ``obj`` that tasks can take as an argument (sent to workers once)."""
        ...


def _bar(total: int | None, desc: str, unit: str, progress: bool) -> tqdm[Any]:
    return tqdm(total=total, desc=desc, unit=unit, disable=not progress, leave=False, dynamic_ncols=True)


class LocalRunner:
    """Tasks in ``n_jobs`` joblib worker processes of this machine (in this process for 1)."""

    def __init__(self, n_jobs: int) -> None:
        self.n_workers = int(n_jobs)
        self.stats: list[TaskStats] = []

    def share(self, obj: Any) -> Any:
        return obj

    def run(
        self,
        tasks: Iterable[Task],
        *,
        total: int | None = None,
        desc: str = "tasks",
        unit: str = "task",
        progress: bool = True,
        window: int | None = None,
    ) -> Iterator[Any]:
        with requires("train", "running tasks in local worker processes (thor.parallel.cluster)"):
            from joblib import Parallel, delayed
        listed = list(tasks)
        owner = os.getpid() if self.n_workers > 1 else None
        results = Parallel(n_jobs=self.n_workers, return_as="generator")(
            delayed(_call)(t.fn, t.args, t.kind, t.label, owner) for t in listed
        )
        bar = _bar(len(listed) if total is None else total, desc, unit, progress)
        finished = False
        try:
            for task in listed:
                try:
                    result, stats = next(results)
                except Exception as exc:
                    raise _relabel(exc, task.label) from exc
                self.stats.append(stats)
                bar.update(1)
                yield result
            next(results, None)  # run joblib's generator to its end: closing it early warns
            finished = True
        finally:
            bar.close()
            if not finished:  # a task failed or the caller stopped: cancel the rest, as intended
                with warnings.catch_warnings():
                    warnings.filterwarnings("ignore", message=r".*tasks which were still being processed")
                    results.close()


class DaskRunner:
    """Tasks on a Dask ``distributed`` cluster through ``client``, at most ``window`` in flight."""

    def __init__(self, client: Client) -> None:
        self.client = client
        self.stats: list[TaskStats] = []
        self._token = uuid.uuid4().hex[:8]
        self._count = 0
        self.n_workers = max(1, len(client.scheduler_info().get("workers", {})))

    def share(self, obj: Any) -> Any:
        # On every worker: scattered data cannot be recomputed, so a copy on one worker only
        # would be lost with it (its tasks then cancelled instead of retried).
        return self.client.scatter(obj, broadcast=True, hash=False)

    def _key(self, task: Task) -> str:
        self._count += 1
        slug = re.sub(r"[^A-Za-z0-9_.-]+", "-", task.label)[:60].strip("-")
        return f"thor-{task.kind}-{slug}-{self._token}-{self._count}"

    def run(
        self,
        tasks: Iterable[Task],
        *,
        total: int | None = None,
        desc: str = "tasks",
        unit: str = "task",
        progress: bool = True,
        window: int | None = None,
    ) -> Iterator[Any]:
        from distributed import as_completed
        from distributed.client import FutureCancelledError
        from distributed.scheduler import KilledWorker

        source = iter(tasks)
        limit = max(1, window) if window is not None else None
        pending: dict[Any, tuple[int, Task]] = {}
        done: dict[int, tuple[Any, TaskStats]] = {}
        submitted = 0
        next_out = 0
        queue = as_completed()
        bar = _bar(total, desc, unit, progress)

        def submit_more() -> None:
            nonlocal submitted
            while limit is None or len(pending) + len(done) < limit:
                task = next(source, None)
                if task is None:
                    return
                fut = self.client.submit(
                    _call, task.fn, task.args, task.kind, task.label, None, key=self._key(task), pure=False, retries=0
                )
                pending[fut] = (submitted, task)
                queue.add(fut)
                submitted += 1

        try:
            submit_more()
            while pending or done:
                while next_out in done:
                    result, stats = done.pop(next_out)
                    self.stats.append(stats)
                    next_out += 1
                    submit_more()
                    yield result
                if not pending:
                    continue
                fut = next(queue)
                index, task = pending.pop(fut)
                if fut.status == "error":
                    exc = fut.exception()
                    if isinstance(exc, KilledWorker):
                        raise WorkerError(
                            f"{task.label}: the Dask worker running it died each of the times it was tried "
                            f"({exc}); look for out-of-memory kills or crashes in the worker logs"
                        ) from exc
                    raise _relabel(exc, task.label) from exc
                if fut.status == "cancelled":
                    raise ClusterError(
                        f"{task.label}: the task was cancelled on the cluster (its input was lost with the workers "
                        "holding it, or the scheduler restarted); run the build again (the cache resumes it)"
                    )
                try:
                    done[index] = fut.result()
                except FutureCancelledError as exc:
                    raise ClusterError(f"{task.label}: the task was cancelled on the cluster ({exc})") from exc
                fut.release()
                bar.update(1)
        finally:
            bar.close()
            for fut in pending:
                fut.cancel()


def parse_scheduler(spec: str) -> tuple[str, int | str]:
    """``"local:N"`` -> ("local", N); a scheduler URL -> ("address", url); anything else is a
    :class:`~thor.errors.ClusterError`."""
    text = str(spec).strip()
    m = _LOCAL.fullmatch(text)
    if m:
        n = int(m.group(1))
        if not 1 <= n <= 1024:
            raise ClusterError(f"scheduler {spec!r}: local:N needs 1 <= N <= 1024 worker processes")
        return "local", n
    m = _URL.fullmatch(text)
    if m:
        _check_address(spec, m.group(1), m.group(2))
        return "address", text
    raise ClusterError(
        f"scheduler {spec!r} is neither local:N (a LocalCluster of N worker processes) nor a scheduler "
        "address such as tcp://HOST:8786"
    )


def _check_address(spec: str, scheme: str, rest: str) -> None:
    """Raise :class:`ClusterError` unless ``scheme://rest`` is ``HOST[:PORT]`` over one of
    :data:`SCHEMES`, HOST a DNS name, an IPv4 address or a bracketed IPv6 one, PORT 1-65535."""
    shown = f"scheduler {spec[:80]!r}"
    if scheme not in SCHEMES:
        why = {
            "inproc": "reaches a scheduler inside the same process only",
            "ucx": "needs the optional ucx-py transport",
        }.get(scheme, "is not a Dask transport")
        raise ClusterError(f"{shown}: {scheme}:// {why}; give tcp://HOST:8786 (or tls://, ws://, wss://)")
    host, sep, port = rest.rpartition(":") if not rest.endswith("]") else (rest, "", "")
    if not sep:
        host = rest
    elif not (port.isdigit() and 1 <= int(port) <= 65535):
        raise ClusterError(f"{shown}: port {port[:20]!r} is not a number in 1..65535; e.g. {scheme}://HOST:8786")
    if host.startswith("[") and host.endswith("]"):
        try:
            ipaddress.IPv6Address(host[1:-1])
        except ValueError:
            raise ClusterError(f"{shown}: {host[:60]!r} is not an IPv6 address in brackets, e.g. [::1]") from None
    elif not _HOSTNAME.fullmatch(host):
        raise ClusterError(
            f"{shown}: host {host[:60]!r}{'...' if len(host) > 60 else ''} is not a host name (letters, digits, "
            "hyphens and dots; labels of at most 63, 253 in all), an IPv4 address or a bracketed IPv6 one"
        )


#: Worker settings of the LocalCluster that ``local:N`` starts: no ``MALLOC_TRIM_THRESHOLD_``
#: (it made NumPy temporaries fresh mmaps), no statistical profiler, slower admin ticks.  A
#: remote cluster's workers keep their own settings.  Measurements: docs/decisions.md.
_LOCAL_WORKER_CONFIG: dict[str, object] = {
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
}


@contextmanager
def _without_env(name: str) -> Iterator[None]:
    """``name`` absent from this process's environment inside the block (workers spawned
    then do not inherit it; an earlier nanny of this process may have set it)."""
    old = os.environ.pop(name, None)
    try:
        yield
    finally:
        if old is not None:
            os.environ[name] = old


def _check_tls(address: str) -> None:
    """Raise :class:`ClusterError` unless Dask's configuration names the TLS files a
    ``tls://`` client needs (``distributed.comm.tls.ca-file``, ``.client.cert``)."""
    import dask

    missing = [k for k in ("ca-file", "client.cert") if not dask.config.get(f"distributed.comm.tls.{k}", None)]
    if missing:
        raise ClusterError(
            f"scheduler {address[:80]!r}: a tls:// address needs Dask's TLS configuration "
            f"({', '.join('distributed.comm.tls.' + k for k in missing)} unset): set them in ~/.config/dask "
            "or DASK_DISTRIBUTED__COMM__TLS__* variables, or use tcp://"
        )


@contextmanager
def connect(scheduler: str | Client, *, progress: bool = True, timeout_s: float = 30.0) -> Iterator[Client]:
    """A Dask client for ``scheduler``: ``local:N`` starts (and afterwards stops) a
    LocalCluster of N single-threaded worker processes; a URL connects to a running scheduler
    (waiting up to ``timeout_s`` for it and for one worker); a ``Client`` is used as it is.
    The dashboard link is printed to stderr with ``progress``."""
    with requires("cluster", "running on a Dask cluster (thor.parallel.cluster)"):
        from distributed import Client, LocalCluster
    if isinstance(scheduler, Client):
        yield scheduler
        return
    kind, value = parse_scheduler(scheduler)
    cluster = None
    try:
        if kind == "local":
            import dask

            # the nannies hand the configuration to their workers
            with dask.config.set(_LOCAL_WORKER_CONFIG), _without_env("MALLOC_TRIM_THRESHOLD_"):
                cluster = LocalCluster(
                    n_workers=int(value),
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=":0",
                    silence_logs=logging.ERROR,
                )
            client = Client(cluster)
        else:
            if str(value).startswith("tls://"):
                _check_tls(str(value))
            try:
                client = Client(str(value), timeout=timeout_s)
            except (OSError, TimeoutError) as exc:
                raise ClusterError(
                    f"cannot reach the Dask scheduler at {value} within {timeout_s:.0f} s ({exc}); start one "
                    "with `dask scheduler` and workers with `dask worker ADDRESS`, or use --scheduler local:N"
                ) from None
        try:
            if kind == "address":
                try:
                    client.wait_for_workers(1, timeout=timeout_s)
                except TimeoutError:
                    raise ClusterError(
                        f"the Dask scheduler at {value} has no workers after {timeout_s:.0f} s; "
                        "start some with `dask worker ADDRESS`"
                    ) from None
            served = "dashboard" in client.scheduler_info().get("services", {})
            link = client.dashboard_link if served else "not served (the scheduler needs bokeh: pip install bokeh)"
            if progress:
                print(f"thor: Dask dashboard: {link}", file=sys.stderr)
            log.info("Dask cluster %s, dashboard %s", value, link)
            yield client
        finally:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()


def worker_peaks(stats: Iterable[TaskStats]) -> dict[str, float]:
    """The highest peak RSS (MiB) seen per worker process over ``stats``."""
    out: dict[str, float] = {}
    for s in stats:
        out[s.worker] = max(out.get(s.worker, 0.0), s.peak_rss_mib)
    return dict(sorted(out.items()))
