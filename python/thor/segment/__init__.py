"""Instance segmentation from depth alone, so that a robot needs no second (learned) model.

THOR (paper Sec. IV-D, VI-A4) takes instance masks as given; :func:`segment_depth` makes them
on the CPU from a depth frame and the intrinsics, for objects on a support surface: (1) the
**support plane**, by RANSAC (:mod:`thor.segment.plane`) or as given; (2) the **height band**
``min_height_m``..``max_height_m`` above it; (3) **clustering** on the image grid:
4-connected components after cutting depth jumps and concave creases between touching
objects; (4) **limits** on size, on resting on the plane and on standing over its visible
part; (5) **split masks** ("object unity", paper Sec. I; ``merge``, off by default): parts of
one object cut by a nearer segment are joined, each merge reported (:class:`Merge`).
The rules: :func:`segment_depth`, :class:`SegmentParams`.  The label image (0 = background)
goes to :func:`thor.frames.extract_instances` unchanged; quality metrics are in
:mod:`thor.evaluation.segmentation`.
Measurements: docs/decisions.md ("Depth segmentation: creases, merges, speed").
"""

from __future__ import annotations

from thor.segment.core import MAX_SEGMENT_PIXELS, Merge, Segmentation, segment_depth
from thor.segment.params import SegmentParams
from thor.segment.plane import Plane, fit_plane

__all__ = ["MAX_SEGMENT_PIXELS", "Merge", "Plane", "SegmentParams", "Segmentation", "fit_plane", "segment_depth"]
