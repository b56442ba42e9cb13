"""SimRobot: the Robot contract, tracking, wrench convention, grasp assist and faults."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from ground_truth_oracle import R_DOWN, GroundTruthOracle, grasp_from_above
from progvlm.common.errors import ConfigError, JointLimitError, NotConnectedError
from progvlm.edge.interfaces import CAMERAS, ROBOTS
from progvlm.sim.camera import SimCamera
from progvlm.sim.faults import FaultConfig, nudge_direction
from progvlm.sim.robot import SimRobot
from progvlm.sim.tasks.connector_docking import PLUG_HEIGHT_M
from progvlm.sim.transforms import inv_T, make_T
from progvlm.sim.world import Q_HOME


def test_commands_need_connect() -> None:
    robot = SimRobot()
    with pytest.raises(NotConnectedError):
        robot.state()
    with pytest.raises(NotConnectedError):
        robot.servo_joints(Q_HOME)


def test_joint_limit_violation_is_refused_before_moving() -> None:
    with SimRobot() as robot:
        lo, hi = robot.joint_limits()
        before = robot.state()
        bad = Q_HOME.copy()
        bad[3] = hi[3] + 0.01
        with pytest.raises(JointLimitError, match="joint 4"):
            robot.follow_joint_trajectory(np.array([0.5, 1.0]), np.vstack([Q_HOME, bad]))
        with pytest.raises(JointLimitError):
            robot.servo_joints(np.full(7, np.nan))
        after = robot.state()
        assert after.stamp_ns == before.stamp_ns
        np.testing.assert_array_equal(after.q, before.q)


def test_trajectory_tracking_and_servo_period() -> None:
    with SimRobot() as robot:
        q_goal = Q_HOME + np.array([0.3, -0.2, 0.2, 0.3, -0.3, 0.2, 0.5])
        t0 = robot.sim_time_ns()
        robot.follow_joint_trajectory(np.array([1.0, 2.0]), np.vstack([(Q_HOME + q_goal) / 2, q_goal]))
        s = robot.state()
        assert (s.stamp_ns - t0) / 1e9 >= 2.0
        assert np.abs(s.q - q_goal).max() < 5e-4
        assert not s.moving
        assert robot.control_period_s() == pytest.approx(0.001)
        s2 = robot.servo_joints(q_goal)
        assert s2.stamp_ns - s.stamp_ns == 1_000_000


def test_streamed_servo_targets_track_within_half_a_millimetre() -> None:
    with SimRobot() as robot:
        oracle = GroundTruthOracle(robot)
        T0 = robot.state().T_base_ee
        T1 = T0.copy()
        T1[:3, 3] += [0.05, 0.05, -0.1]
        oracle.move_line(T1, speed_mps=0.05)
        err = np.linalg.norm(robot.state().T_base_ee[:3, 3] - T1[:3, 3])
        assert err < 5e-4


def test_wrench_is_the_environment_push_on_the_tool_in_base_frame() -> None:
    with SimRobot() as robot:
        assert np.allclose(robot.state().wrench_ee, 0.0)
        robot.gripper_move(0.0)
        oracle = GroundTruthOracle(robot)
        T = robot.state().T_base_ee.copy()
        T[:3, 3] = [0.45, 0.30, 0.03]  # clear of the task objects
        oracle.move_to(T, 1.5)
        T[2, 3] = 0.0
        assert not oracle.move_line(T, speed_mps=0.01, step_m=0.0005, max_force_n=10.0)
        w = robot.state().wrench_ee
        assert w[2] > 10.0  # the table pushes the fingertips up (+z)
        assert np.linalg.norm(w[:2]) < 0.5 * w[2]
        # the summed wrench is, to the bit, the per-contact force and r x f of each tool contact
        assert np.array_equal(w, _reference_wrench(robot))
        assert np.abs(w[3:]).max() > 0.0


def _reference_wrench(robot: SimRobot) -> np.ndarray:
    w = robot.world
    m, d = w.model, w.data
    tool = set(w.tool_body_ids)
    out = np.zeros(6)
    for i in range(d.ncon):
        c = d.contact[i]
        in1, in2 = int(m.geom_bodyid[c.geom1]) in tool, int(m.geom_bodyid[c.geom2]) in tool
        if in1 == in2:
            continue
        f6 = np.zeros(6)
        mujoco.mj_contactForce(m, d, i, f6)
        f = c.frame.reshape(3, 3).T @ f6[:3]
        f_tool = f if in2 else -f
        out[:3] += f_tool
        out[3:] += np.cross(c.pos - d.site_xpos[w.tcp_site], f_tool)
    return out


def test_gripper_move_and_empty_grasp() -> None:
    with SimRobot() as robot:
        robot.gripper_move(0.05)
        assert robot.state().gripper.width_m == pytest.approx(0.05, abs=5e-4)
        assert robot.gripper_grasp(0.016, force_n=20.0) is False  # nothing between the fingers
        assert not robot.state().gripper.is_grasped
        with pytest.raises(ConfigError, match="width"):
            robot.gripper_move(0.1)
        with pytest.raises(ConfigError, match="force"):
            robot.gripper_grasp(0.02, force_n=500.0)


def held_pose(robot: SimRobot) -> np.ndarray:
    return inv_T(robot.state().T_base_ee) @ robot.world.body_pose("plug")


def test_grasp_assist_holds_the_pose_of_grasp_time_and_releases_on_open() -> None:
    with SimRobot() as robot:
        grasp_from_above(robot, "plug", PLUG_HEIGHT_M - 0.012, 0.016)
        s = robot.state()
        assert s.gripper.is_grasped and s.gripper.force_n == pytest.approx(20.0)
        assert s.gripper.width_m == pytest.approx(0.016, abs=1e-3)
        T_held = held_pose(robot)
        assert abs(T_held[2, 3] - (PLUG_HEIGHT_M - 0.012)) < 5e-4  # EE z points down: bottom 33 mm below
        oracle = GroundTruthOracle(robot)
        T = robot.state().T_base_ee.copy()
        T[:3, 3] += [0.05, -0.05, 0.05]
        oracle.move_to(T, 0.6)
        np.testing.assert_allclose(held_pose(robot), T_held, atol=1e-4)
        robot.gripper_move(0.04)
        assert not robot.state().gripper.is_grasped
        robot.idle(0.5)
        assert robot.world.body_pose("plug")[2, 3] < 0.005  # fell to the table


def test_slip_fault_moves_the_held_pose_after_grasp() -> None:
    faults = FaultConfig(slip_mm=2.0, slip_yaw_deg=4.0)
    with SimRobot("connector-docking", 0, faults=faults) as robot, SimRobot("connector-docking", 0) as clean:
        for r in (robot, clean):
            grasp_from_above(r, "plug", PLUG_HEIGHT_M - 0.012, 0.016)
            r.idle(0.1)
        delta = held_pose(robot) @ inv_T(held_pose(clean))  # in the EE frame
        np.testing.assert_allclose(delta[:3, 3], faults.T_slip()[:3, 3], atol=2e-4)
        yaw = np.degrees(np.arctan2(delta[1, 0], delta[0, 0]))
        assert yaw == pytest.approx(4.0, abs=0.1)


def test_nudge_fault_shifts_the_receptacle_during_the_fine_phase() -> None:
    faults = FaultConfig(nudge_mm=1.5, nudge_trigger_m=0.05)
    with SimRobot("connector-docking", 0, faults=faults) as robot:
        w = robot.world
        p0 = w.body_pose("receptacle")[:3, 3].copy()
        grasp_from_above(robot, "plug", PLUG_HEIGHT_M - 0.012, 0.016)
        np.testing.assert_array_equal(w.body_pose("receptacle")[:3, 3], p0)  # not yet
        goal = w.scene.goals[0]
        T_goal = w.body_pose("receptacle") @ goal.T_fixture_obj
        T_ee = T_goal @ inv_T(held_pose(robot))
        T_ee[2, 3] += 0.03
        GroundTruthOracle(robot).move_to(T_ee, 1.5)
        robot.idle(0.2)
        shift = w.body_pose("receptacle")[:3, 3] - p0
        np.testing.assert_allclose(shift, nudge_direction(0) * 1.5e-3, atol=1e-9)


def test_same_commands_same_trajectory() -> None:
    def run() -> np.ndarray:
        with SimRobot("truss-assembly", 4) as robot:
            oracle = GroundTruthOracle(robot)
            oracle.move_to(make_T(R_DOWN, [0.5, 0.1, 0.2]), 0.5)
            robot.gripper_move(0.03)
            return np.concatenate([robot.world.data.qpos, robot.world.data.qvel])

    np.testing.assert_array_equal(run(), run())


def test_registry_defaults_share_one_world() -> None:
    robot = ROBOTS.resolve("sim")()
    camera = CAMERAS.resolve("sim")()
    assert isinstance(robot, SimRobot) and isinstance(camera, SimCamera)
    assert camera.world is robot.world
    assert robot.world.task_name == "connector-docking" and robot.world.seed == 0


def test_reset_restores_the_seeded_start() -> None:
    with SimRobot("connector-docking", 2) as robot:
        w = robot.world
        q0, plug0 = robot.state().q, w.body_pose("plug")
        grasp_from_above(robot, "plug", PLUG_HEIGHT_M - 0.012, 0.016)
        robot.reset()
        s = robot.state()
        assert s.stamp_ns == 0 and not s.gripper.is_grasped
        assert s.gripper.width_m == pytest.approx(0.08, abs=1e-4)
        np.testing.assert_allclose(s.q, q0, atol=1e-9)
        np.testing.assert_allclose(w.body_pose("plug"), plug0, atol=1e-9)
        grasp_from_above(robot, "plug", PLUG_HEIGHT_M - 0.012, 0.016)  # and it works again
        assert robot.state().gripper.is_grasped
