"""The probability floor of the decision: constructed probabilities, no models."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from _library import box_view
from thor.errors import InvalidParameterError
from thor.library import Library
from thor.recognize import Recognizer, RecognizerParams
from thor.recognize.decision import choose_sized

CLASSES = ["a", "b", "c", "d"]


def _lib() -> Any:
    return SimpleNamespace(classes_=CLASSES, rule_codes_={})


def test_a_restricted_answer_below_the_floor_falls_back_to_the_unrestricted_one() -> None:
    probas = {"g": np.array([0.9, 0.07, 0.01, 0.02])}
    fits = np.array([False, False, True, True])  # the size check leaves only c, d (0.01, 0.02)
    used, pr, index, _, sized = choose_sized(_lib(), RecognizerParams(), probas, fits, ["g"], 0)
    assert not sized and index == 0 and pr[0] == 0.9 and used["g"] is probas["g"]
    # the same restriction with a plausible answer above the floor is kept
    probas = {"g": np.array([0.8, 0.05, 0.1, 0.05])}
    used, pr, index, _, sized = choose_sized(_lib(), RecognizerParams(), probas, fits, ["g"], 0)
    assert sized and index == 2 and used["g"][0] == 0.0
    # floor 0: the paper's behaviour, the restriction always stands
    used, pr, index, _, sized = choose_sized(
        _lib(), RecognizerParams(min_probability=0.0), {"g": np.array([0.9, 0.07, 0.01, 0.02])}, fits, ["g"], 0
    )
    assert sized and index == 3


@settings(max_examples=60, deadline=None)
@given(
    raw=st.lists(st.floats(0.0, 1.0), min_size=4, max_size=4).filter(lambda v: sum(v) > 1e-6),
    mask=st.lists(st.booleans(), min_size=4, max_size=4),
    floor=st.floats(0.0, 1.0),
)
def test_choose_sized_never_keeps_a_restricted_answer_below_the_floor(raw, mask, floor) -> None:  # type: ignore[no-untyped-def]
    p = np.asarray(raw) / sum(raw)
    fits = np.asarray(mask)
    used, pr, index, best, sized = choose_sized(
        _lib(), RecognizerParams(min_probability=floor), {"g": p}, fits, ["g"], 0
    )
    if sized:
        assert fits.any() and pr[index] >= floor and (fits[index] or not (p * fits).any())
    else:
        assert index == int(np.argmax(p)) and np.array_equal(used["g"], p)
    assert best["g"] == index


def test_an_answer_below_the_floor_is_unknown_with_its_top_k(small_library: Library) -> None:
    r = Recognizer(small_library, RecognizerParams(max_workers=1, min_probability=0.999999)).recognize_view(box_view())
    assert r.status == "unknown" and r.label is None and r.top_k and r.probability < 0.999999
    ok = Recognizer(small_library, RecognizerParams(max_workers=1, min_probability=0.0)).recognize_view(box_view())
    assert ok.status == "ok" and ok.label is not None
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(InvalidParameterError, match="min_probability"):
            RecognizerParams(min_probability=bad)


def test_a_view_taller_than_the_image_grid_is_recognized_not_failed(small_library: Library) -> None:
    from thor.descriptor import diagrams

    view = box_view(size=(0.5, 1.2, 0.1))  # persistence 1.2 > the grid's 0.775 (scaled units)
    dgms = diagrams(view.points, small_library.params_)
    assert max(float((d[:, 1] - d[:, 0]).max()) for d in dgms) > small_library.params_.pi_pers_range[1]
    r = Recognizer(small_library, RecognizerParams(max_workers=1, min_probability=0.0)).recognize_view(view)
    assert r.status == "ok" and r.label is not None
