"""Instance segmentation from depth alone, so that a robot needs no second (learned) model.

THOR (the paper, Sec. IV-D and VI-A4) takes instance masks as given; the paper's robot runs
get them from a separate network.  :func:`segment_depth` makes them from a depth frame and the
camera intrinsics on the CPU, without a learned model, for the paper's setting of objects on
a support surface:

1. **Support plane** (:mod:`thor.segment.plane`): RANSAC over a strided, evenly thinned
   back-projection with local 3-point hypotheses (seeded by ``random_state``), only planes
   at most ``max_camera_height_m`` from the camera, then three least-squares refits; the
   largest such plane, or the largest within ``max_tilt_deg`` of a given ``up``, or a plane
   the caller gives.
2. **Height band**: pixels whose point is ``min_height_m``..``max_height_m`` above the plane.
3. **Clustering** on the image grid: 4-connected components of the band after removing (a)
   the far pixel of every neighbour pair whose depths differ by more than ``jump_m + jump_rel
   * depth`` (a depth discontinuity: neighbouring pixels are ~1 mm apart laterally at 1 m, so
   their 3-D distance is their depth difference) and (b) concave creases, pixels more than
   ``crease_m`` behind the mean of the pixels ``crease_px`` to either side, where two touching
   objects meet.  The removed pixels then rejoin the neighbour on their own surface, so an
   occluded segment touches its occluder and :func:`thor.frames.occlusion_boundary` flags it
   as for given masks.  Without (b) touching objects merged: recall 0.79 with 10
   under-segmentations on 16 synthetic YCB frames, 0.93 with it.  Faces of touching objects
   that lie in one plane (two boxes side by side, fronts aligned) stay one segment: depth alone
   cannot tell them apart.
4. **Limits**: segments under ``min_pixels`` or over ``max_pixels``; segments whose lowest
   point is over ``max_base_height_m`` above the plane and that nothing nearer occludes (not
   resting on the plane); segments whose foot is not over the convex hull of the visible
   plane (``on_support``: clutter beyond the table's edge).
5. **Split masks** ("object unity", paper Sec. I; ``merge``, off by default): two segments
   both occluded by the same nearer segment, not touching, tops at one height above the plane
   (``merge_height_m``), facing ends within ``merge_gap_m`` with the occluder between them, are
   one object; :meth:`thor.recognize.Recognizer.recognize_depth` also requires that the union
   is recognized more confidently than both parts.  Measured with a 21-class YCB library
   (``benches/bench_segment.py --library``): the geometric rule alone made 7 merges on 16 dense
   synthetic frames, 6 of them joining two objects (mean per-class accuracy 76.6 -> 64.9 %);
   with the confidence check merging was neutral on all three sets tried (accuracy unchanged,
   one correct merge kept on one set, one wrong one refused elsewhere), so it is left off.
   Every merge is reported (:class:`Merge`).

Speed (``benches/bench_segment.py``, 1280x720 synthetic frames with 4-6 YCB objects, one core
shared with other jobs): 14.0 ms median per frame, p95 22.4 ms.  The band's bounding box
bounds the work after the height map; per-label minima through ``scipy.ndimage`` sorted the
whole image and cost 118 ms before; ``np.take`` gathers are twice as fast as indexing (depth
table, relabelling).

The label image (0 = background) goes to :func:`thor.frames.extract_instances` /
:meth:`thor.recognize.Recognizer.recognize_frame` unchanged.  Quality metrics are in
:mod:`thor.evaluation.segmentation`.
"""

from __future__ import annotations

from thor.segment.core import Merge, Segmentation, segment_depth
from thor.segment.params import SegmentParams
from thor.segment.plane import Plane, fit_plane

__all__ = ["Merge", "Plane", "SegmentParams", "Segmentation", "fit_plane", "segment_depth"]
