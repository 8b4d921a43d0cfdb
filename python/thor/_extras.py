"""Optional dependencies: which extra provides which module, and one error when one is missing.

The base install is what recognition needs (a robot loads a library, recognizes frames
and evaluates datasets without Open3D).  ``[train]`` adds Open3D, trimesh, networkx and
joblib; ``[report]`` adds matplotlib; ``[ros]`` adds rosbags (robot recordings in and
out); ``[rerun]`` adds rerun-sdk (``--rerun`` recordings).

A module that needs an extra imports it inside ``with requires("train", "what it is for"):``;
a missing module then raises :class:`~thor.errors.MissingExtraError` naming the extra
(chained to the original ``ModuleNotFoundError``), which the command line prints as one line.
Only the extra's own modules are translated: any other import error propagates unchanged.
Measurements: docs/decisions.md ("Optional extras: a small base install").
"""

from __future__ import annotations

import importlib.util
from collections.abc import Iterator
from contextlib import contextmanager

from thor.errors import MissingExtraError

__all__ = ["EXTRAS", "check_extra", "requires"]

#: Top-level modules each extra provides (the distributions are in ``pyproject.toml``).
EXTRAS: dict[str, frozenset[str]] = {
    "train": frozenset({"open3d", "trimesh", "networkx", "joblib"}),
    "report": frozenset({"matplotlib"}),
    "cluster": frozenset({"dask", "distributed"}),
    "ros": frozenset({"rosbags"}),
    "rerun": frozenset({"rerun"}),
}


def _missing(extra: str, purpose: str, module: str) -> MissingExtraError:
    return MissingExtraError(
        f"{purpose} needs {module}, which is not installed; install the {extra!r} extra: "
        f"pip install 'thor-tops[{extra}]' (or 'thor-tops[all]')"
    )


def check_extra(extra: str, purpose: str) -> None:
    """Raise :class:`~thor.errors.MissingExtraError` at once if a module of ``extra`` is not
    installed (found without importing it: a command checks before doing any work)."""
    for module in sorted(EXTRAS[extra]):
        try:
            found = importlib.util.find_spec(module) is not None
        except ModuleNotFoundError:  # an import hook that refuses the module: not installed either
            found = False
        if not found:
            raise _missing(extra, purpose, module)


@contextmanager
def requires(extra: str, purpose: str) -> Iterator[None]:
    """Run the imports of the block; a missing module of ``extra`` raises
    :class:`~thor.errors.MissingExtraError` saying that ``purpose`` needs it."""
    modules = EXTRAS[extra]
    try:
        yield
    except ModuleNotFoundError as exc:
        root = (exc.name or "").partition(".")[0]
        if root not in modules:
            raise
        raise _missing(extra, purpose, root) from exc
