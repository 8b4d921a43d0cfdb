"""What the subcommands' parsers share: checked argument types, option groups, :func:`add_command`.

Each command module (:mod:`thor.cli.library`, :mod:`thor.cli.recognize`, ...) adds its
subparser with :func:`add_command` and its options with these types; :mod:`thor.cli.parser`
makes the top-level parser and calls every module's ``register``.
"""

from __future__ import annotations

import argparse
import weakref
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from thor.errors import ClusterError

__all__ = [
    "DATASET_LAYOUTS",
    "FIGURE_SUFFIXES",
    "HelpFormatter",
    "add_command",
    "add_depth_unit",
    "add_mesh_source",
    "add_recognition_options",
    "add_scheduler",
    "add_segment_options",
    "config_default",
    "coverage",
    "depth_unit",
    "figure_path",
    "layer_sizes",
    "non_negative_float",
    "non_negative_int",
    "novelty_threshold",
    "positive_float",
    "positive_int",
    "worker_count",
    "probability",
    "scheduler",
    "seed",
]


# --------------------------------------------------------------------------- argument types
def _checked(convert: Callable[[str], Any], ok: Callable[[Any], bool], what: str) -> Callable[[str], Any]:
    """An argparse ``type``: ``convert`` the text, then require ``ok`` (``what`` says how)."""

    def parse(text: str) -> Any:
        try:
            v = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{text!r} is not {'an integer' if convert is int else 'a number'}"
            ) from None
        if not ok(v):
            raise argparse.ArgumentTypeError(f"{v} must be {what}")
        return v

    return parse


positive_int = _checked(int, lambda v: v >= 1, ">= 1")


def worker_count(text: str) -> int:
    """``--workers`` / ``--jobs``: 1 to :func:`thor.parallel.workers.max_workers` processes
    (this machine's CPUs, at least 2, within the open-file limit)."""
    from thor.parallel.workers import max_workers, usable_cpus

    v = positive_int(text)
    if v > max_workers():
        raise argparse.ArgumentTypeError(
            f"{v} worker processes is more than this machine runs at once: at most {max_workers()} "
            f"({usable_cpus()} usable CPUs, at least 2, within the open-file limit)"
        )
    return int(v)


positive_float = _checked(float, lambda v: bool(np.isfinite(v) and v > 0), "a positive number")
probability = _checked(float, lambda v: 0 <= v <= 1, "a probability in [0, 1]")
seed = _checked(int, lambda v: 0 <= v < 2**63, "a seed in [0, 2^63)")
non_negative_int = _checked(int, lambda v: v >= 0, ">= 0")
non_negative_float = _checked(float, lambda v: bool(np.isfinite(v) and v >= 0), "a number >= 0")
coverage = _checked(float, lambda v: 0 < v <= 1, "a fraction in (0, 1]")


def depth_unit(text: str) -> float:
    """``--depth-unit``: metres per raw depth unit within :data:`thor.camera.DEPTH_UNIT_RANGE`."""
    from thor.camera import DEPTH_UNIT_RANGE  # only when the option is given

    lo, hi = DEPTH_UNIT_RANGE
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text[:40]!r} is not a number of metres per raw depth unit") from None
    if not lo <= v <= hi:
        raise argparse.ArgumentTypeError(
            f"{text[:40]} must be in [{lo:g}, {hi:g}] metres per raw depth unit (0.001: millimetres, 1: metres)"
        )
    return v


def novelty_threshold(text: str) -> float | str:
    """``--max-novelty``: a novelty in [0, 1], or ``calibrated`` (the library's stored threshold)."""
    if text == "calibrated":
        return text
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text[:40]!r} is not a number in [0, 1] or 'calibrated'") from None
    if not 0 <= v <= 1:
        raise argparse.ArgumentTypeError(f"{v} must be a novelty in [0, 1] or 'calibrated'")
    return v


def layer_sizes(text: str) -> tuple[int, ...]:
    """``--hidden``: comma-separated positive layer sizes, e.g. ``512,256``."""
    parts = text.split(",")
    if not all(p.strip().isdigit() and 1 <= int(p) <= 100_000 for p in parts):
        raise argparse.ArgumentTypeError(
            f"{text[:40]!r} is not a list of layer sizes: give comma-separated integers in 1..100000, e.g. 512,256"
        )
    return tuple(int(p) for p in parts)


