"""Input checks: a frame either passes or raises a typed :class:`BadFrameError`.

A frame that fails never reaches the spatial network, so a NaN depth map, an
empty mask or a frame older than the last one cannot become garbage in the
scene graph. The pipeline counts each failure by class and, by default, skips
the frame (``FrameConfig.on_bad_frame``).

A wrist camera also sees the robot's own gripper in every frame, unlabelled like the table:
:func:`in_hand_box` marks the points inside the hand's box in the tool frame, so that no fit
of the scene (the support plane) takes the fingers for part of it.
"""

from __future__ import annotations

from typing import cast

import numpy as np
import numpy.typing as npt
from progvlm.common.errors import EmptyMaskError, FrameShapeError, InvalidDepthError, OutOfOrderFrameError
from progvlm.edge.interfaces import RGBDFrame, RobotState
from progvlm.edge.spatial.config import FrameConfig
from progvlm.edge.spatial.projection import transform_points

FloatArray = npt.NDArray[np.float64]
HAND_BOX_CENTER_EE = np.array([0.0, 0.0, -0.05])
HAND_BOX_HALF_M = np.array([0.04, 0.07, 0.07])
"""Region of the gripper (hand and fingers) in the tool frame: its centre and half-extents."""


def _finite_matrix(name: str, value: object, shape: tuple[int, int]) -> None:
    arr = np.asarray(value)
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        raise FrameShapeError(f"{name} must be a finite {shape[0]}x{shape[1]} matrix, got shape {arr.shape}")


def check_frame(frame: RGBDFrame, state: RobotState, config: FrameConfig, last_seq: int, last_stamp_ns: int) -> None:
    """Raise the matching :class:`BadFrameError` subclass if the frame cannot be used."""
    depth = np.asarray(frame.depth_m)
    if depth.ndim != 2 or depth.size == 0:
        raise FrameShapeError(f"depth_m must be a non-empty (H, W) array, got shape {depth.shape}")
    h, w = depth.shape
    if np.asarray(frame.rgb).shape != (h, w, 3):
        raise FrameShapeError(f"rgb must be ({h}, {w}, 3) to match depth, got {np.asarray(frame.rgb).shape}")
    if frame.mask is not None and np.asarray(frame.mask).shape != (h, w):
        raise FrameShapeError(f"mask must be ({h}, {w}) to match depth, got {np.asarray(frame.mask).shape}")
    _finite_matrix("K", frame.K, (3, 3))
    if frame.K[0, 0] <= 0 or frame.K[1, 1] <= 0:
        raise FrameShapeError(f"K must have positive focal lengths, got fx={frame.K[0, 0]}, fy={frame.K[1, 1]}")
    _finite_matrix("T_ee_cam", frame.T_ee_cam, (4, 4))
    _finite_matrix("T_base_ee", frame.T_base_ee if frame.T_base_ee is not None else state.T_base_ee, (4, 4))
    if frame.seq <= last_seq or frame.stamp_ns <= last_stamp_ns:
        raise OutOfOrderFrameError(
            f"frame seq {frame.seq} / stamp {frame.stamp_ns} ns is not newer than the last used "
            f"(seq {last_seq}, stamp {last_stamp_ns} ns)"
        )
    if frame.T_base_ee is None:
        skew_ms = abs(frame.stamp_ns - state.stamp_ns) * 1e-6
        if skew_ms > config.max_state_skew_ms:
            raise OutOfOrderFrameError(
                f"frame and robot state are {skew_ms:.1f} ms apart; max_state_skew_ms is {config.max_state_skew_ms}"
            )
    sparse = depth[::4, ::4]  # the fraction is estimated on a 1/16 sample: do not test every pixel
    # Both bounds are finite (the config says so), so NaN and ±inf fail one comparison: no isfinite pass.
    valid = (sparse > config.min_depth_m) & (sparse < config.max_depth_m)
    fraction = np.count_nonzero(valid) / valid.size  # valid.mean()'s value, without a float pass
    if fraction < config.min_valid_fraction:
        raise InvalidDepthError(
            f"only {fraction:.1%} of the depth is finite and within [{config.min_depth_m}, {config.max_depth_m}] m; "
            f"min_valid_fraction is {config.min_valid_fraction:.0%}"
        )
    if frame.mask is not None:
        mask = np.asarray(frame.mask)
        # The 1/16 grid is a subset of the 1/4 one, so an instance on it settles the question.
        if not np.any(mask[::4, ::4] > 0) and not np.any(mask[::2, ::2] > 0):
            raise EmptyMaskError("the instance mask holds no instance (all zeros)")


def in_hand_box(p_base: FloatArray, T_base_ee: FloatArray) -> npt.NDArray[np.bool_]:
    """Which of the points ``p_base`` (N, 3) lie inside the gripper's box (:data:`HAND_BOX_HALF_M`
    about :data:`HAND_BOX_CENTER_EE`, tool frame) with the end-effector at ``T_base_ee``."""
    p_ee = transform_points(cast(FloatArray, np.linalg.inv(T_base_ee)), p_base)
    out: npt.NDArray[np.bool_] = np.all(np.abs(p_ee - HAND_BOX_CENTER_EE) <= HAND_BOX_HALF_M, axis=1)
    return out
