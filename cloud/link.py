"""The planner's view of the edge: :class:`EdgeLink`, the one interface it and the goal protocol speak through.

:class:`~progvlm.cloud.node.ZenohEdgeLink` implements it over Zenoh; tests implement it with an
in-process edge. It lives apart from the planner so :mod:`progvlm.cloud.goals`, which the planner
uses, needs nothing of the planner.
"""

from __future__ import annotations

from typing import Protocol

from progvlm.common.messages import ActionGoal, ActionResult, GoalReply, ResultReply, SceneGraph, TaskMemorySnapshot


class EdgeLink(Protocol):
    """What the planner needs from the edge."""

    def wait_scene(self, newer_than_seq: int, timeout_s: float) -> SceneGraph | None:
        """The newest scene with ``seq > newer_than_seq``, or None on timeout."""

    def wait_scene_after(self, result: ActionResult, timeout_s: float) -> SceneGraph | None:
        """The first scene observed after ``result``: stamped no earlier than it, or published after it
        arrived (a scene sent right after a goal may carry the last camera frame's older stamp)."""

    def send_goal(self, goal: ActionGoal, timeout_s: float) -> GoalReply:
        """Send a goal; the edge accepts or rejects at once. Raise QueryTimeoutError without a reply."""

    def wait_result(self, goal_id: str, timeout_s: float) -> ActionResult | None:
        """The result of ``goal_id``, or None if none arrives within ``timeout_s``."""

    def fetch_result(self, goal_id: str, timeout_s: float) -> ResultReply | None:
        """Ask the edge what became of ``goal_id`` (its result store); None when the edge does not answer."""

    def request_scene(self, timeout_s: float) -> SceneGraph | None:
        """Ask the edge for its newest scene (an idle edge publishes none by itself); None without an answer.
        The answer also becomes what :meth:`wait_scene` sees, if it is the newest."""

    def publish_memory(self, snapshot: TaskMemorySnapshot) -> None:
        """Put the task memory snapshot on the wire."""

    def latest_image(self) -> bytes | None:
        """The newest camera preview (JPEG), if any."""
