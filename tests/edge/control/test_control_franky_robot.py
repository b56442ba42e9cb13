"""FrankyRobot against franky-sim's libfranka-protocol server (MuJoCo), started here on loopback.

The server runs in a spawned child bound to a random 127.x.y.z address (port 1337, TCP
and UDP, as libfranka expects), lives at most ``_SERVER_LIFETIME_S`` and is terminated at
teardown. Only the driver boundary is "simulated": franky and libfranka run for real.
"""

from __future__ import annotations

import multiprocessing as mp
import random
from collections.abc import Iterator

import numpy as np
import pytest
from progvlm.common.actions import validate_call
from progvlm.edge.control.config import ControlConfig
from progvlm.edge.control.executor import Executor
from progvlm.edge.control.kinematics import Fr3Kinematics
from progvlm.edge.control.targets import tcp_down

pytest.importorskip("franky", reason="needs franky-control")
pytest.importorskip("franky_sim", reason="needs franky-sim")
_SERVER_LIFETIME_S = 150.0


def _serve(hosts: list[str], ready: mp.Queue, lifetime_s: float) -> None:  # runs in the child
    import time

    import franky_sim
    from franky_sim.mujoco_simulator import MujocoSimulator

    with MujocoSimulator(enable_visualization=False) as sim:
        robot = sim.add_robot()
        with franky_sim.SimulationServer(sim, hostname_candidates=hosts) as server:
            ready.put(robot.hostname)
            server.run_async()
            time.sleep(lifetime_s)  # deliberate: the simulated robot server's lifetime


@pytest.fixture(scope="module")
def franka_host() -> Iterator[str]:
    ctx = mp.get_context("spawn")
    ready: mp.Queue = ctx.Queue()
    rnd = random.Random()
    hosts = [f"127.{rnd.randint(1, 254)}.{rnd.randint(1, 254)}.{rnd.randint(1, 254)}" for _ in range(20)]
    proc = ctx.Process(target=_serve, args=(hosts, ready, _SERVER_LIFETIME_S), daemon=True)
    proc.start()
    try:
        yield str(ready.get(timeout=60))
    finally:
        proc.terminate()
        proc.join(5)
        if proc.is_alive():
            proc.kill()


@pytest.fixture(scope="module")
def robot(franka_host: str) -> Iterator[object]:
    from progvlm.edge.devices.franky_robot import FrankyRobot

    with FrankyRobot(franka_host, realtime=False) as r:
        yield r


def test_state_is_the_tcp_our_kinematics_computes(robot) -> None:  # type: ignore[no-untyped-def]
    st = robot.state()
    np.testing.assert_allclose(st.T_base_ee, Fr3Kinematics().forward(st.q), atol=1e-5)
    assert st.q.shape == (7,) and st.wrench_ee.shape == (6,)


def test_move_to_and_move_linear_through_the_executor(robot) -> None:  # type: ignore[no-untyped-def]
    ex = Executor(robot, ControlConfig())
    assert not ex.streaming  # FrankyRobot says it takes whole trajectories
    report = ex.run([validate_call({"name": "move_to", "args": {"x": 0.45, "y": 0.05, "z": 0.35}})], None)
    assert report.status == "succeeded", report
    T = robot.state().T_base_ee
    assert np.linalg.norm(T[:3, 3] - [0.45, 0.05, 0.35]) < 2e-3
    np.testing.assert_allclose(T[:3, :3], tcp_down(np.zeros(3), 0.0)[:3, :3], atol=0.01)
    report = ex.run([validate_call({"name": "move_linear", "args": {"dx": 0.03, "dz": -0.04}})], None)
    assert report.status == "succeeded", report
    assert np.linalg.norm(robot.state().T_base_ee[:3, 3] - [0.48, 0.05, 0.31]) < 2e-3


def test_gripper_move_and_grasp(robot) -> None:  # type: ignore[no-untyped-def]
    robot.gripper_move(0.06)
    assert abs(robot.state().gripper.width_m - 0.06) < 2e-3
    # Nothing between the fingers: the fingers close to about 0 (franky-sim does not
    # check the grasp's epsilon window, so only the closed width is asserted).
    assert robot.gripper_grasp(0.0, 20.0, epsilon_m=0.1)
    g = robot.state().gripper
    assert g.is_grasped and g.force_n == 20.0 and g.width_m < 0.01
    robot.gripper_move(0.08)
    assert not robot.state().gripper.is_grasped
