"""The hardware the edge talks to, behind two small interfaces.

``sim/`` and the real backends (RealSense, franky) implement these; the edge's
perception and control code sees nothing else, so it cannot tell the simulator
from a robot.

Frames are spelled in names: ``T_base_ee`` maps end-effector coordinates to the
robot base, ``T_ee_cam`` maps camera (optical, z forward) coordinates to the
end-effector frame. So a pixel ``(u, v)`` with depth ``d`` lands at
``p_base = T_base_ee @ T_ee_cam @ [d * K^-1 [u v 1]^T; 1]``.

A camera fixed in the base frame (a scene camera in the cell) keeps that one formula: its frame
carries its calibrated ``T_base_cam`` and the ``T_base_ee`` sampled with it, and ``T_ee_cam`` is
``inv(T_base_ee) @ T_base_cam`` for that instant (:func:`fixed_camera_pose`).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from types import TracebackType
from typing import Self

import numpy as np
import numpy.typing as npt
from progvlm.common.registry import Registry

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class RGBDFrame:
    """One aligned colour + depth capture.

    ``rgb`` is (H, W, 3) uint8; ``depth_m`` is (H, W) float32 metres with 0 where
    the sensor has no return; ``mask`` is (H, W) int32 instance ids (0 = none) or
    None when the camera has no segmenter. Ids are class-agnostic: they say which
    pixels belong together, never what they are.
    ``T_base_ee`` is the end-effector pose at ``stamp_ns`` when the robot state was
    sampled with the frame, else None. ``T_base_cam`` is set only by a camera fixed in
    the base frame: its pose there; ``T_ee_cam`` is then derived from it and ``T_base_ee``.
    """

    rgb: npt.NDArray[np.uint8]
    depth_m: npt.NDArray[np.float32]
    K: FloatArray
    T_ee_cam: FloatArray
    stamp_ns: int
    seq: int
    mask: npt.NDArray[np.int32] | None = None
    T_base_ee: FloatArray | None = None
    T_base_cam: FloatArray | None = None

    @property
    def fixed(self) -> bool:
        """The camera is fixed in the base frame (not on the wrist)."""
        return self.T_base_cam is not None

    @property
    def height(self) -> int:
        return int(self.depth_m.shape[0])

    @property
    def width(self) -> int:
        return int(self.depth_m.shape[1])


def fixed_camera_pose(T_base_cam: FloatArray, T_base_ee: FloatArray) -> FloatArray:
    """``T_ee_cam`` of a camera fixed at ``T_base_cam`` while the end effector is at ``T_base_ee``
    (so ``T_base_ee @ T_ee_cam == T_base_cam``)."""
    R, p = T_base_ee[:3, :3], T_base_ee[:3, 3]
    T_ee_base = np.eye(4)
    T_ee_base[:3, :3], T_ee_base[:3, 3] = R.T, -R.T @ p
    out: FloatArray = T_ee_base @ T_base_cam
    return out


class _Device(abc.ABC):
    """``connect`` on entering a ``with`` block, ``disconnect`` on leaving it."""

    @abc.abstractmethod
    def connect(self) -> None: ...

    @abc.abstractmethod
    def disconnect(self) -> None: ...

    def __enter__(self) -> Self:
        self.connect()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.disconnect()


class Camera(_Device):
    """An RGB-D camera. Contract: ``read_latest(a).stamp_ns >= now_ns() - a * 1e6``,
    or :class:`~progvlm.common.errors.StaleFrameError` is raised."""

    name: str = "camera"

    @abc.abstractmethod
    def read_latest(self, max_age_ms: float) -> RGBDFrame:
        """Return the newest frame; raise ``StaleFrameError`` if it is older than ``max_age_ms``."""

    def now_ns(self) -> int:
        """The clock frames are stamped with (sim time for the simulator)."""
        import time

        return time.monotonic_ns()

    def connect(self) -> None:  # noqa: B027 - optional hook
        """Open the device. Default: nothing to open."""

    def disconnect(self) -> None:  # noqa: B027 - optional hook
        """Close the device. Default: nothing to close."""



@dataclass(frozen=True)
class GripperState:
    width_m: float
    """Current opening between the fingers."""
    force_n: float = 0.0
    """Measured grasp force (0 when open)."""
    is_grasped: bool = False
    """True when the last grasp closed on an object within its tolerance."""


@dataclass(frozen=True)
class RobotState:
    """A consistent snapshot of the arm. ``wrench_ee`` is (fx, fy, fz, tx, ty, tz) in
    N and N·m, expressed in the base frame at the end-effector, positive when the
    environment pushes on the tool."""

    q: FloatArray
    dq: FloatArray
    T_base_ee: FloatArray
    wrench_ee: FloatArray
    gripper: GripperState
    stamp_ns: int
    moving: bool = False
    extras: dict[str, float] = field(default_factory=dict)


def joint_limit_violation(q: npt.ArrayLike, lower: FloatArray, upper: FloatArray) -> str | None:
    """Why ``q`` (..., 7) is not a valid joint target -- the first joint past its limit, with the excess
    spelled out (a rounded value would hide a target just past the limit) -- or None if it is one."""
    qa = np.asarray(q, dtype=float)
    nan = np.argwhere(~np.isfinite(qa))
    if len(nan):
        return f"joint {int(nan[0][-1]) + 1} target {float(qa[tuple(nan[0])])} is not finite"
    bad = np.argwhere((qa < lower) | (qa > upper))
    if not len(bad):
        return None
    j = int(bad[0][-1])
    v = float(qa[tuple(bad[0])])
    side, limit = ("above the upper", float(upper[j])) if v > upper[j] else ("below the lower", float(lower[j]))
    return (f"joint {j + 1} target {v!r} rad is {abs(v - limit):.3g} rad {side} limit {limit!r} "
            f"(range [{float(lower[j])!r}, {float(upper[j])!r}])")


class Robot(_Device):
    """A 7-DoF arm with a parallel gripper, at the level a Franka driver takes.

    Contract: after ``move_joints(q)`` returns, ``state().q`` is within the
    backend's tracking tolerance of ``q``; a ``q`` outside ``joint_limits()``
    raises :class:`~progvlm.common.errors.JointLimitError` before anything moves.
    """

    name: str = "robot"
    time_in_commands_only: bool = False
    """True for a simulated robot whose clock advances only inside commands (never while idle):
    the edge can then run in lockstep with it (see :mod:`progvlm.edge.node`). A real robot's
    clock is the wall clock: False."""

    @abc.abstractmethod
    def state(self) -> RobotState:
        """The newest state."""

    @abc.abstractmethod
    def joint_limits(self) -> tuple[FloatArray, FloatArray]:
        """Lower and upper joint position limits in rad, each shape (7,)."""

    @abc.abstractmethod
    def follow_joint_trajectory(self, times_s: FloatArray, q: FloatArray) -> None:
        """Track ``q[k]`` (shape (N, 7)) at ``times_s[k]`` seconds from now, then stop."""

    @abc.abstractmethod
    def servo_joints(self, q: FloatArray) -> RobotState:
        """Command one control-period joint target and return the state after it.

        This is the primitive for force-guarded fine motion: the caller reads the
        wrench each cycle and decides the next target.
        """

    @abc.abstractmethod
    def gripper_move(self, width_m: float, speed_mps: float = 0.05) -> None:
        """Open or close the fingers to ``width_m``."""

    @abc.abstractmethod
    def gripper_grasp(self, width_m: float, force_n: float, epsilon_m: float = 0.005) -> bool:
        """Close on an object of nominal ``width_m`` with ``force_n``; True if it holds."""

    def control_period_s(self) -> float:
        """The period of ``servo_joints``."""
        return 0.001

    def stop(self) -> None:  # noqa: B027 - optional hook
        """Stop any motion as soon as possible (within one control cycle)."""



CAMERAS: Registry[Camera] = Registry("camera", Camera, "progvlm.cameras")
ROBOTS: Registry[Robot] = Registry("robot", Robot, "progvlm.robots")

# Lazy targets: nothing below is imported until a backend is asked for by name.
# The simulator registers "sim" through the progvlm.cameras / progvlm.robots
# entry points in pyproject.toml, so this package never names it.
ROBOTS.register("franky", "progvlm.edge.devices.franky_robot:FrankyRobot")
CAMERAS.register("realsense", "progvlm.edge.devices.realsense_camera:RealSenseCamera")
