"""Seeded depth-sensor noise models for synthetic scenes (structured-light class sensors).

:func:`apply_sensor_noise` applies, to an ideal z-depth image in metres, axial Gaussian
noise (the Kinect v1 fit of Nguyen, Izadi & Lovell, 3DIMPVT 2012), flying (mixed-depth)
pixels at depth edges, edge dropout, holes, disparity quantization and the depth range,
with the parameters of :class:`SensorNoise` (flying pixels and disparity quantization are
off by default, so the default model is the one scenes and libraries were made with).
:class:`SensorFamily` is a box of such models; ``sample(rng)`` draws one (a sensor per
training view).  Quantization to the stored depth unit happens when an image is stored
(:func:`thor.synthetic.render.quantize_depth`).  Every random draw comes from the
generator passed in, so a seed fixes the result.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import binary_dilation, gaussian_filter

from thor._validate import check_fields, check_int, check_number, check_pair
from thor.errors import InvalidParameterError

__all__ = ["SensorFamily", "SensorNoise", "apply_sensor_noise", "depth_sigma"]


@dataclass(frozen=True)
class SensorNoise:
    """Parameters of :func:`apply_sensor_noise` (metres, pixels, probabilities).

    ``flying_pixels`` (a probability, 0 = off), ``disparity_step_per_m`` (1/m, 0 = off) and
    ``correlation_px`` (pixels, 0 = independent per pixel) were added after scenes and
    libraries were first written: :meth:`to_dict` leaves them out while they are off and
    :meth:`from_dict` takes a dict without them as off.
    """

    sigma_base_m: float = 0.0012
    sigma_quad_per_m: float = 0.0019
    sigma_ref_m: float = 0.4
    edge_threshold_m: float = 0.02
    edge_dropout: float = 0.5
    edge_width_px: int = 1
    hole_fraction: float = 0.01
    hole_size_px: float = 4.0
    min_depth_m: float = 0.26
    max_depth_m: float = 4.0
    flying_pixels: float = 0.0
    disparity_step_per_m: float = 0.0
    correlation_px: float = 0.0

    def __post_init__(self) -> None:
        for name in ("sigma_base_m", "sigma_quad_per_m", "edge_threshold_m", "hole_size_px", "correlation_px"):
            check_number("SensorNoise", name, getattr(self, name), lo=0)
        check_number("SensorNoise", "disparity_step_per_m", self.disparity_step_per_m, lo=0, unit="1/m")
        for name in ("edge_dropout", "hole_fraction", "flying_pixels"):
            check_number("SensorNoise", name, getattr(self, name), lo=0, hi=1)
        check_int("SensorNoise", "edge_width_px", self.edge_width_px, lo=1, what="pixels")
        check_number("SensorNoise", "min_depth_m", self.min_depth_m, lo=0, unit="metres")
        check_number("SensorNoise", "max_depth_m", self.max_depth_m, lo=0, unit="metres")
        if not (0 <= self.min_depth_m < self.max_depth_m):
            raise InvalidParameterError(
                f"SensorNoise range [{self.min_depth_m}, {self.max_depth_m}] m must satisfy 0 <= min < max"
            )

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form (stored in a scene's metadata); the added fields only when on, so
        the default model's dict (and every digest over it) is the one from before them."""
        d = asdict(self)
        for name, off in _ADDED_OFF.items():
            if d[name] == off:
                del d[name]
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SensorNoise:
        """Inverse of :meth:`to_dict`; every field but the added ones (missing: off) is
        required and unknown keys are an error."""
        return cls(**{**_ADDED_OFF, **check_fields(cls, data, optional=_ADDED_OFF)})


#: Fields added to SensorNoise after scenes and libraries were first written, with their "off" value.
_ADDED_OFF: dict[str, Any] = {
    "flying_pixels": 0.0,
    "disparity_step_per_m": 0.0,
    "correlation_px": 0.0,
}


