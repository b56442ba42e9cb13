"""The edge's result store: what became of each goal this edge process accepted, kept for a cloud that
missed the result (it was dead, or the link was cut when the result left) and asks by goal id on
``action/results``.

    store = ResultStore(capacity=256)
    store.running(goal_id)            # on accept
    store.done(result)                # with the published result (refusals too)
    store.reply(ResultRequest(goal_id=...))  -> ResultReply(state="done", result=...)

Bounded: the oldest goal is forgotten past ``capacity`` (a cloud asks only about the goal it left in flight,
which is among the newest). Process memory only: a new edge process knows none of the old one's goals and
answers ``unknown``, which tells a cloud that this is another edge (the goal did not run here).
"""

from __future__ import annotations

import threading
from collections import OrderedDict

from progvlm.common.messages import ActionResult, ResultReply, ResultRequest


class ResultStore:
    """Goal id -> None (accepted, running) or its result; thread-safe."""

    def __init__(self, capacity: int = 256) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be at least 1, got {capacity}")
        self.capacity = capacity
        self._goals: OrderedDict[str, ActionResult | None] = OrderedDict()
        self._lock = threading.Lock()

    def running(self, goal_id: str) -> None:
        with self._lock:
            self._goals[goal_id] = None
            self._goals.move_to_end(goal_id)
            self._trim()

    def done(self, result: ActionResult) -> None:
        with self._lock:
            self._goals[result.goal_id] = result
            self._goals.move_to_end(result.goal_id)
            self._trim()

    def get(self, goal_id: str) -> tuple[bool, ActionResult | None]:
        """(known, result): known and None means accepted and still running."""
        with self._lock:
            return goal_id in self._goals, self._goals.get(goal_id)

    def reply(self, req: ResultRequest) -> ResultReply:
        known, res = self.get(req.goal_id)
        if not known:
            return ResultReply(goal_id=req.goal_id, state="unknown")
        if res is None:
            return ResultReply(goal_id=req.goal_id, state="running")
        return ResultReply(goal_id=req.goal_id, state="done", result=res)

    def __len__(self) -> int:
        with self._lock:
            return len(self._goals)

    def _trim(self) -> None:
        while len(self._goals) > self.capacity:
            self._goals.popitem(last=False)
