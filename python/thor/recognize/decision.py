"""The decision over the selected model groups (paper Sec. IV-D3), the size check's restriction,
the support novelty and the open-set configuration a recognizer uses on a library."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from thor.errors import NotCalibratedError
from thor.library import Library
from thor.recognize.params import RecognizerParams


def restrict(proba: NDArray[np.float64], allowed: NDArray[np.bool_]) -> NDArray[np.float64]:
    """``proba`` with the classes not ``allowed`` set to 0, not renormalized: a model that
    put its mass on excluded classes keeps only its (low) confidence in the others, so it
    cannot outvote a model that was confident in a plausible class.  Unchanged if the
    model gives the allowed classes no mass at all (it has nothing to say about them)."""
    kept = np.where(allowed, proba, 0.0)
    return kept if float(kept.sum()) > 0 else proba


def support_novelty(probas: dict[str, NDArray[np.float64]], groups: list[str], label_index: int) -> float:
    """One minus the mean probability the selected groups give class ``label_index``, in [0, 1]:
    low when every selected model agrees on the answer with confidence, high when they
    disagree or none is sure."""
    support = float(np.mean([probas[g][label_index] for g in groups]))
    return min(1.0, max(0.0, 1.0 - support))


def open_set(library: Library, p: RecognizerParams) -> tuple[Literal["support", "combined"], float | None]:
    """The novelty kind and the numeric ``max_novelty`` a recognizer with ``p`` uses on ``library``."""
    cal = library.calibration_ if p.calibrated else None
    can_combine = cal is not None and "distance" in cal.reference and bool(library.novelty_)
    kind: Literal["support", "combined"]
    if p.novelty == "auto":
        kind = "combined" if can_combine else "support"
    elif p.novelty == "combined" and not can_combine:
        why = (
            "was built without Mahalanobis statistics (rebuild it with this thor, then run thor calibrate on it)"
            if not library.novelty_
            else f"has no novelty reference in its calibration (run: thor calibrate {library.path})"
        )
        raise NotCalibratedError(f"novelty='combined' asked of library {library.path}, which {why}")
    else:
        kind = "support" if p.novelty == "support" else "combined"
    if p.max_novelty != "calibrated":
        return kind, p.max_novelty
    if cal is None or kind not in cal.thresholds:
        state = (
            "was never calibrated"
            if cal is None
            else f"has a version-{cal.version} calibration without a {kind!r} threshold"
        )
        raise NotCalibratedError(
            f"max_novelty='calibrated' asked of library {library.path}, which {state}; run: thor calibrate "
            f"{library.path} (or give a numeric max_novelty)"
        )
    return kind, cal.thresholds[kind]


def choose(
    library: Library, params: RecognizerParams, probas: Mapping[str, NDArray[np.float64]], groups: list[str], code: int
) -> tuple[NDArray[np.float64], int, dict[str, int]]:
    """The decision (paper Sec. IV-D3, or ``decision="product"``) over the selected groups'
    probabilities: (the answer's class probabilities, its class index, each group's best)."""
    lib, p = library, params
    best = {g: int(np.argmax(pr)) for g, pr in probas.items()}
    candidates = list(groups)
    if len({best[g] for g in groups}) > 1:
        valid = [g for g in groups if code in lib.rule_codes_.get(lib.classes_[best[g]], frozenset())]
        if 0 < len(valid) < len(groups):
            candidates = valid
    if p.decision == "product":
        # log of 0 (a class a group's model never saw) stays finite, so one group cannot veto
        logp = sum(np.log(np.maximum(probas[g], 1e-12)) for g in candidates)
        pr = np.exp(logp - np.max(logp))
        return pr / pr.sum(), int(np.argmax(pr)), best
    chosen = max(candidates, key=lambda g: (probas[g][best[g]], -groups.index(g)))
    return probas[chosen], best[chosen], best


def choose_sized(
    library: Library,
    params: RecognizerParams,
    probas: Mapping[str, NDArray[np.float64]],
    fits: NDArray[np.bool_] | None,
    groups: list[str],
    code: int,
) -> tuple[dict[str, NDArray[np.float64]], NDArray[np.float64], int, dict[str, int], bool]:
    """:func:`choose` over the classes the size check ``fits`` leaves (``None`` or all
    ``False``: no restriction); when the restricted answer's probability is below
    ``params.min_probability`` the size check gives up and the unrestricted answer is used.
    Returns (the groups' probabilities used, the answer's class probabilities, its class
    index, each group's best, whether the restriction was kept)."""
    if fits is not None and fits.any():
        kept = {g: restrict(pr, fits) for g, pr in probas.items()}
        pr, index, best = choose(library, params, kept, groups, code)
        if float(pr[index]) >= params.min_probability:
            return kept, pr, index, best, True
    pr, index, best = choose(library, params, probas, groups, code)
    return dict(probas), pr, index, best, False
