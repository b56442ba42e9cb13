"""A contact model for the fine controller: a kinematic FR3 whose tool tip presses on a plate with a bore.

    arm = KinematicArmOnBorePlate(kin, q0, tip_m=0.03, p_hole=np.array([0.501, 0.0, 0.02]), z_surface=0.02)
    servo = fine.CartesianServo(arm, kin, q0, R_base_tcp, threading.Event(), 1e9)

Not a robot backend (it is registered nowhere and no process can pick it): it stands at the
robot-driver boundary for ``progvlm bench control`` and for the fine controller's tests. The arm
is kinematic (its state is the last command; no dynamics), the plate lies at ``z_surface`` in the
base frame with a bore of ``hole_depth_m`` at ``p_hole`` that a tip within ``capture_m`` of its
axis drops into, and the reaction is a spring: f_z = stiffness * penetration. It also records the
wall time between successive ``servo_joints`` calls, which is the controller's compute per cycle.
"""

from __future__ import annotations

import time

import numpy as np
from progvlm.edge.control.kinematics import FloatArray, Fr3Kinematics
from progvlm.edge.interfaces import GripperState, Robot, RobotState


class KinematicArmOnBorePlate(Robot):
    """Kinematic arm (state = command) over a plate at ``z_surface`` with a bore at ``p_hole``; f_z = k * penetration."""

    def __init__(self, kin: Fr3Kinematics, q: FloatArray, tip_m: float, p_hole: FloatArray, z_surface: float,
                 hole_depth_m: float = 0.015, capture_m: float = 0.0003, stiffness_n_per_m: float = 1e4) -> None:
        self.kin, self.q, self.tip, self.hole, self.z0 = kin, q.copy(), tip_m, p_hole, z_surface
        self.depth, self.capture, self.k = hole_depth_m, capture_m, stiffness_n_per_m
        self.t_ns, self.robot_s = 0, 0.0
        self.between_calls_s: list[float] = []
        """Wall time from each ``servo_joints`` return to the next call: the controller's compute."""
        self._left: float | None = None

    def connect(self) -> None: ...
    def disconnect(self) -> None: ...

    def joint_limits(self) -> tuple[FloatArray, FloatArray]:
        return self.kin.q_lower, self.kin.q_upper

    def state(self) -> RobotState:
        T_base_ee = self.kin.forward(self.q)
        p_tip = T_base_ee[:3, 3] - [0.0, 0.0, self.tip]
        inside = np.linalg.norm(p_tip[:2] - self.hole[:2]) < self.capture
        floor_z = self.z0 - (self.depth if inside else 0.0)
        fz = self.k * max(0.0, floor_z - p_tip[2])
        return RobotState(q=self.q.copy(), dq=np.zeros(7), T_base_ee=T_base_ee,
                          wrench_ee=np.array([0, 0, fz, 0, 0, 0.0]), gripper=GripperState(0.016, 20.0, True),
                          stamp_ns=self.t_ns)

    def servo_joints(self, q: FloatArray) -> RobotState:
        t0 = time.perf_counter()
        if self._left is not None:
            self.between_calls_s.append(t0 - self._left)
        self.q = np.asarray(q, dtype=float).copy()
        self.t_ns += 1_000_000
        st = self.state()
        self._left = time.perf_counter()
        self.robot_s += self._left - t0
        return st

    def follow_joint_trajectory(self, times_s: FloatArray, q: FloatArray) -> None:
        self.q = np.asarray(q[-1], dtype=float).copy()

    def gripper_move(self, width_m: float, speed_mps: float = 0.05) -> None: ...

    def gripper_grasp(self, width_m: float, force_n: float, epsilon_m: float = 0.005) -> bool:
        return True
