"""``SimRobot``: the :class:`~progvlm.edge.interfaces.Robot` interface on the MuJoCo FR3.

Construct with ``SimRobot(task="connector-docking", seed=0)`` (its own :class:`World`)
or ``SimRobot(world=world)``; then ``with robot: ...`` (commands before ``connect()``
raise ``NotConnectedError``).

* Control period 1 ms = one physics step. Time advances only inside commands, so
  everything runs in sim time; ``sim_time_ns()`` is the clock.
* Joint control: the fr3.xml position servos (kp 2000-4500 N m/rad) with gravity
  compensation (MuJoCo ``gravcomp``) and velocity feed-forward ``ctrl = q_d + kv/kp *
  dq_d``; contact deflection is about 0.1 mm per N at the TCP.
* EE frame: the ``tcp`` site (Franka's default EE: flange -> hand rotated -45 deg about z,
  then +0.1034 m along z, midway between the fingertip pads).
* ``wrench_ee``: contact wrench on the tool, base frame, at the EE origin (see
  :mod:`progvlm.sim.grasp`), plus the wrench bias and noise faults (:mod:`progvlm.sim.sensor_faults`);
  the raw, uncompensated flange F/T sensor is
  :meth:`SimRobot.ft_sensor_raw` (hand frame).
* Gripper: width 0-0.08 m; ``gripper_grasp`` presses with ``force_n`` per finger and,
  on success, engages grasp assist (:mod:`progvlm.sim.grasp`).
"""

from __future__ import annotations

import functools
import logging
import time
from collections.abc import Callable
from typing import Any, TypeVar, cast

import mujoco
import numpy as np
import numpy.typing as npt
from progvlm.common.errors import ConfigError, JointLimitError, NotConnectedError
from progvlm.edge.interfaces import GripperState, Robot, RobotState, joint_limit_violation
from progvlm.sim.faults import FaultConfig, FixtureNudge
from progvlm.sim.grasp import GraspAssist, robot_contacts, tool_wrench
from progvlm.sim.sensor_faults import WrenchCorruption
from progvlm.sim.shared import set_shared_world
from progvlm.sim.tasks import check_seeds
from progvlm.sim.transforms import FloatArray
from progvlm.sim.world import ARM_JOINTS, World, WorldConfig
from scipy.interpolate import CubicSpline

_F = TypeVar("_F", bound=Callable[..., Any])
log = logging.getLogger("progvlm.sim.robot")
_CONTACT_EVERY = 10
"""Ticks between looks at what the robot touches (for the diagnostic log only)."""


def _command(method: _F) -> _F:
    """Run a command with the world's command lock held (so idle time never interleaves)."""

    @functools.wraps(method)
    def wrapper(self: SimRobot, *args: Any, **kwargs: Any) -> Any:
        self._require()
        with self.world.command_lock:
            return method(self, *args, **kwargs)

    return cast(_F, wrapper)


MAX_WIDTH_M = 0.08
MAX_FORCE_N = 70.0
GRIPPER_SPEED_MAX_MPS = 0.1
_SETTLE_TIMEOUT_S = 1.0
_GRIPPER_TIMEOUT_S = 3.0


