"""The one validation layer of thor's parameter objects and clouds.

Every frozen ``*Params`` / ``*Config`` dataclass checks its fields in ``__post_init__``
through the functions below, so a bad value gives the same message everywhere --
``Owner.field = value: must be <requirement> (<unit>)`` -- and the same error class
(:class:`~thor.errors.InvalidParameterError` unless the caller names another), a wrong
*type* (a string, a bool where a number is meant, NaN) included: never a ``TypeError``.
:func:`as_cloud` is the one check of an (n, 3) point cloud that every stage uses, and
:func:`check_fields` the strict half of every ``from_dict`` (unknown and missing fields are
errors).

Naming rule: ``*Params`` says how a step runs (``TopsParams``, ``PreprocessParams``, ...);
``*Config`` says what a library build produces and is stored in its manifest
(``TrainsetConfig``, ``ClassifierConfig``, ``LibraryConfig``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Collection, Mapping
from numbers import Integral, Real
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from thor.errors import InvalidCloudError, InvalidParameterError, ThorValueError

__all__ = [
    "as_cloud",
    "as_vector3",
    "check_bool",
    "check_choice",
    "check_fields",
    "check_int",
    "check_number",
    "check_pair",
    "finite_float",
]


def _fail(error: type[ThorValueError], owner: str, name: str, value: object, requirement: str) -> ThorValueError:
    where = f"{owner}.{name}" if owner else name
    try:
        shown = repr(value)
    except ValueError:  # an int of more than 4300 digits has no repr
        shown = f"<{type(value).__name__} of {value.bit_length()} bits>" if isinstance(value, int) else "<?>"
    if len(shown) > 60:  # never echo unbounded input
        shown = shown[:57] + "..."
    return error(f"{where} = {shown}: must be {requirement}")


def finite_float(value: object) -> float | None:
    """``value`` as a finite float, or ``None`` for anything else: a bool, a non-number, NaN,
    infinity, or an integer too large for a double (``float(10**400)`` raises OverflowError)."""
    if isinstance(value, bool) or not isinstance(value, Real):
        return None
    try:
        v = float(value)
    except (OverflowError, ValueError, TypeError):
        return None
    return v if math.isfinite(v) else None


def _bounds(lo: float | None, hi: float | None, lo_open: bool, hi_open: bool) -> str:
    if lo is not None and hi is not None:
        return f"in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {lo:g}"
    if hi is not None:
        return f"{'<' if hi_open else '<='} {hi:g}"
    return "finite"


def check_number(
    owner: str,
    name: str,
    value: Any,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    unit: str = "",
    error: type[ThorValueError] = InvalidParameterError,
) -> float:
    """``value`` as a finite float within the bounds (``lo_open``: strictly above ``lo``),
    or ``error`` naming ``owner.name``, the value, the bounds and ``unit``."""
    requirement = "a finite number " + _bounds(lo, hi, lo_open, hi_open) + (f" ({unit})" if unit else "")
    v = finite_float(value)
    if (
        v is None
        or (lo is not None and (v <= lo if lo_open else v < lo))
        or (hi is not None and (v >= hi if hi_open else v > hi))
    ):
        raise _fail(error, owner, name, value, requirement)
    return v


def check_int(
    owner: str,
    name: str,
    value: Any,
    *,
    lo: int | None = None,
    hi: int | None = None,
    what: str = "",
    error: type[ThorValueError] = InvalidParameterError,
) -> int:
    """``value`` as an int within [lo, hi] (bools are not integers here), or ``error``."""
    requirement = "an integer " + _bounds(lo, hi, False, False) + (f" ({what})" if what else "")
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise _fail(error, owner, name, value, requirement)
    v = int(value)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise _fail(error, owner, name, value, requirement)
    return v


def check_bool(owner: str, name: str, value: Any, *, error: type[ThorValueError] = InvalidParameterError) -> bool:
    """``value`` if it is a bool (NumPy's included; not 0/1), else ``error``."""
    if not isinstance(value, (bool, np.bool_)):
        raise _fail(error, owner, name, value, "True or False")
    return bool(value)


def check_choice(
    owner: str,
    name: str,
    value: Any,
    options: Collection[object],
    *,
    error: type[ThorValueError] = InvalidParameterError,
) -> Any:
    """``value`` if it is one of ``options``, else ``error`` listing them."""
    if not isinstance(value, (str, int, float)) or value not in options:
        raise _fail(error, owner, name, value, "one of " + ", ".join(repr(o) for o in options))
    return value


def check_pair(
    owner: str,
    name: str,
    value: Any,
    *,
    lo: float | None = None,
    strict: bool = True,
    unit: str = "",
    error: type[ThorValueError] = InvalidParameterError,
) -> tuple[float, float]:
    """``value`` as a (low, high) pair of finite floats with low < high (``strict``) or
    low <= high, both >= ``lo`` when given."""
    requirement = f"a (low, high) pair of finite numbers with low {'<' if strict else '<='} high" + (
        f", both >= {lo:g}" if lo is not None else ""
    )
    requirement += f" ({unit})" if unit else ""
    try:
        a, b = value
    except (TypeError, ValueError):
        raise _fail(error, owner, name, value, requirement) from None
    pair = []
    for v in (a, b):
        f = finite_float(v)
        if f is None:
            raise _fail(error, owner, name, value, requirement)
        pair.append(f)
    low, high = pair
    if (low >= high if strict else low > high) or (lo is not None and low < lo):
        raise _fail(error, owner, name, value, requirement)
    return low, high


def as_vector3(value: ArrayLike, what: str, name: str) -> NDArray[np.float64]:
    """``value`` as a finite (3,) float64 vector, or :class:`InvalidParameterError`
    naming ``what`` (e.g. "camera_position") of input ``name``."""
    try:
        vec = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        vec = np.empty(0)
    if vec.shape != (3,) or not np.isfinite(vec).all():
        raise InvalidParameterError(f"{name}: {what} must be 3 finite numbers, got {value!r:.80}")
    return vec


def as_cloud(points: ArrayLike, name: str = "points", *, finite: bool = True) -> NDArray[np.float64]:
    """``points`` as a C-contiguous (n, 3) float64 array (no copy if it is one), or
    :class:`InvalidCloudError` naming input ``name``: a non-numeric dtype, a wrong shape,
    or (with ``finite``) NaN/inf.  ``finite=False`` leaves that check to the caller (the
    Rust core checks it while it reads the points)."""
    try:
        arr = np.asarray(points)
    except ValueError as exc:  # ragged nested sequences
        raise InvalidCloudError(f"{name} is not an (n, 3) array: {exc}") from None
    if arr.dtype.kind not in "fiu":
        raise InvalidCloudError(
            f"{name} has dtype {arr.dtype}: expected real numbers (float or int), e.g. "
            f"np.asarray({name}, dtype=np.float64)"
        )
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InvalidCloudError(f"{name} has shape {arr.shape}: expected (n, 3) with columns x, y, z")
    arr = np.require(arr, dtype=np.float64, requirements=("C", "A"))
    if finite and not np.isfinite(arr).all():
        bad = int((~np.isfinite(arr).all(axis=1)).sum())
        raise InvalidCloudError(f"{name}: {bad} of {arr.shape[0]} points hold NaN/inf; drop invalid depth first")
    return arr


def check_fields(
    cls: type[Any],
    data: object,
    *,
    optional: Collection[str] = (),
    error: type[ThorValueError] = InvalidParameterError,
) -> dict[str, Any]:
    """The strict half of every ``from_dict``: ``data`` must be a mapping whose keys are
    exactly the fields of dataclass ``cls`` -- an unknown key is a typo or a file of another
    version, a missing one a truncated or hand-edited file.  ``optional`` names fields added
    after files were first written, which may be missing (they take their defaults).
    Returns a plain dict copy."""
    owner = cls.__name__
    if not isinstance(data, Mapping):
        raise error(f"{owner}: expected a mapping of its fields, got {type(data).__name__}")
    known = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(str(k) for k in data if k not in known)
    missing = [k for k in known if k not in data and k not in optional]
    if unknown or missing:
        parts = [f"unknown field(s) {unknown}"] if unknown else []
        parts += [f"missing field(s) {missing}"] if missing else []
        raise error(f"{owner}: {' and '.join(parts)}; expected exactly {known}")
    return dict(data)
