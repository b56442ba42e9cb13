"""The crash-safe goal protocol between the planner and the edge.

    record (in flight) -> send (query, timeout) -> accepted? -> await the result -> resolve

* A goal is written to memory *before* it is sent, so a SIGKILL at any point
  leaves at most one in-flight row. :meth:`GoalRunner.reconcile` settles it after a
  restart, before anything else, from the edge's result store (``action/results``):
  the result the edge kept (even one published while this cloud was dead), or
  "running" (wait for it), or "unknown" (this edge never accepted it: nothing ran).
  Without an answer from the store, :meth:`GoalRunner.settle_unknown` waits for the
  result, else decides from a fresh scene (asked of the edge). It never re-sends a
  goal: the edge runs a goal id at most once, and a second copy of a motion is not
  idempotent.
* A plan made on an older scene is sent against the newest scene when nothing
  it relies on moved (:meth:`GoalRunner.revalidate`), since the edge refuses
  goals planned on scenes older than its limit.
* ``busy``, ``stale_scene``, ``no_scene`` and ``holding`` refusals are transient:
  they cost no failure; the planner re-observes and plans again, after a back-off that doubles with
  each transient refusal in a row (``refusal_backoff_s`` up to ``refusal_backoff_max_s``), each logged
  with the edge's reason, so an edge that cannot see does not use up the iterations in seconds.
* Any other refusal (``workspace``, ``force``, ``unreachable``...) means nothing moved: it is
  counted apart (``goals_refused``, the subtask's ``refusals``), never as a motion failure nor
  against the subtask's motion retries; the subtask fails after ``max_plan_failures`` of them
  (a refused plan is a plan the edge could not use).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Literal

import numpy as np
from progvlm.cloud import outcomes
from progvlm.cloud.config import PlannerConfig
from progvlm.cloud.link import EdgeLink
from progvlm.cloud.memory import Outcome, TaskMemory
from progvlm.cloud.parsing import Plan
from progvlm.cloud.state import InflightRow, SubtaskRow
from progvlm.common.errors import QueryTimeoutError
from progvlm.common.messages import ActionCall, ActionGoal, ActionResult, GoalMode, SceneGraph

log = logging.getLogger(__name__)
StoreAnswer = Literal["settled", "running", "silent"]
TRANSIENT_REFUSALS = frozenset({"stale_scene", "no_scene", "busy", "holding"})


class GoalRunner:
    """Runs one goal at a time; ``take_scene`` hands any scene it observes back to the planner."""

    def __init__(self, memory: TaskMemory, link: EdgeLink, config: PlannerConfig,
                 take_scene: Callable[[SceneGraph], SceneGraph]) -> None:
        self.memory, self.link, self.config, self.take_scene = memory, link, config, take_scene
        self.rest: tuple[str, GoalMode, list[ActionCall]] | None = None
        """(subtask, mode, calls): what an outage left unrun of the last goal (:meth:`take_rest`)."""
        self.refusals_in_a_row = 0
        """Transient refusals since the last accepted goal (the back-off doubles with each)."""

    def run(self, sub: SubtaskRow, mode: str, plan: Plan, scene: SceneGraph) -> ActionResult | None:
        """Send ``plan`` for ``sub``; the result once recorded, or None (refused, or outcome unknown)."""
        goal = ActionGoal(goal_id=self.memory.next_goal_id(), scene_seq=self.revalidate(sub, scene),
                          subtask_id=sub.id, mode=mode, calls=plan.action_calls())
        inflight = self.memory.prepare_goal(goal)
        self.memory.bump("goals_sent")
        log.info("sending goal %s (%s: %s)", goal.goal_id, mode, ", ".join(c.name for c in goal.calls))
        try:
            reply = self.link.send_goal(goal, self.config.goal_timeout_s)
        except QueryTimeoutError as exc:
            log.warning("goal %s unanswered: %s", goal.goal_id, exc)
            return self.settle_unknown(inflight, self.config.reconcile_wait_s, scene)
        if not reply.accepted:
            self.memory.bump("goals_refused")
            if reply.reason_code in TRANSIENT_REFUSALS:  # not the plan's fault: re-observe, count no failure
                self.memory.resolve_goal(inflight, "refused", {}, Outcome(sub.status, None, True),
                                         f"{reply.reason_code}: {reply.reason}")
                self.back_off(reply.reason_code, reply.reason, scene)
            else:
                n = sub.progress.refusals + 1
                status = "failed" if n >= self.config.max_plan_failures else sub.status
                log.warning("goal %s refused by the edge (%d of %d for %s): %s: %s", goal.goal_id, n,
                            self.config.max_plan_failures, sub.id, reply.reason_code, reply.reason[:200])
                self.memory.resolve_goal(inflight, "refused", {}, Outcome(status, replace(sub.progress, refusals=n), True),
                                         f"{reply.reason_code}: {reply.reason}")
            return None
        self.refusals_in_a_row = 0
        self.memory.goal_accepted(goal.goal_id)
        res = self.link.wait_result(goal.goal_id, self.config.result_timeout_s)
        if res is None:
            return self.settle_unknown(inflight, 0.0, scene)
        self.resolve(inflight, res)
        return res

    def back_off(self, code: str, reason: str, scene: SceneGraph) -> None:
        """After a transient refusal: wait the back-off (bounded, logged), then take the newest scene if a
        newer one came (an idle edge may publish none; the planner then plans again on this one)."""
        c = self.config
        self.refusals_in_a_row += 1
        delay_s = min(c.refusal_backoff_max_s, c.refusal_backoff_s * 2.0 ** (self.refusals_in_a_row - 1))
        log.warning("goal refused by the edge (%s: %s); %d in a row, planning again in %.2f s", code, reason,
                    self.refusals_in_a_row, delay_s)
        t_end = time.monotonic() + delay_s
        self.link.wait_scene(scene.seq, max(delay_s, min(1.0, c.scene_timeout_s)))
        time.sleep(max(0.0, t_end - time.monotonic()))
        fresh = self.link.wait_scene(scene.seq, 0.0)  # the newest, if any came meanwhile
        if fresh is not None:
            self.take_scene(fresh)

    def revalidate(self, sub: SubtaskRow, scene: SceneGraph) -> int:
        """The scene seq to send a plan with: the newest scene, if nothing the plan relies on moved since."""
        # A look at what the link holds, not a wait: even a 1 ms wait hands the GIL away, and with a fleet's
        # threads runnable, getting it back took tens of ms of a plan's latency.
        newest = self.link.wait_scene(scene.seq, 0.0)
        if newest is None:
            return scene.seq
        tol = self.config.revalidate_tol_m
        before = {o.id: o for o in scene.objects}
        after = {o.id: o for o in newest.objects}
        for oid in {int(x) for x in sub.objects}:
            a, b = before.get(oid), after.get(oid)
            if a is None or b is None or a.state != b.state or float(np.linalg.norm(a.mean - b.mean)) > tol:
                return scene.seq
        ee_moved = float(np.linalg.norm(np.asarray(scene.T_base_ee)[:3, 3] - np.asarray(newest.T_base_ee)[:3, 3]))
        return newest.seq if ee_moved <= tol else scene.seq

    def from_store(self, inflight: InflightRow) -> tuple[StoreAnswer, ActionResult | None]:
        """Settle ``inflight`` from the edge's result store. ``settled``: a result the edge kept is resolved
        (returned), or a goal the edge never accepted is recorded as not run (no failure counted);
        ``running``: its result is still to come; ``silent``: the store did not answer."""
        reply = self.link.fetch_result(inflight.goal_id, self.config.goal_timeout_s)
        if reply is None:
            return "silent", None
        if reply.state == "done" and reply.result is not None:
            self.memory.bump("results_fetched")
            self.resolve(inflight, reply.result)
            return "settled", reply.result
        if reply.state == "unknown" and inflight.state == "accepted":
            # This edge accepted it once but does not know it now: another edge process (the store lives in
            # the process). It may have run there: only the scene can tell.
            log.warning("goal %s was accepted, but the edge has no record of it (a new edge process)",
                        inflight.goal_id)
            return "silent", None
        if reply.state == "unknown":
            sub = self.memory.get(inflight.subtask_id)
            self.memory.bump("goals_not_received")
            self.memory.resolve_goal(inflight, "refused", {}, Outcome(sub.status, None, True),
                                     "not_received: the edge has no record of this goal; nothing ran")
            return "settled", None
        return "running", None

    def settle_unknown(self, inflight: InflightRow, wait_s: float, scene: SceneGraph | None) -> ActionResult | None:
        """No result for a goal that may have run: ask the edge's result store, wait a little, else decide from
        a fresh scene."""
        answer, res = self.from_store(inflight)
        if answer == "settled":
            return res
        res = self.link.wait_result(inflight.goal_id, wait_s) if wait_s > 0 else None
        if res is not None:
            self.resolve(inflight, res)
            return res
        self.memory.bump("reconciled")
        fresh = self.link.request_scene(self.config.goal_timeout_s) or self.link.wait_scene(
            scene.seq if scene is not None else -1, self.config.scene_timeout_s)
        if fresh is not None:
            scene = self.take_scene(fresh)
        sub = self.memory.get(inflight.subtask_id)
        done = scene is not None and outcomes.observed_done(sub, scene)
        progress = outcomes.observed_progress(sub, scene) if scene is not None and not done else None
        self.memory.resolve_goal(inflight, "unknown", {}, Outcome("done" if done else sub.status, progress, False),
                                 "result not received; outcome taken from the scene")
        return None

    def reconcile(self, scene: SceneGraph | None) -> ActionResult | None:
        """Settle a goal left in flight by a previous process (killed between send and record); the edge's
        result for it, if one settled it (the next step must observe a scene after it)."""
        inflight = self.memory.inflight()
        if inflight is None:
            return None
        log.warning("reconciling goal %s (%s) left in flight", inflight.goal_id, inflight.state)
        answer, res = self.from_store(inflight)
        if answer == "settled":
            return res
        # The store says it runs (wait as long as any result), or did not answer (wait a little).
        if answer == "running":
            res = self.link.wait_result(inflight.goal_id, self.config.result_timeout_s)
            if res is not None:
                self.resolve(inflight, res)
                return res
            wait = 0.0
        else:
            wait = min(self.config.reconcile_wait_s * (3 if inflight.state == "accepted" else 1),
                       self.config.result_timeout_s)
        return self.settle_unknown(inflight, wait, scene)

    def take_rest(self, subtask_id: str) -> tuple[GoalMode, list[ActionCall]] | None:
        """The calls a goal of ``subtask_id`` left unrun when the edge aborted it for losing this cloud
        (``holding``), once: they are sent again as they were, before anything new is planned."""
        rest, self.rest = self.rest, None
        if rest is None or rest[0] != subtask_id:
            return None
        return rest[1], rest[2]

    def resolve(self, inflight: InflightRow, res: ActionResult) -> None:
        if res.status == "aborted" and res.error_code == "holding" and res.calls_completed < len(inflight.calls):
            rest = list(inflight.calls[res.calls_completed:])
            self.rest = (inflight.subtask_id, inflight.mode, rest)
            log.warning("goal %s aborted by an outage; its rest (%s) is sent again", inflight.goal_id,
                        ", ".join(c.name for c in rest))
        sub = self.memory.get(inflight.subtask_id)
        c = self.config
        out = outcomes.evaluate(sub, inflight, res, slip_mm_max=c.slip_mm_max, fine_limit=c.max_fine_attempts,
                                coarse_limit=c.max_coarse_failures)
        self.memory.bump("motions_ok" if out.success else "motions_failed")
        error = f"{res.error_code}: {res.error}" if res.error_code or res.error else ""
        self.memory.resolve_goal(inflight, res.status, dict(res.measured), out, error)
