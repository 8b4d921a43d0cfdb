"""Reliability diagrams: accuracy against confidence per bin, before and after calibration
(:mod:`thor.library.calibration`), for ``thor calibrate`` and the ``thor evaluate`` report.

Drawn on a :class:`matplotlib.figure.Figure` with the Agg canvas directly (no pyplot, no
global backend switch); needs the ``report`` extra.
"""

from __future__ import annotations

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

    fig = Figure(figsize=(4.0 * len(panels), 4.2), dpi=100)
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
        ax.set_title(f"{caption}: ECE {b.ece:.3f} (n = {int(b.count.sum())})", fontsize=9)
        twin = ax.twinx()
        twin.step(b.edges, np.append(b.count, b.count[-1]), where="post", color="0.4", linewidth=0.8)
        twin.set_ylabel("answers per bin", fontsize=8, color="0.4")
        twin.tick_params(labelsize=7, colors="0.4")
    axes[0].set_ylabel("accuracy")
    axes[0].legend(loc="upper left", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def save_reliability_figure(panels: Mapping[str, ReliabilityBins], path: str | Path, title: str = "") -> Path:
    """Write :func:`reliability_figure` to ``path`` (PNG) and return it."""
    out = Path(path)
    reliability_figure(panels, title).savefig(out, format="png")
    return out
