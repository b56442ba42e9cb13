"""Task memory M = {TTP, SS, MSH} (paper Sec. III-E), persisted in a :class:`MemoryStore`.

* TTP: the hierarchical subtask graph. Each subtask has a ``parent`` (its group,
  e.g. "dock the plug") and ``depends_on``; the order is the decomposer's.
* SS: per-subtask ``status`` (pending, active, done, failed), ``attempts`` (goals
  sent for it), ``failures`` (goals that did not succeed) and its
  :class:`~progvlm.cloud.state.Progress` (seated, unseen steps, failure counts by cause).
* MSH: the stack of executed motions with their calls, outcome and the edge's
  measured feedback, queryable by subtask kind and object category.

Crash safety: :meth:`TaskMemory.prepare_goal` records a goal *before* it is
sent; :meth:`TaskMemory.resolve_goal` records its result, the subtask status it
implies and clears the in-flight row in one transaction. After a SIGKILL, at
most one goal is in flight and no finished subtask can look unfinished; the
planner reconciles the in-flight goal by waiting for its result or observing.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

from progvlm.cloud.state import STATUSES, InflightRow, MotionRow, MotionStatus, Progress, SubtaskRow
from progvlm.cloud.store import MemoryStore
from progvlm.common.errors import MemoryStoreError
from progvlm.common.messages import ActionGoal, Measured, MotionRecord, SubtaskEntry, SubtaskStatus, TaskMemorySnapshot


@dataclass(frozen=True)
class Outcome:
    """What a result means for its subtask: the new status, its progress (None: unchanged) and whether
    the motion counts as a success."""

    status: SubtaskStatus
    progress: Progress | None = None
    success: bool = False

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"status must be one of {STATUSES}, got {self.status!r}")


class TaskMemory:
    """The planner's view of M; every mutation is durable when the method returns."""

    def __init__(self, store: MemoryStore) -> None:
        self.store = store

    # --- task -----------------------------------------------------------------------
    @property
    def task_id(self) -> str:
        return str(self.store.get_meta("task_id", ""))

    @property
    def instruction(self) -> str:
        return str(self.store.get_meta("instruction", ""))

    def has_task(self) -> bool:
        return bool(self.task_id)

    def start_task(self, task_id: str, instruction: str, ttp: list[SubtaskRow]) -> None:
        """Store a new task's TTP; refuse if the store already holds a different task."""
        if not ttp:
            raise MemoryStoreError("a task needs at least one subtask")
        ids = [s.id for s in ttp]
        if len(set(ids)) != len(ids):
            raise MemoryStoreError(f"subtask ids must be unique, got {ids}")
        for s in ttp:
            unknown = set(s.depends_on) - set(ids)
            if unknown:
                raise MemoryStoreError(f"subtask {s.id} depends on unknown {sorted(unknown)}")
        with self.store.transaction():
            if self.has_task():
                raise MemoryStoreError(
                    f"{self.store.path} already holds task {self.task_id!r}; use another --state-dir to start anew"
                )
            self.store.set_meta("task_id", task_id)
            self.store.set_meta("instruction", instruction)
            self.store.set_meta("started_ns", time.time_ns())
            self.store.put_subtasks(ttp)

    # --- TTP / SS ---------------------------------------------------------------------
    def subtasks(self) -> list[SubtaskRow]:
        return self.store.subtasks()

    def get(self, sid: str) -> SubtaskRow:
        for s in self.subtasks():
            if s.id == sid:
                return s
        raise MemoryStoreError(f"no subtask {sid!r}; known: {[s.id for s in self.subtasks()]}")

    def next_subtask(self) -> SubtaskRow | None:
        """The first subtask, in TTP order, that is not done and whose dependencies are done."""
        rows = self.subtasks()
        done = {s.id for s in rows if s.status == "done"}
        for s in rows:
            if s.status in ("pending", "active") and set(s.depends_on) <= done:
                return s
        return None

    @property
    def done(self) -> bool:
        rows = self.subtasks()
        return bool(rows) and all(s.status == "done" for s in rows)

    @property
    def failed(self) -> bool:
        return any(s.status == "failed" for s in self.subtasks())

    def mark_active(self, sid: str) -> SubtaskRow:
        row = self.get(sid)
        if row.status == "pending":
            row = replace(row, status="active")
            self.store.update_subtask(row)
        return row

    def set_status(self, sid: str, status: SubtaskStatus, progress: Progress | None = None) -> SubtaskRow:
        """Set a subtask's status and, if given, its progress (derived by the caller from the row it read)."""
        if status not in STATUSES:
            raise ValueError(f"status must be one of {STATUSES}, got {status!r}")
        row = self.get(sid)
        row = replace(row, status=status, progress=row.progress if progress is None else progress)
        self.store.update_subtask(row)
        return row

    def rebind(self, old: int, new: int) -> list[str]:
        """The edge re-identified object ``old`` as ``new``: update every unfinished subtask naming it."""
        changed: list[str] = []
        with self.store.transaction():
            for row in self.subtasks():
                if row.status in ("pending", "active") and old in row.objects and new not in row.objects:
                    row = replace(row, objects=tuple(new if o == old else o for o in row.objects),
                                  progress=replace(row.progress, rebound=(*row.progress.rebound, (old, new))))
                    self.store.update_subtask(row)
                    changed.append(row.id)
        return changed

    # --- goals -----------------------------------------------------------------------
    def prepare_goal(self, goal: ActionGoal) -> InflightRow:
        """Record ``goal`` as in flight; call before it is sent."""
        if self.store.inflight():
            raise MemoryStoreError(f"goal {self.store.inflight()[0].goal_id} is still in flight")
        row = InflightRow(goal.goal_id, goal.subtask_id, goal.mode, tuple(goal.calls), goal.scene_seq, "prepared",
                          time.time_ns())
        self.store.put_inflight(row)
        return row

    def goal_accepted(self, goal_id: str) -> None:
        self.store.set_inflight_state(goal_id, "accepted")

    def inflight(self) -> InflightRow | None:
        rows = self.store.inflight()
        return rows[0] if rows else None

    def resolve_goal(
        self, inflight: InflightRow, status: MotionStatus, measured: dict[str, Measured], outcome: Outcome,
        error: str = "",
    ) -> SubtaskRow:
        """Atomically: push the motion on MSH, update SS for its subtask, clear the in-flight row."""
        with self.store.transaction():
            row = self.get(inflight.subtask_id)
            if not self.store.has_motion(inflight.goal_id):
                self.store.add_motion(MotionRow(
                    row.id, inflight.goal_id, inflight.mode, row.kind, row.category, inflight.calls, status,
                    dict(measured), error[:1024], time.time_ns(),
                ))
                row = replace(row, attempts=row.attempts + 1, failures=row.failures + (0 if outcome.success else 1))
            row = replace(row, status=outcome.status,
                          progress=row.progress if outcome.progress is None else outcome.progress)
            self.store.update_subtask(row)
            self.store.clear_inflight(inflight.goal_id)
        return row

    def next_goal_id(self) -> str:
        """A goal id unique across restarts: ``<task>-g<n>``."""
        n = self.store.bump("goal_counter")
        return f"{self.task_id[:40]}-g{n}"

    # --- MSH ---------------------------------------------------------------------------
    def history(self, subtask_id: str | None = None, limit: int | None = None) -> list[MotionRow]:
        return self.store.motions(subtask_id=subtask_id, limit=limit)

    def similar(self, kind: str, category: str, limit: int = 4, exclude_subtask: str | None = None) -> list[MotionRow]:
        """Past motions of the same subtask kind on the same object category, newest last."""
        rows = self.store.motions(kind=kind, category=category)
        if exclude_subtask is not None:
            rows = [r for r in rows if r.subtask_id != exclude_subtask]
        return rows[-limit:] if limit > 0 else []

    # --- counters ----------------------------------------------------------------------
    def bump(self, counter: str, by: int = 1) -> int:
        return self.store.bump(f"count:{counter}", by)

    def counters(self) -> dict[str, int]:
        names = ("iterations", "plan_attempts", "plan_valid", "goals_sent", "goals_refused", "motions_ok",
                 "motions_failed", "reconciled", "results_fetched", "goals_not_received", "scene_timeouts")
        return {n: int(self.store.get_meta(f"count:{n}", 0)) for n in names}

    # --- wire -----------------------------------------------------------------------------
    def snapshot(self, tail: int = 8) -> TaskMemorySnapshot:
        rows = self.subtasks()
        active = next((s.id for s in rows if s.status == "active"), "")
        return TaskMemorySnapshot(
            task_id=self.task_id or "none",
            instruction=self.instruction[:4096],
            subtasks=[
                SubtaskEntry(id=s.id, kind=s.kind, objects=[str(o) for o in s.objects][:8],
                             depends_on=list(s.depends_on[:16]), status=s.status, attempts=s.attempts)
                for s in rows[:128]
            ],
            active_subtask=active,
            history_tail=[
                MotionRecord(subtask_id=m.subtask_id, goal_id=m.goal_id, mode=m.mode,
                             calls=list(m.calls), status=m.status,
                             measured=m.measured)
                for m in self.history(limit=min(tail, 64))
            ],
            done=bool(rows) and all(s.status == "done" for s in rows),
        )
