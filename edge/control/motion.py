"""Jerk-limited trajectories from Ruckig: joint moves, via-point paths, straight Cartesian lines, brakes.

Limits are the FR3 datasheet joint limits (the ones franky and libfranka use) times a
dynamics factor in (0, 1]. Cartesian lines time the path length with a one-axis
Ruckig profile under Cartesian speed/acceleration/jerk caps, solve IK at 10 ms knots
(warm-started, no restarts, so the arm cannot flip branch mid-line) and interpolate
the knots with a cubic spline; if the result would exceed a joint velocity limit, the
speed cap is lowered and the line re-timed. Nothing here shapes time by hand.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from progvlm.common.errors import TrajectoryError, UnreachableError
from progvlm.edge.control.kinematics import FloatArray, Fr3Kinematics
from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig, Trajectory
from scipy.interpolate import CubicSpline

FR3_V_MAX: FloatArray = np.array([2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26])
FR3_A_MAX: FloatArray = np.full(7, 10.0)
FR3_J_MAX: FloatArray = np.full(7, 5000.0)
_ROT_RADIUS_M = 0.1
"""A rotation of 1 rad counts as this much path length when timing Cartesian moves."""


@dataclass(frozen=True)
class JointTrajectory:
    """Samples ``q[k]`` (N, 7) at ``times_s[k]`` from the start; the last sample is at rest."""

    times_s: FloatArray
    q: FloatArray
    dq: FloatArray
    calc_time_s: float
    """Wall time spent in Ruckig (and IK, for Cartesian lines) to compute it."""

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1]) if len(self.times_s) else 0.0


def scaled_limits(dynamics_factor: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Joint velocity, acceleration and jerk limits scaled by ``dynamics_factor``."""
    if not 0.0 < dynamics_factor <= 1.0:
        raise TrajectoryError(f"dynamics_factor must be in (0, 1], got {dynamics_factor}")
    f = dynamics_factor
    return FR3_V_MAX * f, FR3_A_MAX * f, FR3_J_MAX * f


