"""Stub edges on real Zenoh keys, for the cloud's tests and ``progvlm bench fleet``: the edge boundary (a
robot that answers goals without a robot), not the thing measured.

:class:`ZenohStubEdge` serves a :class:`~progvlm.bench.stub_world.StubWorld` as the edge does: scenes on
``scene`` (every 0.2 s, and after each goal), the ``goal`` queryable (one goal at a time, never one goal
id twice), ``result``/``results``, ``scene_request`` and the edge's presence token. :class:`StubFleet` is
N of them on one bus, each with the real edge's :class:`~progvlm.edge.owner_lease.OwnerLease`, and a board
of every task status the cloud publishes.

    with Bus(SessionSettings(mode="peer", listen=["tcp/127.0.0.1:7447"])) as bus:
        fleet = StubFleet(bus, ["fr3-0", "fr3-1"])
        fleet.submit("fr3-0", "t1")
        fleet.wait_state("fr3-0", "t1", ENDED, 120)
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from progvlm.bench.stub_world import StubWorld, load_scene
from progvlm.common import keys, streams
from progvlm.common.bus import Bus
from progvlm.common.errors import CloudError, QueryTimeoutError
from progvlm.common.messages import (
    ActionGoal,
    ActionResult,
    GoalReply,
    ResultReply,
    ResultRequest,
    SceneGraph,
    SceneRequest,
    TaskMemorySnapshot,
    TaskRequest,
    TaskStatus,
)
from progvlm.edge.owner_lease import OwnerLease

ENDED = ("done", "failed", "cancelled")
SCENE_PERIOD_S = 0.2
"""An idle stub edge's scene rate (5 Hz)."""


class ZenohStubEdge:
    """The StubWorld on the real keys: scene (cached), goal queryable, results, liveliness.

    ``on_goal(goal, phase)``, if given, is called with phase ``received``, ``executed`` and ``published``."""

    def __init__(self, bus: Bus, robot: str, world: StubWorld, exec_s: float = 0.05,
                 on_goal: Callable[[ActionGoal, str], object] | None = None) -> None:
        self.bus, self.world, self.exec_s, self.on_goal = bus, world, exec_s, on_goal
        self.k = keys.RobotKeys(robot)
        self.scene_pub = bus.publisher(streams.SCENE, self.k)
        self.result_pub = bus.publisher(streams.RESULT, self.k)
        self.seen: set[str] = set()
        self.busy = threading.Lock()
        self.snapshots: list[TaskMemorySnapshot] = []
        self.store: dict[str, ActionResult | None] = {}
        """The edge's result store, as the real edge keeps it: goal id -> None (running) or its result."""
        self.last_scene: SceneGraph | None = None
        bus.queryable(streams.GOAL, self.k, self._on_goal)
        bus.queryable(streams.RESULTS, self.k, self._on_results)
        bus.queryable(streams.SCENE_REQUEST, self.k, self._on_scene_request)
        bus.subscribe(streams.MEMORY, self.k, lambda _k, m: self.snapshots.append(m))
        bus.declare_token(streams.EDGE_ALIVE, self.k)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._scene_loop, daemon=True)
        self._thread.start()

    def _scene_loop(self) -> None:
        while not self._stop.wait(SCENE_PERIOD_S):
            self.last_scene = self.scene_pub.put(self.world.scene())

    def _on_results(self, req: ResultRequest) -> ResultReply:
        if req.goal_id not in self.store:
            return ResultReply(goal_id=req.goal_id, state="unknown")
        res = self.store[req.goal_id]
        return ResultReply(goal_id=req.goal_id, state="running" if res is None else "done", result=res)

    def _on_scene_request(self, _req: SceneRequest) -> SceneGraph:
        if self.last_scene is None:
            self.last_scene = self.scene_pub.put(self.world.scene())
        return self.last_scene

    def _on_goal(self, goal: ActionGoal) -> GoalReply:
        if self.on_goal is not None:
            self.on_goal(goal, "received")
        if goal.goal_id in self.seen:
            return GoalReply(goal_id=goal.goal_id, accepted=False, reason_code="duplicate_goal", reason="already run")
        if not self.busy.acquire(blocking=False):
            return GoalReply(goal_id=goal.goal_id, accepted=False, reason_code="busy", reason="executing a goal")
        self.seen.add(goal.goal_id)
        self.store[goal.goal_id] = None
        threading.Thread(target=self._run, args=(goal,), daemon=True).start()
        return GoalReply(goal_id=goal.goal_id, accepted=True)

    def _run(self, goal: ActionGoal) -> None:
        try:
            time.sleep(self.exec_s)  # the stub's execution time, a window for a kill mid-goal
            res = self.world.execute(goal)
            if self.on_goal is not None:
                self.on_goal(goal, "executed")
            self.store[goal.goal_id] = res
            self.last_scene = self.scene_pub.put(self.world.scene())
            self.result_pub.put(res)
            if self.on_goal is not None:
                self.on_goal(goal, "published")
        finally:
            self.busy.release()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)


class StubFleet:
    """Stub edges (each with its lease, built by ``make_lease``) on one bus, and a status board fed by
    ``task/status``."""

    def __init__(self, bus: Bus, robots: list[str], scene: str = "docking_scene", exec_s: float = 0.05,
                 make_lease: Callable[[Bus, str], OwnerLease] = OwnerLease) -> None:
        self.bus = bus
        self.worlds = {r: StubWorld(load_scene(scene)) for r in robots}
        self.stubs = {r: ZenohStubEdge(bus, r, self.worlds[r], exec_s=exec_s) for r in robots}
        self.leases = {r: make_lease(bus, r).start() for r in robots}
        self.status: dict[tuple[str, str], TaskStatus] = {}
        self._cond = threading.Condition()
        for r in robots:
            bus.subscribe(streams.TASK_STATUS, r, lambda k, st: self._on_status(k.split("/")[1], st))

    def _on_status(self, robot: str, st: TaskStatus) -> None:
        with self._cond:
            self.status[(robot, st.task_id)] = st
            self._cond.notify_all()

    def owned(self) -> bool:
        """Every robot's lease is held by some worker."""
        return all(lease.owner is not None for lease in self.leases.values())

    def submit(self, robot: str, task_id: str, timeout_s: float = 20.0) -> None:
        """Submit through whichever worker owns ``robot``, asking until one answers (no worker may own it yet);
        raises :class:`CloudError` if the owner refuses, :class:`QueryTimeoutError` past ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                reply = self.bus.query(streams.TASK, robot, TaskRequest(op="submit", task_id=task_id), 1.0)
            except QueryTimeoutError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)  # no worker owns the robot yet; ask again
                continue
            if not reply.ok:
                raise CloudError(f"{robot}: task {task_id!r} refused: {reply.reason}")
            return

    def wait_state(self, robot: str, task_id: str, states: tuple[str, ...], timeout_s: float) -> TaskStatus:
        """The task's status once it is in one of ``states``; :class:`QueryTimeoutError` past ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                st = self.status.get((robot, task_id))
                if st is not None and st.state in states:
                    return st
                left = deadline - time.monotonic()
                if left <= 0:
                    raise QueryTimeoutError(f"{robot}/{task_id} never reached {states} in {timeout_s} s: {st}")
                self._cond.wait(min(0.5, left))

    def stop(self) -> None:
        for s in self.stubs.values():
            s.stop()
