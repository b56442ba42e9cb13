"""``FrankyRobot``: the :class:`~progvlm.edge.interfaces.Robot` interface on a real Franka (FR3) via franky.

franky-control (``pip install franky-control``, imported only when this backend is
used) drives the arm over libfranka's FCI at 1 kHz in its own real-time thread; this
class hands it whole motions:

* ``follow_joint_trajectory``: the trajectory as franky joint waypoints (position and
  velocity every ``waypoint_dt_s``), which franky re-times with its own Ruckig within
  the robot's limits; ``stop()`` ends it from another thread;
* ``servo_joints``: an asynchronous franky joint motion to the target, replaced each
  call (franky cannot take 1 kHz set-points from Python; see the executor's
  ``streaming`` option, which is off for this backend);
* ``gripper_move`` / ``gripper_grasp``: franky's gripper (``epsilon`` both ways);
* ``state()``: measured ``q``, ``dq``, ``O_T_EE`` (the EE frame set in Desk, by default
  the Franka Hand TCP, 0.1034 m) and ``O_F_ext_hat_K`` (libfranka's estimated external
  wrench on the stiffness frame, base-frame coordinates) as ``wrench_ee``.

Use ``FrankyRobot("172.16.0.2")`` (the robot's FCI address) in ``with``; for franky-sim or
a kernel without PREEMPT_RT pass ``realtime=False``.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
from progvlm.common.errors import ConfigError, DeviceError, JointLimitError, NotConnectedError
from progvlm.edge.control.kinematics import Fr3Kinematics
from progvlm.edge.interfaces import FloatArray, GripperState, Robot, RobotState, joint_limit_violation

_KIN_LIMITS = Fr3Kinematics()
Q_LOWER, Q_UPPER = _KIN_LIMITS.q_lower.copy(), _KIN_LIMITS.q_upper.copy()
MAX_WIDTH_M = 0.08
_V_MAX = _KIN_LIMITS.v_max.copy()


def _flag(value: object) -> bool:
    if isinstance(value, str):
        return value.strip().lower() in ("1", "true", "yes", "on")
    return bool(value)


class FrankyRobot(Robot):
    name = "franky"
    supports_streaming = False
    """franky takes whole motions; the executor hands it trajectories, not 1 kHz set-points."""

    def __init__(self, host: str = "172.16.0.2", *, dynamics_factor: float = 0.2, realtime: bool = True,
                 waypoint_dt_s: float = 0.1, torque_threshold_nm: float = 20.0, force_threshold_n: float = 30.0,
                 gripper: bool = True) -> None:
        # Values may arrive as strings from ``progvlm edge --robot-arg K=V``.
        dynamics_factor, waypoint_dt_s = float(dynamics_factor), float(waypoint_dt_s)
        realtime, gripper = _flag(realtime), _flag(gripper)
        if not 0.0 < dynamics_factor <= 1.0:
            raise ConfigError(f"dynamics_factor must be in (0, 1], got {dynamics_factor}")
        if not 0.001 <= waypoint_dt_s <= 1.0:
            raise ConfigError(f"waypoint_dt_s must be in [0.001, 1.0] s, got {waypoint_dt_s}")
        self.host = host
        self.dynamics_factor = dynamics_factor
        self.realtime = realtime
        self.waypoint_dt_s = waypoint_dt_s
        self.thresholds = (float(torque_threshold_nm), float(force_threshold_n))
        self.use_gripper = gripper
        self._robot: Any = None
        self._gripper: Any = None
        self._grasp_force = 0.0
        self._lock = threading.Lock()

    # --- lifecycle ---------------------------------------------------------------------
    def connect(self) -> None:
        import franky  # lazy: only this backend needs franky and libfranka

        try:
            rt = franky.RealtimeConfig.Enforce if self.realtime else franky.RealtimeConfig.Ignore
            self._robot = franky.Robot(self.host, realtime_config=rt)
            # Global factor 1: each motion passes its own (trajectories need their planned speed).
            self._robot.relative_dynamics_factor = 1.0
            self._robot.set_collision_behavior(*self.thresholds)
            self._gripper = franky.Gripper(self.host) if self.use_gripper else None
        except Exception as exc:  # franky raises its own exception types
            self._robot = self._gripper = None
            raise DeviceError(f"cannot connect to the Franka at {self.host}: {type(exc).__name__}: {exc}") from exc
        self._franky = franky

    def disconnect(self) -> None:
        if self._robot is not None:
            try:
                self._robot.stop()
                self._robot.join_motion(timeout=2.0)
            except Exception:  # noqa: BLE001 - closing anyway
                pass
        self._robot = self._gripper = None

    def _r(self) -> Any:
        if self._robot is None:
            raise NotConnectedError("FrankyRobot is not connected; call connect() or use 'with robot:'")
        return self._robot

    def joint_limits(self) -> tuple[FloatArray, FloatArray]:
        return Q_LOWER.copy(), Q_UPPER.copy()

    def control_period_s(self) -> float:
        return 0.001

    # --- state -----------------------------------------------------------------------------
    def state(self) -> RobotState:
        s = self._r().state
        g = self._gripper_state()
        return RobotState(
            q=np.array(s.q, dtype=float), dq=np.array(s.dq, dtype=float),
            T_base_ee=np.array(s.O_T_EE.matrix, dtype=float), wrench_ee=np.array(s.O_F_ext_hat_K, dtype=float),
            gripper=g, stamp_ns=time.monotonic_ns(), moving=bool(np.abs(np.array(s.dq)).max() > 1e-3),
        )

    def _gripper_state(self) -> GripperState:
        if self._gripper is None:
            return GripperState(width_m=0.0)
        gs = self._gripper.state
        grasped = bool(gs.is_grasped)
        return GripperState(width_m=float(gs.width), force_n=self._grasp_force if grasped else 0.0, is_grasped=grasped)

    # --- arm -----------------------------------------------------------------------------
    def _check(self, q: Any) -> FloatArray:
        qa = np.asarray(q, dtype=float)
        if qa.shape[-1:] != (7,) or not np.all(np.isfinite(qa)):
            raise JointLimitError(f"joint targets must be finite with last dimension 7, got shape {qa.shape}")
        why = joint_limit_violation(qa, Q_LOWER, Q_UPPER)
        if why is not None:
            raise JointLimitError(why)
        return qa

    def follow_joint_trajectory(self, times_s: FloatArray, q: FloatArray) -> None:
        f = self._franky
        t = np.asarray(times_s, dtype=float).reshape(-1)
        qs = self._check(q)
        if qs.ndim != 2 or qs.shape[0] != t.shape[0] or t.shape[0] == 0:
            raise ConfigError(f"need times_s (N,) and q (N, 7), got {t.shape} and {qs.shape}")
        dq = np.gradient(qs, t, axis=0) if len(t) > 2 else np.zeros_like(qs)
        picks = sorted(set(np.searchsorted(t, np.arange(t[0], t[-1], self.waypoint_dt_s)[1:]).tolist()) - {0})
        waypoints = [f.JointWaypoint(f.JointState(qs[k], dq[k])) for k in picks if k < len(t) - 1]
        waypoints.append(f.JointWaypoint(f.JointState(qs[-1])))
        # franky re-times between waypoints; give it just enough of the FR3 limits for the planned speeds.
        peak = float(np.max(np.abs(dq) / _V_MAX)) if len(dq) else 0.0
        factor = float(np.clip(max(peak * 1.3, self.dynamics_factor), 0.01, 1.0))
        try:
            self._r().move(f.JointWaypointMotion(waypoints, relative_dynamics_factor=factor))
        except Exception as exc:
            self._recover()
            raise DeviceError(f"franky joint motion failed: {type(exc).__name__}: {exc}") from exc

    def servo_joints(self, q: FloatArray) -> RobotState:
        f = self._franky
        try:
            self._r().move(f.JointMotion(self._check(q).tolist(), relative_dynamics_factor=self.dynamics_factor),
                           asynchronous=True)
        except Exception as exc:
            self._recover()
            raise DeviceError(f"franky servo target failed: {type(exc).__name__}: {exc}") from exc
        time.sleep(self.control_period_s())
        return self.state()

    def move_cartesian_relative(self, d_base: FloatArray) -> None:
        """Straight TCP offset ``d_base`` (base frame) with franky's own Cartesian motion generator."""
        f = self._franky
        T = np.array(self._r().state.O_T_EE.matrix)
        T[:3, 3] += np.asarray(d_base, dtype=float)
        try:
            self._r().move(f.CartesianMotion(f.Affine(T), relative_dynamics_factor=self.dynamics_factor))
        except Exception as exc:
            self._recover()
            raise DeviceError(f"franky Cartesian motion failed: {type(exc).__name__}: {exc}") from exc

    def stop(self) -> None:
        if self._robot is not None:
            self._robot.stop()

    def _recover(self) -> None:
        try:
            if self._robot is not None and self._robot.has_errors:
                self._robot.recover_from_errors()
        except Exception:  # noqa: BLE001 - best effort; the original error is raised by the caller
            pass

    # --- gripper -------------------------------------------------------------------------
    def _g(self) -> Any:
        if self._gripper is None:
            raise NotConnectedError("FrankyRobot has no gripper (gripper=False or not connected)")
        return self._gripper

    def gripper_move(self, width_m: float, speed_mps: float = 0.05) -> None:
        if not 0.0 <= width_m <= MAX_WIDTH_M:
            raise ConfigError(f"gripper width must be in [0, {MAX_WIDTH_M}] m, got {width_m}")
        if not self._g().move(float(width_m), float(speed_mps)):
            raise DeviceError(f"gripper did not reach {width_m * 1e3:.1f} mm")
        self._grasp_force = 0.0

    def gripper_grasp(self, width_m: float, force_n: float, epsilon_m: float = 0.005) -> bool:
        if not 0.0 <= width_m <= MAX_WIDTH_M:
            raise ConfigError(f"grasp width must be in [0, {MAX_WIDTH_M}] m, got {width_m}")
        if not 0.0 < force_n <= 140.0:
            raise ConfigError(f"grasp force must be in (0, 140] N, got {force_n}")
        ok = bool(self._g().grasp(float(width_m), 0.05, float(force_n), epsilon_inner=epsilon_m,
                                  epsilon_outer=epsilon_m))
        self._grasp_force = float(force_n) if ok else 0.0
        return ok
