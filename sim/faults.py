"""Fault injection knobs for the simulator. Every fault is off by default.

``FaultConfig`` is handed to :class:`~progvlm.sim.world.World`; the devices apply it:

* ``slip_mm`` / ``slip_tilt_deg`` / ``slip_yaw_deg``: in-hand slip, applied once after
  grasp assist attaches an object, when it has been lifted 10 mm (under load, not into the
  table). The held pose is the pose at grasp time moved by
  ``slip_mm`` along the EE +z axis (out of the fingers), rotated ``slip_tilt_deg``
  about the EE y axis (the finger-travel axis, the axis a pinched object pivots about)
  and ``slip_yaw_deg`` about EE z. The edge is never told.
* ``nudge_mm``: the receptacle / slot fixture under a held object is shifted once by
  this much, horizontally in a seeded direction over ``nudge_duration_s``, when the held
  object first comes within ``nudge_trigger_m`` of it (the fine phase).
* ``drop_frame_prob``: each wrist-camera frame tick is lost with this probability, so
  ``read_latest`` keeps serving the previous frame (and may raise ``StaleFrameError``).
* ``depth_noise_scale``: multiplies the depth-noise sigma (1.0 = the nominal D405 model).
* ``depth_hole_frac`` / ``depth_nan_frac``: that fraction of each depth image, in seeded blobs of
  about ``depth_blob_px`` pixels a side, reads 0 (no return, as a RealSense reports a hole) or NaN
  (as some drivers do).
* ``freeze_at_s`` / ``freeze_s``: the camera delivers no new frame from ``freeze_at_s`` of sim time
  for ``freeze_s`` seconds (a stalled USB stream: ``read_latest`` keeps the last frame, then raises
  ``StaleFrameError`` once it is too old).
* ``pose_noise_mm`` / ``pose_noise_deg``: the ``T_base_ee`` sampled with each frame is off by a seeded
  random translation and rotation of these standard deviations (encoder jitter, new each frame).
* ``hand_eye_mm`` / ``hand_eye_deg``: the wrist camera's true mount is off the extrinsic the edge is told by
  this translation and rotation, in seeded directions; the sim renders from the true mount.
* ``wrench_bias_n`` / ``wrench_bias_nm``: a constant, seeded offset of this magnitude on the force and the
  torque the robot reports (fixed in the EE frame); ``wrench_noise_n`` / ``wrench_noise_nm``: white noise of
  this sigma per axis on them.
* ``flying_pixel_frac``: this fraction of the depth-edge pixels read a depth between fore- and background.

:mod:`progvlm.sim.sensor_faults` says exactly what the last three groups do.

``progvlm sim --fault NAME=VALUE`` sets any of these (repeatable); a bad value names the field and its range.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from progvlm.common.config import Config
from progvlm.sim.transforms import FloatArray, make_T, rot_y, rot_z
from pydantic import Field


class FaultConfig(Config):
    slip_mm: float = Field(0.0, ge=-20.0, le=20.0)
    slip_tilt_deg: float = Field(0.0, ge=-30.0, le=30.0)
    slip_yaw_deg: float = Field(0.0, ge=-45.0, le=45.0)
    nudge_mm: float = Field(0.0, ge=-50.0, le=50.0)
    nudge_trigger_m: float = Field(0.03, gt=0.0, le=1.0)
    nudge_duration_s: float = Field(0.05, gt=0.0, le=10.0)
    drop_frame_prob: float = Field(0.0, ge=0.0, lt=1.0)
    depth_noise_scale: float = Field(1.0, ge=0.0, le=100.0)
    depth_hole_frac: float = Field(0.0, ge=0.0, le=1.0)
    depth_nan_frac: float = Field(0.0, ge=0.0, le=1.0)
    depth_blob_px: int = Field(16, ge=1, le=512)
    freeze_at_s: float = Field(0.0, ge=0.0)
    freeze_s: float = Field(0.0, ge=0.0, le=3600.0)
    pose_noise_mm: float = Field(0.0, ge=0.0, le=100.0)
    pose_noise_deg: float = Field(0.0, ge=0.0, le=45.0)
    hand_eye_mm: float = Field(0.0, ge=0.0, le=50.0)
    hand_eye_deg: float = Field(0.0, ge=0.0, le=20.0)
    wrench_noise_n: float = Field(0.0, ge=0.0, le=50.0)
    wrench_noise_nm: float = Field(0.0, ge=0.0, le=5.0)
    wrench_bias_n: float = Field(0.0, ge=0.0, le=50.0)
    wrench_bias_nm: float = Field(0.0, ge=0.0, le=5.0)
    flying_pixel_frac: float = Field(0.0, ge=0.0, le=1.0)

    @property
    def any_active(self) -> bool:
        return self != FaultConfig()

    def T_slip(self) -> FloatArray:
        """The slip as a transform in the EE frame: held pose ``T_ee_obj`` becomes ``T_slip @ T_ee_obj``."""
        R = rot_y(np.deg2rad(self.slip_tilt_deg)) @ rot_z(np.deg2rad(self.slip_yaw_deg))
        return make_T(R, [0.0, 0.0, self.slip_mm * 1e-3])
    def frozen(self, time_s: float) -> bool:
        """The camera delivers no new frame at ``time_s`` of sim time."""
        return self.freeze_s > 0.0 and self.freeze_at_s <= time_s < self.freeze_at_s + self.freeze_s


def corrupt_depth(depth_m: npt.NDArray[np.float32], config: FaultConfig,
                  rng: np.random.Generator) -> npt.NDArray[np.float32]:
    """``depth_m`` with the hole and NaN blobs of ``config`` (a copy; the input when both are off)."""
    if config.depth_hole_frac == 0.0 and config.depth_nan_frac == 0.0:
        return depth_m
    h, w = depth_m.shape
    b = config.depth_blob_px
    # One uniform draw per blob cell, upsampled: a cell below the hole fraction is a hole, the next
    # band of the draw is NaN, so the two never overlap and each covers its fraction on average.
    u = rng.random((-(-h // b), -(-w // b))).repeat(b, axis=0).repeat(b, axis=1)[:h, :w]
    out = depth_m.copy()
    out[u < config.depth_hole_frac] = 0.0
    out[(u >= config.depth_hole_frac) & (u < config.depth_hole_frac + config.depth_nan_frac)] = np.nan
    return out


def perturb_pose(T_base_ee: FloatArray, config: FaultConfig, rng: np.random.Generator) -> FloatArray:
    """``T_base_ee`` off by a random translation (``pose_noise_mm`` sigma per axis) and a rotation about a
    random axis (``pose_noise_deg`` sigma), applied in the EE frame; the input when both are zero."""
    if config.pose_noise_mm == 0.0 and config.pose_noise_deg == 0.0:
        return T_base_ee
    axis = rng.standard_normal(3)
    axis /= max(float(np.linalg.norm(axis)), 1e-12)
    angle = np.deg2rad(config.pose_noise_deg) * rng.standard_normal()
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    R = np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)  # Rodrigues
    result: FloatArray = T_base_ee @ make_T(R, rng.standard_normal(3) * config.pose_noise_mm * 1e-3)
    return result


def nudge_direction(seed: int) -> FloatArray:
    """The seeded horizontal unit vector a fixture nudge moves along."""
    a = np.random.default_rng([seed, 0x6E75]).uniform(-np.pi, np.pi)
    return np.array([np.cos(a), np.sin(a), 0.0])


class FixtureNudge:
    """Runs the ``nudge_mm`` fault: moves one mocap fixture once, smoothly, when triggered.

    The robot calls ``maybe_trigger`` with the held object's distance to its goal pose and
    ``advance`` every control period.
    """

    def __init__(self, config: FaultConfig, seed: int) -> None:
        self.config = config
        self.direction = nudge_direction(seed)
        self.start_s: float | None = None
        self.mocap_id = -1
        self.p0: FloatArray = np.zeros(3)

    @property
    def triggered(self) -> bool:
        return self.start_s is not None

    def maybe_trigger(self, time_s: float, mocap_pos: FloatArray, mocap_id: int, distance_m: float) -> None:
        """Start the nudge of fixture ``mocap_id`` if the held object is within the trigger distance."""
        if self.config.nudge_mm == 0.0 or self.start_s is not None or distance_m > self.config.nudge_trigger_m:
            return
        self.start_s, self.mocap_id, self.p0 = time_s, mocap_id, mocap_pos[mocap_id].copy()

    def advance(self, time_s: float, mocap_pos: FloatArray) -> None:
        """Write the nudged fixture position into ``mocap_pos`` (nmocap, 3)."""
        if self.start_s is None:
            return
        s = min(1.0, (time_s - self.start_s) / self.config.nudge_duration_s)
        s = s * s * (3.0 - 2.0 * s)  # smoothstep
        mocap_pos[self.mocap_id] = self.p0 + self.direction * (self.config.nudge_mm * 1e-3 * s)
