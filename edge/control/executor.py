"""The executor: catalogue calls -> motions on a :class:`~progvlm.edge.interfaces.Robot`.

Coarse calls (``move_to``, ``approach``) solve IK for the goal and follow a Ruckig joint
trajectory; when the straight TCP path would pass through a distractor's envelope
(grown by ``obstacle_clearance_m``), they go through via-points above it instead (lift,
traverse, descend, each a straight Cartesian line). When IK puts the goal in another arm posture
(joint 7 near a limit, say) and the joint path would carry the tool more than ``coarse_dip_tol_m``
below the straight path, the move goes as a straight line too. ``move_linear``, ``retreat`` and
``align`` are straight Cartesian lines; ``insert`` is the force-guarded routine of
:mod:`progvlm.edge.control.fine`; ``grasp`` descends, closes with a force, verifies by
finger width and force, and lifts. Poses come only from the perceived scene graph
(:mod:`progvlm.edge.control.calls`).

Trajectories are streamed one control period at a time through ``Robot.servo_joints``,
so a cancel is seen within one cycle; the arm then brakes on a jerk-limited Ruckig stop.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable
from dataclasses import replace

import numpy as np
from progvlm.common.actions import ValidatedCall
from progvlm.common.errors import (
    CanceledError,
    ContactError,
    ControlError,
    DeviceError,
    SafetyRefusal,
    UnreachableError,
)
from progvlm.common.geometry import OPENINGS
from progvlm.common.messages import SceneGraph
from progvlm.edge.control import fine
from progvlm.edge.control.calls import resolve
from progvlm.edge.control.config import ControlConfig
from progvlm.edge.control.cycle_time import call_times
from progvlm.edge.control.kinematics import FloatArray, Fr3Kinematics, pose_error
from progvlm.edge.control.motion import Brake, JointTrajectory, plan_cartesian_line, plan_joint_trajectory
from progvlm.edge.control.obstacles import via_poses
from progvlm.edge.control.report import Measured, Progress, Report, failure
from progvlm.edge.control.targets import Held, ObjectGeometry, Predicted, entry_point, open_width
from progvlm.edge.interfaces import Robot, RobotState

log = logging.getLogger(__name__)

WITHDRAW_CLEAR_M = 0.005
"""How far above where it entered a part is left after a failed insert (a motion margin)."""
WITHDRAW_SPEED_MPS = 0.02
"""Speed of pulling a part out along the insertion axis (it is aligned with the opening it is in)."""


class Executor:
    """Runs validated calls on ``robot``. One goal at a time; ``cancel()`` may be called from any thread."""

    def __init__(self, robot: Robot, config: ControlConfig | None = None, kin: Fr3Kinematics | None = None,
                 on_progress: Callable[[Progress], None] | None = None, feedback_period_s: float = 0.05) -> None:
        self.robot = robot
        self.config = config or ControlConfig()
        self.kin = kin or Fr3Kinematics(self.config.tcp_offset_m)
        self.on_progress = on_progress
        self.held: Held | None = None
        self.cycle_stats = fine.CycleStats()
        self._cancel = threading.Event()
        self._dt = robot.control_period_s()
        stream = self.config.streaming
        self.streaming = bool(getattr(robot, "supports_streaming", True)) if stream is None else stream
        self._fb_every = max(1, int(feedback_period_s / self._dt))
        self._where = (0, "", "")
        self.observing = threading.Event()
        """Set while an ``observe`` call holds the arm still: perception may run during the goal."""
        self.on_observe: Callable[[], None] | None = None
        """Called after an ``observe`` hold; blocks until perception has seen the still scene (see edge/loops.py)."""

    # --- public ------------------------------------------------------------------------
    def cancel(self) -> None:
        self._cancel.set()
        if not self.streaming:
            self.robot.stop()

    @property
    def canceled(self) -> bool:
        return self._cancel.is_set()

    def predicted(self) -> Predicted:
        return Predicted(self.robot.state().T_base_ee, self.held)

    def run(self, calls: list[ValidatedCall], scene: SceneGraph | None,
            between: Callable[[int], bool] | None = None) -> Report:
        """Execute ``calls`` in order. ``between(i)`` is asked before call ``i`` (i > 0); False holds there."""
        self._cancel.clear()
        measured: Measured = {}
        times: dict[str, float] = {}

        def timed(report: Report) -> Report:
            report.robot_time_s = times
            return report

        for i, call in enumerate(calls):
            if i > 0 and between is not None and not between(i):
                return timed(Report("canceled", i, measured, "holding", "stopped between primitives: holding"))
            self._where = (i, call.name, "")
            t0_ns = self.robot.state().stamp_ns
            got: Measured = {}
            try:
                got = self.execute(call, scene)
                for k, v in got.items():
                    measured[k if len(calls) == 1 else f"{i}.{k}"[:64]] = v
            except (ControlError, DeviceError) as exc:
                got = exc.measured if isinstance(exc, ContactError) else {}
                return timed(failure(exc, i, measured, len(calls) > 1))
            finally:
                for k, s in call_times(call.name, (self.robot.state().stamp_ns - t0_ns) / 1e9, got).items():
                    times[k] = times.get(k, 0.0) + s
        return timed(Report("succeeded", len(calls), measured))

    def execute(self, call: ValidatedCall, scene: SceneGraph | None) -> Measured:
        """One call; returns what it measured, raises a ``ControlError`` on failure."""
        a = call
        plan = resolve(call, scene, self.predicted(), self.config.support_z_m)
        speed = a.number("speed", 0.5)
        if call.name in ("move_to", "approach", "look_at"):
            return self._reach(self.move_coarse(plan.poses[0], speed, scene, exclude=plan.geometry), plan.poses[0])
        if call.name in ("move_linear", "retreat", "align"):
            return self._reach(self.move_line(plan.poses[0], speed), plan.poses[0])
        if call.name == "observe":
            self.observing.set()
            try:
                self.hold(a.number("hold_s"))
                if self.on_observe is not None:
                    self.on_observe()  # the owner's perception folds frames of the still scene meanwhile
            finally:
                self.observing.clear()
            return {}
        if call.name == "release":
            self.robot.gripper_move(a.number("width"))
            self.held = None
            return {"finger_width_m": float(self.robot.state().gripper.width_m)}
        if call.name == "grasp":
            return self._grasp(call, plan.poses, plan.after, scene, plan.geometry)
        if call.name == "insert":
            return self._insert(call, plan.poses, plan.geometry)
        raise SafetyRefusal("unknown_function", f"no executor semantics for {call.name!r}")

    # --- motions -----------------------------------------------------------------------
    def move_coarse(self, T_goal: FloatArray, speed: float, scene: SceneGraph | None, exclude: object = None) -> RobotState:
        """IK + Ruckig to ``T_goal``, via points above any obstacle envelope in the way."""
        st = self.robot.state()
        vias = self._vias(st.T_base_ee, T_goal, scene, exclude)
        if vias:
            for T in [*vias, T_goal]:
                st = self.move_line(T, speed)
            return st
        traj = self._joint_move(st.q, T_goal, speed)
        dip = self._tcp_dip_m(traj, st.T_base_ee[:3, 3], T_goal[:3, 3])
        if dip > self.config.coarse_dip_tol_m:
            # IK changed the arm's posture (redundancy, or joint 7 at its limit): interpolating joints
            # would carry the tool below the straight path the obstacle model checked, into whatever is
            # under it (the target included). A straight line keeps the tool on that path.
            log.info("coarse move as a line: the joint path sags %.0f mm below the straight one", dip * 1e3)
            try:
                return self.move_line(T_goal, speed)
            except UnreachableError as exc:
                log.warning("no straight line to the coarse goal (%s): moving in joint space", exc)
                traj = self._joint_move(self.robot.state().q, T_goal, speed)
        return self.stream(traj, "coarse")

    def _joint_move(self, q_from: FloatArray, T_goal: FloatArray, speed: float) -> JointTrajectory:
        q_goal = self.kin.solve_ik(T_goal, q_from).q
        factor = min(self.config.dynamics_factor * speed / 0.5, self.config.caps.max_dynamics_factor)
        v_cap = speed * self.config.caps.max_speed_mps
        traj = plan_joint_trajectory(q_from, q_goal, factor, self._dt)
        for _ in range(3):  # the TCP speed cap holds for joint moves too: re-time slower if it is exceeded
            peak = self._tcp_speed_peak(traj)
            if peak <= v_cap * 1.02:
                break
            factor *= max(v_cap / peak, 0.05) * 0.95
            traj = plan_joint_trajectory(q_from, q_goal, factor, self._dt)
        return traj

    def _tcp_dip_m(self, traj: JointTrajectory, p_from: FloatArray, p_to: FloatArray, every: int = 10) -> float:
        """How far the tool point of ``traj`` sinks below the straight segment ``p_from -> p_to`` (m, >= 0)."""
        p = np.array([self.kin.forward(traj.q[k])[:3, 3] for k in range(0, len(traj.q), every)] +
                     [self.kin.forward(traj.q[-1])[:3, 3]])
        ab = p_to - p_from
        s = np.clip((p - p_from) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
        z_line = p_from[2] + s * ab[2]
        return float(max(np.max(z_line - p[:, 2]), 0.0))

    def _tcp_speed_peak(self, traj: JointTrajectory, every: int = 10) -> float:
        idx = np.arange(0, len(traj.q), every)
        if len(idx) < 2:
            return 0.0
        p = np.array([self.kin.forward(traj.q[k])[:3, 3] for k in idx])
        return float(np.max(np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(traj.times_s[idx])))

    def move_line(self, T_goal: FloatArray, speed: float) -> RobotState:
        st = self.robot.state()
        line = {"max_speed_mps": speed * self.config.caps.max_speed_mps, "max_acc_mps2": self.config.cartesian_acc_mps2,
                "max_jerk_mps3": self.config.cartesian_jerk_mps3, "dynamics_factor": self.config.caps.max_dynamics_factor,
                "dt": self._dt}
        try:
            traj = plan_cartesian_line(self.kin, st.q, T_goal, **line)
        except UnreachableError:
            q_turned = self._wrist_the_other_way(st.q, T_goal)
            if q_turned is None:
                raise
            # The line's shortest turn takes joint 7 through its limit (a keyed part's heading is
            # fixed, so no equivalent yaw helps): turn the wrist the long way round in joint space
            # first (joint 7 turns about the tool axis, so the tool point barely moves).
            self.stream(plan_joint_trajectory(st.q, q_turned, self.config.dynamics_factor * 0.5, self._dt), "wrist")
            traj = plan_cartesian_line(self.kin, self.robot.state().q, T_goal, **line)
        return self.stream(traj, "line")

    def _wrist_the_other_way(self, q: FloatArray, T_goal: FloatArray) -> FloatArray | None:
        """IK of ``T_goal`` with joint 7 turned the long way round from ``q``, or None if that is out of range."""
        T_now = self.kin.forward(q)
        turn = math.atan2(float(T_goal[1, 0]), float(T_goal[0, 0])) - math.atan2(float(T_now[1, 0]), float(T_now[0, 0]))
        turn = (turn + math.pi) % (2 * math.pi) - math.pi
        if turn == 0.0:
            return None
        long_way = turn - math.copysign(2 * math.pi, turn)
        for q7 in (float(q[6]) - long_way, float(q[6]) + long_way):  # which sign depends on the tool's mounting
            if not (self.kin.q_lower[6] < q7 < self.kin.q_upper[6]):
                continue
            seed = np.asarray(q, dtype=float).copy()
            seed[6] = q7
            try:
                q_goal = self.kin.solve_ik(T_goal, seed).q
            except UnreachableError:
                continue
            if abs(float(q_goal[6]) - q7) < 0.3:  # IK kept the wrist on the far side
                return q_goal
        return None

    def stream(self, traj: JointTrajectory, phase: str) -> RobotState:
        """Send ``traj`` one period at a time; on cancel, brake (jerk-limited) and raise ``CanceledError``."""
        guard = self.config.caps.max_contact_force_n
        if not self.streaming:
            if self._cancel.is_set():
                raise CanceledError(f"canceled before {phase} motion")
            self.robot.follow_joint_trajectory(traj.times_s, traj.q)
            if self._cancel.is_set():
                raise CanceledError(f"canceled during {phase} motion")
            return self.robot.state()
        st = self.robot.state()
        n = len(traj.q)
        for k in range(1, n):
            if self._cancel.is_set():
                self._brake(traj.q[k - 1], traj.dq[k - 1])
                raise CanceledError(f"canceled during {phase} motion at {k / n:.0%}")
            st = self.robot.servo_joints(traj.q[k])
            force = float(np.linalg.norm(st.wrench_ee[:3]))
            if force > guard:
                self._brake(traj.q[k], traj.dq[k])
                raise ContactError(f"unexpected contact: {force:.1f} N during {phase} motion (cap {guard} N)",
                                   "collision", {"force_n": force})
            if k % self._fb_every == 0:
                self._progress(phase, k / n, st)
        return self._settle(traj.q[-1])

    def _settle(self, q_goal: FloatArray, max_s: float = 0.5) -> RobotState:
        st = self.robot.state()
        for _ in range(int(max_s / self._dt)):
            if np.max(np.abs(st.q - q_goal)) < 2e-5 and np.max(np.abs(st.dq)) < 1e-3:
                break
            if self._cancel.is_set():
                raise CanceledError("canceled while settling")
            st = self.robot.servo_joints(q_goal)
        return st

    def _brake(self, q: FloatArray, dq: FloatArray) -> None:
        brake = Brake(q, dq, np.zeros(7), self.config.caps.max_dynamics_factor, self._dt)
        while not brake.done:
            self.robot.servo_joints(self.kin.clamp(brake.step()))
        self.robot.stop()

    def hold(self, seconds: float, q_hold: FloatArray | None = None) -> RobotState:
        """Hold the arm still for ``seconds`` at ``q_hold`` (default: where it is now). A caller holding in
        many short pieces passes the same ``q_hold`` to each: re-reading the measured posture every piece
        lets the arm sag under gravity, a little more each time."""
        st = self.robot.state()
        if not self.streaming:  # the driver holds its last target by itself
            if self._cancel.wait(seconds):
                raise CanceledError("canceled while holding")
            return self.robot.state()
        # a joint resting at its limit measures a hair past it: hold inside
        q = self.kin.clamp(st.q if q_hold is None else q_hold)
        for _ in range(int(seconds / self._dt)):
            if self._cancel.is_set():
                raise CanceledError("canceled while holding")
            st = self.robot.servo_joints(q)
        return st

    def _vias(self, T_from: FloatArray, T_to: FloatArray, scene: SceneGraph | None, exclude: object) -> list[FloatArray]:
        skip = {i for i in (getattr(exclude, "id", None), self.held.object_id if self.held else None) if i is not None}
        tip = self.held.tip_below_tcp_m if self.held is not None else 0.0
        return via_poses(T_from, T_to, scene, skip, tip, self.config.obstacle_clearance_m, self.config.support_z_m)

    def _reach(self, st: RobotState, T_goal: FloatArray) -> Measured:
        dp, dr = pose_error(st.T_base_ee, T_goal)
        return {"pos_error_mm": dp * 1e3, "rot_error_deg": math.degrees(dr)}

    def _progress(self, phase: str, frac: float, st: RobotState) -> None:
        if self.on_progress is not None:
            i, name, _ = self._where
            self.on_progress(Progress(i, name, phase, float(min(max(frac, 0.0), 1.0)), st))

    # --- gripper and fine --------------------------------------------------------------
    def _grasp(self, call: ValidatedCall, poses: list[FloatArray], after: Predicted | None,
               scene: SceneGraph | None, geo: ObjectGeometry | None) -> Measured:
        a = call
        T_pre, T_grasp, T_lift = poses
        width = a.number("width")
        self.robot.gripper_move(open_width(width))
        self.move_coarse(T_pre, 0.5, scene, exclude=geo)
        self.move_line(T_grasp, 0.3)
        ok = self.robot.gripper_grasp(width, a.number("force"), epsilon_m=self.config.grasp_width_tol_m if width
                                      else 0.04)
        g = self.robot.state().gripper
        closed_m = g.width_m
        meas: Measured = {"finger_width_m": g.width_m, "grip_force_n": g.force_n}
        width_ok = abs(g.width_m - width) <= self.config.grasp_width_tol_m if width > 0 else 0.002 < g.width_m < 0.078
        if not (ok and width_ok and g.force_n >= self.config.min_grasp_force_n):
            self.robot.gripper_move(0.08)
            self.move_line(T_pre, 0.5)
            raise ContactError(f"grasp not verified: fingers at {g.width_m * 1e3:.1f} mm (expected "
                               f"{width * 1e3:.1f} mm), force {g.force_n:.1f} N", "grasp_failed", dict(meas))
        assert after is not None and after.held is not None
        self.held = replace(after.held, width_m=g.width_m, T_base_tcp_grasp=self.robot.state().T_base_ee.copy())
        self.move_line(T_lift, 0.5)
        # Verified again once lifted: a part held by an edge or pinned by a neighbour stays behind, and
        # the fingers then close on nothing (or the force drops). Carrying on as if it were held would
        # take an empty gripper to the target.
        g = self.robot.state().gripper
        meas["lifted_finger_width_m"] = g.width_m
        if g.width_m < closed_m - self.config.grasp_width_tol_m / 2 or g.force_n < self.config.min_grasp_force_n:
            self.held = None
            self.robot.gripper_move(0.08)
            raise ContactError(f"grasp lost on the lift: fingers at {g.width_m * 1e3:.1f} mm (closed at "
                               f"{closed_m * 1e3:.1f} mm), force {g.force_n:.1f} N", "grasp_failed",
                               dict(meas))
        return meas

    def _insert(self, call: ValidatedCall, poses: list[FloatArray], geo: ObjectGeometry | None) -> Measured:
        a = call
        T_entry = poses[0]
        st = self.robot.state()
        if np.linalg.norm(st.T_base_ee[:3, 3] - T_entry[:3, 3]) > 0.03:
            raise SafetyRefusal("bad_argument", "insert starts within 30 mm of the entry: call align first")
        self.move_line(T_entry, 0.2)
        assert geo is not None and self.held is not None
        p_entry, into = entry_point(geo)
        off = np.array([a.number("offset_x"), a.number("offset_y"), 0.0])
        expected_entry_tcp = p_entry + off - into * self.held.tip_below_tcp_m
        st = self.robot.state()
        servo = fine.CartesianServo(self.robot, self.kin, st.q, T_entry[:3, :3], self._cancel,
                                    self.config.caps.max_contact_force_n, self._fine_progress)
        servo.stats = self.cycle_stats
        try:
            return dict(fine.insert(
                servo, self.config, st.T_base_ee[:3, 3], into, depth=a.number("depth"),
                max_force=a.number("max_force"), search=a.text("search"), search_radius=a.number("search_radius"),
                expected_entry_tcp=expected_entry_tcp, dt=self._dt,
                line_dir=np.asarray(geo.entry.axis, dtype=float) if geo.entry is not None else None,
                opening_depth_m=geo.opening_depth_m, twist_rad=math.radians(a.number("twist_deg")),
                entry_measured=geo.entry is not None and geo.entry.kind in OPENINGS[:2],  # a bore or slot rim
            ))
        except ContactError as exc:
            self._withdraw(servo, into, exc)
            raise

    def _withdraw(self, servo: fine.CartesianServo, into: FloatArray, exc: ContactError) -> None:
        """After a failed insert, leave the part clear of the fixture, still held, for the cloud's next
        attempt: a part that went in comes out along the insertion axis by as far as it went (the next
        attempt's align moves sideways and turns the key, which a part still in the opening cannot do),
        one that rests on the rim is lifted off it (and out of an opening it touched inside)."""
        m = exc.measured
        engaged = m.get("entry_found") is True
        depth = float(m.get("achieved_depth_m", 0.0) or 0.0) if engaged else 0.0
        # (a contact below the expected entry may have been inside an opening it was not told of)
        below = float(m.get("contact_below_entry_m", 0.0) or 0.0)
        distance = max(depth, below, 0.0) + WITHDRAW_CLEAR_M
        if exc.code in ("over_force", "collision") and not engaged:
            return  # pressed on something that is not the opening: the next call plans its own way off
        try:
            fine.back_off(servo, into, distance, self._dt, speed_mps=WITHDRAW_SPEED_MPS if engaged else 0.01)
        except ContactError as again:
            log.warning("withdrawing the part after a failed insert: %s", again)
            m["withdraw_error"] = str(again)[:120]
            return
        m["backed_off_m"] = distance

    def _fine_progress(self, st: RobotState) -> None:
        self._fb_count = getattr(self, "_fb_count", 0) + 1
        if self._fb_count % self._fb_every == 0:
            self._progress("fine", 0.0, st)

