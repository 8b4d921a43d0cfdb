"""The TOPS parameters: one typed, validated, frozen object with the paper's defaults (Sec. VI-A2)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from thor._validate import check_fields, check_number, check_pair
from thor.errors import InvalidParameterError

__all__ = ["MAX_PI_PIXELS", "TopsParams"]

#: The most pixels along one axis of the persistence-image grid (the paper's has 32, Sec. VI-A2).
MAX_PI_PIXELS = 1024


@dataclass(frozen=True)
class TopsParams:
    """Parameters of the TOPS descriptor (paper Sec. IV-B; defaults from paper Sec. VI-A2 and the
    Appendix).  Lengths are in scaled units
    (metres x ``sigma_s``) unless stated otherwise.

    Attributes:
        sigma_s: scale applied to clouds in metres before descriptor work (unitless, 2.5).
        sigma1: slice thickness along z (0.1).
        sigma2: strip thickness along x (0.025).
        alpha: tilt of the longitudinal axis; the cloud is rotated by -alpha about y
            (radians, pi/4).
        pi_birth_range, pi_pers_range: the persistence-image grid's birth and persistence
            extents, (low, high) ((-0.025, 0.775) each: the range (0, 0.75) of paper Sec. VI-A2
            padded by half a pixel, which gives the paper's 32 x 32 grid of 0.025 pixels).
        pi_pixel_size: pixel side (0.025).
        pi_variance: variance of the Gaussian kernel, persim's ``sigma`` (2.5e-4).
        pi_weight_power: the weight is persistence ** pi_weight_power (1: linear).
        pad_value: feature value of slices an object does not have (1.0).
    """

    sigma_s: float = 2.5
    sigma1: float = 0.1
    sigma2: float = 0.025
    alpha: float = math.pi / 4
    pi_birth_range: tuple[float, float] = (-0.025, 0.775)
    pi_pers_range: tuple[float, float] = (-0.025, 0.775)
    pi_pixel_size: float = 0.025
    pi_variance: float = 2.5e-4
    pi_weight_power: float = 1.0
    pad_value: float = 1.0

    def __post_init__(self) -> None:
        owner = "TopsParams"
        check_number(owner, "sigma_s", self.sigma_s, lo=0, lo_open=True, unit="scale factor")
        check_number(owner, "sigma1", self.sigma1, lo=0, lo_open=True, unit="slice thickness, scaled units")
        check_number(owner, "sigma2", self.sigma2, lo=0, lo_open=True, unit="strip thickness, scaled units")
        check_number(owner, "alpha", self.alpha, unit="radians")
        check_number(owner, "pi_pixel_size", self.pi_pixel_size, lo=0, lo_open=True, unit="scaled units")
        # Normalize sequences (e.g. from JSON lists) to tuples so the object stays hashable.
        for name in ("pi_birth_range", "pi_pers_range"):
            lo, hi = check_pair(owner, name, getattr(self, name), unit="scaled units")
            object.__setattr__(self, name, (lo, hi))
            n = (hi - lo) / self.pi_pixel_size
            if not n <= MAX_PI_PIXELS:  # also catches an overflow to inf
                raise InvalidParameterError(
                    f"{name} = {(lo, hi)!r} spans {n:g} pixels of pi_pixel_size = {self.pi_pixel_size:g}, more "
                    f"than the {MAX_PI_PIXELS} a persistence-image axis may have (the paper's grid has 32)"
                )
            if abs(n - round(n)) > 1e-9 * max(1.0, n):
                raise InvalidParameterError(
                    f"{name} = {(lo, hi)!r} spans {hi - lo:g}, not a whole number of pixels of "
                    f"pi_pixel_size = {self.pi_pixel_size:g}; choose a range that is a multiple of it"
                )
        check_number(owner, "pi_variance", self.pi_variance, lo=0, lo_open=True, unit="scaled units squared")
        check_number(owner, "pi_weight_power", self.pi_weight_power, lo=0)
        check_number(owner, "pad_value", self.pad_value)

    @property
    def pi_shape(self) -> tuple[int, int]:
        """Persistence-image size (birth pixels, persistence pixels): (32, 32) by default."""
        return (
            round((self.pi_birth_range[1] - self.pi_birth_range[0]) / self.pi_pixel_size),
            round((self.pi_pers_range[1] - self.pi_pers_range[0]) / self.pi_pixel_size),
        )

    @property
    def pi_size(self) -> int:
        """Values per slice in the descriptor (1024 by default)."""
        nb, npers = self.pi_shape
        return nb * npers

    def pixel_edges(self) -> tuple[np.ndarray, np.ndarray]:
        """Pixel edges along birth (nb + 1,) and persistence (np + 1,), as persim builds them."""
        nb, npers = self.pi_shape
        (b0, b1), (p0, p1), px = self.pi_birth_range, self.pi_pers_range, self.pi_pixel_size
        return (
            np.linspace(b0, b1 + px, nb + 1, endpoint=False, dtype=np.float64),
            np.linspace(p0, p1 + px, npers + 1, endpoint=False, dtype=np.float64),
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form (tuples become lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TopsParams:
        """Inverse of :meth:`to_dict`; every field is required and unknown keys are an error."""
        return cls(**check_fields(cls, data))
