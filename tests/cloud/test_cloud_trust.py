"""The cloud follows one edge run: a third client's scene or result is ignored, a restarted edge is followed
although its seq and stamps start lower. Real Zenoh on loopback; the edge is played by bare buses."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
from cloud_stub_edge import StubWorld, ZenohStubEdge, load_fixture
from progvlm.cloud.zenoh_link import ZenohEdgeLink
from progvlm.common import codec, keys, streams
from progvlm.common.bus import Bus
from progvlm.common.epochs import Epoch
from progvlm.common.messages import ActionCall, ActionGoal, ActionResult, GoalReply, SceneGraph
from progvlm.common.settings import SessionSettings

ROBOT = "fr3t"
K = keys.RobotKeys(ROBOT)
HUGE = 2**62


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def settings(port: int, listen: bool = False) -> SessionSettings:
    ep = [f"tcp/127.0.0.1:{port}"]
    return SessionSettings(mode="peer", listen=ep) if listen else SessionSettings(mode="peer", connect=ep)


def scene(stamp: int, x: float = 0.0) -> SceneGraph:
    return SceneGraph(stamp_ns=stamp, focus=[x, 0, 0], T_base_ee=np.eye(4))


def until(cond: object, timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < deadline:  # type: ignore[operator]
        time.sleep(0.02)
    return bool(cond())  # type: ignore[operator]


class Edge:
    """A bare edge run: its token, scene and result publishers, a goal queryable that accepts everything."""

    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self.scenes = bus.publisher(streams.SCENE, K)
        self.results = bus.publisher(streams.RESULT, K)
        self.goals: list[str] = []
        bus.queryable(streams.GOAL, K, self._on_goal)
        bus.declare_token(streams.EDGE_ALIVE, K)

    def _on_goal(self, goal: ActionGoal) -> GoalReply:
        self.goals.append(goal.goal_id)
        return GoalReply(goal_id=goal.goal_id, accepted=True)


def test_a_spoofed_scene_and_a_third_client_s_result_are_ignored() -> None:
    port = free_port()
    with Bus(settings(port, listen=True)) as edge_bus, Bus(settings(port)) as cloud_bus, \
            Bus(settings(port)) as third:
        edge = Edge(edge_bus)
        link = ZenohEdgeLink(cloud_bus, ROBOT)
        assert until(lambda: link.edge_epoch == edge_bus.epoch)
        edge.scenes.put(scene(1_000, x=0.1))
        first = link.wait_scene(-1, 5.0)
        assert first is not None and first.seq == 1
        # The third client republishes the real scene, seq and stamp 2^62, untagged, with a tag of its own
        # and with the edge's tag copied.
        spoof = first.model_copy(update={"focus": np.array([0.9, 0.0, 0.0])})
        third.session.put(K.scene, codec.encode(spoof, HUGE, HUGE))
        third.session.put(K.scene, codec.encode(spoof, HUGE, HUGE), attachment=third.epoch.wire)
        third.session.put(K.scene, codec.encode(spoof, HUGE, HUGE), attachment=edge_bus.epoch.wire)
        assert until(lambda: link.ignored.get("scene", 0) == 2 and cloud_bus.counters["forged_epoch"] == 1)
        assert link.wait_scene(first.seq, 0.3) is None  # nothing new from the edge followed
        edge.scenes.put(scene(2_000, x=0.2))
        nxt = link.wait_scene(first.seq, 5.0)
        assert nxt is not None and nxt.seq == 2 and float(nxt.focus[0]) == np.float32(0.2)

        # Results: a third client's well-formed `succeeded` for the running goal does not count.
        goal = ActionGoal(goal_id="g1", scene_seq=nxt.seq, calls=[ActionCall(name="observe")])
        assert link.send_goal(goal, 3.0).accepted and edge.goals == ["g1"]
        fake = third.publisher(streams.RESULT, K)
        assert fake.wait_matched(5.0)
        fake.put(ActionResult(goal_id="g1", status="succeeded"))
        assert until(lambda: link.ignored.get("result", 0) == 1)
        assert link.wait_result("g1", 0.0) is None
        edge.results.put(ActionResult(goal_id="g1", status="failed", error_code="contact"))
        got = link.wait_result("g1", 5.0)
        assert got is not None and got.status == "failed"
        # A result from the edge followed, for a goal this process did not send, is kept for a waiter (a goal
        # a previous process of this cloud left in flight, from its memory).
        edge.results.put(ActionResult(goal_id="from-memory", status="succeeded"))
        assert link.wait_result("from-memory", 5.0) is not None


def test_a_restarted_edge_is_followed_although_its_seq_and_stamps_start_lower() -> None:
    port = free_port()
    switches: list[tuple[Epoch, bool]] = []
    with Bus(settings(port, listen=True)), Bus(settings(port)) as cloud_bus:  # a hub the edge runs join
        link = ZenohEdgeLink(cloud_bus, ROBOT)
        link.on_edge = lambda e, alive: switches.append((e, alive))
        with Bus(settings(port)) as old_bus:
            old = Edge(old_bus)
            assert until(lambda: link.edge_epoch == old_bus.epoch)
            for k in range(5):
                old.scenes.put(scene(10**12 + k))
            assert until(lambda: (s := link.wait_scene(-1, 0.05)) is not None and s.seq == 5)
            last = link.wait_scene(-1, 0.1)
            assert last is not None and last.seq == 5
            old_epoch = old_bus.epoch
        assert until(lambda: not link.edge_alive)  # the old run's token went
        with Bus(settings(port)) as new_bus:
            new = Edge(new_bus)
            assert until(lambda: link.edge_epoch == new_bus.epoch)
            new.scenes.put(scene(1_000))  # seq 1, an older stamp: a restarted simulator's clock starts again
            fresh = link.wait_scene(last.seq, 5.0)
            assert fresh is not None and fresh.seq == 1 and fresh.stamp_ns == 1_000
            # A goal planned on the old run's scene is not sent to the new run.
            stale = link.send_goal(ActionGoal(goal_id="g8", scene_seq=last.seq, calls=[ActionCall(name="observe")]), 3.0)
            assert not stale.accepted and stale.reason_code == "stale_scene" and new.goals == []
            goal = ActionGoal(goal_id="g9", scene_seq=fresh.seq, calls=[ActionCall(name="observe")])
            assert link.send_goal(goal, 3.0).accepted and new.goals == ["g9"]
        assert switches[0] == (old_epoch, True) and (old_epoch, False) in switches
        assert any(e == new_bus.epoch and alive for e, alive in switches)


class StrictStubEdge(ZenohStubEdge):
    """The stub edge, refusing as the real edge does a goal planned on a scene this run never published."""

    def __init__(self, *args: Any, **kw: Any) -> None:
        self.stale: list[str] = []
        super().__init__(*args, **kw)

    def _on_goal(self, goal: ActionGoal) -> GoalReply:
        if goal.scene_seq > self.scene_pub._seq:  # noqa: SLF001 - the seq this run's publisher reached
            self.stale.append(goal.goal_id)
            return GoalReply(goal_id=goal.goal_id, accepted=False, reason_code="stale_scene",
                             reason=f"scene {goal.scene_seq} is unknown here")
        return super()._on_goal(goal)


def test_the_cloud_process_carries_on_with_a_restarted_edge_whose_seq_and_stamps_start_lower(tmp_path: Path) -> None:
    port = free_port()
    world = StubWorld(load_fixture("docking_scene"))
    cmd = [sys.executable, "-m", "progvlm.cloud.node", "--robot", ROBOT, "--vlm", "offline", "--state-dir",
           str(tmp_path / "state"), "--mode", "peer", "--connect", f"tcp/127.0.0.1:{port}", "--cloud-id", "c1",
           "--result-timeout", "10", "--scene-timeout", "10", "--log-level", "WARNING"]
    with Bus(settings(port, listen=True)):
        with Bus(settings(port)) as first_bus:
            first = StrictStubEdge(first_bus, ROBOT, world, exec_s=0.05)
            proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                    env={**os.environ, "PYTHONUNBUFFERED": "1"})
            assert until(lambda: len(world.log) >= 1 or proc.poll() is not None, 60.0), "no goal ran"
            assert proc.poll() is None
            first.busy.acquire()  # between goals: the first run accepts no more, then goes
            first.stop()
        old_seq = first.scene_pub._seq  # noqa: SLF001
        world.clock -= 10**12  # a restarted simulator's clock starts again lower
        with Bus(settings(port)) as second_bus:
            second = StrictStubEdge(second_bus, ROBOT, world, exec_s=0.05)
            try:
                out, err = proc.communicate(timeout=90)
            finally:
                second.stop()
                if proc.poll() is None:
                    proc.kill()
    assert proc.returncode == 0, err[-3000:]
    assert json.loads(out.strip().splitlines()[-1])["status"] == "done"
    assert old_seq > 1 and second.stale == [] and first.stale == []
    assert "a new edge epoch appeared" in err
    assert Counter(k for k, _ in world.events) == {"grasped": 1, "seated": 1, "released_seated": 1}


def test_a_wait_for_a_scene_asks_the_edge_when_none_comes() -> None:
    """An idle edge publishes nothing, and its first scene can miss a cloud (a history query lost on a loaded
    host): a wait that goes ``ASK_SCENE_S`` without a scene asks the edge for its newest one."""
    port = free_port()
    with Bus(settings(port, listen=True)) as edge_bus, Bus(settings(port)) as cloud_bus:
        asked: list[int] = []
        newest = scene(5_000, x=0.3).model_copy(update={"seq": 7})

        def on_request(req: Any) -> SceneGraph:
            asked.append(req.newer_than_seq)
            return newest

        edge_bus.queryable(streams.SCENE_REQUEST, K, on_request)
        edge_bus.declare_token(streams.EDGE_ALIVE, K)
        link = ZenohEdgeLink(cloud_bus, ROBOT)
        link.ASK_SCENE_S = 0.5
        assert until(lambda: link.edge_epoch == edge_bus.epoch)
        got = link.wait_scene(-1, 10.0)
        assert got is not None and got.seq == 7 and asked and asked[0] == -1
        assert link.wait_scene(7, 1.2) is None  # asked again, nothing newer: the wait still ends at its deadline
        assert len(asked) >= 2
