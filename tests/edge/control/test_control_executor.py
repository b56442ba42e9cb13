"""The executor on the MuJoCo FR3 (SimRobot): coarse accuracy, obstacle via-points, cancel,
grasp verification, and force-guarded insertion that finds a bore 1.5 mm from where it is believed.

Scene graphs come from the test-only *perceived scene stand-in* (ground truth written as
envelopes); the executor itself sees nothing but the scene graph and the robot interface.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from control_scene_standin import (
    BAR_IDS,
    PLUG_ID,
    RECEPTACLE_ID,
    SLOT_IDS,
    perceived_scene_standin,
    perceived_truss_standin,
)
from progvlm.common.actions import validate_call
from progvlm.edge.control.executor import Executor, Progress
from progvlm.edge.control.kinematics import pose_error
from progvlm.edge.control.motion import plan_joint_trajectory
from progvlm.edge.control.targets import tcp_down

sim_devices = pytest.importorskip("progvlm.sim.devices", reason="needs the simulator (issue 3)")
scoring = pytest.importorskip("progvlm.sim.scoring")


def _calls(*specs: tuple[str, dict]) -> list:  # type: ignore[type-arg]
    return [validate_call({"name": n, "args": a}) for n, a in specs]


@pytest.mark.parametrize(("xyz", "yaw"), [((0.45, 0.1, 0.25), 0.0), ((0.55, -0.2, 0.12), 35.0), ((0.35, 0.25, 0.4), -60.0)])
def test_move_to_reaches_within_1mm_and_half_a_degree(xyz: tuple[float, float, float], yaw: float) -> None:
    robot, _ = sim_devices.make_sim("connector-docking", seed=0)
    with robot:
        report = Executor(robot).run(_calls(("move_to", {"x": xyz[0], "y": xyz[1], "z": xyz[2], "yaw_deg": yaw})), None)
        assert report.status == "succeeded", report
        dp, dr = pose_error(robot.state().T_base_ee, tcp_down(np.array(xyz), math.radians(yaw)))
        assert dp < 1e-3 and math.degrees(dr) < 0.5, (dp, math.degrees(dr))
        assert report.measured["pos_error_mm"] < 1.0


def test_move_linear_is_straight_and_exact() -> None:
    robot, _ = sim_devices.make_sim("connector-docking", seed=0)
    with robot:
        p0 = robot.state().T_base_ee[:3, 3].copy()
        path: list[np.ndarray] = []
        ex = Executor(robot, on_progress=lambda p: path.append(p.state.T_base_ee[:3, 3].copy()), feedback_period_s=0.005)
        assert ex.run(_calls(("move_linear", {"dx": 0.08, "dz": -0.1})), None).status == "succeeded"
        p1 = robot.state().T_base_ee[:3, 3]
        np.testing.assert_allclose(p1 - p0, [0.08, 0.0, -0.1], atol=5e-4)
        u = np.array([0.08, 0.0, -0.1]) / np.linalg.norm([0.08, 0.0, -0.1])
        d = np.array(path) - p0
        assert np.max(np.linalg.norm(d - np.outer(d @ u, u), axis=1)) < 1e-3


def test_coarse_move_passes_over_a_distractor_envelope() -> None:
    robot, _ = sim_devices.make_sim("connector-docking", seed=0)
    with robot:
        p0 = robot.state().T_base_ee[:3, 3].copy()
        goal = p0 + np.array([0.2, 0.0, -0.35])
        mid = (p0 + goal) / 2
        obstacle = (float(mid[0]), float(mid[1]), 0.10)  # a tall box top at 0.14 m, right in the way
        scene = perceived_scene_standin(robot.world, distractor=obstacle)
        zs: list[tuple[float, float]] = []
        ex = Executor(robot, on_progress=lambda p: zs.append((float(p.state.T_base_ee[0, 3]), float(p.state.T_base_ee[2, 3]))),
                      feedback_period_s=0.005)
        report = ex.run(_calls(("move_to", {"x": goal[0], "y": goal[1], "z": goal[2]})), scene)
        assert report.status == "succeeded", report
        near = [z for x, z in zs if abs(x - obstacle[0]) < 0.03]
        assert near and min(near) >= 0.10 + 0.04 + ex.config.obstacle_clearance_m - 1e-3


def test_cancel_during_a_move_stops_it() -> None:
    robot, _ = sim_devices.make_sim("connector-docking", seed=0)
    with robot:
        seen: list[Progress] = []
        ex: Executor

        def on_progress(p: Progress) -> None:
            seen.append(p)
            if p.progress > 0.3:
                ex.cancel()

        ex = Executor(robot, on_progress=on_progress, feedback_period_s=0.01)
        goal = (0.6, -0.25, 0.15)
        t_cancel = None
        report = ex.run(_calls(("move_to", {"x": goal[0], "y": goal[1], "z": goal[2], "speed": 0.5})), None)
        assert report.status == "canceled", report
        t_cancel = seen[-1].state.stamp_ns
        st = robot.state()
        assert (st.stamp_ns - t_cancel) * 1e-9 < 0.3, "braking took too long"
        assert np.max(np.abs(st.dq)) < 0.05
        assert np.linalg.norm(st.T_base_ee[:3, 3] - goal) > 0.05, "the move went on to its goal"
        q_stop = st.q.copy()
        for _ in range(100):
            st = robot.servo_joints(q_stop)
        np.testing.assert_allclose(st.q, q_stop, atol=1e-3)  # it stays where it stopped


def test_grasp_of_nothing_is_not_verified() -> None:
    robot, _ = sim_devices.make_sim("connector-docking", seed=0)
    with robot:
        scene = perceived_scene_standin(robot.world)
        plug = scene.objects[0]
        moved = plug.model_copy(update={"mean": np.asarray(plug.mean) + [0.0, 0.08, 0.0]})  # believed 8 cm off
        scene = scene.model_copy(update={"objects": [moved, *scene.objects[1:]]})
        ex = Executor(robot)
        report = ex.run(_calls(("approach", {"object_id": PLUG_ID}), ("grasp", {"object_id": PLUG_ID, "width": 0.016})), scene)
        assert report.status == "failed" and report.error_code == "grasp_failed", report
        assert report.measured["1.finger_width_m"] < 0.005
        assert ex.held is None


def _insert_trial(seed: int, offset_m: float) -> tuple[bool, dict]:  # type: ignore[type-arg]
    robot, _ = sim_devices.make_sim("connector-docking", seed=seed)
    with robot:
        ang = np.random.default_rng(seed).uniform(0, 2 * np.pi)
        scene = perceived_scene_standin(robot.world, bore_offset_m=(offset_m * np.cos(ang), offset_m * np.sin(ang)))
        ex = Executor(robot)
        report = ex.run(_calls(
            ("approach", {"object_id": PLUG_ID, "standoff": 0.05}),
            ("grasp", {"object_id": PLUG_ID, "width": 0.016, "force": 20.0}),
            ("approach", {"object_id": RECEPTACLE_ID, "standoff": 0.03}),
            ("align", {"target_id": RECEPTACLE_ID, "standoff": 0.005}),
        ), scene)
        assert report.status == "succeeded", report
        t0_ns = robot.state().stamp_ns
        report = ex.run(_calls(("insert", {"target_id": RECEPTACLE_ID, "depth": 0.0145, "max_force": 15.0,
                                           "search": "spiral", "search_radius": 0.003})), scene)
        insert_s = (robot.state().stamp_ns - t0_ns) / 1e9
        ok = report.status == "succeeded"
        if ok:
            ok = ex.run(_calls(("release", {}), ("retreat", {"dz": 0.05})), scene).status == "succeeded"
        seated = scoring.seated_states(robot.world)[0]
        return ok and seated.seated, {"report": report, "seated": seated, "insert_s": insert_s}


# One seed in the default suite; the others join the slow suite's 20 trials below (each trial is ~15 s of physics).
@pytest.mark.parametrize("seed", [0, pytest.param(1, marks=pytest.mark.slow), pytest.param(2, marks=pytest.mark.slow)])
def test_insert_finds_a_bore_offset_by_1_5_mm(seed: int) -> None:
    ok, info = _insert_trial(seed, 0.0015)
    assert ok, info
    m = info["report"].measured
    assert m["entry_found"] and 0.0005 < m["search_offset_m"] < 0.003
    assert m["achieved_depth_m"] >= 0.0145 - 1e-4 and m["max_force_n"] <= 15.0 * 1.5
    # the insert's robot time splits at the entry into search and insertion, and adds up to the call's
    t = info["report"].robot_time_s
    assert set(t) == {"search", "insert"} and t["search"] > m["search_time_s"] and t["insert"] > 0.0
    assert abs(t["search"] + t["insert"] - info["insert_s"]) < 1e-9


def test_a_part_stopped_on_an_unmeasured_floor_comes_out_before_the_next_align() -> None:
    """The depth asked for is only a bound (21 mm; the bore is 15 mm): the plug stops on the floor, the
    insert fails as jammed with that floor, and the part is pulled out along the bore's axis as far as it
    went in, so the next attempt's align (sideways, key turned) cannot drag it against the bore wall; the
    next insert to the floor seats it."""
    robot, _ = sim_devices.make_sim("connector-docking", seed=0)
    with robot:
        scene = perceived_scene_standin(robot.world, bore_offset_m=(0.0012, 0.0))  # it lands on the rim
        ex = Executor(robot)
        report = ex.run(_calls(
            ("approach", {"object_id": PLUG_ID, "standoff": 0.05}),
            ("grasp", {"object_id": PLUG_ID, "width": 0.016, "force": 20.0}),
            ("approach", {"object_id": RECEPTACLE_ID, "standoff": 0.03}),
            ("align", {"target_id": RECEPTACLE_ID, "standoff": 0.005}),
            ("insert", {"target_id": RECEPTACLE_ID, "depth": 0.021, "max_force": 15.0, "search": "spiral",
                        "search_radius": 0.002}),
        ), scene)
        assert report.status == "failed" and report.error_code == "jammed", report
        m = report.measured
        floor = float(m["4.floor_depth_m"])
        assert m["4.entry_found"] and abs(floor - 0.015) < 0.002
        assert float(m["4.backed_off_m"]) > float(m["4.achieved_depth_m"])
        report = ex.run(_calls(
            ("align", {"target_id": RECEPTACLE_ID, "standoff": 0.01, "offset_x": 0.001, "yaw_offset_deg": 4.0}),
            ("align", {"target_id": RECEPTACLE_ID, "standoff": 0.005}),
            ("insert", {"target_id": RECEPTACLE_ID, "depth": floor, "max_force": 20.0, "search": "spiral",
                        "search_radius": 0.002}),
            ("release", {}), ("retreat", {"dz": 0.05}),
        ), scene)
        assert report.status == "succeeded", report
        assert scoring.seated_states(robot.world)[0].seated


@pytest.mark.slow
def test_insert_with_1_5_mm_offset_succeeds_in_95_percent_of_20_trials() -> None:
    results = [_insert_trial(seed, 0.0015)[0] for seed in range(100, 120)]
    print(f"insert with a 1.5 mm bore offset: {sum(results)}/20 seated")
    assert sum(results) >= 19, results


def test_truss_bar_is_turned_onto_the_slot_axis_and_found_1_5_mm_along_it() -> None:
    """Long red bar into the left slot; the believed slot is 1.5 mm off along its (unchamfered) axis."""
    robot, _ = sim_devices.make_sim("truss-assembly", seed=1, n_distractors=0)
    with robot:
        scene = perceived_truss_standin(robot.world, slot_offset_along_m=0.0015)
        bar, slot = BAR_IDS["bar_long_red"], SLOT_IDS["slot_left"]
        ex = Executor(robot)
        report = ex.run(_calls(
            ("approach", {"object_id": bar, "standoff": 0.05}),
            ("grasp", {"object_id": bar, "width": 0.016, "force": 30.0}),
            ("approach", {"object_id": slot, "standoff": 0.03}),
            ("align", {"target_id": slot, "standoff": 0.005}),
            ("insert", {"target_id": slot, "depth": 0.013, "max_force": 20.0, "search": "spiral"}),
            ("release", {}), ("retreat", {"dz": 0.05}),
        ), scene)
        assert report.status == "succeeded", report
        assert report.measured["4.entry_found"] and report.measured["4.search_offset_m"] > 0.0008
        left = next(s for s in scoring.seated_states(robot.world) if s.obj == "bar_long_red")
        assert left.seated, left


@pytest.mark.parametrize("speed", [0.2, 1.0])
def test_coarse_joint_moves_respect_the_tcp_speed_cap(speed: float) -> None:
    robot, _ = sim_devices.make_sim("connector-docking", seed=0)
    with robot:
        samples: list[tuple[int, np.ndarray]] = []
        ex = Executor(robot, on_progress=lambda p: samples.append((p.state.stamp_ns, p.state.T_base_ee[:3, 3].copy())),
                      feedback_period_s=0.01)
        report = ex.run(_calls(("move_to", {"x": 0.6, "y": -0.25, "z": 0.15, "speed": speed})), None)
        assert report.status == "succeeded", report
        t = np.array([s[0] for s in samples]) * 1e-9
        p = np.array([s[1] for s in samples])
        v = np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(t)
        assert v.max() <= speed * ex.config.caps.max_speed_mps * 1.1, v.max()


def test_observe_holds_then_waits_for_perception_with_the_flag_up() -> None:
    seen: list[bool] = []
    robot, _ = sim_devices.make_sim("connector-docking", seed=0)
    with robot:
        ex = Executor(robot)
        ex.on_observe = lambda: seen.append(ex.observing.is_set())
        report = ex.run(_calls(("observe", {"hold_s": 0.05})), None)
        assert report.status == "succeeded" and seen == [True] and not ex.observing.is_set()
        assert ex.run(_calls(("retreat", {"dz": 0.01})), None).status == "succeeded" and seen == [True]



def test_a_line_whose_short_wrist_turn_crosses_joint_7s_limit_turns_the_long_way() -> None:
    """Tool down at yaw -150 deg puts joint 7 within 0.01 rad of its limit; a line to yaw 175 deg is a
    35 deg turn the short way, past the limit. Without the long-way turn the line is unreachable."""
    robot, _ = sim_devices.make_sim("connector-docking", seed=0)
    with robot:
        ex = Executor(robot)
        assert ex.run(_calls(("move_to", {"x": 0.45, "y": 0.0, "z": 0.25, "yaw_deg": -150.0})), None).status == "succeeded"
        q7_start = float(robot.state().q[6])
        assert ex.kin.q_upper[6] - q7_start < 0.05
        T = tcp_down(np.array([0.45, 0.0, 0.23]), math.radians(175.0))
        ex.move_line(T, 0.3)
        st = robot.state()
        dp, dr = pose_error(st.T_base_ee, T)
        assert dp < 1e-3 and math.degrees(dr) < 0.5, (dp, math.degrees(dr))
        assert q7_start - float(st.q[6]) > math.pi  # the long way: about 325 deg, not 35
        assert np.all(st.q >= ex.kin.q_lower) and np.all(st.q <= ex.kin.q_upper)


def test_a_coarse_wrist_turn_that_changes_the_arms_posture_keeps_the_tool_up() -> None:
    """From this posture (joint 7 near its lower limit, tool down 14 cm over the table) a 60 deg turn
    of the tool about its axis has IK swing joints 1, 3, 5 and 7 to another posture; interpolating
    joints there sweeps the fingers 10 cm down, into whatever stands under the tool. The coarse
    move must keep the tool on its straight path instead."""
    q_start = np.array([-0.44, 0.57, 0.89, -2.07, -0.62, 2.34, -2.56])
    robot, _ = sim_devices.make_sim("connector-docking", seed=0)
    with robot:
        zs: list[float] = []
        ex = Executor(robot, on_progress=lambda p: zs.append(float(p.state.T_base_ee[2, 3])), feedback_period_s=0.005)
        ex.stream(plan_joint_trajectory(robot.state().q, q_start, 0.3, 0.001), "posture")
        T_start = robot.state().T_base_ee.copy()
        yaw = math.atan2(float(T_start[1, 0]), float(T_start[0, 0])) + math.radians(60.0)
        T_goal = tcp_down(T_start[:3, 3], yaw)
        zs.clear()
        ex.move_coarse(T_goal, 0.3, None)
        dp, dr = pose_error(robot.state().T_base_ee, T_goal)
        assert dp < 1e-3 and math.degrees(dr) < 0.5, (dp, math.degrees(dr))
        assert min(zs) >= T_start[2, 3] - ex.config.coarse_dip_tol_m, (min(zs), T_start[2, 3])


# slow (about 14 s): a whole family scene's coarse path on MuJoCo
@pytest.mark.slow
def test_via_points_clear_the_real_top_of_a_post_not_its_box_top() -> None:
    """A post on a plate: its points reach the enclosing ellipsoid's pole, far above the box top that
    the prism rule gives. A tool passing near it must be lifted clearance above the real top."""
    from progvlm.common import geometry
    from progvlm.common.messages import SceneGraph, SceneObject
    from progvlm.edge.control.obstacles import via_poses
    from progvlm.edge.spatial.ellipsoid import khachiyan

    g = np.linspace(-0.029, 0.029, 15)
    plate = np.array([(x, y, z) for x in g for y in g for z in (0.0, 0.010)])
    a = np.linspace(0.0, 2 * math.pi, 16, endpoint=False)
    post = np.array([(0.006 * math.cos(t), 0.006 * math.sin(t), z) for t in a for z in np.linspace(0.010, 0.104, 12)])
    e = khachiyan(np.vstack([plate, post]) + np.array([0.55, 0.0, 0.0]))
    obj = SceneObject(id=3, category="receptacle", mean=list(e.center), cov=e.shape / geometry.ENCLOSING_SIGMA**2,
                      zone="near")  # type: ignore[arg-type]
    scene = SceneGraph(seq=1, focus=[0.5, 0.0, 0.0], T_base_ee=np.eye(4), objects=[obj])  # type: ignore[arg-type]
    T_from, T_to = tcp_down(np.array([0.45, 0.0, 0.12]), 0.0), tcp_down(np.array([0.65, 0.0, 0.12]), 0.0)
    vias = via_poses(T_from, T_to, scene, set(), 0.0, 0.05, 0.0)
    assert vias and all(T[2, 3] >= 0.104 + 0.05 - 1e-3 for T in vias), [T[2, 3] for T in vias]


def test_a_grasp_whose_fingers_would_land_on_a_neighbour_turns_a_quarter_turn() -> None:
    """A round part with a block standing close along the fingers' closing direction: at the usual yaw
    one finger comes down on the block (family seed 0 closed on such a distractor and carried it off);
    a quarter turn round the fingers close across the free direction. With nothing near, no turn."""
    from progvlm.common.messages import SceneGraph, SceneObject
    from progvlm.edge.control.calls import resolve
    from progvlm.edge.control.obstacles import FINGER_CLEAR_M, finger_clearance_m
    from progvlm.edge.control.targets import Predicted, open_width, tcp_yaw

    def box(i: int, xyz: tuple[float, float, float], half: tuple[float, float, float]) -> SceneObject:
        return SceneObject(id=i, category="unknown", mean=list(xyz), zone="near",
                           cov=np.diag([(h / math.sqrt(3.0)) ** 2 for h in half]))  # type: ignore[arg-type]

    part = box(1, (0.5, 0.0, 0.02), (0.008, 0.0079, 0.02))
    call = validate_call({"name": "grasp", "args": {"object_id": 1, "width": 0.016, "force": 20.0}}, "fine")
    pred = Predicted(tcp_down(np.array([0.5, 0.0, 0.1]), 0.0), None)
    free = resolve(call, SceneGraph(seq=1, focus=[0.5, 0.0, 0.0], T_base_ee=np.eye(4), objects=[part]), pred, 0.0)
    yaw0 = tcp_yaw(free.poses[1])
    # the block beside the part, where the TCP's y (the closing direction) points at yaw0
    y_dir = np.array([math.sin(yaw0), -math.cos(yaw0)])
    cx, cy = np.array([0.5, 0.0]) + 0.03 * y_dir
    block = box(2, (float(cx), float(cy), 0.02), (0.01, 0.01, 0.02))
    scene = SceneGraph(seq=1, focus=[0.5, 0.0, 0.0], T_base_ee=np.eye(4), objects=[part, block])
    p = free.poses[1][:3, 3]
    assert finger_clearance_m(p, yaw0, open_width(0.016), scene, {1}, 0.0) < 0.0
    plan = resolve(call, scene, pred, 0.0)
    yaw = tcp_yaw(plan.poses[1])
    assert abs(math.cos(yaw - yaw0)) < 1e-6  # a quarter turn
    assert finger_clearance_m(plan.poses[1][:3, 3], yaw, open_width(0.016), scene, {1}, 0.0) >= FINGER_CLEAR_M
