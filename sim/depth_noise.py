"""RealSense-like depth noise: range-dependent Gaussian, quantisation, edge dropouts.

Model (per pixel, depth ``z`` along the optical axis, metres)::

    sigma(z) = scale * sigma_ref_m * (z / ref_range_m) ** exponent   # stereo: sigma ~ z^2
    z_noisy  = round((z + N(0, sigma(z)^2)) / quantum_m) * quantum_m
    z_noisy  = 0   where z is outside [min_range_m, max_range_m] (no return)
    z_noisy  = 0   with probability edge_dropout_prob where a 4-neighbour differs
                   by more than max(edge_jump_m, edge_jump_rel * z) (a depth edge)

Defaults follow a D405 at 640x480: about 1 mm sigma at 0.3 m, 0.1 mm depth unit.
``DepthNoiseConfig(enabled=False)`` returns the rendered depth unchanged apart
from the range cut, which is a property of the sensor, not noise.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from progvlm.common.config import Config
from pydantic import Field, model_validator

DepthImage = npt.NDArray[np.float32]


class DepthNoiseConfig(Config):
    enabled: bool = True
    sigma_ref_m: float = Field(0.001, ge=0.0, le=0.1)
    ref_range_m: float = Field(0.3, gt=0.0, le=10.0)
    exponent: float = Field(2.0, ge=0.0, le=4.0)
    quantum_m: float = Field(0.0001, ge=0.0, le=0.01)
    edge_jump_m: float = Field(0.01, ge=0.0, le=1.0)
    edge_jump_rel: float = Field(0.03, ge=0.0, le=1.0)
    edge_dropout_prob: float = Field(0.5, ge=0.0, le=1.0)
    min_range_m: float = Field(0.07, ge=0.0, le=10.0)
    max_range_m: float = Field(1.5, gt=0.0, le=20.0)
    scale: float = Field(1.0, ge=0.0, le=100.0)
    """Multiplies sigma; the ``depth_noise_scale`` fault sets it."""

    @model_validator(mode="after")
    def _ordered(self) -> DepthNoiseConfig:
        if not self.min_range_m < self.max_range_m:
            raise ValueError(f"min_range_m must be less than max_range_m, got {self.min_range_m} and {self.max_range_m}")
        return self

    def scaled(self, factor: float) -> DepthNoiseConfig:
        return self.model_copy(update={"scale": self.scale * factor})

    def sigma_m(self, z_m: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Noise standard deviation at range ``z_m``."""
        z = np.asarray(z_m, dtype=np.float64)
        return self.scale * self.sigma_ref_m * (z / self.ref_range_m) ** self.exponent


def depth_edges(z: DepthImage, jump_m: float, jump_rel: float) -> npt.NDArray[np.bool_]:
    """Pixels whose depth differs from a 4-neighbour by more than ``max(jump_m, jump_rel * z)``."""
    z64 = z.astype(np.float64)
    diff = np.zeros_like(z64)
    dv = np.abs(np.diff(z64, axis=0))
    dh = np.abs(np.diff(z64, axis=1))
    diff[1:, :] = np.maximum(diff[1:, :], dv)
    diff[:-1, :] = np.maximum(diff[:-1, :], dv)
    diff[:, 1:] = np.maximum(diff[:, 1:], dh)
    diff[:, :-1] = np.maximum(diff[:, :-1], dh)
    return diff > np.maximum(jump_m, jump_rel * z64)


def apply_depth_noise(z_true: DepthImage, config: DepthNoiseConfig, rng: np.random.Generator) -> DepthImage:
    """Noisy depth (float32 metres, 0 = no return) from the ideal rendered depth."""
    z = z_true.astype(np.float64)
    valid = (z >= config.min_range_m) & (z <= config.max_range_m)
    if config.enabled:
        edges = depth_edges(z_true, config.edge_jump_m, config.edge_jump_rel)
        z = z + rng.standard_normal(z.shape) * config.sigma_m(z)
        if config.quantum_m > 0:
            z = np.round(z / config.quantum_m) * config.quantum_m
        valid &= ~(edges & (rng.random(z.shape) < config.edge_dropout_prob))
    return np.where(valid, z, 0.0).astype(np.float32)