def scheduler(text: str) -> str:
    """``--scheduler``: ``local:N`` or a Dask scheduler address (see :func:`thor.parallel.cluster.parse_scheduler`)."""
    from thor.parallel.cluster import parse_scheduler  # tqdm; only when the option is given

    try:
        parse_scheduler(text)
    except ClusterError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


#: ``--kind``: "auto" and :data:`thor.datasets.DATASET_KINDS` (not imported: 0.1 s; a test
#: checks they agree).
DATASET_LAYOUTS = ("auto", "uwis", "ocid", "ycbv", "thor")

#: What ``describe -o`` and ``calibrate --figure`` can write (Matplotlib's Agg backend).
FIGURE_SUFFIXES = (".png", ".pdf", ".svg", ".jpg", ".jpeg")


def figure_path(text: str) -> Path:
    """A figure file name with one of :data:`FIGURE_SUFFIXES`."""
    path = Path(text)
    if path.suffix.lower() not in FIGURE_SUFFIXES:
        raise argparse.ArgumentTypeError(
            f"{text[:80]!r} has suffix {path.suffix!r}; a figure is written as {', '.join(FIGURE_SUFFIXES)}"
        )
    return path


# --------------------------------------------------------------------------- help
#: Options whose parser default ``None`` means "the config's default": the value help shows.
_CONFIG_DEFAULTS: weakref.WeakKeyDictionary[argparse.Action, Callable[[], object]] = weakref.WeakKeyDictionary()


def config_default(action: argparse.Action, shown: Callable[[], object]) -> argparse.Action:
    """Mark ``action`` (added with ``default=None``: the command then keeps the config's own
    default) to show ``shown()`` as its default in help, e.g. ``TrainsetConfig().view_step_deg``;
    ``shown`` runs only when help is printed, so it may import what parsing must not.
    Raises ValueError if the action has a default of its own (the default would be written twice)."""
    if action.default is not None:
        raise ValueError(f"{action.dest}: config_default needs default=None, not {action.default!r}")
    _CONFIG_DEFAULTS[action] = shown
    return action


def _shown(value: object) -> str:
    """A default as it would be typed: sequences space-separated."""
    if isinstance(value, (list, tuple)):
        return " ".join(str(v) for v in value)
    return str(value)


