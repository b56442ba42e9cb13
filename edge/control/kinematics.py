"""FR3 kinematics on Pinocchio: forward kinematics, the frame Jacobian and damped-least-squares IK.

The model is ``fr3_kinematics.urdf`` next to this file (derived from franky-sim's
``fr3_clean.urdf``, Apache-2.0, see ``NOTICE_fr3_kinematics.txt``). The end-effector
frame is the Franka Hand TCP: the flange (``link8``) turned -45 deg about z, then
``tcp_offset_m`` along the hand's z (0.1034 m, the fingertip centre of the Franka Hand).

IK solves ``min |log(T_base_target^-1 T_base_ee(q))|`` by damped least squares,

    dq = J^T (J J^T + lambda^2 I)^-1 e  +  (I - J^+ J) k_null (q_posture - q),

with ``J`` the 6x7 frame Jacobian in the base-aligned frame at the TCP
(``[v; w] = J dq``), ``e = [p_target - p; log3(R_target R^T)]``, each step clamped to
the joint limits. A target the solver cannot reach from the start and a few seeded
restarts raises :class:`~progvlm.common.errors.UnreachableError`.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pinocchio as pin
from progvlm.common.errors import ConfigError, UnreachableError

FloatArray = npt.NDArray[np.float64]
URDF_PATH = Path(__file__).with_name("fr3_kinematics.urdf")
TCP_OFFSET_M = 0.1034
"""Franka Hand TCP: flange-to-fingertip-centre distance along the hand's z."""
Q_HOME: FloatArray = np.array([0.0, -0.7854, 0.0, -2.3562, 0.0, 1.5708, 0.7854])
"""The Franka ready pose; the default posture of the IK null space."""
_REACH_M = 0.316 + 0.0825 + 0.0825 + 0.384 + 0.088 + 0.107 + TCP_OFFSET_M + 0.01
"""Sum of the FR3 link lengths from the shoulder: past this no iteration is needed."""
_SHOULDER = np.array([0.0, 0.0, 0.333])
LIMIT_MARGIN_RAD = 1e-4
"""Every joint target the edge computes (IK solutions, trajectory samples, fine-control commands) stays
this far inside the joint limits: a driver refuses a target at or past a limit, and a target exactly at
one is one rounding away from past it."""


@dataclass(frozen=True)
class IKResult:
    q: FloatArray
    iterations: int
    """Total DLS iterations over all attempts."""
    attempts: int
    err_pos_m: float
    err_rot_rad: float


def pose_error(T_base_a: FloatArray, T_base_b: FloatArray) -> tuple[float, float]:
    """Position (m) and rotation (rad) distance between two poses."""
    dp = float(np.linalg.norm(T_base_b[:3, 3] - T_base_a[:3, 3]))
    dr = float(np.linalg.norm(pin.log3(T_base_b[:3, :3] @ T_base_a[:3, :3].T)))
    return dp, dr


