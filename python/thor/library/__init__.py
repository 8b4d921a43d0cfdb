"""Classifier libraries: build one from meshes, store it verified on disk, load it to recognize.

- :mod:`thor.library.config`      -- :class:`TrainsetConfig`, :class:`LibraryConfig`, the demo presets
- :mod:`thor.library.trainset`    -- training samples (views -> normalized clouds -> slice images), cached per object
- :mod:`thor.library.classifiers` -- the MLP and calibrated-SVM pipelines (and how the MLP differs from the paper's)
- :mod:`thor.library.build`       -- :func:`build_library`: samples -> a model per (group, slice count) -> folder
- :mod:`thor.library.tasks`       -- the build's tasks: views of one object, one model's training
- :mod:`thor.library.format`      -- the library folder, a module per kind of file: ``.manifest`` (schema,
  version, sha256 of every file, verify), ``.models`` (skops, trusted types), ``.arrays`` (npz), ``.files``
  (shared checks, the stable zip), ``.folder`` (``write_library``, ``load_library``)
- :mod:`thor.library.load`        -- :class:`Library`: load, verify, predict (:mod:`~thor.library.forward`)
- :mod:`thor.library.novelty`, :mod:`thor.library.calibration` -- open-set statistics, the stored calibration

Loading names lazily keeps ``import thor.library`` cheap, and loading a library never
imports the renderer (Open3D) that building one needs.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from thor._lazy import lazy_exports

if TYPE_CHECKING:
    from thor.library.build import BuildReport, build_library, estimate_build_seconds
    from thor.library.classifiers import ClassifierConfig
    from thor.library.config import DEMO_CONFIG, DEMO_QUICK_CONFIG, LibraryConfig, TrainsetConfig
    from thor.library.format import is_thor_library, verify_library
    from thor.library.load import Library

__all__ = [
    "DEMO_CONFIG",
    "DEMO_QUICK_CONFIG",
    "BuildReport",
    "ClassifierConfig",
    "Library",
    "LibraryConfig",
    "TrainsetConfig",
    "build_library",
    "estimate_build_seconds",
    "is_thor_library",
    "verify_library",
]

__getattr__, __dir__ = lazy_exports(
    __name__,
    {
        "BuildReport": "thor.library.build",
        "build_library": "thor.library.build",
        "estimate_build_seconds": "thor.library.build",
        "ClassifierConfig": "thor.library.classifiers",
        "DEMO_CONFIG": "thor.library.config",
        "DEMO_QUICK_CONFIG": "thor.library.config",
        "LibraryConfig": "thor.library.config",
        "TrainsetConfig": "thor.library.config",
        "is_thor_library": "thor.library.format",
        "verify_library": "thor.library.format",
        "Library": "thor.library.load",
    },
    __all__,
)
