"""Names that moved in the renovation still resolve from their old path for one release,
with a DeprecationWarning naming the new one, and are the same objects."""

from __future__ import annotations

import importlib

import pytest

MOVED = [
    ("thor.library.calibration", "calibrate_library", "thor.calibrate"),
    ("thor.library.calibration", "calibrate_library_report", "thor.calibrate"),
    ("thor.library.calibration", "CalibrationParams", "thor.calibrate"),
    ("thor.library.calibration", "CalibrationReport", "thor.calibrate"),
]


@pytest.mark.parametrize(("old", "name", "new"), MOVED)
def test_old_path_warns_and_gives_the_same_object(old: str, name: str, new: str) -> None:
    module = importlib.import_module(old)
    with pytest.warns(DeprecationWarning, match=f"{new}.{name}"):
        obj = getattr(module, name)
    assert obj is getattr(importlib.import_module(new), name)


def test_a_name_that_never_existed_is_still_an_attribute_error() -> None:
    module = importlib.import_module("thor.library.calibration")
    with pytest.raises(AttributeError, match="no_such_name"):
        module.no_such_name  # noqa: B018
