"""Test-time recognition (paper Sec. IV-D): per instance, occluded-end flip, slice count, face
analysis, model-set selection, and the decision by face-area relation then probability.

``Recognizer(Library.load("lib/")).recognize_frame(depth, labels, intrinsics)`` returns a
:class:`FrameRecognition` with one :class:`InstanceRecognition` per instance -- failed
instances included, with their reason, never dropped.  Open set (not in the paper, whose
decision always answers a library class): every answer carries a ``novelty`` in [0, 1], and
``RecognizerParams(max_novelty=...)`` / ``reject_below`` answer ``"unknown"``.

- :mod:`thor.recognize.params`     -- :class:`RecognizerParams`
- :mod:`thor.recognize.results`    -- :class:`InstanceRecognition`, :class:`FrameRecognition`, :class:`Evidence`
- :mod:`thor.recognize.decision`   -- the decision over model groups, size restriction, novelty
- :mod:`thor.recognize.recognizer` -- :class:`Recognizer` (frames, segmentation, worker processes)
"""

from __future__ import annotations

from thor.normalize import occluded_end_is_low
from thor.recognize.params import RecognizerParams
from thor.recognize.recognizer import Recognizer
from thor.recognize.results import Evidence, FrameRecognition, InstanceRecognition

__all__ = [
    "Evidence",
    "FrameRecognition",
    "InstanceRecognition",
    "Recognizer",
    "RecognizerParams",
    "occluded_end_is_low",
]