class HelpFormatter(argparse.HelpFormatter):
    """Each option's default shown once, as ``(default: X)``: the config's for options marked
    with :func:`config_default`, else the parser's; nothing for flags or a default of ``None``
    or ``[]`` (their help says in words what happens), nor where the help already has one."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if "%(default)" in text or "(default:" in text:
            return action.help
        shown = _CONFIG_DEFAULTS.get(action)
        if shown is not None:
            value = _shown(shown())
        elif action.nargs == 0 or action.default in (None, argparse.SUPPRESS, [], ()):
            return action.help
        elif not action.option_strings and action.nargs not in (argparse.OPTIONAL, argparse.ZERO_OR_MORE):
            return action.help  # a required positional
        else:
            value = _shown(action.default)
        return f"{text} (default: {value.replace('%', '%%')})"


# --------------------------------------------------------------------------- subparsers and option groups
def add_command(
    sub: argparse._SubParsersAction[argparse.ArgumentParser], name: str, *, help: str, description: str
) -> argparse.ArgumentParser:
    """The subparser of ``thor <name>``, with ``-v`` and the help formatter every command uses;
    a parsed command's ``command_parser`` is it (its usage line precedes a UsageError's message)."""
    p = sub.add_parser(name, formatter_class=HelpFormatter, help=help, description=description)
    p.add_argument("-v", "--verbose", action="count", default=0, help="log progress (-v) or details (-vv) to stderr")
    p.set_defaults(command_parser=p)  # for the usage line of the command's own usage errors
    return p


def add_scheduler(p: argparse.ArgumentParser, what: str) -> None:
    """``--scheduler``: run ``what`` on a Dask cluster."""
    p.add_argument(
        "--scheduler",
        type=scheduler,
        default=None,
        metavar="ADDRESS",
        help=f"run {what} on a Dask cluster: local:N (a LocalCluster of N worker processes) or a scheduler "
        "address such as tcp://HOST:8786 (needs the 'cluster' extra on every machine)",
    )


def add_mesh_source(p: argparse.ArgumentParser) -> None:
    """MESHES or --procedural, exactly one (checked by :func:`thor.cli.common.mesh_source`)."""
    p.add_argument("meshes", type=Path, nargs="?", help="mesh folder or file (omit with --procedural)")
    p.add_argument("--procedural", action="store_true", help="use the 12 embedded procedural objects")


def add_depth_unit(p: argparse.ArgumentParser) -> None:
    """``--depth-unit``: metres per raw depth unit, ``None`` when not given (the camera file's)."""
    p.add_argument(
        "--depth-unit",
        type=depth_unit,
        default=None,
        help="metres per raw depth unit, 1e-6 to 10 (default: 1/depth_scale of the intrinsics JSON, else 0.001: mm)",
    )


def _recognizer() -> Any:
    from thor.recognize import RecognizerParams  # scikit-learn

    return RecognizerParams()


def add_recognition_options(p: argparse.ArgumentParser, workers: int | None) -> None:
    """The options ``recognize`` and ``serve`` share (read by :func:`thor.cli.common.recognizer_params`);
    ``workers``: the command's own default, or ``None`` for RecognizerParams'."""
    add_depth_unit(p)
    p.add_argument("--background", type=int, nargs="+", default=[0], help="label values that are not objects")
    p.add_argument("--no-heuristics", action="store_true", help="use all three model groups (no face/curvature rules)")
    p.add_argument(
        "--no-size-check", action="store_true", help="keep classes no training view fits in size (see RecognizerParams)"
    )
    p.add_argument("--reject-below", type=probability, default=None, help="answer 'unknown' below this probability")
    p.add_argument(
        "--max-novelty",
        type=novelty_threshold,
        default=None,
        help="answer 'unknown' above this novelty (0-1, see RecognizerParams.novelty), or 'calibrated': the "
        "threshold `thor calibrate` stored (keeps 95 %% of known calibration instances)",
    )
    config_default(
        p.add_argument("--top-k", type=positive_int, default=None, help="(class, probability) pairs per instance"),
        lambda: _recognizer().top_k,
    )
    a = p.add_argument(
        "--workers", type=worker_count, default=workers, help="worker processes over instances (at most the CPUs)"
    )
    if workers is None:
        config_default(a, lambda: _recognizer().max_workers)


def _segmentation() -> Any:
    from thor.segment import SegmentParams  # SciPy

    return SegmentParams()


def add_segment_options(p: argparse.ArgumentParser) -> None:
    """The segmentation options (``thor segment``, ``recognize`` without ``--labels``,
    ``evaluate --segment``; read by :func:`thor.cli.common.segment_params`); the rest of
    :class:`thor.segment.SegmentParams` keeps its defaults."""
    g = p.add_argument_group("segmentation from depth (thor.segment)")
    config_default(
        g.add_argument("--min-pixels", type=positive_int, default=None, help="smallest instance (pixels)"),
        lambda: _segmentation().min_pixels,
    )
    g.add_argument("--max-pixels", type=positive_int, default=None, help="largest instance (pixels) [no limit]")
    config_default(
        g.add_argument(
            "--plane-threshold", type=positive_float, help="RANSAC inlier distance to the support plane (m)"
        ),
        lambda: _segmentation().plane_threshold_m,
    )
    config_default(
        g.add_argument("--min-height", type=float, help="lowest object point above the plane (m)"),
        lambda: _segmentation().min_height_m,
    )
    config_default(
        g.add_argument("--max-height", type=positive_float, help="highest object point above the plane (m)"),
        lambda: _segmentation().max_height_m,
    )
    g.add_argument(
        "--merge",
        action="store_true",
        help="merge segments split by an occluder (recognize/evaluate: only when the union is recognized more "
        "confidently than both parts); off by default: measured neutral with that check, harmful without",
    )
    config_default(
        g.add_argument("--seed", type=seed, help="RANSAC random state"), lambda: _segmentation().random_state
    )
