"""The sensor family and the added sensor effects (flying pixels, disparity quantization)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from thor.errors import InvalidParameterError
from thor.library.config import DEMO_QUICK_CONFIG, TrainsetConfig
from thor.library.trainset import object_samples
from thor.synthetic.procedural import make_object
from thor.synthetic.sensor import (
    _FAMILY_ADDED_OFF,
    _FAMILY_RANGED,
    SensorFamily,
    SensorNoise,
    apply_sensor_noise,
    depth_sigma,
)

#: SensorNoise's JSON keys before flying pixels and disparity quantization were added.
OLD_KEYS = [
    "sigma_base_m",
    "sigma_quad_per_m",
    "sigma_ref_m",
    "edge_threshold_m",
    "edge_dropout",
    "edge_width_px",
    "hole_fraction",
    "hole_size_px",
    "min_depth_m",
    "max_depth_m",
]
#: The ranged fields of a SensorFamily before noise correlation, in draw order.
OLD_RANGED = [n for n in _FAMILY_RANGED if f"{n}_range" not in _FAMILY_ADDED_OFF]


def _step_scene() -> np.ndarray:
    d = np.full((60, 80), 1.5)
    d[20:40, 20:50] = 0.8  # a box 0.7 m in front of a wall
    return d


def test_old_dicts_load_and_the_default_dict_is_unchanged() -> None:
    old = {k: v for k, v in SensorNoise().to_dict().items()}
    assert list(old) == OLD_KEYS  # digests over the default model stay those of before
    assert SensorNoise.from_dict(old) == SensorNoise()
    on = SensorNoise(flying_pixels=0.3, disparity_step_per_m=0.002)
    assert SensorNoise.from_dict(on.to_dict()) == on and "flying_pixels" in on.to_dict()
    with pytest.raises(InvalidParameterError, match="unknown"):
        SensorNoise.from_dict({**old, "flying": 0.1})
    with pytest.raises(InvalidParameterError, match="missing"):
        SensorNoise.from_dict({k: v for k, v in old.items() if k != "sigma_base_m"})
    old_trainset = TrainsetConfig().to_dict()
    assert TrainsetConfig.from_dict(old_trainset) == TrainsetConfig()


def test_effects_off_leave_the_noise_unchanged_and_on_add_mixed_depths() -> None:
    d = _step_scene()
    base = apply_sensor_noise(d, np.random.default_rng(4))
    assert np.array_equal(base, apply_sensor_noise(d, np.random.default_rng(4), SensorNoise(flying_pixels=0.0)))
    quiet = replace(SensorNoise(), sigma_base_m=0.0, sigma_quad_per_m=0.0, hole_fraction=0.0, edge_dropout=0.0)
    flying = apply_sensor_noise(d, np.random.default_rng(4), replace(quiet, flying_pixels=1.0))
    between = (flying > 0.82) & (flying < 1.48)
    assert between.sum() > 50  # the box's outline: foreground and background pixels mixed
    assert not ((apply_sensor_noise(d, np.random.default_rng(4), quiet) > 0.82) & (d < 1.48) & (d > 0.82)).any()


def test_disparity_quantization_steps_grow_with_depth_squared() -> None:
    z = np.linspace(0.8, 2.2, 4000).reshape(40, 100)
    noise = replace(SensorNoise(), sigma_base_m=0.0, sigma_quad_per_m=0.0, hole_fraction=0.0, edge_dropout=0.0)
    q = apply_sensor_noise(z, np.random.default_rng(0), replace(noise, disparity_step_per_m=0.003))
    levels = np.unique(q[q > 0])
    near = np.diff(levels[(levels > 0.95) & (levels < 1.05)]).mean()
    far = np.diff(levels[(levels > 1.95) & (levels < 2.05)]).mean()
    assert near == pytest.approx(0.003, rel=0.05) and far / near == pytest.approx(4.0, rel=0.1)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_family_samples_are_seeded_and_inside_the_ranges(seed: int) -> None:
    fam = SensorFamily()
    a, b = fam.sample(np.random.default_rng(seed)), fam.sample(np.random.default_rng(seed))
    assert a == b
    for name in ("sigma_base_m", "sigma_quad_per_m", "edge_dropout", "hole_fraction", "flying_pixels"):
        lo, hi = getattr(fam, f"{name}_range")
        assert lo <= getattr(a, name) <= hi
    assert fam.edge_width_px_range[0] <= a.edge_width_px <= fam.edge_width_px_range[1]
    assert (a.sigma_ref_m, a.min_depth_m, a.max_depth_m) == (0.4, 0.26, 4.0)  # the base's


def test_the_default_family_spans_3x_in_sigma_and_validates() -> None:
    lo, hi = SensorFamily().sigma_base_m_range
    assert hi >= 3 * lo
    assert SensorFamily.from_dict(SensorFamily().to_dict()) == SensorFamily()
    for bad in ({"flying_pixels_range": (0.5, 1.5)}, {"sigma_base_m_range": (0.003, 0.001)}):
        with pytest.raises(InvalidParameterError):
            SensorFamily(**bad)  # type: ignore[arg-type]
    with pytest.raises(InvalidParameterError, match="edge_width_px_range"):
        SensorFamily(edge_width_px_range=(2, 1))


def test_a_trainset_with_a_family_draws_a_sensor_per_view_and_round_trips() -> None:
    ts = replace(DEMO_QUICK_CONFIG.trainset, noise=SensorFamily())
    back = TrainsetConfig.from_dict(ts.to_dict())
    assert back == ts and back.digest() == ts.digest() != DEMO_QUICK_CONFIG.trainset.digest()
    sensors = {ts.view_noise(ts.view_rng(v)) for v in range(5)}
    assert len(sensors) == 5  # each view its own sensor
    assert ts.view_noise(ts.view_rng(3)) == ts.view_noise(ts.view_rng(3))
    mesh = make_object("soup_can")
    a, b = object_samples(mesh, range(0, 6), ts), object_samples(mesh, range(0, 6), ts)
    assert a.n_samples > 0 and np.array_equal(a.images, b.images)
    fixed = object_samples(mesh, range(0, 6), DEMO_QUICK_CONFIG.trainset)
    assert not (fixed.images.shape == a.images.shape and np.array_equal(fixed.images, a.images))


def test_correlated_noise_keeps_sigma_and_errs_together() -> None:
    flat = np.full((120, 160), 1.0)
    quiet = replace(SensorNoise(), hole_fraction=0.0, edge_dropout=0.0)
    white = apply_sensor_noise(flat, np.random.default_rng(2), quiet) - 1.0
    assert np.array_equal(white + 1.0, apply_sensor_noise(flat, np.random.default_rng(2), quiet))
    corr = apply_sensor_noise(flat, np.random.default_rng(2), replace(quiet, correlation_px=2.0)) - 1.0
    sigma = float(depth_sigma(np.array(1.0)))
    assert white.std() == pytest.approx(sigma, rel=0.05) and corr.std() == pytest.approx(sigma, rel=0.15)

    def lag1(r: np.ndarray) -> float:
        return float(np.corrcoef(r[:, :-1].ravel(), r[:, 1:].ravel())[0, 1])

    assert abs(lag1(white)) < 0.05 and lag1(corr) > 0.85
    on = replace(quiet, correlation_px=1.5)
    assert SensorNoise.from_dict(on.to_dict()) == on and "correlation_px" not in quiet.to_dict()
    with pytest.raises(InvalidParameterError, match="correlation_px"):
        SensorNoise(correlation_px=-1.0)


def test_a_family_stored_before_correlation_draws_the_sensors_it_drew() -> None:
    stored = {k: v for k, v in SensorFamily().to_dict().items() if k != "correlation_px_range"}
    old = SensorFamily.from_dict(stored)
    assert old.correlation_px_range == (0.0, 0.0)
    rng = np.random.default_rng(9)
    drawn = old.sample(rng)
    replay = np.random.default_rng(9)
    width = int(replay.integers(old.edge_width_px_range[0], old.edge_width_px_range[1] + 1))
    uniforms = [replay.uniform(*getattr(old, f"{n}_range")) for n in OLD_RANGED]
    assert drawn.edge_width_px == width and [getattr(drawn, n) for n in OLD_RANGED] == uniforms
    assert len(OLD_RANGED) == 6 and drawn.correlation_px == 0.0
    assert rng.random() == replay.random()  # the stream goes on as before
    assert 0.0 <= SensorFamily().sample(np.random.default_rng(1)).correlation_px <= 3.0
