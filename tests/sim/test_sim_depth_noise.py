"""Measured depth-noise statistics match the configured RealSense-like model."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from progvlm.common.errors import ConfigError
from progvlm.sim.depth_noise import DepthNoiseConfig, apply_depth_noise, depth_edges


def plane(z: float, shape: tuple[int, int] = (240, 320)) -> np.ndarray:
    return np.full(shape, z, dtype=np.float32)


@pytest.mark.parametrize("z", [0.15, 0.3, 0.6])
def test_sigma_grows_with_range_as_configured(z: float) -> None:
    cfg = DepthNoiseConfig()
    noisy = apply_depth_noise(plane(z), cfg, np.random.default_rng(0))
    err = noisy.astype(np.float64) - z
    expected = 1e-3 * (z / 0.3) ** 2
    assert float(cfg.sigma_m(0.3)) == pytest.approx(1e-3)
    assert err.std() == pytest.approx(expected, rel=0.05, abs=3e-5)  # quantisation adds q^2/12
    assert abs(err.mean()) < 5 * expected / np.sqrt(err.size) + 2e-5


def test_values_are_quantised_to_the_depth_unit() -> None:
    cfg = DepthNoiseConfig(quantum_m=1e-4)
    noisy = apply_depth_noise(plane(0.4), cfg, np.random.default_rng(1)).astype(np.float64)
    units = noisy / 1e-4
    np.testing.assert_allclose(units, np.round(units), atol=1e-3)


def test_dropouts_only_at_depth_edges_with_configured_probability() -> None:
    z = plane(0.3)
    z[:, 160:] = 0.5  # a 20 cm step
    cfg = DepthNoiseConfig(edge_dropout_prob=0.5)
    edges = depth_edges(z, cfg.edge_jump_m, cfg.edge_jump_rel)
    assert edges.sum() == 2 * 240 and edges[:, 159:161].all()
    dropped = np.zeros_like(z, dtype=bool)
    for seed in range(20):
        dropped |= False
        noisy = apply_depth_noise(z, cfg, np.random.default_rng(seed))
        assert not (noisy[~edges] == 0).any()
        dropped = noisy == 0
        frac = dropped[edges].mean()
        assert 0.35 < frac < 0.65


def test_switched_off_returns_the_rendered_depth_and_keeps_the_range_cut() -> None:
    z = plane(0.3)
    z[0, 0], z[0, 1] = 0.05, 2.0  # closer than min range, farther than max range
    noisy = apply_depth_noise(z, DepthNoiseConfig(enabled=False), np.random.default_rng(0))
    assert noisy[0, 0] == 0 and noisy[0, 1] == 0
    np.testing.assert_array_equal(noisy[1:], z[1:])


def test_noise_scale_fault_scales_sigma() -> None:
    cfg = DepthNoiseConfig().scaled(3.0)
    err = apply_depth_noise(plane(0.3), cfg, np.random.default_rng(2)).astype(np.float64) - 0.3
    assert err.std() == pytest.approx(3e-3, rel=0.05)


@settings(max_examples=25, deadline=None)
@given(z=st.floats(0.08, 1.4), seed=st.integers(0, 2**16))
def test_noise_is_deterministic_per_seed_and_never_negative(z: float, seed: int) -> None:
    cfg = DepthNoiseConfig()
    a = apply_depth_noise(plane(z, (16, 16)), cfg, np.random.default_rng(seed))
    b = apply_depth_noise(plane(z, (16, 16)), cfg, np.random.default_rng(seed))
    np.testing.assert_array_equal(a, b)
    assert (a >= 0).all() and a.dtype == np.float32


def test_invalid_config_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"^DepthNoiseConfig.edge_dropout_prob must be in \[0, 1\], got 1.5$"):
        DepthNoiseConfig(edge_dropout_prob=1.5)
    with pytest.raises(ConfigError, match=r"^DepthNoiseConfig: min_range_m must be less than max_range_m"):
        DepthNoiseConfig(min_range_m=2.0, max_range_m=1.0)
