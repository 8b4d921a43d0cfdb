"""Reliability diagrams: accuracy against confidence per bin, before and after calibration
(:mod:`thor.library.calibration`), for ``thor calibrate`` and the ``thor evaluate`` report.

Drawn on a :class:`matplotlib.figure.Figure` with the Agg canvas directly (no pyplot, no
global backend switch); needs the ``report`` extra.
"""

from __future__ import annotations

import textwrap
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from thor._extras import requires
from thor.errors import InvalidParameterError

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from thor.library.calibration import ReliabilityBins

__all__ = ["reliability_figure", "save_reliability_figure"]


_TITLE_PT = 10


def _wrap(text: str, width_in: float, points: float) -> str:
    """``text`` broken into lines that fit ``width_in`` inches at ``points`` pt (DejaVu Sans
    averages ~0.55 em per character of lower-case text); its own line breaks are kept and
    words longer than a line are split."""
    width = max(12, int(width_in * 72 / (0.57 * points)))
    return "\n".join(textwrap.fill(line, width=width) for line in text.splitlines())


def reliability_figure(panels: Mapping[str, ReliabilityBins], title: str = "") -> Figure:
    """One panel per ``panels`` entry (caption -> bins, e.g. ``{"uncalibrated": b0,
    "temperature-scaled": b1}``): bars of each bin's accuracy at its centre, the bins'
    counts as a step line on a second axis, the diagonal of perfect calibration, and the
    ECE in the caption.  Raises :class:`~thor.errors.InvalidParameterError` for no panel."""
    if not panels:
        raise InvalidParameterError("reliability_figure: give at least one panel (caption -> ReliabilityBins)")
    with requires("report", "reliability diagrams (thor.figures.reliability)"):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

    width_in = 4.0 * len(panels)
    # Wrapped to the figure's width (a report's title names the dataset and library paths);
    # each line past the first makes the figure taller, so the panels keep their size.
    title = _wrap(title, width_in, _TITLE_PT)
    fig = Figure(figsize=(width_in, 4.2 + title.count("\n") * _TITLE_PT * 1.3 / 72), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(panels), sharey=True, squeeze=False)[0]
    for ax, (caption, b) in zip(axes, panels.items(), strict=True):
        centres = 0.5 * (b.edges[:-1] + b.edges[1:])
        width = float(b.edges[1] - b.edges[0])
        used = b.count > 0
        ax.bar(centres[used], b.accuracy[used], width=width, edgecolor="k", alpha=0.7, label="accuracy")
        ax.plot([0, 1], [0, 1], "r--", linewidth=1, label="perfect calibration")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.set_xlabel("confidence of the answer")
        # the axes take ~3 of a panel's 4 inches
        ax.set_title(_wrap(f"{caption}: ECE {b.ece:.3f} (n = {int(b.count.sum())})", 3.0, 9), fontsize=9)
        twin = ax.twinx()
        twin.step(b.edges, np.append(b.count, b.count[-1]), where="post", color="0.4", linewidth=0.8)
        twin.set_ylabel("answers per bin", fontsize=8, color="0.4")
        twin.tick_params(labelsize=7, colors="0.4")
    axes[0].set_ylabel("accuracy")
    axes[0].legend(loc="upper left", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=_TITLE_PT)
    fig.tight_layout()
    return fig


def save_reliability_figure(panels: Mapping[str, ReliabilityBins], path: str | Path, title: str = "") -> Path:
    """Write :func:`reliability_figure` to ``path`` (PNG) and return it."""
    out = Path(path)
    reliability_figure(panels, title).savefig(out, format="png")
    return out
