"""Instance segmentation from depth alone, so that a robot needs no second (learned) model.

THOR (the paper, Sec. IV-D and VI-A4) takes instance masks as given; the paper's robot runs
get them from a separate network.  :func:`segment_depth` makes them from a depth frame and the
camera intrinsics on the CPU, without a learned model, for the paper's setting of objects on
a support surface:

1. **Support plane**: RANSAC (3-point hypotheses, seeded by ``random_state``) over a strided,
   evenly thinned back-projection, then a least-squares refit on the inliers
   (:func:`thor.segment.plane.fit_plane`); the largest plane, or the largest within
   ``max_tilt_deg`` of a given ``up``, or a plane the caller gives.
2. **Height band**: pixels whose point is ``min_height_m``..``max_height_m`` above the plane.
3. **Clustering** on the image grid: 4-connected components of the band after removing the
   far pixel of every neighbour pair whose depths differ by more than ``jump_m + jump_rel *
   depth`` (a depth discontinuity: the lateral spacing of neighbouring pixels is ~1 mm at 1 m,
   so the 3-D distance of neighbours is their depth difference); the removed pixels then join
   the neighbour on their own surface, so an occluded segment touches its occluder and
   :func:`thor.frames.occlusion_boundary` flags it as before.
4. **Limits**: segments under ``min_pixels`` or over ``max_pixels``, and segments whose lowest
   point is over ``max_base_height_m`` above the plane (not resting on it), are dropped.
5. **Split masks merged** ("object unity", paper Sec. I): two segments both occluded by the
   same nearer segment, not touching each other, with their tops at the same height above the
   plane (``merge_height_m``) and their faces towards the occluder within ``merge_gap_m``, are
   one object; an optional check (``accept_merge``; :meth:`thor.recognize.Recognizer.
   recognize_depth` passes "the union is recognized more confidently than both parts") must
   also pass.  Every merge is reported.

The label image (0 = background) goes to :func:`thor.frames.extract_instances` /
:meth:`thor.recognize.Recognizer.recognize_frame` unchanged.  Quality metrics are in
:mod:`thor.evaluation.segmentation`.
"""

from __future__ import annotations

from thor.segment.core import Merge, Segmentation, segment_depth
from thor.segment.params import SegmentParams
from thor.segment.plane import Plane, fit_plane

__all__ = ["Merge", "Plane", "SegmentParams", "Segmentation", "fit_plane", "segment_depth"]