class Fr3Kinematics:
    """FK, Jacobian and IK for the FR3 TCP. Thread-safe: each thread gets its own Pinocchio data."""

    n_joints = 7

    def __init__(self, tcp_offset_m: float = TCP_OFFSET_M, urdf_path: Path = URDF_PATH) -> None:
        if not 0.0 <= tcp_offset_m <= 0.5:
            raise ConfigError(f"tcp_offset_m must be in [0, 0.5] m, got {tcp_offset_m}")
        self.model = pin.buildModelFromUrdf(str(urdf_path))
        hand = self.model.getFrameId("hand")
        placement = pin.SE3(np.eye(3), np.array([0.0, 0.0, tcp_offset_m]))
        frame = pin.Frame("tcp", self.model.frames[hand].parentJoint, hand,
                          self.model.frames[hand].placement * placement, pin.FrameType.OP_FRAME)
        self.ee_frame = self.model.addFrame(frame)
        self.hand_frame = hand
        self.tcp_offset_m = tcp_offset_m
        self.q_lower: FloatArray = self.model.lowerPositionLimit.copy()
        self.q_upper: FloatArray = self.model.upperPositionLimit.copy()
        self.v_max: FloatArray = self.model.velocityLimit.copy()
        self._local = threading.local()

    @property
    def _data(self) -> pin.Data:
        data = getattr(self._local, "data", None)
        if data is None:
            data = self._local.data = self.model.createData()
        return data

    # --- forward ---------------------------------------------------------------
    def forward(self, q: FloatArray, frame: str = "tcp") -> FloatArray:
        """``T_base_<frame>(q)`` as a 4x4 matrix; ``frame`` is ``tcp`` or any URDF link (``hand``, ``link8``)."""
        fid = self.ee_frame if frame == "tcp" else self.model.getFrameId(frame)
        data = self._data
        pin.framesForwardKinematics(self.model, data, np.asarray(q, dtype=float))
        return np.array(data.oMf[fid].homogeneous)

    def jacobian(self, q: FloatArray) -> FloatArray:
        """6x7 TCP Jacobian, base-aligned at the TCP: ``[v_base; w_base] = J dq``."""
        return self._fk_jacobian(np.asarray(q, dtype=float))[1]

    def _fk_jacobian(self, q: FloatArray) -> tuple[pin.SE3, FloatArray]:
        data = self._data
        pin.computeJointJacobians(self.model, data, q)
        pin.updateFramePlacement(self.model, data, self.ee_frame)
        J = pin.getFrameJacobian(self.model, data, self.ee_frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        return data.oMf[self.ee_frame], J

    def within_limits(self, q: FloatArray, margin: float = 0.0) -> bool:
        q = np.asarray(q, dtype=float)
        return bool(np.all(q >= self.q_lower + margin) and np.all(q <= self.q_upper - margin))

    def clamp(self, q: FloatArray, margin: float = LIMIT_MARGIN_RAD) -> FloatArray:
        return np.clip(q, self.q_lower + margin, self.q_upper - margin)

    # --- inverse -----------------------------------------------------------------
    def ik_step(
        self, q: FloatArray, T_base_target: FloatArray, damping: float = 1e-6, error_damping: float = 1.0,
        q_posture: FloatArray | None = None, k_null: float = 0.0, max_step: float = 0.5,
    ) -> tuple[FloatArray, float, float]:
        """One damped step towards the target: ``(q_next, err_pos_m, err_rot_rad)`` measured at ``q``.

        The damping is ``lambda^2 = damping + error_damping * |e|^2`` (Levenberg-Marquardt in
        Sugihara's form): heavy far from the target, vanishing at it, so the step is robust
        near singularities and converges quadratically at the end. The posture term is
        switched off within 1 mm so it cannot bias the fixed point.
        """
        oMf, J = self._fk_jacobian(q)
        e = np.empty(6)
        e[:3] = T_base_target[:3, 3] - oMf.translation
        e[3:] = pin.log3(T_base_target[:3, :3] @ oMf.rotation.T)
        sq = float(e @ e)
        lam = damping + error_damping * sq
        # Active set: a joint at a limit that the step would push further is frozen and
        # the step re-solved without it, so the others take up its share of the motion.
        J = J.copy()
        for _ in range(3):
            JJt = J @ J.T
            JJt[np.diag_indices(6)] += lam
            dq = J.T @ np.linalg.solve(JJt, e)
            if k_null > 0.0 and q_posture is not None and sq > 1e-6:
                J_pinv = np.linalg.solve(JJt, J).T
                dq += (np.eye(7) - J_pinv @ J) @ (k_null * (q_posture - q))
            edge = 2 * LIMIT_MARGIN_RAD
            blocked = ((q <= self.q_lower + edge) & (dq < 0.0)) | ((q >= self.q_upper - edge) & (dq > 0.0))
            if not blocked.any():
                break
            J[:, blocked] = 0.0
            dq[blocked] = 0.0
        peak = float(np.max(np.abs(dq)))
        if peak > max_step:
            dq *= max_step / peak
        return self.clamp(q + dq), float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))

    def solve_ik(
        self,
        T_base_target: FloatArray,
        q_init: FloatArray,
        *,
        tol_pos_m: float = 1e-5,
        tol_rot_rad: float = 1e-4,
        max_iter: int = 60,
        restarts: int = 16,
        damping: float = 1e-6,
        k_null: float = 0.05,
        q_posture: FloatArray | None = None,
        seed: int = 0,
    ) -> IKResult:
        """Solve IK from ``q_init``, then from seeded random starts; raise ``UnreachableError``."""
        T = np.asarray(T_base_target, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise UnreachableError(f"target must be a finite 4x4 pose, got shape {T.shape}")
        if np.linalg.norm(T[:3, 3] - _SHOULDER) > _REACH_M:
            raise UnreachableError(
                f"target {np.round(T[:3, 3], 3).tolist()} m is beyond the arm's reach ({_REACH_M:.3f} m from the shoulder)"
            )
        posture = Q_HOME if q_posture is None else np.asarray(q_posture, dtype=float)
        rng = np.random.default_rng(seed)
        total, best = 0, (np.inf, np.inf)
        starts = [self.clamp(np.asarray(q_init, dtype=float))]
        for attempt in range(restarts + 1):
            if attempt > 0:
                blend = rng.uniform(self.q_lower, self.q_upper)
                starts.append(self.clamp(0.5 * (blend + posture) if attempt % 2 else blend))
            q = starts[-1]
            # Only the first attempt is pulled towards the posture: near the joint limits
            # that pull is what traps it, so restarts solve the task alone.
            k = k_null if attempt == 0 else 0.0
            for _ in range(max_iter):
                total += 1
                q_next, ep, er = self.ik_step(q, T, damping, 1.0, posture, k)
                if ep < tol_pos_m and er < tol_rot_rad:
                    return IKResult(q, total, attempt + 1, ep, er)
                best = min(best, (ep, er))
                q = q_next
        raise UnreachableError(
            f"IK found no solution within the joint limits after {restarts + 1} starts "
            f"({total} iterations); best residual {best[0] * 1e3:.2f} mm, {np.degrees(best[1]):.2f} deg"
        )