class SimRobot(Robot):
    name = "sim"
    time_in_commands_only = True

    def __init__(
        self,
        task: str = "connector-docking",
        seed: int = 0,
        *,
        world: World | None = None,
        faults: FaultConfig | None = None,
        config: WorldConfig | None = None,
        grasp_assist: bool = True,
        held_out: bool = False,
        **knobs: float,
    ) -> None:
        if world is None:  # built by name (``progvlm edge --robot sim --task T --seed S``): no held-out seeds
            check_seeds(task, [int(seed)], held_out=held_out)
            world = World(task, seed, config=config, faults=faults, **knobs)
        elif faults is not None or config is not None or knobs:
            raise ConfigError("pass faults/config/knobs to World(...), not with world=")
        self.world = world
        set_shared_world(world)
        self._connected = False
        m = world.model
        self._lower = m.jnt_range[[m.joint(j).id for j in ARM_JOINTS], 0].copy()
        self._upper = m.jnt_range[[m.joint(j).id for j in ARM_JOINTS], 1].copy()
        kp = m.actuator_gainprm[world.arm_actuators, 0]
        kv = -m.actuator_biasprm[world.arm_actuators, 2]
        self._ff_gain = kv / kp
        self._dt = float(m.opt.timestep)
        self._grasp = GraspAssist(world, world.faults, enabled=grasp_assist)
        self._goal_of = {g.obj: g for g in world.scene.goals}
        self._nudge_on = world.faults.nudge_mm != 0.0
        self._wrench_fault = WrenchCorruption(world.faults, world.seed)
        self.physics_s = 0.0
        """Wall seconds inside ``mj_step`` (the physics of every control period)."""
        self._init_command_state()

    def _init_command_state(self) -> None:
        w = self.world
        self._nudge = FixtureNudge(w.faults, w.seed)
        self._grip_target = float(w.data.ctrl[w.hand_actuator])
        self._grip_goal = self._grip_target
        self._grip_speed = 0.05
        self._grasped = False
        self._grasp_force_n = 0.0
        self._stop = False
        self._last_servo: tuple[int, FloatArray] | None = None
        self._ticks = 0
        self._touching: dict[tuple[str, str], float] = {}
        self._q_cmd: FloatArray = w.data.qpos[w.arm_q].copy()
        """The last joint target (without velocity feed-forward); holds use it."""

    @_command
    def reset(self) -> None:
        """Start the episode again: same seed, same scene, arm at home, gripper open, time 0."""
        self._grasp.release()
        w = self.world
        w.model.actuator_forcerange[w.hand_actuator] = [-140.0, 140.0]
        w.reset()
        self._init_command_state()

    # --- lifecycle ---------------------------------------------------------------------
    def connect(self) -> None:
        self._connected = True

    def disconnect(self) -> None:
        self._connected = False

    def _require(self) -> None:
        if not self._connected:
            raise NotConnectedError("SimRobot is not connected; call connect() or use 'with robot:'")

    def control_period_s(self) -> float:
        return self._dt

    def sim_time_ns(self) -> int:
        return self.world.sim_time_ns

    @property
    def instruction(self) -> str:
        """The task's natural-language instruction (what an operator would type), not ground truth."""
        return str(self.world.scene.instruction)

    def joint_limits(self) -> tuple[FloatArray, FloatArray]:
        return self._lower.copy(), self._upper.copy()

    # --- state ---------------------------------------------------------------------------
    def state(self) -> RobotState:
        self._require()
        w = self.world
        with w.lock:
            d = w.data
            q = d.qpos[w.arm_q].copy()
            dq = d.qvel[w.arm_dq].copy()
            width = float(d.qpos[w.finger_qpos_adr].sum())
            held = self._grasp.held_body
            grasped = self._grasped and (held is not None or not self._grasp.enabled)
            T = np.empty((4, 4))
            T[:3, :3] = d.site_xmat[w.tcp_site].reshape(3, 3)
            T[:3, 3] = d.site_xpos[w.tcp_site]
            T[3] = (0.0, 0.0, 0.0, 1.0)
            return RobotState(
                q=q, dq=dq, T_base_ee=T, wrench_ee=self._wrench_fault.apply(tool_wrench(w, held), T[:3, :3], self._ticks),
                gripper=GripperState(width_m=width, force_n=self._grasp_force_n if grasped else 0.0,
                                     is_grasped=grasped),
                stamp_ns=w.sim_time_ns, moving=bool(np.abs(dq).max() > 1e-3),
            )

    def ft_sensor_raw(self) -> FloatArray:
        """The flange F/T sensor as MuJoCo measures it (hand frame, force then torque),
        uncompensated: includes the weight and inertia of hand, fingers and held object."""
        d = self.world.data
        return np.concatenate([d.sensor("ft_force").data, d.sensor("ft_torque").data])

    # --- arm -----------------------------------------------------------------------------
    def check_limits(self, q: npt.ArrayLike) -> FloatArray:
        """``q`` as a (..., 7) array, or ``JointLimitError`` naming the first violation (NaN included)."""
        qa = np.asarray(q, dtype=float)
        if qa.shape == (7,) and (self._lower <= qa).all() and (qa <= self._upper).all():  # NaN fails both
            return qa  # the common case, once per control period: no error text to build
        if qa.shape[-1:] != (7,):
            raise JointLimitError(f"joint targets must have last dimension 7, got shape {qa.shape}")
        why = joint_limit_violation(qa, self._lower, self._upper)
        if why is not None:
            raise JointLimitError(why)
        return qa

    def _tick(self, q_d: FloatArray, dq_d: FloatArray | None = None) -> None:
        """One control period: arm and gripper targets, faults, physics step."""
        w = self.world
        with w.lock:
            d = w.data
            d.ctrl[w.arm_ctrl] = q_d if dq_d is None else q_d + self._ff_gain * dq_d
            self._q_cmd = q_d
            step = self._grip_speed * self._dt / 2.0
            self._grip_target += min(step, max(-step, self._grip_goal - self._grip_target))
            d.ctrl[w.hand_actuator] = self._grip_target
            if self._nudge_on:
                self._apply_nudge()
            self._grasp.step()
            t0 = time.perf_counter()
            mujoco.mj_step(w.model, d)
            self.physics_s += time.perf_counter() - t0
            self._ticks += 1
            if self._ticks % _CONTACT_EVERY == 0:
                self._log_new_contacts()

    def _log_new_contacts(self) -> None:
        """Log each contact of the robot (or the part it holds) with a task body when it starts, and its
        peak force when it ends: ground truth of what collided with what, for reading episodes."""
        now = robot_contacts(self.world, self._grasp.held_body)
        for pair, f in now.items():
            if pair not in self._touching:
                log.info("contact begins: %s touches %s (%.1f N) at t=%.3f s", *pair, f, self.world.data.time)
            self._touching[pair] = max(self._touching.get(pair, 0.0), f)
        for pair in [p for p in self._touching if p not in now]:
            log.info("contact ends: %s left %s (peak %.1f N) at t=%.3f s", *pair, self._touching.pop(pair),
                     self.world.data.time)

    def _apply_nudge(self) -> None:
        w = self.world
        if not self._nudge.triggered:
            held = self._grasp.held_body
            goal = self._goal_of.get(w.model.body(held).name) if held is not None else None
            if held is None or goal is None:
                return
            p_goal = (w.body_pose(goal.fixture) @ goal.T_fixture_obj)[:3, 3]
            mocap_id = int(w.model.body_mocapid[w.model.body(goal.fixture).id])
            distance = float(np.linalg.norm(w.data.xpos[held] - p_goal))
            self._nudge.maybe_trigger(w.data.time, w.data.mocap_pos, mocap_id, distance)
        self._nudge.advance(w.data.time, w.data.mocap_pos)

    @_command
    def servo_joints(self, q: FloatArray) -> RobotState:
        """One period towards ``q``; the velocity feed-forward is the finite difference of
        consecutive servo targets (as Franka's joint position interface expects smooth streams)."""
        self._require()
        qa = self.check_limits(q).copy()
        last = self._last_servo
        dq_d = (qa - last[1]) / self._dt if last is not None and last[0] == self._ticks else None
        self._tick(qa, dq_d)
        self._last_servo = (self._ticks, qa)
        return self.state()

    @_command
    def follow_joint_trajectory(self, times_s: FloatArray, q: FloatArray) -> None:
        self._require()
        t = np.asarray(times_s, dtype=float).reshape(-1)
        qs = self.check_limits(q)
        if qs.ndim != 2 or qs.shape[0] != t.shape[0] or t.shape[0] == 0:
            raise ConfigError(f"need times_s (N,) and q (N, 7) with N >= 1, got {t.shape} and {qs.shape}")
        if np.any(np.diff(t) <= 0) or t[0] < 0:
            raise ConfigError("times_s must be non-negative and strictly increasing")
        q_now = self.world.data.qpos[self.world.arm_qpos_adr].copy()
        if t[0] > 0:
            t, qs = np.concatenate([[0.0], t]), np.vstack([q_now, qs])
        self._stop = False
        if t.shape[0] >= 2:
            spline = CubicSpline(t, qs, bc_type="clamped")
            n = int(np.ceil(t[-1] / self._dt))
            for k in range(1, n + 1):
                if self._stop:
                    return
                tk = min(k * self._dt, t[-1])
                self._tick(np.clip(spline(tk), self._lower, self._upper), spline(tk, 1))
        self._settle(qs[-1])

    @_command
    def move_joints(self, q: FloatArray, duration_s: float | None = None, max_speed_rps: float = 1.0) -> None:
        """Move to ``q`` on a smooth (clamped cubic) path; duration from ``max_speed_rps`` if not given."""
        self._require()
        qa = self.check_limits(q)
        q_now = self.world.data.qpos[self.world.arm_qpos_adr]
        dist = float(np.abs(qa - q_now).max())
        duration = duration_s if duration_s is not None else max(0.1, 1.5 * dist / max_speed_rps)
        self.follow_joint_trajectory(np.array([duration]), qa[None, :])

    def _settle(self, q_final: FloatArray, tol_rad: float = 2e-4) -> None:
        for _ in range(int(_SETTLE_TIMEOUT_S / self._dt)):
            d = self.world.data
            err = np.abs(d.qpos[self.world.arm_qpos_adr] - q_final).max()
            if err < tol_rad and np.abs(d.qvel[self.world.arm_dof_adr]).max() < 1e-3:
                return
            if self._stop:
                return
            self._tick(q_final)

    def stop(self) -> None:
        self._stop = True

    @_command
    def idle(self, duration_s: float) -> None:
        """Hold the current targets for ``duration_s`` of sim time (the world keeps running)."""
        self._require()
        q_hold = self._q_cmd.copy()
        for _ in range(int(round(duration_s / self._dt))):
            self._tick(q_hold)

    # --- gripper -------------------------------------------------------------------------
    def _gripper_run(self, done_width: float | None) -> None:
        q_hold = self._q_cmd.copy()
        w = self.world
        still = 0
        for _ in range(int(_GRIPPER_TIMEOUT_S / self._dt)):
            self._tick(q_hold)
            v = self._finger_speed()
            width = float(w.data.qpos[w.finger_qpos_adr].sum())
            if done_width is not None and abs(width - done_width) < 5e-4 and v < 1e-3:
                return
            reached = abs(self._grip_target - self._grip_goal) < 1e-9
            still = still + 1 if (reached or done_width is None) and v < 2e-3 else 0
            if still >= 30:
                return

    def _finger_speed(self) -> float:
        w = self.world
        dofs = [w.model.joint(j).dofadr[0] for j in ("finger_joint1", "finger_joint2")]
        return float(np.abs(w.data.qvel[dofs]).max())

    def _set_grip(self, goal_half_width: float, speed_mps: float, force_limit_n: float) -> None:
        w = self.world
        w.model.actuator_forcerange[w.hand_actuator] = [-force_limit_n, force_limit_n]
        self._grip_goal = goal_half_width
        self._grip_speed = float(np.clip(speed_mps, 1e-3, GRIPPER_SPEED_MAX_MPS))

    @_command
    def gripper_move(self, width_m: float, speed_mps: float = 0.05) -> None:
        self._require()
        if not 0.0 <= width_m <= MAX_WIDTH_M:
            raise ConfigError(f"gripper width must be in [0, {MAX_WIDTH_M}] m, got {width_m}")
        if width_m > float(self.world.data.qpos[self.world.finger_qpos_adr].sum()) - 1e-4:
            self._grasp.release()
            self._grasped = False
        self._set_grip(width_m / 2.0, speed_mps, 140.0)
        self._gripper_run(width_m)

    @_command
    def gripper_grasp(self, width_m: float, force_n: float, epsilon_m: float = 0.005) -> bool:
        self._require()
        if not 0.0 <= width_m <= MAX_WIDTH_M:
            raise ConfigError(f"grasp width must be in [0, {MAX_WIDTH_M}] m, got {width_m}")
        if not 0.0 < force_n <= MAX_FORCE_N:
            raise ConfigError(f"grasp force must be in (0, {MAX_FORCE_N}] N, got {force_n}")
        self._grasp.release()
        # Tendon force = 2 x per-finger force (the tendon is the mean of the two finger joints).
        self._set_grip(-0.02, 0.05, 2.0 * force_n)
        self._gripper_run(None)
        width = float(self.world.data.qpos[self.world.finger_qpos_adr].sum())
        self._grasped = abs(width - width_m) <= epsilon_m
        if self._grasped and self._grasp.enabled:
            self._grasped = self._grasp.try_attach() is not None
            if self._grasped:
                # Finger contacts are off while welded: park the fingers where they touched.
                self._grip_goal = self._grip_target = width / 2.0
        self._grasp_force_n = force_n if self._grasped else 0.0
        return self._grasped
