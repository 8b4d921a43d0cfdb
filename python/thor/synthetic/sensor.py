"""A seeded depth-sensor noise model for synthetic scenes (structured-light class sensor).

:func:`apply_sensor_noise` applies, to an ideal z-depth image in metres, axial Gaussian
noise (the Kinect v1 fit of Nguyen, Izadi & Lovell, 3DIMPVT 2012), edge dropout, holes and
the depth range, with the parameters of :class:`SensorNoise`.  Invalid is 0.  Quantization
to the depth unit happens when the image is stored
(:func:`thor.synthetic.render.quantize_depth`).  Every random draw comes from the generator
passed in, so a seed fixes the result.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import binary_dilation, gaussian_filter

from thor._validate import check_fields, check_int, check_number
from thor.errors import InvalidParameterError

__all__ = ["SensorNoise", "apply_sensor_noise", "depth_sigma"]


@dataclass(frozen=True)
class SensorNoise:
    """Parameters of :func:`apply_sensor_noise` (metres, pixels, probabilities)."""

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

    def __post_init__(self) -> None:
        for name in ("sigma_base_m", "sigma_quad_per_m", "edge_threshold_m", "hole_size_px"):
            check_number("SensorNoise", name, getattr(self, name), lo=0)
        for name in ("edge_dropout", "hole_fraction"):
            check_number("SensorNoise", name, getattr(self, name), lo=0, hi=1)
        check_int("SensorNoise", "edge_width_px", self.edge_width_px, lo=1, what="pixels")
        check_number("SensorNoise", "min_depth_m", self.min_depth_m, lo=0, unit="metres")
        check_number("SensorNoise", "max_depth_m", self.max_depth_m, lo=0, unit="metres")
        if not (0 <= self.min_depth_m < self.max_depth_m):
            raise InvalidParameterError(
                f"SensorNoise range [{self.min_depth_m}, {self.max_depth_m}] m must satisfy 0 <= min < max"
            )

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form (stored in a scene's metadata)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SensorNoise:
        """Inverse of :meth:`to_dict`; every field is required and unknown keys are an error."""
        return cls(**check_fields(cls, data))


def depth_sigma(z_m: NDArray[np.floating], noise: SensorNoise = SensorNoise()) -> NDArray[np.float64]:
    """Axial noise standard deviation (metres) at depths ``z_m`` (metres)."""
    z = np.asarray(z_m, dtype=np.float64)
    return noise.sigma_base_m + noise.sigma_quad_per_m * (z - noise.sigma_ref_m) ** 2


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
       fit of Nguyen, Izadi & Lovell (3DIMPVT 2012): 1.2 mm + 1.9 mm/m² · (z − 0.4 m)².
    2. **Edge dropout**: pixels at a depth discontinuity (a 4-neighbour differs by more than
       ``edge_threshold_m``, or is invalid) are dropped with probability ``edge_dropout``,
       after dilating the edge band to ``edge_width_px`` pixels.
    3. **Holes**: smooth random blobs covering ``hole_fraction`` of the valid pixels
       (thresholded Gaussian-filtered white noise with blob scale ``hole_size_px``).
    4. **Range**: depths outside [``min_depth_m``, ``max_depth_m``] become invalid (0).
    """
    d = np.asarray(depth_m, dtype=np.float64)
    if d.ndim != 2:
        raise InvalidParameterError(f"depth image must be 2-D (H, W), got shape {d.shape}")
    valid = np.isfinite(d) & (d > 0)
    out = np.where(valid, d, 0.0)
    # 1. axial noise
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
    # 4. range
    out[(out < noise.min_depth_m) | (out > noise.max_depth_m)] = 0.0
    return out
