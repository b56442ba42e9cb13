"""Force-guarded fine motion at the control rate, driven by the wrist wrench through ``Robot.servo_joints``.

:class:`CartesianServo` turns a commanded TCP position (orientation held) into one
joint target per cycle: one damped-least-squares step from the last commanded ``q``,
so the per-cycle cost is one Pinocchio Jacobian and a 6x6 solve.

:func:`insert` runs the fine insertion, with ``a`` the insertion direction and
``F_ax = -(f . a)`` the axial force the environment pushes back with:

1. *guarded approach*: move along ``a`` until ``F_ax > contact_force_n``;
2. *search* (spiral or lateral raster, pitch ``spiral_pitch_m``, radius ``search_radius``; or a
   ``twist`` about the insertion axis, at ``twist_speed_rps``, for a part whose turn is off):
   hold ``search_force_n`` axially by admittance (``v_ax = k (F_target - F_ax)``) while the
   pattern moves sideways; a drop of ``drop_m`` below the contact height means the
   entry is found (the pattern pauses on any partial drop so the part can fall in);
3. *compliant insertion*: advance along ``a`` while ``F_ax`` stays under ``max_force``,
   yielding sideways to lateral force (``v_lat = c f_lat``);
4. *jam*: no depth progress for ``jam_time_s`` at the force limit backs off
   ``jam_backoff_m`` and retries, up to ``max_jams`` times; when every retry stopped within half a
   back-off of the same depth, that depth is reported as ``floor_depth_m`` (the opening's floor,
   when the commanded depth was only a bound on it); when it matches the opening's perceived depth
   (rim to floor) the part is seated there (``on_floor``). A part that went in without
   touching the rim and stops where it first touched has reached the bottom
   (``bottomed``; its depth is then measured from the perceived entry, not from contact).

The result's ``measured`` holds the contact force, the search offset, the achieved
depth and the jam count, so the cloud can adapt its next attempt.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from progvlm.common.errors import CanceledError, ContactError
from progvlm.edge.control.config import ControlConfig
from progvlm.edge.control.kinematics import LIMIT_MARGIN_RAD, FloatArray, Fr3Kinematics
from progvlm.edge.interfaces import Robot, RobotState


@dataclass
class CycleStats:
    """Wall time the controller spends per cycle, excluding the robot call."""

    n: int = 0
    total_s: float = 0.0
    worst_s: float = 0.0
    samples: list[float] = field(default_factory=list)

    def add(self, dt: float) -> None:
        self.n += 1
        self.total_s += dt
        self.worst_s = max(self.worst_s, dt)
        if len(self.samples) < 100_000:
            self.samples.append(dt)


class CartesianServo:
    """Per-cycle differential IK on the commanded configuration; orientation fixed at ``R_base_tcp``."""

    def __init__(self, robot: Robot, kin: Fr3Kinematics, q_start: FloatArray, R_base_tcp: FloatArray,
                 cancel: threading.Event, guard_force_n: float,
                 on_cycle: Callable[[RobotState], None] | None = None) -> None:
        self.robot, self.kin = robot, kin
        self.q_cmd = np.asarray(q_start, dtype=float).copy()
        self.R = np.asarray(R_base_tcp, dtype=float)
        self.cancel, self.guard = cancel, guard_force_n
        self.on_cycle = on_cycle
        self.stats = CycleStats()
        self._data = kin.model.createData()
        self._e = np.empty(6)
        self._lo, self._hi = kin.q_lower + LIMIT_MARGIN_RAD, kin.q_upper - LIMIT_MARGIN_RAD
        self._diag = np.diag_indices(6)

    def step(self, p_cmd: FloatArray) -> RobotState:
        """Command one cycle towards TCP position ``p_cmd``; return the state after it."""
        t0 = time.perf_counter()
        if self.cancel.is_set():
            raise CanceledError("canceled during a fine motion")
        m, d, fid = self.kin.model, self._data, self.kin.ee_frame
        pin.computeJointJacobians(m, d, self.q_cmd)
        pin.updateFramePlacement(m, d, fid)
        J = pin.getFrameJacobian(m, d, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        o = d.oMf[fid]
        e = self._e
        e[:3] = p_cmd - o.translation
        e[3:] = pin.log3(self.R @ o.rotation.T)
        JJt = J @ J.T
        JJt[self._diag] += 1e-6
        self.q_cmd = np.minimum(np.maximum(self.q_cmd + J.T @ np.linalg.solve(JJt, e), self._lo), self._hi)
        self.stats.add(time.perf_counter() - t0)
        state = self.robot.servo_joints(self.q_cmd)
        w = state.wrench_ee
        f = math.sqrt(float(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]))
        if f > self.guard:
            raise ContactError(f"wrist force {f:.1f} N exceeded the cap {self.guard} N", "over_force", {"force_n": f})
        if self.on_cycle is not None:
            self.on_cycle(state)
        return state


def _basis(a: FloatArray) -> tuple[FloatArray, FloatArray]:
    u = np.cross(a, [0.0, 1.0, 0.0] if abs(a[0]) > 0.9 else [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    return u, np.cross(a, u)


def _rot_about(a: FloatArray, angle: float) -> FloatArray:
    """Rotation by ``angle`` about the unit axis ``a`` (Rodrigues)."""
    out: FloatArray = pin.exp3(np.asarray(a, dtype=float) * angle)
    return out


def twist_angles(limit_rad: float, step_rad: float) -> list[float]:
    """Turns of the ``twist`` search, ``step_rad`` apart: 0 -> +limit -> -limit -> 0, nearest first."""
    if limit_rad <= 0.0:
        return [0.0]
    step = max(step_rad, 1e-6)
    ts = np.concatenate([np.arange(0.0, limit_rad, step), np.arange(limit_rad, -limit_rad, -step),
                         np.arange(-limit_rad, step / 2, step)])
    return [float(t) for t in ts]


def search_offsets(kind: str, radius: float, pitch: float, ds: float,
                   line_uv: tuple[float, float] = (1.0, 0.0)) -> list[tuple[float, float]]:
    """Lateral offsets of the search pattern, ``ds`` apart along the path (first at 0, 0).

    ``slot``: a slot's V-guides centre the part across it, but its straight end walls leave
    only the clearance along it, so the search sweeps the line ``line_uv`` (the slot's length
    direction in the pattern's basis) out to ``±radius``, nearest offsets first."""
    pts: list[tuple[float, float]] = [(0.0, 0.0)]
    if kind == "slot":
        lu, lv = line_uv
        step = max(ds, 1e-6)
        ts = np.concatenate([np.arange(step, radius, step), np.arange(radius, -radius, -step),
                             np.arange(-radius, step / 2, step)])  # 0 -> +r -> -r -> 0
        pts.extend((float(t * lu), float(t * lv)) for t in ts)
        return pts
    if kind == "spiral":  # Archimedean r = b theta, b = pitch / 2 pi, constant path speed
        b, theta = pitch / (2 * math.pi), 0.0
        while b * theta <= radius:
            theta += ds / max(b * theta, pitch / 2)
            r = b * theta
            pts.append((r * math.cos(theta), r * math.sin(theta)))
    elif kind == "lateral":  # boustrophedon raster over the square of half-side radius
        rows = np.arange(-radius, radius + 1e-12, pitch)
        for i, y in enumerate(rows):
            xs = np.arange(-radius, radius + 1e-12, ds)
            for x in xs if i % 2 == 0 else xs[::-1]:
                pts.append((float(x), float(y)))
    return pts


def insert(servo: CartesianServo, config: ControlConfig, p_tcp_start: FloatArray, a: FloatArray, *,
           depth: float, max_force: float, search: str, search_radius: float, expected_entry_tcp: FloatArray,
           dt: float, line_dir: FloatArray | None = None,
           opening_depth_m: float | None = None, twist_rad: float = 0.0,
           entry_measured: bool = True) -> dict[str, float | bool]:
    """Run the four phases from the current pose (TCP at ``p_tcp_start``); return measured data or raise.
    ``line_dir``: the slot's length direction (base frame), for the ``slot`` search. ``opening_depth_m``:
    the opening's rim-to-floor depth as perceived; a floor found (every back-off stops at one depth)
    within ``bottom_tol_m`` of it is the part seated on that floor, however deep ``depth`` asked for.
    ``twist``: the search turns the part about the insertion axis, out to ``twist_rad`` either way, while
    it presses on the rim (a polygon or a key that is a turn off finds its opening as it comes round).
    ``entry_measured``: the expected entry is a perceived opening; when it is only the target's top, a
    contact below it says nothing of having entered (the rim may be lower than the top read), so the
    search runs from the contact."""
    g = config.fine
    a = np.asarray(a, dtype=float) / np.linalg.norm(a)
    u, v = _basis(a)
    meas: dict[str, float | bool] = {"entry_found": False, "jams": 0, "max_force_n": 0.0}
    p_cmd = np.asarray(p_tcp_start, dtype=float).copy()
    # The budget is for contact, search and jams; travelling the depth itself comes on top of it.
    t_budget = int((g.max_fine_s + depth / g.insert_speed_mps) / dt)
    cycles = 0

    def tick(p: FloatArray) -> tuple[RobotState, float, FloatArray]:
        nonlocal cycles
        cycles += 1
        if cycles > t_budget:
            raise ContactError(f"fine insertion ran out of its {g.max_fine_s} s budget", "timeout", dict(meas))
        st = servo.step(p)
        f = st.wrench_ee[:3] - bias
        f_ax = -float(f @ a)
        meas["max_force_n"] = max(float(meas["max_force_n"]), f_ax)
        return st, f_ax, f + f_ax * a  # (state, axial, lateral force)

    # Tare: the sensor's reading in free air is its bias (a real F/T sensor drifts).
    bias = np.zeros(3)
    samples = [servo.step(p_cmd).wrench_ee[:3] for _ in range(10)]
    bias = np.mean(samples, axis=0)

    # 1. guarded approach
    travelled, f_ax = 0.0, 0.0
    st = servo.robot.state()
    while f_ax < g.contact_force_n:
        if travelled > g.max_approach_m:
            raise ContactError(f"no contact within {g.max_approach_m * 1e3:.0f} mm of guarded approach",
                               "no_contact", dict(meas))
        p_cmd = p_cmd + a * g.approach_speed_mps * dt
        travelled += g.approach_speed_mps * dt
        st, f_ax, _ = tick(p_cmd)
    p_contact = st.T_base_ee[:3, 3].copy()
    meas["contact_force_n"] = f_ax
    # Where the contact is relative to the expected entry (positive: below it, i.e. already in).
    below_entry = float((p_contact - expected_entry_tcp) @ a)
    meas["contact_below_entry_m"] = below_entry
    p_ref = p_contact  # depth is measured from here
    lateral0 = p_cmd.copy()

    # 2. search, unless the part is already past the entry
    if below_entry > 3.0 * g.drop_m and entry_measured:
        meas["entry_found"] = True
        p_ref = expected_entry_tcp
    else:
        ld = np.asarray(line_dir, dtype=float) if line_dir is not None else u
        pattern = search_offsets(search, search_radius, g.spiral_pitch_m, g.search_speed_mps * dt,
                                 (float(ld @ u), float(ld @ v)))
        turns = twist_angles(twist_rad, g.twist_speed_rps * dt) if search == "twist" else [0.0]
        R0 = servo.R.copy()
        if search == "twist":
            pattern = [(0.0, 0.0)] * len(turns)
        k = 0
        t_search = paused = 0
        pause_max = int(0.3 / dt)
        while True:
            drop = float((st.T_base_ee[:3, 3] - p_contact) @ a)
            if drop > g.drop_m:
                meas["entry_found"] = True
                break
            # Pause the pattern while the part is starting to fall in, but not for ever:
            # a part caught on an edge resumes the search after 0.3 s.
            paused = paused + 1 if drop >= 0.3 * g.drop_m else 0
            if paused == 0 or paused > pause_max:
                k += 1
                if k >= len(pattern):
                    meas["search_time_s"] = t_search * dt
                    raise ContactError(f"no entry within {search_radius * 1e3:.1f} mm ({search} search)",
                                       "no_entry", dict(meas))
            ox, oy = pattern[min(k, len(pattern) - 1)]
            if search == "twist":
                servo.R = _rot_about(a, turns[min(k, len(turns) - 1)]) @ R0
            v_ax = min(max(g.admittance_mps_per_n * (g.search_force_n - f_ax), -0.005), 0.01)
            p_ax = float((p_cmd - lateral0) @ a) + v_ax * dt
            p_cmd = lateral0 + ox * u + oy * v + p_ax * a
            st, f_ax, _ = tick(p_cmd)
            t_search += 1
        meas["search_time_s"] = t_search * dt
        if search == "twist":  # the turn it entered at, as a yaw about base z (the cloud keeps it)
            meas["twist_yaw_deg"] = math.degrees(float(a[2]) * turns[min(k, len(turns) - 1)])
    meas["entry_time_s"] = cycles * dt  # where the fine time splits into search and insertion
    off = st.T_base_ee[:3, 3] - p_contact
    off -= (off @ a) * a
    meas["search_offset_x_m"], meas["search_offset_y_m"] = float(off[0]), float(off[1])
    meas["search_offset_m"] = float(np.linalg.norm(off))

    # 3./4. compliant insertion with jam back-off
    best, since_best = 0.0, 0
    stops: list[float] = []
    jam_cycles = int(g.jam_time_s / dt)
    direct = p_ref is expected_entry_tcp
    first_stop = float((st.T_base_ee[:3, 3] - p_ref) @ a)
    while True:
        achieved = float((st.T_base_ee[:3, 3] - p_ref) @ a)
        meas["achieved_depth_m"] = achieved
        if achieved >= depth:
            break
        if achieved > best + 1e-4:
            best, since_best = achieved, 0
        else:
            since_best += 1
        if since_best > jam_cycles:
            if achieved >= depth - g.bottom_tol_m:
                break  # bottomed out close to the goal depth: seated
            if direct and achieved < first_stop + 0.0005:
                # Went in without touching the rim and stopped where it first touched: the bottom.
                # Depth is then only as good as the perceived entry height, so say so.
                meas["bottomed"] = True
                break
            meas["jams"] = int(meas["jams"]) + 1
            stops.append(achieved)
            if len(stops) > 1 and max(stops) - min(stops) <= g.jam_backoff_m / 2:
                meas["floor_depth_m"] = max(stops)
                if opening_depth_m is not None and abs(max(stops) - opening_depth_m) <= g.bottom_tol_m:
                    meas["on_floor"] = True  # the floor perception measured: seated, not jammed
                    break
            else:
                meas.pop("floor_depth_m", None)
            if int(meas["jams"]) > g.max_jams or "floor_depth_m" in meas:
                # (a floor found ends the try: every further back-off would stop on it again)
                raise ContactError(f"jammed at {achieved * 1e3:.1f} mm of {depth * 1e3:.1f} mm after "
                                   f"{int(meas['jams']) - 1} back-offs", "jammed", dict(meas))
            p_back = p_cmd - a * g.jam_backoff_m
            for _ in range(int(0.15 / dt)):
                p_cmd = p_cmd + (p_back - p_cmd) * 0.05
                st, f_ax, _ = tick(p_cmd)
            since_best = 0
            continue
        v_ax = g.insert_speed_mps if f_ax < 0.7 * max_force else g.admittance_mps_per_n * (0.7 * max_force - f_ax)
        v_ax = min(max(v_ax, -0.01), g.insert_speed_mps)
        st, f_ax, f_lat = tick(p_cmd)
        p_cmd = p_cmd + a * v_ax * dt + g.lateral_compliance_mps_per_n * f_lat * dt
        if f_ax > max_force * 1.5:
            raise ContactError(f"axial force {f_ax:.1f} N far above the limit {max_force} N", "over_force",
                               dict(meas))
    # Relax: stop pushing, hold where the part is.
    p_hold = st.T_base_ee[:3, 3].copy()
    for _ in range(int(0.05 / dt)):
        p_cmd = p_cmd + (p_hold - p_cmd) * 0.1
        st, f_ax, _ = tick(p_cmd)
    meas["final_force_n"] = f_ax
    meas["achieved_depth_m"] = float((st.T_base_ee[:3, 3] - p_ref) @ a)
    meas["fine_time_s"] = cycles * dt
    return meas


def back_off(servo: CartesianServo, a: FloatArray, distance_m: float, dt: float, speed_mps: float = 0.01) -> None:
    """Withdraw ``distance_m`` against the insertion direction ``a`` (after a failed fine primitive)."""
    st = servo.robot.state()
    p = st.T_base_ee[:3, 3].copy()
    goal = p - np.asarray(a, dtype=float) * distance_m
    n = max(int(distance_m / speed_mps / dt), 1)
    for k in range(1, n + 1):
        servo.step(p + (goal - p) * (k / n))
