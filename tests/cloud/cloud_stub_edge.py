"""The planner's link over a :class:`~progvlm.bench.stub_world.StubWorld`, in this process, for the cloud's
tests; the world, its scene files and the Zenoh stub edge live in ``progvlm.bench`` (one copy, which
``progvlm bench fleet`` uses too) and are re-exported here for the tests that import them from this module.
"""

from __future__ import annotations

from typing import Any

from progvlm.bench.stub_edge import ZenohStubEdge
from progvlm.bench.stub_world import StubWorld, load_scene
from progvlm.common.actions import validate_call
from progvlm.common.errors import ActionError
from progvlm.common.messages import ActionGoal, ActionResult, GoalReply, ResultReply, SceneGraph, TaskMemorySnapshot

__all__ = ["InProcessLink", "StubWorld", "ZenohStubEdge", "load_fixture"]


def load_fixture(name: str) -> dict[str, Any]:
    """A scene file of ``progvlm/bench/scenes`` by name (``docking_scene``, ``truss_scene``)."""
    return load_scene(name)


class InProcessLink:
    """The planner's EdgeLink over a StubWorld, synchronously."""

    def __init__(self, world: StubWorld) -> None:
        self.world = world
        self.results: dict[str, ActionResult] = {}
        self.snapshots: list[TaskMemorySnapshot] = []
        self.goals: list[ActionGoal] = []
        self._scene = world.scene()
        self.image: bytes | None = None

    def wait_scene(self, newer_than_seq: int, timeout_s: float) -> SceneGraph | None:
        if self._scene.seq <= newer_than_seq:
            self._scene = self.world.scene()
        return self._scene

    def wait_scene_after(self, result: ActionResult, timeout_s: float) -> SceneGraph | None:
        if self._scene.stamp_ns < result.stamp_ns:
            self._scene = self.world.scene()
        return self._scene

    def send_goal(self, goal: ActionGoal, timeout_s: float) -> GoalReply:
        self.goals.append(goal)
        if goal.goal_id in self.results:
            return GoalReply(goal_id=goal.goal_id, accepted=False, reason_code="duplicate_goal", reason="seen")
        try:
            for c in goal.calls:
                validate_call(c, goal.mode)
        except ActionError as exc:
            return GoalReply(goal_id=goal.goal_id, accepted=False, reason_code="bad_argument", reason=str(exc))
        self.results[goal.goal_id] = self.world.execute(goal)
        return GoalReply(goal_id=goal.goal_id, accepted=True)

    def wait_result(self, goal_id: str, timeout_s: float) -> ActionResult | None:
        return self.results.get(goal_id)

    def fetch_result(self, goal_id: str, timeout_s: float) -> ResultReply | None:
        res = self.results.get(goal_id)
        return ResultReply(goal_id=goal_id, state="done" if res else "unknown", result=res)

    def request_scene(self, timeout_s: float) -> SceneGraph | None:
        return self._scene

    def publish_memory(self, snapshot: TaskMemorySnapshot) -> None:
        self.snapshots.append(snapshot)

    def latest_image(self) -> bytes | None:
        return self.image


