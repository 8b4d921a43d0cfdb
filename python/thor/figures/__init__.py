"""Pictures of the pipeline.

- :mod:`thor.figures.describe` -- the TOPS figure of one cloud (the paper's Fig. 3), matplotlib
- :mod:`thor.figures.overlay`  -- recognition results drawn over a frame, Pillow only
- :mod:`thor.figures.reliability` -- reliability diagrams before/after calibration, matplotlib

Names load on first use, so drawing an overlay never imports matplotlib.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from thor._lazy import lazy_exports

if TYPE_CHECKING:
    from thor.figures.describe import SliceStrips, TopsSlicing, describe_figure, save_describe_figure, tops_slicing
    from thor.figures.overlay import FAILED_COLOUR, UNKNOWN_COLOUR, depth_to_rgb, overlay_labels, save_overlay
    from thor.figures.reliability import reliability_figure, save_reliability_figure

__all__ = [
    "FAILED_COLOUR",
    "SliceStrips",
    "TopsSlicing",
    "UNKNOWN_COLOUR",
    "depth_to_rgb",
    "describe_figure",
    "overlay_labels",
    "reliability_figure",
    "save_describe_figure",
    "save_overlay",
    "save_reliability_figure",
    "tops_slicing",
]

__getattr__, __dir__ = lazy_exports(
    __name__,
    {
        **dict.fromkeys(
            ["SliceStrips", "TopsSlicing", "describe_figure", "save_describe_figure", "tops_slicing"],
            "thor.figures.describe",
        ),
        **dict.fromkeys(
            ["FAILED_COLOUR", "UNKNOWN_COLOUR", "depth_to_rgb", "overlay_labels", "save_overlay"],
            "thor.figures.overlay",
        ),
        **dict.fromkeys(["reliability_figure", "save_reliability_figure"], "thor.figures.reliability"),
    },
    __all__,
)
