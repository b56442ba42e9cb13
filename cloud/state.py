"""The task memory's typed rows: a TTP node with its SS entry, an MSH entry, the in-flight goal.

Every row is a frozen dataclass; :class:`~progvlm.cloud.memory.TaskMemory` changes one by
``dataclasses.replace`` and writes it back. Rows are values: the store hands the same object to
every reader of the same stored row, so nothing may mutate one (nor its calls or measurements).
The statuses are the wire's Literals (:mod:`progvlm.common.messages`), plus ``unknown`` for a
motion whose result never arrived.

:class:`Progress` is what the planner learns about a subtask while working on it (the store's
``params`` column): the part is ``seated``, how many iterations its objects stayed out of view,
how many plans and motions failed, why it failed, which object ids the edge re-identified.
The store validates every row it reads with pydantic against these types (:data:`SUBTASK_ADAPTER`
and friends), so a damaged or foreign file fails with a :class:`~progvlm.common.errors.MemoryStoreError`
naming the row, not later with a ``KeyError`` in the planner.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Annotated, Literal

from progvlm.common.messages import ActionCall, GoalMode, Measured, ResultStatus, SubtaskStatus
from pydantic import ConfigDict, Field, TypeAdapter, with_config

SubtaskKind = Literal["pick", "insert"]
MotionStatus = ResultStatus | Literal["unknown"]
"""A motion's recorded status: the edge's result status, or ``unknown`` (no result; decided from the scene)."""
InflightState = Literal["prepared", "accepted"]
"""``prepared``: recorded, maybe not sent; ``accepted``: the edge said yes."""
Count = Annotated[int, Field(ge=0)]

STATUSES: tuple[SubtaskStatus, ...] = ("pending", "active", "done", "failed")


@with_config(ConfigDict(extra="forbid"))
@dataclass(frozen=True)
class Progress:
    """What the planner has learned about one subtask beyond its status and counts."""

    seated: bool = False
    """The held part is in its target (an insert's release is what is left)."""
    unseen_steps: Count = 0
    """Iterations in a row in which an object the subtask needs was out of view."""
    plan_failures: Count = 0
    """Prompts for this subtask that gave no valid plan."""
    refusals: Count = 0
    """Goals the edge refused on a safety check (nothing moved): neither motion failures nor retries."""
    fine_failures: Count = 0
    coarse_failures: Count = 0
    """Motions of each mode that did not succeed (each mode has its own limit)."""
    reason: str = ""
    """Why the subtask failed, when the planner (not a motion result) failed it."""
    rebound: tuple[tuple[int, int], ...] = ()
    """``(old, new)`` object ids the edge re-identified while the subtask was unfinished."""


@dataclass(frozen=True)
class SubtaskRow:
    """One TTP node with its SS entry. ``objects`` are scene-graph ids (the held object first)."""

    id: str
    kind: SubtaskKind
    objects: tuple[int, ...]
    parent: str = ""
    depends_on: tuple[str, ...] = ()
    categories: tuple[str, ...] = ()
    """The objects' categories when the task was decomposed (the held object's first)."""
    goal: str = ""
    """The subtask in words, for the prompt ("pick up truss_bar 0")."""
    status: SubtaskStatus = "pending"
    attempts: Count = 0
    failures: Count = 0
    progress: Progress = field(default_factory=Progress)
    ord: int = 0

    @property
    def category(self) -> str:
        """The held object's category ("" if unknown): the key MSH is searched by."""
        return self.categories[0] if self.categories else ""


@dataclass(frozen=True)
class MotionRow:
    """One MSH entry: the calls of a goal, its outcome and the edge's measured feedback."""

    subtask_id: str
    goal_id: str
    mode: GoalMode
    kind: SubtaskKind
    category: str
    calls: tuple[ActionCall, ...]
    status: MotionStatus
    measured: Mapping[str, Measured]
    """Read-only: rows are shared (the store caches them by content)."""
    error: str = ""
    stamp_ns: int = 0
    n: int = 0


@dataclass(frozen=True)
class InflightRow:
    """The goal recorded before it was sent and not yet resolved (at most one)."""

    goal_id: str
    subtask_id: str
    mode: GoalMode
    calls: tuple[ActionCall, ...]
    scene_seq: int
    state: InflightState
    stamp_ns: int = 0


SUBTASK_ADAPTER: TypeAdapter[SubtaskRow] = TypeAdapter(SubtaskRow)
MOTION_ADAPTER: TypeAdapter[MotionRow] = TypeAdapter(MotionRow)
INFLIGHT_ADAPTER: TypeAdapter[InflightRow] = TypeAdapter(InflightRow)
