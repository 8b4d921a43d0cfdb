"""thor: THOR / TOPS topological recognition of occluded objects in cluttered RGB-D scenes.

Stages in pipeline order: :mod:`thor.camera` (intrinsics, back-projection), :mod:`thor.frames`
(frame -> instance clouds -> normalized views), :mod:`thor.segment` (instances from depth
alone), :mod:`thor.preprocess`, :mod:`thor.normalize`, :mod:`thor.descriptor` (TOPS and
persistence images; parameters in :mod:`thor.params`), :mod:`thor.faces`, :mod:`thor.curvature`
and :mod:`thor.groups` (the model-set heuristics), :mod:`thor.library` (train, store, load),
:mod:`thor.recognize`, :mod:`thor.calibrate` (temperatures, open-set thresholds),
:mod:`thor.evaluation`, :mod:`thor.figures`.  Around them: :mod:`thor.synthetic` (meshes,
views, sensor noise, scenes), :mod:`thor.datasets`, :mod:`thor.parallel` (processes, Dask),
:mod:`thor.demo`, :mod:`thor.cli`, :mod:`thor.testing` (the kernels' oracles), :mod:`thor.errors`.

The names below are the short public API (``from thor import Library, Recognizer``); they load
on first use, so ``import thor`` imports neither scikit-learn nor Open3D.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from thor import errors
from thor._lazy import lazy_exports

if TYPE_CHECKING:
    from thor.camera import CameraIntrinsics
    from thor.datasets import open_dataset
    from thor.descriptor import (
        align,
        diagrams,
        diagrams_batch,
        persistence_images,
        tops_descriptor,
        tops_descriptors,
    )
    from thor.evaluation import evaluate_dataset, summarize, write_report
    from thor.frames import FrameParams, process_frame
    from thor.library import Library, LibraryConfig, build_library
    from thor.params import TopsParams
    from thor.recognize import Recognizer, RecognizerParams
    from thor.transformer import TopsTransformer

__all__ = [
    "__version__",
    "CameraIntrinsics",
    "FrameParams",
    "Library",
    "LibraryConfig",
    "Recognizer",
    "RecognizerParams",
    "TopsParams",
    "TopsTransformer",
    "align",
    "build_library",
    "diagrams",
    "diagrams_batch",
    "errors",
    "evaluate_dataset",
    "open_dataset",
    "persistence_images",
    "process_frame",
    "summarize",
    "tops_descriptor",
    "tops_descriptors",
    "write_report",
]

__getattr__, __dir__ = lazy_exports(
    __name__,
    {
        "__version__": "thor._tops",
        "CameraIntrinsics": "thor.camera",
        "FrameParams": "thor.frames",
        "Library": "thor.library.load",
        "LibraryConfig": "thor.library.config",
        "Recognizer": "thor.recognize",
        "RecognizerParams": "thor.recognize",
        "TopsParams": "thor.params",
        "TopsTransformer": "thor.transformer",
        "align": "thor.descriptor",
        "build_library": "thor.library.build",
        "diagrams": "thor.descriptor",
        "diagrams_batch": "thor.descriptor",
        "errors": "thor.errors",
        "evaluate_dataset": "thor.evaluation.run",
        "open_dataset": "thor.datasets",
        "persistence_images": "thor.descriptor",
        "process_frame": "thor.frames",
        "summarize": "thor.evaluation.summary",
        "tops_descriptor": "thor.descriptor",
        "tops_descriptors": "thor.descriptor",
        "write_report": "thor.evaluation.report",
    },
    __all__,
)
