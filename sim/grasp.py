"""Grasp assist and the tool contact wrench.

**Grasp assist.** Friction-only grasps of small rigid parts in MuJoCo creep by tenths of a
millimetre, which would swamp the sub-millimetre tasks. So when ``gripper_grasp`` closes
with both fingers touching the same movable object, the world's weld equality
``grasp_<object>`` is activated with the relative pose hand->object *as it is at grasp
time* (then moved by the slip fault, if set), and finger-object contacts are switched
off (bit 2 of the object's geom conaffinity) so fingers and weld do not fight. The weld
is released as soon as the gripper opens. The edge is never told the held pose: it
has to perceive it, as with a real gripper.

**Wrench.** ``tool_wrench`` sums the contact forces the environment exerts on the tool
(hand, fingers and an assisted-grasp object) and expresses them in the base frame at
the EE origin: what an ideally gravity- and inertia-compensated wrist F/T sensor
would read.
"""

from __future__ import annotations

import mujoco
import numpy as np
from progvlm.sim.faults import FaultConfig
from progvlm.sim.transforms import FloatArray, inv_T, make_T, mat_to_quat
from progvlm.sim.world import World

_FINGER_BIT = 2


def _contact_force_world(model: mujoco.MjModel, data: mujoco.MjData, i: int) -> FloatArray:
    """Force (world frame) that contact ``i`` exerts on its geom2."""
    f6 = np.zeros(6)
    mujoco.mj_contactForce(model, data, i, f6)
    frame = data.contact[i].frame.reshape(3, 3)
    return np.asarray(frame.T @ f6[:3])


def tool_wrench(world: World, held_body: int | None) -> FloatArray:
    """(fx, fy, fz, tx, ty, tz): environment on tool, base frame, torque about the EE origin."""
    m, d = world.model, world.data
    wrench = np.zeros(6)
    n = d.ncon
    if n == 0:
        return wrench
    # Read once per call, as arrays: this runs every control period (each servo_joints returns a state), and
    # a d.contact[i] wrapper plus np.cross per contact were most of the control loop's Python time.
    con = d.contact
    tool = world.tool_body_mask
    if held_body is not None:
        tool = tool.copy()
        tool[held_body] = True
    in1, in2 = tool[m.geom_bodyid[con.geom1]], tool[m.geom_bodyid[con.geom2]]
    crossing = np.flatnonzero(in1 != in2)
    if crossing.size == 0:
        return wrench
    frames, pos = con.frame, con.pos
    px, py, pz = (float(v) for v in d.site_xpos[world.tcp_site])
    f6 = np.zeros(6)
    for i in crossing.tolist():
        mujoco.mj_contactForce(m, d, i, f6)
        f = frames[i].reshape(3, 3).T @ f6[:3]
        f_tool = f if in2[i] else -f
        wrench[:3] += f_tool
        fx, fy, fz = float(f_tool[0]), float(f_tool[1]), float(f_tool[2])
        rx, ry, rz = float(pos[i, 0]) - px, float(pos[i, 1]) - py, float(pos[i, 2]) - pz
        # r x f written out (np.cross costs ~10 us on 3-vectors); the same float64 products and differences
        wrench[3] += ry * fz - rz * fy
        wrench[4] += rz * fx - rx * fz
        wrench[5] += rx * fy - ry * fx
    return wrench


def finger_contacts(world: World) -> dict[int, set[str]]:
    """Movable-object body id -> which fingers (``"left"``, ``"right"``) touch it."""
    m, d = world.model, world.data
    fingers = {int(m.body("left_finger").id): "left", int(m.body("right_finger").id): "right"}
    out: dict[int, set[str]] = {}
    for i in range(d.ncon):
        c = d.contact[i]
        b1, b2 = int(m.geom_bodyid[c.geom1]), int(m.geom_bodyid[c.geom2])
        for fb, ob in ((b1, b2), (b2, b1)):
            if fb in fingers and ob in world.movable_body_ids:
                out.setdefault(ob, set()).add(fingers[fb])
    return out


