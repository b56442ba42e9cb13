"""The cameras' models: the wrist RGB-D camera (D405-like) and its mount on the hand, and a fixed scene
camera whose pose is fixed in the robot base frame, as in cells with a static camera.

``T_EE_CAM`` maps the wrist camera's optical frame (x right, y down, z forward) into the EE
(``tcp``) frame; ``CameraConfig.K`` is the pinhole matrix in pixel-index coordinates;
``FixedCameraConfig.T_base_cam`` is the fixed camera's optical frame in the base frame.
"""

from __future__ import annotations

import numpy as np
from progvlm.common.config import Config
from progvlm.sim.transforms import FloatArray, make_T
from pydantic import Field, model_validator

HAND_TCP_OFFSET_M = 0.1034
"""Franka's flange-to-EE distance; the ``tcp`` site sits this far along the hand's z."""

# Wrist camera mount in the hand (flange) frame: 65 mm behind the gripper axis (on the
# hand's -x side, towards the robot at home), 40 mm down the hand, tilted 20 deg forward
# so the optical axis crosses the gripper axis about 0.18 m out. Image up = hand +x.
CAM_POS_HAND = np.array([-0.065, 0.0, 0.040])
CAM_TILT_RAD = np.deg2rad(20.0)


def R_hand_optical() -> FloatArray:
    """Rotation of the optical frame in the hand frame (z forward, y down in the image)."""
    a = CAM_TILT_RAD
    z_opt = np.array([np.sin(a), 0.0, np.cos(a)])
    y_opt = np.array([-np.cos(a), 0.0, np.sin(a)])
    x_opt = np.cross(y_opt, z_opt)
    return np.column_stack([x_opt, y_opt, z_opt])


T_EE_CAM: FloatArray = make_T(R_hand_optical(), CAM_POS_HAND - np.array([0.0, 0.0, HAND_TCP_OFFSET_M]))
"""Hand-eye transform: wrist camera optical frame -> EE (``tcp``) frame."""

# Optical (x right, y down, z forward) -> MuJoCo camera (x right, y up, looks along -z).
R_OPT_MJCAM = np.diag([1.0, -1.0, -1.0])


class CameraConfig(Config):
    """Wrist camera settings. D405-like: 58 deg vertical field of view at any resolution."""

    width: int = Field(640, ge=1, le=8192)
    height: int = Field(480, ge=1, le=8192)
    fovy_deg: float = Field(58.0, ge=10.0, le=120.0)
    rate_hz: float = Field(30.0, gt=0.0, le=1000.0)
    min_range_m: float = Field(0.07, ge=0.0, le=10.0)
    max_range_m: float = Field(1.5, gt=0.0, le=20.0)

    @model_validator(mode="after")
    def _ordered(self) -> CameraConfig:
        if not self.min_range_m < self.max_range_m:
            raise ValueError(f"min_range_m must be less than max_range_m, got {self.min_range_m} and {self.max_range_m}")
        return self

    @property
    def K(self) -> FloatArray:
        """Pinhole intrinsics in pixel-index coordinates (pixel (0, 0) centre is at 0, 0)."""
        f = 0.5 * self.height / np.tan(np.deg2rad(self.fovy_deg) / 2.0)
        return np.array([[f, 0.0, (self.width - 1) / 2.0], [0.0, f, (self.height - 1) / 2.0], [0.0, 0.0, 1.0]])


Vec3 = tuple[float, float, float]


class FixedCameraConfig(CameraConfig):
    """A camera fixed in the base frame, at ``eye_base_m`` looking at ``target_base_m`` (image up towards
    base +z). The default stands 0.53 m in front of the workspace, 0.4 m up, looking back at the robot
    49 deg down, so the table and parts are inside the range the edge finds a support plane at."""

    eye_base_m: Vec3 = (0.80, 0.0, 0.40)
    target_base_m: Vec3 = (0.45, 0.0, 0.0)

    @model_validator(mode="after")
    def _looks_somewhere(self) -> FixedCameraConfig:
        view = np.subtract(self.target_base_m, self.eye_base_m)
        if np.linalg.norm(view) < 0.05:
            raise ValueError(f"target_base_m must be at least 0.05 m from eye_base_m, got {self.target_base_m} "
                             f"and {self.eye_base_m}")
        if np.linalg.norm(np.cross(view / np.linalg.norm(view), [0.0, 0.0, 1.0])) < 1e-3:
            raise ValueError(f"the fixed camera must not look straight up or down (image up is base +z), got "
                             f"eye_base_m={self.eye_base_m} and target_base_m={self.target_base_m}")
        return self

    @property
    def T_base_cam(self) -> FloatArray:
        """Optical frame (x right, y down, z forward) in the base frame."""
        eye = np.asarray(self.eye_base_m, dtype=float)
        z = np.asarray(self.target_base_m, dtype=float) - eye
        z /= np.linalg.norm(z)
        x = np.cross(z, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        return make_T(np.column_stack([x, np.cross(z, x), z]), eye)