def depth_sigma(z_m: NDArray[np.floating], noise: SensorNoise = SensorNoise()) -> NDArray[np.float64]:
    """Axial noise standard deviation (metres) at depths ``z_m`` (metres)."""
    z = np.asarray(z_m, dtype=np.float64)
    return noise.sigma_base_m + noise.sigma_quad_per_m * (z - noise.sigma_ref_m) ** 2


def _axial_field(shape: tuple[int, ...], rng: np.random.Generator, correlation_px: float) -> NDArray[np.float64]:
    """Unit-variance Gaussian noise over the image: white, or (``correlation_px`` > 0) white
    noise smoothed with a Gaussian of that standard deviation in pixels and rescaled to unit
    variance, so that neighbouring pixels err together as in a structured-light or stereo
    sensor, whose depth comes from a correlation window, not from one pixel."""
    field = rng.standard_normal(shape)
    if correlation_px <= 0:
        return field
    smooth = gaussian_filter(field, correlation_px, mode="reflect")
    # the variance of white noise filtered by a unit-sum Gaussian of std s is ~1 / (4 pi s^2)
    impulse = np.zeros((int(8 * correlation_px) | 1,) * 2)
    impulse[impulse.shape[0] // 2, impulse.shape[1] // 2] = 1.0
    gain = float(np.sqrt((gaussian_filter(impulse, correlation_px, mode="constant") ** 2).sum()))
    return smooth / gain


def _far_neighbour(depth: NDArray[np.float64]) -> NDArray[np.float64]:
    """Per pixel, the valid 4-neighbour depth differing most from it (its own depth if none)."""
    pad = np.pad(depth, 1)
    best = depth.copy()
    gap = np.zeros(depth.shape)
    for dy, dx in ((0, 1), (2, 1), (1, 0), (1, 2)):
        nb = pad[dy : dy + depth.shape[0], dx : dx + depth.shape[1]]
        diff = np.where(nb > 0, np.abs(nb - depth), 0.0)
        take = diff > gap
        best[take], gap[take] = nb[take], diff[take]
    return best


def _quantize_disparity(depth: NDArray[np.float64], step_per_m: float) -> NDArray[np.float64]:
    """``depth`` (metres, 0 = invalid) rounded in disparity 1/z to multiples of ``step_per_m``:
    a depth step of about ``step_per_m`` * z² (structured light's z² quantization)."""
    out = depth.copy()
    valid = out > 0
    levels = np.maximum(np.round(1.0 / (out[valid] * step_per_m)), 1.0)
    out[valid] = 1.0 / (levels * step_per_m)
    return out


def _edges(depth: NDArray[np.float64], threshold: float) -> NDArray[np.bool_]:
    valid = depth > 0
    edge = np.zeros(depth.shape, dtype=bool)
    for axis in (0, 1):
        d = np.diff(depth, axis=axis)
        v = np.logical_and(
            np.take(valid, range(1, depth.shape[axis]), axis=axis),
            np.take(valid, range(0, depth.shape[axis] - 1), axis=axis),
        )
        jump = (np.abs(d) > threshold) | ~v
        lo = [slice(None), slice(None)]
        hi = [slice(None), slice(None)]
        lo[axis] = slice(0, depth.shape[axis] - 1)
        hi[axis] = slice(1, depth.shape[axis])
        edge[tuple(lo)] |= jump
        edge[tuple(hi)] |= jump
    return edge & valid


def apply_sensor_noise(
    depth_m: NDArray[np.floating], rng: np.random.Generator, noise: SensorNoise = SensorNoise()
) -> NDArray[np.float64]:
    """Noisy copy (H, W) float64 metres of an ideal depth image (0 = invalid).

    Applied in this order:

    1. **Axial Gaussian noise** with depth-dependent standard deviation
       σ(z) = ``sigma_base_m`` + ``sigma_quad_per_m`` · (z − ``sigma_ref_m``)² — the Kinect v1
       fit of Nguyen, Izadi & Lovell (3DIMPVT 2012): 1.2 mm + 1.9 mm/m² · (z − 0.4 m)²;
       independent per pixel, or (``correlation_px`` > 0) spatially correlated over a
       Gaussian window of that standard deviation in pixels, same σ per pixel.
    2. **Edge dropout**: pixels at a depth discontinuity (a 4-neighbour differs by more than
       ``edge_threshold_m``, or is invalid) are dropped with probability ``edge_dropout``,
       after dilating the edge band to ``edge_width_px`` pixels.
    3. **Holes**: smooth random blobs covering ``hole_fraction`` of the valid pixels
       (thresholded Gaussian-filtered white noise with blob scale ``hole_size_px``).
    4. **Flying pixels** (``flying_pixels`` > 0): a kept pixel whose valid 4-neighbour lies
       more than ``edge_threshold_m`` deeper or nearer becomes, with that probability, a
       mixed depth t·z + (1 − t)·z_neighbour, t ~ U(0, 1), plus its axial noise.
    5. **Disparity quantization** (``disparity_step_per_m`` > 0): 1/z rounded to that step.
    6. **Range**: depths outside [``min_depth_m``, ``max_depth_m``] become invalid (0).
    """
    d = np.asarray(depth_m, dtype=np.float64)
    if d.ndim != 2:
        raise InvalidParameterError(f"depth image must be 2-D (H, W), got shape {d.shape}")
    valid = np.isfinite(d) & (d > 0)
    out = np.where(valid, d, 0.0)
    # 1. axial noise (the independent draw is the one scenes were made with before correlation_px)
    if noise.correlation_px > 0:
        out[valid] += _axial_field(d.shape, rng, noise.correlation_px)[valid] * depth_sigma(out[valid], noise)
    else:
        out[valid] += rng.standard_normal(int(valid.sum())) * depth_sigma(out[valid], noise)
    # 2. edge dropout (edges of the ideal image)
    edge = _edges(np.where(valid, d, 0.0), noise.edge_threshold_m)
    if noise.edge_width_px > 1:
        edge = binary_dilation(edge, iterations=noise.edge_width_px - 1) & valid
    drop = edge & (rng.random(d.shape) < noise.edge_dropout)
    # 3. holes: the top `hole_fraction` of a smooth random field over the valid pixels
    field = rng.standard_normal(d.shape)
    if noise.hole_fraction > 0 and valid.any():
        if noise.hole_size_px > 0:
            field = gaussian_filter(field, noise.hole_size_px)
        cut = np.quantile(field[valid], 1.0 - noise.hole_fraction)
        drop |= valid & (field > cut)
    out[drop] = 0.0
    if noise.flying_pixels > 0:  # 4. mixed depths at discontinuities between two surfaces
        ideal = np.where(valid, d, 0.0)
        other = _far_neighbour(ideal)
        fly = valid & ~drop & (np.abs(other - ideal) > noise.edge_threshold_m)
        fly &= rng.random(d.shape) < noise.flying_pixels
        t = rng.random(int(fly.sum()))
        mixed = t * ideal[fly] + (1.0 - t) * other[fly]
        out[fly] = mixed + rng.standard_normal(mixed.size) * depth_sigma(mixed, noise)
    if noise.disparity_step_per_m > 0:  # 5.
        out = _quantize_disparity(np.maximum(out, 0.0), noise.disparity_step_per_m)
    # 6. range
    out[(out < noise.min_depth_m) | (out > noise.max_depth_m)] = 0.0
    return out


#: The fields of SensorNoise a SensorFamily draws, each uniformly from its (low, high) range.
_FAMILY_RANGED = (
    "sigma_base_m",
    "sigma_quad_per_m",
    "edge_dropout",
    "hole_fraction",
    "flying_pixels",
    "disparity_step_per_m",
    "correlation_px",
)
#: Ranges added to SensorFamily after families were first stored, with the range every
#: family had before them (off): a stored family without one draws nothing for it.
_FAMILY_ADDED_OFF: dict[str, tuple[float, float]] = {
    "correlation_px_range": (0.0, 0.0),
}


@dataclass(frozen=True)
class SensorFamily:
    """A family of sensor models: ``sample(rng)`` draws one :class:`SensorNoise`.

    Each ``*_range`` is a (low, high) range of the :class:`SensorNoise` field of that name
    (same units: metres, metres per m², probabilities, 1/m), drawn uniformly;
    ``edge_width_px_range`` is an inclusive range of whole pixels.  The other fields
    (σ reference depth, edge threshold, hole size, depth range) are ``base``'s.  The default
    spans σ at 0.4 m of 0.6 .. 3 mm (5x; the Kinect v1 fit is 1.2 mm), edge dropout
    0.2 .. 0.8 over a band of 1 .. 6 px, holes 0 .. 8 %, flying pixels 0 .. 40 % of edge pixels and disparity steps
    0 .. 0.003 1/m (up to 3 mm at 1 m), and noise correlated over 0 .. 3 px (0: independent
    per pixel; an added range of (0, 0) draws nothing, as families stored before it did).

    Example: ``SensorFamily().sample(np.random.default_rng(0))`` is one seeded sensor.
    """

    sigma_base_m_range: tuple[float, float] = (0.0006, 0.003)
    sigma_quad_per_m_range: tuple[float, float] = (0.001, 0.004)
    edge_dropout_range: tuple[float, float] = (0.2, 0.8)
    edge_width_px_range: tuple[int, int] = (1, 6)
    hole_fraction_range: tuple[float, float] = (0.0, 0.08)
    flying_pixels_range: tuple[float, float] = (0.0, 0.4)
    disparity_step_per_m_range: tuple[float, float] = (0.0, 0.003)
    correlation_px_range: tuple[float, float] = (0.0, 3.0)
    base: SensorNoise = SensorNoise()

    def __post_init__(self) -> None:
        if not isinstance(self.base, SensorNoise):
            raise InvalidParameterError(f"SensorFamily.base = {self.base!r}: must be a SensorNoise")
        for name in _FAMILY_RANGED:
            pair = check_pair("SensorFamily", f"{name}_range", getattr(self, f"{name}_range"), lo=0.0, strict=False)
            object.__setattr__(self, f"{name}_range", pair)
        lo_w, hi_w = (
            check_int("SensorFamily", "edge_width_px_range", v, lo=1, what="pixels") for v in self.edge_width_px_range
        )
        if lo_w > hi_w:
            raise InvalidParameterError(
                f"SensorFamily.edge_width_px_range = {self.edge_width_px_range!r}: need low <= high"
            )
        object.__setattr__(self, "edge_width_px_range", (lo_w, hi_w))
        for end in (0, 1):  # both corners of the box are valid sensors (SensorNoise checks the domain)
            self._noise({n: getattr(self, f"{n}_range")[end] for n in _FAMILY_RANGED}, self.edge_width_px_range[end])

    def _noise(self, values: dict[str, float], width: int) -> SensorNoise:
        return SensorNoise(**{**asdict(self.base), **values, "edge_width_px": int(width)})

    def sample(self, rng: np.random.Generator) -> SensorNoise:
        """One sensor drawn from ``rng``: the edge width, then each range in field order."""
        width = int(rng.integers(self.edge_width_px_range[0], self.edge_width_px_range[1] + 1))
        values = {}
        for n in _FAMILY_RANGED:
            lo, hi = getattr(self, f"{n}_range")
            if f"{n}_range" in _FAMILY_ADDED_OFF and hi == 0:
                values[n] = 0.0  # no draw: the stream (and the sensor) of a family stored before it
            else:
                values[n] = float(rng.uniform(lo, hi))
        return self._noise(values, width)

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form: the ranges as lists, ``base`` as :meth:`SensorNoise.to_dict`."""
        d: dict[str, Any] = {f.name: list(getattr(self, f.name)) for f in fields(self) if f.name != "base"}
        d["base"] = self.base.to_dict()
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SensorFamily:
        """Inverse of :meth:`to_dict`; every field but the added ranges (missing: off) is
        required and unknown keys are an error."""
        d = {**_FAMILY_ADDED_OFF, **check_fields(cls, data, optional=_FAMILY_ADDED_OFF)}
        ranges = {k: tuple(v) for k, v in d.items() if k != "base"}
        return cls(base=SensorNoise.from_dict(d["base"]), **ranges)