def robot_contacts(world: World, held_body: int | None) -> dict[tuple[str, str], float]:
    """``(robot body or held part, other task body) -> contact force (N)`` now: what the arm, hand,
    fingers or the part in hand touch (the table and the held part's own fingers excluded).
    Ground truth for diagnosis only: the edge never sees it."""
    m, d = world.model, world.data
    robot = set(world.arm_body_ids) | ({held_body} if held_body is not None else set())
    task = world.task_body_ids
    out: dict[tuple[str, str], float] = {}
    for i in range(d.ncon):
        c = d.contact[i]
        b1, b2 = int(m.geom_bodyid[c.geom1]), int(m.geom_bodyid[c.geom2])
        for rb, ob in ((b1, b2), (b2, b1)):
            if rb in robot and ob in task and ob != held_body:
                key = (m.body(rb).name, m.body(ob).name)
                out[key] = out.get(key, 0.0) + float(np.linalg.norm(_contact_force_world(m, d, i)))
    return out


SLIP_AFTER_LIFT_M = 0.01


class GraspAssist:
    """Activates and releases the per-object grasp welds of a :class:`World`."""

    def __init__(self, world: World, faults: FaultConfig, enabled: bool = True) -> None:
        self.world = world
        self.faults = faults
        self.enabled = enabled
        self.held_body: int | None = None
        self._slip_pending = False
        self._z_grasp = 0.0
        self._T_hand_ee: FloatArray = np.eye(4)
        self._T_ee_obj: FloatArray = np.eye(4)

    def try_attach(self) -> int | None:
        """Weld the object both fingers touch to the hand; return its body id (or None)."""
        if not self.enabled:
            return None
        touching = [b for b, f in finger_contacts(self.world).items() if f == {"left", "right"}]
        if len(touching) != 1:
            return None
        self.attach(touching[0])
        return touching[0]

    def attach(self, body_id: int) -> None:
        w = self.world
        d = w.data
        T_base_hand = _body_T(d, w.hand_body)
        T_base_obj = _body_T(d, body_id)
        T_hand_ee = inv_T(T_base_hand) @ w.T_base_ee()
        T_ee_obj = inv_T(w.T_base_ee()) @ T_base_obj
        T_hand_obj = T_hand_ee @ T_ee_obj
        eq = w.grasp_eq[body_id]
        self._set_weld(eq, T_hand_obj)
        d.eq_active[eq] = 1
        self._set_finger_contacts(body_id, enabled=False)
        self.held_body = body_id
        # The slip happens under load, once the object is lifted clear: applied at grasp time it
        # would drive a resting object into the table.
        f = self.faults
        self._slip_pending = f.slip_mm != 0 or f.slip_tilt_deg != 0 or f.slip_yaw_deg != 0
        self._z_grasp = float(T_base_obj[2, 3])
        self._T_hand_ee, self._T_ee_obj = T_hand_ee, T_ee_obj

    def _set_weld(self, eq: int, T_hand_obj: FloatArray) -> None:
        m = self.world.model
        m.eq_data[eq, :] = 0.0
        m.eq_data[eq, 3:6] = T_hand_obj[:3, 3]
        m.eq_data[eq, 6:10] = mat_to_quat(T_hand_obj[:3, :3])
        m.eq_data[eq, 10] = 1.0  # torquescale

    def step(self) -> None:
        """Per physics tick: apply the pending slip once the held object is 10 mm above where it was grasped."""
        if self.held_body is None or not self._slip_pending:
            return
        if float(self.world.data.xpos[self.held_body][2]) < self._z_grasp + SLIP_AFTER_LIFT_M:
            return
        self._slip_pending = False
        self._set_weld(self.world.grasp_eq[self.held_body], self._T_hand_ee @ self.faults.T_slip() @ self._T_ee_obj)

    def release(self) -> None:
        if self.held_body is None:
            return
        self.world.data.eq_active[self.world.grasp_eq[self.held_body]] = 0
        self._set_finger_contacts(self.held_body, enabled=True)
        self.held_body = None

    def _set_finger_contacts(self, body_id: int, enabled: bool) -> None:
        m = self.world.model
        for g in range(m.body_geomadr[body_id], m.body_geomadr[body_id] + m.body_geomnum[body_id]):
            if enabled:
                m.geom_conaffinity[g] |= _FINGER_BIT
            else:
                m.geom_conaffinity[g] &= ~_FINGER_BIT


def _body_T(d: mujoco.MjData, body_id: int) -> FloatArray:
    return make_T(d.xmat[body_id].reshape(3, 3).copy(), d.xpos[body_id].copy())
