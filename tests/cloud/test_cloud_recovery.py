"""Lost and repeated work, with real cloud processes on loopback Zenoh: a result published while the cloud was
dead comes from the edge's result store, and an edge that dies makes the cloud hold, then end clearly or
resume on the edge's new run.

The edge is the stub of tests/cloud/cloud_stub_edge.py (the edge boundary), in this process, on its own bus
so that a test can end its session (its presence token goes, as when the edge process dies).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from cloud_stub_edge import StubWorld, ZenohStubEdge, load_fixture
from progvlm.cloud.memory import TaskMemory
from progvlm.cloud.node import EXIT_CODES
from progvlm.cloud.store import MemoryStore
from progvlm.common.bus import Bus
from progvlm.common.messages import ActionGoal, SceneGraph
from progvlm.common.settings import SessionSettings
from test_cloud_node import ROBOT, cloud_cmd, free_port, spawn

DEADLINE_S = 120.0


def _edge_bus(port: int) -> Bus:
    return Bus(SessionSettings(mode="peer", listen=[f"tcp/127.0.0.1:{port}"], lease_ms=1000))


def _as_perceived(world: StubWorld) -> None:
    """Report a part the gripper holds as ``grasped`` even when it sits in its slot: what the edge's perception
    reports for a held bar, so a scene alone cannot tell that the insert happened."""
    truth = world.scene

    def scene() -> SceneGraph:
        s = truth()
        held = world.held
        objs = [o.model_copy(update={"state": "grasped"}) if o.id == held else o for o in s.objects]
        return s.model_copy(update={"objects": objs})

    world.scene = scene  # type: ignore[method-assign]


def _finish(proc: subprocess.Popen[str], timeout_s: float) -> tuple[str, str]:
    try:
        return proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"cloud did not finish within {timeout_s:.0f} s; stderr: {err[-3000:]}")


def test_a_result_published_while_the_cloud_was_dead_is_fetched_and_no_insert_repeats(tmp_path: Path) -> None:
    port = free_port()
    world = StubWorld(load_fixture("truss_scene"))
    _as_perceived(world)
    state = tmp_path / "state"
    current: dict[str, Any] = {"proc": None}
    killed: list[str] = []

    def hook(goal: ActionGoal, phase: str) -> None:
        # The first goal that seats a part: kill the cloud after the edge ran it, before the edge publishes the
        # result, and wait until it is dead, so the result goes out while no cloud runs.
        if phase == "executed" and not killed and "seated" in world.log[-1]["events"]:
            killed.append(goal.goal_id)
            proc = current["proc"]
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(10)

    with _edge_bus(port) as bus:
        stub = ZenohStubEdge(bus, ROBOT, world, exec_s=0.05, on_goal=hook)
        try:
            deadline = time.monotonic() + DEADLINE_S
            for _ in range(2):
                current["proc"] = proc = spawn(cloud_cmd(port, state))
                out, err = _finish(proc, max(1.0, deadline - time.monotonic()))
                if proc.returncode == 0:
                    break
                assert proc.returncode == -signal.SIGKILL, err[-3000:]
        finally:
            stub.stop()
    assert killed, "no goal seated a part"
    assert proc.returncode == 0, err[-3000:]
    assert json.loads(out.strip().splitlines()[-1])["status"] == "done"

    k = next(i for i, e in enumerate(world.log) if e["goal_id"] == killed[0])
    sub = world.log[k]["subtask_id"]
    # nothing repeated: after the insert that seated it, no goal of that subtask inserts again
    later = [e for e in world.log[k + 1:] if e["subtask_id"] == sub]
    assert not [e for e in later if "insert" in e["calls"]], later
    assert sum(1 for ev, _ in world.events if ev == "seated") == 2  # each bar seated once
    with MemoryStore(state) as store:
        mem = TaskMemory(store)
        assert mem.done and mem.inflight() is None
        assert mem.counters()["results_fetched"] == 1  # the one result the dead cloud missed
        assert mem.counters()["reconciled"] == 0  # no outcome guessed from a scene
        recorded = {m.goal_id: m for m in mem.history()}
        assert recorded[killed[0]].status == "succeeded"


def test_the_cloud_holds_then_exits_4_when_the_edge_dies(tmp_path: Path) -> None:
    port = free_port()
    world = StubWorld(load_fixture("docking_scene"))
    published = threading.Event()
    with _edge_bus(port) as bus:
        stub = ZenohStubEdge(bus, ROBOT, world, exec_s=0.05,
                             on_goal=lambda _g, phase: published.set() if phase == "published" else None)
        proc = spawn(cloud_cmd(port, tmp_path / "state", "--edge-timeout", "3", "--lease-ms", "1000",
                               "--log-level", "INFO"))
        assert published.wait(60), "the cloud sent no goal"
        stub.stop()  # the edge dies: its session ends below and its presence token goes
    out, err = _finish(proc, 60)
    assert proc.returncode == EXIT_CODES["edge_gone"] == 4, err[-3000:]
    assert json.loads(out.strip().splitlines()[-1])["status"] == "edge_gone"
    assert "the edge is gone; holding" in err
    assert "ending: the edge has been gone" in err


def test_the_cloud_resumes_on_the_new_run_of_an_edge_that_keeps_its_world(tmp_path: Path) -> None:
    port = free_port()
    world = StubWorld(load_fixture("docking_scene"))
    published = threading.Event()
    goals: list[str] = []

    def hook(goal: ActionGoal, phase: str) -> None:
        if phase == "received":
            goals.append(goal.goal_id)
        if phase == "published":
            published.set()

    with _edge_bus(port) as bus:
        stub = ZenohStubEdge(bus, ROBOT, world, exec_s=0.05, on_goal=hook)
        proc = spawn(cloud_cmd(port, tmp_path / "state", "--edge-timeout", "60", "--lease-ms", "1000",
                               "--log-level", "INFO"))
        assert published.wait(60), "the cloud sent no goal"
        stub.stop()
    n_before = len(goals)
    # a new edge process on the same robot, the world as it was left (a real robot's cell)
    with _edge_bus(port) as bus:
        stub = ZenohStubEdge(bus, ROBOT, world, exec_s=0.05, on_goal=hook)
        try:
            out, err = _finish(proc, DEADLINE_S)
        finally:
            stub.stop()
    assert proc.returncode == 0, err[-3000:]
    assert json.loads(out.strip().splitlines()[-1])["status"] == "done"
    assert "the edge is gone; holding" in err and "a new edge epoch appeared" in err
    assert len(goals) > n_before  # the task went on with the new run
    assert len(set(goals)) == len(goals)  # and no goal was sent twice
