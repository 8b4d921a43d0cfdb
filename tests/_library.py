"""The small procedural library that test_recognize and test_openset share: three classes
at 30° views, a 64-unit MLP.  Built once per session (``conftest.small_library``); tests
that change a library copy its folder first."""

from __future__ import annotations

from thor.library import LibraryConfig
from thor.library.classifiers import ClassifierConfig
from thor.library.config import TrainsetConfig

CLASSES = ("cracker_box", "soup_can", "bottle")
CONFIG = LibraryConfig(
    trainset=TrainsetConfig(view_step_deg=30.0, polar_min_deg=30.0, polar_max_deg=150.0),
    classifier=ClassifierConfig(hidden_layers=(64,), max_epochs=60, patience=8),
    heldout_fraction=0.0,
    n_jobs=1,
)
