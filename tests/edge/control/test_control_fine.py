"""The fine insertion phases on a kinematic arm over a plate with a bore (force = stiffness x
penetration, :mod:`progvlm.bench.bore_plate`): spiral and lateral search, no entry, no contact, jam back-off."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from progvlm.bench.bore_plate import KinematicArmOnBorePlate
from progvlm.common.errors import CanceledError, ContactError
from progvlm.edge.control import fine
from progvlm.edge.control.config import ControlConfig
from progvlm.edge.control.kinematics import Q_HOME, Fr3Kinematics
from progvlm.edge.control.targets import tcp_down

KIN = Fr3Kinematics()
TIP, Z0 = 0.03, 0.02
T0 = tcp_down(np.array([0.5, 0.0, Z0 + TIP + 0.004]), 0.0)
Q0 = KIN.solve_ik(T0, Q_HOME).q


def _run(hole_xy: tuple[float, float], *, search: str = "spiral", radius: float = 0.003, depth: float = 0.012,
         hole_depth: float = 0.015, z_surface: float = Z0, cancel: threading.Event | None = None,
         stiffness: float = 1e4) -> dict:
    robot = KinematicArmOnBorePlate(KIN, Q0, TIP, np.array([0.5 + hole_xy[0], hole_xy[1], Z0]), z_surface,
                                    hole_depth, stiffness_n_per_m=stiffness)
    servo = fine.CartesianServo(robot, KIN, Q0, T0[:3, :3], cancel or threading.Event(), 1e9)
    return fine.insert(servo, ControlConfig(), T0[:3, 3], np.array([0.0, 0.0, -1.0]), depth=depth, max_force=15.0,
                       search=search, search_radius=radius, expected_entry_tcp=np.array([0.5, 0.0, Z0 + TIP]),
                       dt=0.001) | {"robot": robot}


@pytest.mark.parametrize("search", ["spiral", "lateral"])
def test_search_finds_an_offset_bore_and_reports_the_offset(search: str) -> None:
    m = _run((0.0012, -0.0009), search=search)
    assert m["entry_found"] and m["achieved_depth_m"] >= 0.012
    np.testing.assert_allclose([m["search_offset_x_m"], m["search_offset_y_m"]], [0.0012, -0.0009], atol=4e-4)
    assert 2.0 < m["contact_force_n"] < 10.0 and m["jams"] == 0


def test_bore_outside_the_search_radius_is_no_entry_with_measurements() -> None:
    with pytest.raises(ContactError) as info:
        _run((0.004, 0.0), radius=0.002)
    assert info.value.code == "no_entry"
    assert info.value.measured["contact_force_n"] > 2.0 and info.value.measured["search_time_s"] > 0.5


def test_nothing_under_the_part_is_no_contact() -> None:
    with pytest.raises(ContactError) as info:
        _run((0.0, 0.0), z_surface=-0.1)
    assert info.value.code == "no_contact"


def test_a_shallow_bore_jams_backs_off_and_gives_up_once_it_stops_on_a_floor() -> None:
    with pytest.raises(ContactError) as info:
        _run((0.0005, 0.0), hole_depth=0.006, depth=0.012)
    assert info.value.code == "jammed"
    # it stopped at one depth after a back-off: that depth is the bore's floor (the cloud's next try goes
    # there), and more back-offs would only stop on it again
    assert info.value.measured["jams"] == 2 < ControlConfig().fine.max_jams + 1
    assert info.value.measured["max_force_n"] <= 15.0 * 1.5
    assert abs(info.value.measured["floor_depth_m"] - 0.006) < 0.0015
    assert "on_floor" not in info.value.measured


def test_a_floor_at_the_perceived_opening_depth_is_seated_however_deep_the_bound() -> None:
    robot = KinematicArmOnBorePlate(KIN, Q0, TIP, np.array([0.5005, 0.0, Z0]), Z0, 0.006)
    servo = fine.CartesianServo(robot, KIN, Q0, T0[:3, :3], threading.Event(), 1e9)
    m = fine.insert(servo, ControlConfig(), T0[:3, 3], np.array([0.0, 0.0, -1.0]), depth=0.012, max_force=15.0,
                    search="spiral", search_radius=0.003, expected_entry_tcp=np.array([0.5, 0.0, Z0 + TIP]),
                    dt=0.001, opening_depth_m=0.0062)
    assert m["on_floor"] is True and abs(m["floor_depth_m"] - 0.006) < 0.0015 and m["entry_found"]
    # a floor that is not the perceived one (a part wedged half way) stays a jam
    robot = KinematicArmOnBorePlate(KIN, Q0, TIP, np.array([0.5005, 0.0, Z0]), Z0, 0.006)
    servo = fine.CartesianServo(robot, KIN, Q0, T0[:3, :3], threading.Event(), 1e9)
    with pytest.raises(ContactError) as info:
        fine.insert(servo, ControlConfig(), T0[:3, 3], np.array([0.0, 0.0, -1.0]), depth=0.012, max_force=15.0,
                    search="spiral", search_radius=0.003, expected_entry_tcp=np.array([0.5, 0.0, Z0 + TIP]),
                    dt=0.001, opening_depth_m=0.011)
    assert info.value.code == "jammed"


def test_bottoming_out_within_a_millimetre_counts_as_seated() -> None:
    m = _run((0.0, 0.0), hole_depth=0.0115, depth=0.012)
    assert m["entry_found"] and m["achieved_depth_m"] > 0.011


def test_cancel_stops_the_fine_loop_at_once() -> None:
    ev = threading.Event()
    ev.set()
    with pytest.raises(CanceledError):
        _run((0.001, 0.0), cancel=ev)


def test_spiral_pattern_has_the_configured_pitch_and_radius() -> None:
    pts = np.array(fine.search_offsets("spiral", 0.003, 0.0005, 1e-5))
    r = np.linalg.norm(pts, axis=1)
    assert r.max() <= 0.003 + 1e-5 and np.all(np.linalg.norm(np.diff(pts, axis=0), axis=1) < 2e-5)
    theta = np.unwrap(np.arctan2(pts[1:, 1], pts[1:, 0]))
    turns = (theta[-1] - theta[0]) / (2 * np.pi)
    assert abs(r.max() / turns - 0.0005) < 5e-5


def test_direct_entry_that_stops_at_first_touch_has_bottomed() -> None:
    """No rim contact (the bore is right under the part); the perceived entry is off, so the
    depth falls short of the request, but the part stopped where it first touched: the bottom."""
    # (short by more than bottom_tol_m, or the stall would count as the goal depth reached)
    m = _run((0.0, 0.0), hole_depth=0.012, depth=0.0165, stiffness=1e5)  # a stiff bottom, as a real one is
    assert m["bottomed"] is True and m["contact_below_entry_m"] > 0.01 and m["jams"] == 0


def test_slot_search_sweeps_the_slot_length_only() -> None:
    ds = 0.006 * 0.001
    pts = np.array(fine.search_offsets("slot", 0.006, 0.0005, ds, (0.6, 0.8)))
    assert np.allclose(pts[0], 0.0)
    along = pts @ np.array([0.6, 0.8])
    across = pts @ np.array([-0.8, 0.6])
    assert np.abs(across).max() < 1e-12 and along.max() == pytest.approx(0.006) and along.min() == pytest.approx(-0.006)
    assert np.abs(np.diff(along)).max() <= ds + 1e-12  # one control step apart, so no opening is jumped over
    assert abs(along[len(along) // 4]) > 0.004  # out to one end first, then the other


class _KeyedBorePlate(KinematicArmOnBorePlate):
    """The bore takes the part only with the wrist turned within ``tol_rad`` of ``key_yaw_rad`` (a polygon or a key)."""

    def __init__(self, *args: object, key_yaw_rad: float, tol_rad: float, **kw: object) -> None:
        super().__init__(*args, **kw)  # type: ignore[arg-type]
        self.key, self.tol = key_yaw_rad, tol_rad

    def state(self):  # type: ignore[no-untyped-def]
        st = super().state()
        T = st.T_base_ee
        yaw = np.arctan2(T[1, 0], T[0, 0])
        off = (yaw - self.key + np.pi) % (2 * np.pi) - np.pi
        if abs(off) > self.tol:  # turned off: it rests on the rim
            p_tip = T[:3, 3] - [0.0, 0.0, self.tip]
            fz = self.k * max(0.0, self.z0 - p_tip[2])
            st = st.__class__(q=st.q, dq=st.dq, T_base_ee=T, wrench_ee=np.array([0, 0, fz, 0, 0, 0.0]),
                              gripper=st.gripper, stamp_ns=st.stamp_ns)
        return st


def test_the_twist_search_turns_a_part_a_quarter_off_into_its_opening_and_reports_the_turn() -> None:
    yaw0 = float(np.arctan2(T0[1, 0], T0[0, 0]))
    robot = _KeyedBorePlate(KIN, Q0, TIP, np.array([0.5, 0.0, Z0]), Z0, 0.015, capture_m=0.001,
                            key_yaw_rad=yaw0 - np.radians(25.0), tol_rad=np.radians(2.0))
    servo = fine.CartesianServo(robot, KIN, Q0, T0[:3, :3], threading.Event(), 1e9)
    m = fine.insert(servo, ControlConfig(), T0[:3, 3], np.array([0.0, 0.0, -1.0]), depth=0.012, max_force=15.0,
                    search="twist", search_radius=0.0, expected_entry_tcp=np.array([0.5, 0.0, Z0 + TIP]),
                    dt=0.001, twist_rad=np.radians(45.0))
    assert m["entry_found"] and m["achieved_depth_m"] >= 0.012
    assert abs(m["twist_yaw_deg"] + 25.0) < 3.0
    # the spiral at the part's own turn finds nothing, however wide
    robot = _KeyedBorePlate(KIN, Q0, TIP, np.array([0.5, 0.0, Z0]), Z0, 0.015, capture_m=0.001,
                            key_yaw_rad=yaw0 - np.radians(25.0), tol_rad=np.radians(2.0))
    servo = fine.CartesianServo(robot, KIN, Q0, T0[:3, :3], threading.Event(), 1e9)
    with pytest.raises(ContactError) as info:
        fine.insert(servo, ControlConfig(), T0[:3, 3], np.array([0.0, 0.0, -1.0]), depth=0.012, max_force=15.0,
                    search="spiral", search_radius=0.002, expected_entry_tcp=np.array([0.5, 0.0, Z0 + TIP]),
                    dt=0.001)
    assert info.value.code == "no_entry"


def test_twist_angles_go_out_to_the_limit_both_ways_nearest_first() -> None:
    t = np.array(fine.twist_angles(0.5, 0.01))
    assert t[0] == 0.0 and t.max() == pytest.approx(0.5) and t.min() == pytest.approx(-0.5)
    assert np.abs(np.diff(t)).max() <= 0.01 + 1e-12 and np.argmax(t) < np.argmin(t)
    assert fine.twist_angles(0.0, 0.01) == [0.0]


def test_a_contact_below_an_unmeasured_entry_is_searched_from_not_taken_for_entered() -> None:
    """The entry read from the target's top (no opening perceived) may be above the rim: touching below it
    is touching the rim as likely as having gone in, so it is no entry and no bottom until a drop says so."""
    robot = KinematicArmOnBorePlate(KIN, Q0, TIP, np.array([0.5 + 0.004, 0.0, Z0 - 0.006]), Z0 - 0.006, 0.015)
    servo = fine.CartesianServo(robot, KIN, Q0, T0[:3, :3], threading.Event(), 1e9)
    with pytest.raises(ContactError) as info:  # the rim is 6 mm below the top read, the bore 4 mm aside
        fine.insert(servo, ControlConfig(), T0[:3, 3], np.array([0.0, 0.0, -1.0]), depth=0.012, max_force=15.0,
                    search="spiral", search_radius=0.002, expected_entry_tcp=np.array([0.5, 0.0, Z0 + TIP]),
                    dt=0.001, entry_measured=False)
    assert info.value.code == "no_entry" and info.value.measured["contact_below_entry_m"] > 0.004
    assert info.value.measured["entry_found"] is False
