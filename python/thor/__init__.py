"""thor: THOR / TOPS topological object recognition for RGB-D scenes.

The pipeline, one module per stage (or a subpackage where a stage outgrew one file):

- :mod:`thor.camera`     -- pinhole intrinsics, depth conversion, back-projection
- :mod:`thor.frames`     -- RGB-D frame + instance labels -> object clouds, occlusion boundary
- :mod:`thor.preprocess` -- voxel downsampling, radius outlier removal, scaling (boundary-keeping)
- :mod:`thor.normalize`  -- view normalization (object constancy), mirroring augmentation
- :mod:`thor.params`     -- the typed, validated TOPS parameter object (paper defaults, Sec. VI-A2)
- :mod:`thor.descriptor` -- TOPS diagrams (Rust core), persistence images, descriptors
- :mod:`thor.synthetic`  -- meshes, procedural objects, training views, sensor noise, cluttered scenes
- :mod:`thor.groups`     -- the three view groups front/side/top and how views map to them
- :mod:`thor.faces`      -- box faces, primary face, face-area relation codes, model-set rules
- :mod:`thor.curvature`  -- per-point curvature and the curvature flow of face surfaces
- :mod:`thor.library`    -- training sets, classifiers, building, the on-disk format, loading
- :mod:`thor.recognize`  -- test-time recognition of a frame's instances
- :mod:`thor.datasets`   -- readers for UW-IS Occluded, OCID and thor's own scene folders
- :mod:`thor.evaluation` -- a recognizer over a dataset -> per-instance records -> accuracy numbers -> report folder
- :mod:`thor.figures`    -- the TOPS figure of a cloud, label overlays on frames
- :mod:`thor.parallel`   -- batch tasks on local processes or a Dask cluster, the recognizer's worker pool
- :mod:`thor.cli`        -- the ``thor`` command line (``thor demo``, ``thor --help``)
- :mod:`thor.testing`    -- NumPy/SciPy oracles of the Rust kernels (tests, benchmark baselines)
- :mod:`thor.errors`     -- the typed errors every stage raises

The names below are the short public API (``from thor import Library, Recognizer``); they
load on first use, so ``import thor`` imports neither scikit-learn nor Open3D.  The version
number comes from the Rust crate (``Cargo.toml``) through the extension.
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