def _sample(traj: Trajectory, dt: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    n = max(int(np.ceil(traj.duration / dt)), 1)
    times = np.minimum(np.arange(n + 1) * dt, traj.duration)
    pos = np.empty((n + 1, traj.degrees_of_freedom))
    vel = np.empty_like(pos)
    for k, t in enumerate(times):
        p, v, _ = traj.at_time(float(t))
        pos[k], vel[k] = p, v
    return times, pos, vel


def _profile(start: FloatArray, goal: FloatArray, v: FloatArray, a: FloatArray, j: FloatArray,
             dq0: FloatArray | None = None, ddq0: FloatArray | None = None) -> tuple[Trajectory, float]:
    dof = len(start)
    inp = InputParameter(dof)
    inp.current_position = list(map(float, start))
    inp.current_velocity = list(map(float, dq0 if dq0 is not None else np.zeros(dof)))
    inp.current_acceleration = list(map(float, ddq0 if ddq0 is not None else np.zeros(dof)))
    inp.target_position = list(map(float, goal))
    inp.target_velocity = [0.0] * dof
    inp.target_acceleration = [0.0] * dof
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = list(v), list(a), list(j)
    traj = Trajectory(dof)
    t0 = time.perf_counter()
    result = Ruckig(dof).calculate(inp, traj)
    calc = time.perf_counter() - t0
    if result not in (Result.Working, Result.Finished):
        raise TrajectoryError(f"Ruckig failed ({result}) from {np.round(start, 4)} to {np.round(goal, 4)}")
    return traj, calc


def plan_joint_trajectory(
    q_start: FloatArray, q_goal: FloatArray, dynamics_factor: float, dt: float = 0.001,
    dq_start: FloatArray | None = None, ddq_start: FloatArray | None = None,
) -> JointTrajectory:
    """Time-optimal jerk-limited joint move from ``q_start`` (optionally moving) to rest at ``q_goal``."""
    v, a, j = scaled_limits(dynamics_factor)
    traj, calc = _profile(np.asarray(q_start, float), np.asarray(q_goal, float), v, a, j, dq_start, ddq_start)
    times, q, dq = _sample(traj, dt)
    return JointTrajectory(times, q, dq, calc)


def concatenate(parts: list[JointTrajectory]) -> JointTrajectory:
    """Join trajectories end to start (each ends at rest where the next begins)."""
    if not parts:
        raise TrajectoryError("nothing to concatenate")
    times, qs, dqs, t_end = [], [], [], 0.0
    for i, p in enumerate(parts):
        sl = slice(0, None) if i == 0 else slice(1, None)
        times.append(p.times_s[sl] + t_end)
        qs.append(p.q[sl])
        dqs.append(p.dq[sl])
        t_end += p.duration_s
    return JointTrajectory(np.concatenate(times), np.vstack(qs), np.vstack(dqs), sum(p.calc_time_s for p in parts))


def plan_joint_path(waypoints: list[FloatArray], dynamics_factor: float, dt: float = 0.001) -> JointTrajectory:
    """Through each joint waypoint in turn, at rest at each (Ruckig community has no pass-through waypoints)."""
    if len(waypoints) < 2:
        raise TrajectoryError("a path needs at least a start and a goal")
    return concatenate([plan_joint_trajectory(a, b, dynamics_factor, dt) for a, b in zip(waypoints, waypoints[1:], strict=False)])


def interpolate_pose(T_a: FloatArray, T_b: FloatArray, s: float) -> FloatArray:
    """Straight line in position, geodesic in rotation; ``s`` in [0, 1]."""
    T = np.eye(4)
    T[:3, 3] = (1.0 - s) * T_a[:3, 3] + s * T_b[:3, 3]
    T[:3, :3] = T_a[:3, :3] @ pin.exp3(s * pin.log3(T_a[:3, :3].T @ T_b[:3, :3]))
    return T


def plan_cartesian_line(
    kin: Fr3Kinematics, q_start: FloatArray, T_base_goal: FloatArray, *,
    max_speed_mps: float, max_acc_mps2: float, max_jerk_mps3: float, dynamics_factor: float,
    dt: float = 0.001, knot_dt: float = 0.01,
) -> JointTrajectory:
    """Straight-line TCP move from ``FK(q_start)`` to ``T_base_goal``.

    Raises ``UnreachableError`` if the line leaves the reachable set.
    """
    q_start = np.asarray(q_start, float)
    T_a = kin.forward(q_start)
    dp = float(np.linalg.norm(T_base_goal[:3, 3] - T_a[:3, 3]))
    dr = float(np.linalg.norm(pin.log3(T_a[:3, :3].T @ T_base_goal[:3, :3])))
    length = max(dp, dr * _ROT_RADIUS_M)
    v_lim, _, _ = scaled_limits(dynamics_factor)
    t_calc = 0.0
    speed = max_speed_mps
    if length < 1e-7:
        return JointTrajectory(np.zeros(1), q_start[None, :].copy(), np.zeros((1, 7)), 0.0)
    for _ in range(4):
        t0 = time.perf_counter()
        prof, _calc = _profile(np.zeros(1), np.array([length]), np.array([speed]), np.array([max_acc_mps2]),
                               np.array([max_jerk_mps3]))
        n_knots = max(int(np.ceil(prof.duration / knot_dt)), 2)
        t_knots = np.linspace(0.0, prof.duration, n_knots + 1)
        q_knots = np.empty((len(t_knots), 7))
        q = q_start
        for k, t in enumerate(t_knots):
            s = float(np.clip(prof.at_time(float(t))[0][0] / length, 0.0, 1.0))
            T = interpolate_pose(T_a, T_base_goal, s)
            try:
                # No posture pull (k_null=0): it drifts the null space by a fixed step per knot,
                # a joint velocity that slowing the line down never removes.
                q = kin.solve_ik(T, q, restarts=0, max_iter=40, tol_pos_m=2e-6, tol_rot_rad=2e-5, k_null=0.0).q
            except UnreachableError as exc:
                raise UnreachableError(f"straight line leaves the reachable set at {s:.0%} of the way: {exc}") from exc
            q_knots[k] = q
        spline = CubicSpline(t_knots, q_knots, bc_type="clamped")
        times = np.minimum(np.arange(int(np.ceil(prof.duration / dt)) + 1) * dt, prof.duration)
        # A cubic through knots near a limit can overshoot it between them (by ~1e-4 rad at joint 7's limit,
        # seen on connector seed 205): the samples are held inside the limits, as the knots are.
        qs, dqs = kin.clamp(spline(times)), spline(times, 1)
        t_calc += time.perf_counter() - t0
        ratio = float(np.max(np.abs(dqs) / v_lim))
        if ratio <= 1.0:
            qs[-1] = q_knots[-1]
            return JointTrajectory(times, qs, dqs, t_calc)
        speed /= ratio * 1.1
    raise TrajectoryError(f"cannot keep the line within the joint velocity limits (x{dynamics_factor})")


class Brake:
    """Online Ruckig in velocity mode: from the current motion state to rest, jerk-limited, one cycle at a time."""

    def __init__(self, q: FloatArray, dq: FloatArray, ddq: FloatArray, dynamics_factor: float, dt: float) -> None:
        v, a, j = scaled_limits(1.0 if dynamics_factor <= 0 else max(dynamics_factor, 0.5))
        self._otg = Ruckig(7, dt)
        self._inp = InputParameter(7)
        self._out = OutputParameter(7)
        self._inp.control_interface = ControlInterface.Velocity
        self._inp.current_position, self._inp.current_velocity = list(q), list(dq)
        self._inp.current_acceleration = list(ddq)
        self._inp.target_velocity = [0.0] * 7
        self._inp.target_acceleration = [0.0] * 7
        self._inp.max_velocity, self._inp.max_acceleration, self._inp.max_jerk = list(v), list(a), list(j)
        self.done = False

    def step(self) -> FloatArray:
        """The next position target; sets ``done`` when at rest."""
        result = self._otg.update(self._inp, self._out)
        self._out.pass_to_input(self._inp)
        self.done = result == Result.Finished
        return np.array(self._out.new_position)
