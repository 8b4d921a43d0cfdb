"""Recognizer worker processes that import only thor's runtime, never the caller's script.

:class:`WorkerPool` starts one fresh ``python -m thor.parallel.pool`` process (the
*zygote*, worker 0): it imports only what the set-up function needs, runs it (for the
recognizer: loads the library, BLAS held to one thread through the environment), then
forks the other workers from itself.  The caller's ``__main__`` is never imported, so a
script without an ``if __name__ == "__main__":`` guard works.  Each worker talks to the
owner over its own pair of pipes (length-prefixed pickles, owner to its own children only).

A worker ends when its input pipe closes (the owner closed the pool or died), on a
``None`` message, or -- while busy -- through :func:`thor.parallel.workers.exit_with_parent`.
Workers ignore SIGINT (Ctrl-C is the owner's to handle).  A worker that fails to start or
dies is a :class:`~thor.errors.WorkerError`.  POSIX only (``os.fork``, inherited pipes).
Design and start-up measurements: docs/decisions.md.
"""

from __future__ import annotations

import os
import pickle
import selectors
import signal
import struct
import subprocess
import sys
import weakref
from collections.abc import Callable, Mapping, Sequence
from typing import IO, Any

from thor.errors import WorkerError
from thor.parallel.workers import fd_workers

__all__ = ["WorkerPool"]

_HEADER = struct.Struct("<Q")


def _send(stream: IO[bytes], obj: object) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(_HEADER.pack(len(data)) + data)
    stream.flush()


def _read_exact(stream: IO[bytes], n: int) -> bytes | None:
    chunks: list[bytes] = []
    while n:
        chunk = stream.read(n)
        if not chunk:
            return None
        chunks.append(chunk)
        n -= len(chunk)
    return b"".join(chunks)


def _receive(stream: IO[bytes]) -> tuple[bool, Any]:
    """``(True, message)``, or ``(False, None)`` at the end of the stream."""
    head = _read_exact(stream, _HEADER.size)
    if head is None:
        return False, None
    (size,) = _HEADER.unpack(head)
    body = _read_exact(stream, size)
    if body is None:
        return False, None
    return True, pickle.loads(body)


class _Worker:
    """The owner's ends of one worker's pipes."""

    def __init__(self, to_worker: int, from_worker: int) -> None:
        self.stdin: IO[bytes] = os.fdopen(to_worker, "wb")
        self.stdout: IO[bytes] = os.fdopen(from_worker, "rb")
        self.busy: int | None = None  # index of the task it is working on

    def close(self) -> None:
        for stream in (self.stdin, self.stdout):
            try:
                stream.close()
            except OSError:  # a write end whose reader is gone: nothing left to flush or stop
                pass


class WorkerPool:
    """``n`` worker processes; the first calls ``setup(*setup_args)`` (it returns the task
    function), the others are forked from it afterwards, and each then calls that function
    on its tasks.  ``env`` is added to the zygote's environment (e.g. BLAS thread counts).

    ``setup`` must be importable by its module and qualified name (a module-level function
    of thor).  :meth:`map` runs tasks, at most one per worker at a time, in the order given
    (so callers put the longest first), and returns the results in task order.  A worker
    that fails to start or dies raises :class:`~thor.errors.WorkerError` with its reason;
    the pool is then closed (the next :meth:`map` starts a new one)."""

    def __init__(
        self,
        n: int,
        setup: Callable[..., Callable[..., Any]],
        setup_args: tuple[Any, ...],
        env: Mapping[str, str] | None = None,
    ) -> None:
        self.n = n
        self._setup = (setup.__module__, setup.__qualname__, setup_args)
        self._env = dict(env or {})
        self._workers: list[_Worker] = []
        self._zygote: subprocess.Popen[bytes] | None = None
        self._finalizer: weakref.finalize[Any, Any] | None = None

    def start(self) -> WorkerPool:
        """Start the workers (if not running) and wait until every one is ready."""
        if self._zygote is not None:
            return self
        if self.n > fd_workers():  # each worker's pipes: fail here, not with EMFILE half-way
            raise WorkerError(
                f"{self.n} worker processes need more open files than this process may have "
                f"(at most {fd_workers()} workers under RLIMIT_NOFILE); use fewer workers"
            )
        env = {**os.environ, **self._env}
        # The worker imports this very thor, also when it was found through sys.path alone.
        here = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        env["PYTHONPATH"] = os.pathsep.join([here, *filter(None, [os.environ.get("PYTHONPATH")])])
        child_fds: list[int] = []
        try:
            for _ in range(self.n):
                down_r, down_w = os.pipe()  # owner -> worker
                up_r, up_w = os.pipe()  # worker -> owner
                child_fds += [down_r, up_w]
                self._workers.append(_Worker(down_w, up_r))
            self._zygote = subprocess.Popen(
                [sys.executable, "-m", "thor.parallel.pool", *map(str, child_fds)],
                stdin=subprocess.DEVNULL,
                stdout=sys.stderr.fileno() if _has_fileno(sys.stderr) else None,
                pass_fds=child_fds,
                env=env,
            )
            for fd in child_fds:
                os.close(fd)
            child_fds = []
            # A pool left open (a script that never closes its recognizer) stops at exit.
            self._finalizer = weakref.finalize(self, _shutdown, self._workers, self._zygote)
            _send(self._workers[0].stdin, (os.getpid(), self._setup))
            for k, w in enumerate(self._workers):
                ok, msg = _receive(w.stdout)
                if not ok:
                    raise WorkerError(f"recognizer worker {k} exited at start-up (exit code {self._zygote.wait()})")
                if msg[0] != "ready":
                    raise WorkerError(f"a recognizer worker could not start: {msg[1]}")
        except BaseException:
            for fd in child_fds:
                os.close(fd)
            self.close()
            raise
        return self

    def map(self, tasks: Sequence[tuple[Any, ...]]) -> list[Any]:
        """Results of the tasks (argument tuples), in task order."""
        self.start()
        results: list[Any] = [None] * len(tasks)
        todo = list(range(len(tasks)))[::-1]
        left = len(tasks)
        try:
            with selectors.DefaultSelector() as sel:
                for w in self._workers:
                    sel.register(w.stdout, selectors.EVENT_READ, w)
                while left:
                    for w in self._workers:
                        if w.busy is None and todo:
                            w.busy = todo.pop()
                            _send(w.stdin, tasks[w.busy])
                    for key, _ in sel.select():
                        w = key.data
                        ok, msg = _receive(w.stdout)
                        if not ok or w.busy is None:
                            raise WorkerError("a recognizer worker process died while working on a task")
                        if msg[0] == "error":
                            raise WorkerError(f"a recognizer worker failed: {msg[1]}")
                        results[w.busy] = msg[1]
                        w.busy = None
                        left -= 1
        except BrokenPipeError as exc:
            self.close()
            raise WorkerError(f"a recognizer worker process died ({exc})") from exc
        except BaseException:
            self.close()
            raise
        return results

    def close(self) -> None:
        """Stop every worker (closing its input pipe ends it) and wait for the zygote."""
        if self._finalizer is not None:
            self._finalizer()
        else:
            _shutdown(self._workers, self._zygote)
        self._finalizer = None
        self._workers = []
        self._zygote = None


