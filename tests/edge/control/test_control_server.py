"""The edge action server over real Zenoh sessions on loopback, with the MuJoCo FR3 behind it.

Scene graphs are the test-only perceived scene stand-in, handed to the server's safety in process as the
edge node hands over what perception makes.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
from control_scene_standin import perceived_scene_standin
from progvlm.common import keys as K
from progvlm.common import streams
from progvlm.common.bus import Bus
from progvlm.common.jsonview import payload_view
from progvlm.common.messages import (
    ActionCall,
    ActionFeedback,
    ActionGoal,
    ActionResult,
    CancelReply,
    CancelRequest,
    GoalReply,
)
from progvlm.common.settings import SessionSettings
from progvlm.edge.control.executor import Executor
from progvlm.edge.control.server import ActionServer

sim_devices = pytest.importorskip("progvlm.sim.devices", reason="needs the simulator (issue 3)")
KEYS = K.RobotKeys("fr3")


class Cloud:
    """The cloud side of the test: sends goals and cancels, collects results and feedback."""

    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self.results: list[ActionResult] = []
        self.feedback: list[ActionFeedback] = []
        self.got = threading.Condition()
        bus.subscribe(streams.RESULT, KEYS, self._on_result)
        bus.subscribe(streams.FEEDBACK, KEYS, lambda _k, m: self.feedback.append(m))

    def _on_result(self, _k: str, msg: ActionResult) -> None:
        with self.got:
            self.results.append(msg)
            self.got.notify_all()

    def goal(self, goal_id: str, calls: list[dict], scene_seq: int = 1, mode: str = "coarse") -> GoalReply:
        goal = ActionGoal(goal_id=goal_id, scene_seq=scene_seq, mode=mode, calls=[ActionCall(**c) for c in calls])
        return self.bus.query(streams.GOAL, KEYS, goal, timeout_s=5.0)

    def wait_running(self, goal_id: str, timeout_s: float = 10.0) -> None:
        """Until the first feedback of ``goal_id``: the worker has the goal and the arm moves."""
        deadline = time.monotonic() + timeout_s
        while not any(f.goal_id == goal_id for f in self.feedback):
            assert time.monotonic() < deadline, f"no feedback for {goal_id}"
            time.sleep(0.01)

    def cancel(self, goal_id: str) -> CancelReply:
        return self.bus.query(streams.CANCEL, KEYS, CancelRequest(goal_id=goal_id), timeout_s=5.0)

    def result(self, goal_id: str, timeout_s: float = 60.0) -> ActionResult:
        deadline = time.monotonic() + timeout_s
        with self.got:
            while True:
                for r in self.results:
                    if r.goal_id == goal_id:
                        return r
                left = deadline - time.monotonic()
                assert left > 0, f"no result for {goal_id}"
                self.got.wait(left)


@pytest.fixture
def rig(port: int) -> Iterator[tuple[object, ActionServer, Cloud, Bus]]:
    robot, _ = sim_devices.make_sim("connector-docking", seed=0)
    edge_settings = SessionSettings(listen=[f"tcp/127.0.0.1:{port}"])
    cloud_settings = SessionSettings(connect=[f"tcp/127.0.0.1:{port}"])
    with robot, Bus(edge_settings) as edge_bus, Bus(cloud_settings) as cloud_bus:
        with ActionServer(edge_bus, KEYS, Executor(robot)) as server:
            cloud = Cloud(cloud_bus)
            # The cloud's session reached the edge: its result subscription is matched from the edge side.
            assert edge_bus.publisher(streams.RESULT, KEYS).wait_matched(timeout_s=10.0)
            # Scene stamped on the robot's (sim) clock, as perception stamps it, handed over in process as the
            # edge node hands over the scenes it publishes (the server reads none from the bus).
            server.safety.scenes.update(perceived_scene_standin(robot.world, stamp_ns=max(robot.state().stamp_ns, 1)))
            yield robot, server, cloud, cloud_bus


def _move(x: float = 0.45, y: float = 0.1, z: float = 0.3, speed: float = 0.5) -> dict:
    return {"name": "move_to", "args": {"x": x, "y": y, "z": z, "speed": speed}}


def test_goal_is_accepted_then_feedback_and_result_arrive(rig) -> None:  # type: ignore[no-untyped-def]
    robot, _server, cloud, _ = rig
    reply = cloud.goal("g1", [_move()])
    assert reply.accepted, reply
    result = cloud.result("g1")
    assert result.status == "succeeded", result
    assert result.measured["pos_error_mm"] < 1.0
    assert cloud.feedback and cloud.feedback[-1].goal_id == "g1"
    np.testing.assert_allclose(robot.state().T_base_ee[:3, 3], [0.45, 0.1, 0.3], atol=1e-3)


def test_refusals_come_back_at_once_with_a_reason_and_nothing_moves(rig) -> None:  # type: ignore[no-untyped-def]
    robot, _server, cloud, _ = rig
    before = robot.state()
    t0 = time.monotonic()
    reply = cloud.goal("far", [_move(x=0.85)])
    assert not reply.accepted and reply.reason_code == "workspace", reply
    assert time.monotonic() - t0 < 1.0
    assert cloud.result("far").status == "refused"
    assert not cloud.goal("stale", [_move()], scene_seq=7).accepted
    assert cloud.result("stale").error_code == "stale_scene"
    assert cloud.goal("ok", [_move()]).accepted
    cloud.result("ok")
    moved = robot.state()
    dup = cloud.goal("ok", [_move(x=0.5)])
    assert not dup.accepted and dup.reason_code == "duplicate_goal"
    np.testing.assert_array_equal(robot.state().q, moved.q)
    assert before.stamp_ns < moved.stamp_ns  # only the accepted goal moved the arm


def test_a_tap_sees_each_answered_goal_with_its_reply(rig, port: int) -> None:  # type: ignore[no-untyped-def]
    """Goals are queries, which no subscriber sees; the edge publishes each answered goal on action/log, where
    a raw subscriber decoding as ``progvlm tap`` does reads the goal, the verdict and the reason."""
    _robot, server, cloud, _ = rig
    lines: list[dict] = []
    got = threading.Condition()

    def on_sample(sample) -> None:  # type: ignore[no-untyped-def]
        view = payload_view(str(sample.key_expr), sample.payload.to_bytes())
        if view.get("schema") == "goal_log":
            with got:
                lines.append(view)
                got.notify_all()

    with Bus(SessionSettings(connect=[f"tcp/127.0.0.1:{port}"])) as tap:
        tap.subscribe_raw(K.ALL, on_sample)
        assert server._log.wait_matched(timeout_s=10.0)  # noqa: SLF001 - the tap's subscription reached the edge
        # Matching does not promise the first sample on a new route (seen lost once in a clean CI run): refused
        # probes until the tap hears one, then the goals under test.
        deadline, n = time.monotonic() + 10.0, 0
        while not lines and time.monotonic() < deadline:
            assert not cloud.goal(f"probe-{n}", [_move(x=0.85)]).accepted
            n += 1
            with got:
                got.wait_for(lambda: bool(lines), timeout=0.5)
        assert lines, "the tap heard no goal log"
        with got:
            lines.clear()
        assert not cloud.goal("seen-far", [_move(x=0.85)]).accepted  # first: while one runs, others are "busy"
        assert cloud.goal("seen-ok", [_move()]).accepted
        with got:
            assert got.wait_for(lambda: {"seen-ok", "seen-far"} <= {ln["body"]["goal_id"] for ln in lines},
                                timeout=10.0), lines
    by_id = {line["body"]["goal_id"]: line for line in lines}
    assert by_id["seen-ok"]["key"] == KEYS.action_log and by_id["seen-ok"]["body"]["accepted"] is True
    assert by_id["seen-ok"]["body"]["calls"][0]["name"] == "move_to"
    far = by_id["seen-far"]["body"]
    assert far["accepted"] is False and far["reason_code"] == "workspace" and far["reason"]
    cloud.result("seen-ok")


def test_cancel_stops_a_running_goal(rig) -> None:  # type: ignore[no-untyped-def]
    robot, server, cloud, _ = rig
    assert not server.busy
    assert cloud.goal("long", [_move(0.6, -0.25, 0.12, speed=0.05)]).accepted
    assert server.busy  # from the acceptance on, before the worker picks the goal up
    cloud.wait_running("long")
    dup = cloud.goal("long", [_move()])
    assert not dup.accepted and dup.reason_code == "duplicate_goal"
    busy = cloud.goal("other", [_move()])
    assert not busy.accepted and busy.reason_code == "busy"
    reply = cloud.cancel("long")
    assert reply.canceled, reply
    result = cloud.result("long")
    assert result.status == "canceled"
    assert not server.busy  # the slot is free before the result is published
    assert np.linalg.norm(robot.state().T_base_ee[:3, 3] - [0.6, -0.25, 0.12]) > 0.02
    assert not cloud.cancel("long").canceled


def test_cloud_loss_finishes_the_primitive_then_holds(rig, port: int, caplog) -> None:  # type: ignore[no-untyped-def]
    robot, server, cloud, _ = rig
    with Bus(SessionSettings(connect=[f"tcp/127.0.0.1:{port}"])) as presence:
        presence.declare_token(streams.CLOUD_ALIVE, KEYS, at="planner")
        deadline = time.monotonic() + 5
        while not server._seen_cloud and time.monotonic() < deadline:
            time.sleep(0.02)
        assert cloud.goal("two", [_move(0.6, -0.2, 0.15, speed=0.05), _move(0.4, 0.2, 0.3)]).accepted
        cloud.wait_running("two")
    # The cloud's session is closed: its token is gone.
    result = cloud.result("two")
    assert result.status == "aborted" and result.error_code == "holding", result
    assert result.calls_completed == 1
    np.testing.assert_allclose(robot.state().T_base_ee[:3, 3], [0.6, -0.2, 0.15], atol=1e-3)
    assert server.holding
    refused = cloud.goal("three", [_move()])
    assert not refused.accepted and refused.reason_code == "holding"
    # A cloud back ends the hold, and the edge says so.
    with caplog.at_level(logging.WARNING, logger="progvlm.edge.control.server"), \
            Bus(SessionSettings(connect=[f"tcp/127.0.0.1:{port}"])) as presence:
        presence.declare_token(streams.CLOUD_ALIVE, KEYS, at="planner")
        deadline = time.monotonic() + 10
        while server.holding:
            assert time.monotonic() < deadline, "the edge still holds with a cloud back"
            time.sleep(0.02)  # deliberate: polling the server's presence state, bounded by the deadline
        assert any("is back; holding ends" in r.getMessage() for r in caplog.records)
