"""Sensing faults as real sensors have them: a hand-eye calibration error, force/torque noise and bias, and
flying pixels at depth edges. :class:`~progvlm.sim.faults.FaultConfig` holds the knobs; this module computes
what each does, seeded, so a test can check it against the MuJoCo render.

* Hand-eye error (``hand_eye_mm`` / ``hand_eye_deg``): the wrist camera's true mount is the nominal one
  (:data:`~progvlm.sim.camera_model.T_EE_CAM`, what the edge is told) moved by ``T_cam_true`` =
  a translation of exactly ``hand_eye_mm`` along a seeded unit vector and a rotation of exactly
  ``hand_eye_deg`` about a seeded axis, both in the nominal optical frame::

      T_ee_cam_true = T_EE_CAM @ T_cam_true

  The world moves the MuJoCo camera there (the sim renders from the true mount); frames keep reporting
  ``T_EE_CAM``, so the edge never learns the error.
* Wrench bias (``wrench_bias_n`` / ``wrench_bias_nm``): a constant offset of exactly that magnitude, force and
  torque each along its own seeded direction, fixed in the EE frame (an F/T sensor's offset turns with the
  hand), added to ``wrench_ee`` after rotating into the base frame.
* Wrench noise (``wrench_noise_n`` / ``wrench_noise_nm``): white Gaussian noise of that sigma per axis, one
  draw per control tick (the same snapshot twice in one tick reads the same).
* Flying pixels (``flying_pixel_frac``): that fraction of the depth-edge pixels (a 4-neighbour differs by
  more than the depth model's edge jump) read a depth drawn uniformly between the nearest and farthest
  true depth in their 3x3 neighbourhood, as a ToF or stereo sensor mixes fore- and background returns.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
from progvlm.sim.depth_noise import DepthNoiseConfig, depth_edges
from progvlm.sim.transforms import FloatArray, make_T
from scipy.ndimage import maximum_filter, minimum_filter
from scipy.spatial.transform import Rotation

if TYPE_CHECKING:
    from progvlm.sim.faults import FaultConfig


def _unit(rng: np.random.Generator) -> FloatArray:
    v = rng.standard_normal(3)
    out: FloatArray = v / max(float(np.linalg.norm(v)), 1e-12)
    return out


def hand_eye_error(config: FaultConfig, seed: int) -> FloatArray:
    """``T_cam_true``: the true optical frame in the nominal one (identity when both knobs are zero)."""
    rng = np.random.default_rng([seed, 0x4E4E])
    direction, axis = _unit(rng), _unit(rng)
    R = Rotation.from_rotvec(axis * np.deg2rad(config.hand_eye_deg)).as_matrix()
    return make_T(R, direction * config.hand_eye_mm * 1e-3)


def wrench_bias_ee(config: FaultConfig, seed: int) -> FloatArray:
    """The constant (fx, fy, fz, tx, ty, tz) offset in the EE frame (zeros when both knobs are zero)."""
    rng = np.random.default_rng([seed, 0xB1A5])
    return np.concatenate([_unit(rng) * config.wrench_bias_n, _unit(rng) * config.wrench_bias_nm])


class WrenchCorruption:
    """Adds the seeded bias and white noise of ``config`` to the wrench a robot reports."""

    def __init__(self, config: FaultConfig, seed: int) -> None:
        self.seed = seed
        self.bias_ee = wrench_bias_ee(config, seed)
        self.sigma = np.array([config.wrench_noise_n] * 3 + [config.wrench_noise_nm] * 3)
        self.active = bool(self.bias_ee.any() or self.sigma.any())

    def apply(self, wrench_base: FloatArray, R_base_ee: FloatArray, tick: int) -> FloatArray:
        """``wrench_base`` (base frame) plus the bias turned into the base frame and this tick's noise."""
        if not self.active:
            return wrench_base
        noise = np.random.default_rng([self.seed, 0x57E, tick]).standard_normal(6) * self.sigma
        bias = np.concatenate([R_base_ee @ self.bias_ee[:3], R_base_ee @ self.bias_ee[3:]])
        out: FloatArray = wrench_base + bias + noise
        return out


def add_flying_pixels(depth_m: npt.NDArray[np.float32], z_true: npt.NDArray[np.float32], frac: float,
                      model: DepthNoiseConfig, rng: np.random.Generator) -> npt.NDArray[np.float32]:
    """``depth_m`` (the noisy image) with ``frac`` of the depth-edge pixels of ``z_true`` replaced by a depth
    between the local fore- and background (a copy; the input when ``frac`` is 0). A mixed depth beyond the
    sensor's range reads 0 (no return)."""
    if frac == 0.0:
        return depth_m
    edges = depth_edges(z_true, model.edge_jump_m, model.edge_jump_rel)
    fly = edges & (rng.random(z_true.shape) < frac)
    z_near = minimum_filter(z_true, size=3, mode="nearest")
    z_far = maximum_filter(z_true, size=3, mode="nearest")
    t = rng.random(z_true.shape).astype(np.float32)
    mixed = z_near + t * (z_far - z_near)
    mixed = np.where((mixed >= model.min_range_m) & (mixed <= model.max_range_m), mixed, 0.0).astype(np.float32)
    out = depth_m.copy()
    out[fly] = mixed[fly]
    return out