def _shutdown(workers: list[_Worker], zygote: subprocess.Popen[bytes] | None) -> None:
    for w in workers:
        w.close()
    if zygote is not None:
        try:
            zygote.wait(timeout=10)
        except subprocess.TimeoutExpired:
            zygote.kill()
            zygote.wait()


def _has_fileno(stream: Any) -> bool:
    try:
        stream.fileno()
    except (AttributeError, OSError, ValueError):  # e.g. a test's captured stream
        return False
    return True


def _serve(task: Callable[..., Any], stdin: IO[bytes], stdout: IO[bytes]) -> int:
    """A worker's loop: one answer per task until its input closes.  An owner that closed
    the pool while this worker was busy (a sibling died) ends it quietly: nobody reads the
    answer, and a ``BrokenPipeError`` traceback would only land on the owner's stderr."""
    try:
        _send(stdout, ("ready", None))
        while True:
            ok, args = _receive(stdin)
            if not ok or args is None:
                return 0
            try:
                result = task(*args)
            except Exception as exc:  # the task function turns instance failures into results; this is a bug
                _send(stdout, ("error", f"{type(exc).__name__}: {' '.join(str(exc).split())}"))
                return 1
            _send(stdout, ("ok", result))
    except BrokenPipeError:
        return 0


def _zygote(fds: Sequence[int]) -> int:
    """Worker 0: set up, fork the other workers, then serve (see the module docstring)."""
    import importlib

    from thor.parallel.workers import exit_with_parent

    pairs = [(os.fdopen(fds[2 * k], "rb"), os.fdopen(fds[2 * k + 1], "wb")) for k in range(len(fds) // 2)]
    ok, first = _receive(pairs[0][0])
    if not ok:
        return 0
    owner_pid, (module, qualname, args) = first
    try:
        func: Any = importlib.import_module(module)
        for part in qualname.split("."):
            func = getattr(func, part)
        task = func(*args)
    except Exception as exc:  # sent to the owner, which raises it as a WorkerError
        try:
            _send(pairs[0][1], ("error", f"{type(exc).__name__}: {' '.join(str(exc).split())}"))
        except BrokenPipeError:  # the owner is gone: nobody to tell
            pass
        return 1
    signal.signal(signal.SIGCHLD, signal.SIG_IGN)  # the forked workers are reaped by the kernel
    mine = 0
    for k in range(1, len(pairs)):
        if os.fork() == 0:
            signal.signal(signal.SIGCHLD, signal.SIG_DFL)
            mine = k
            break
    for k, (r, w) in enumerate(pairs):
        if k != mine:
            r.close()
            w.close()
    exit_with_parent(owner_pid)
    return _serve(task, *pairs[mine])


if __name__ == "__main__":
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    code = _zygote([int(a) for a in sys.argv[1:]])
    sys.stdout.flush()
    os._exit(code)  # a forked worker must not run the zygote's interpreter shutdown twice over
