"""The crash-safe goal protocol between the planner and the edge.

    record (in flight) -> send (query, timeout) -> accepted? -> await the result -> resolve

* A goal is written to memory *before* it is sent, so a SIGKILL at any point
  leaves at most one in-flight row; :meth:`GoalRunner.settle_unknown` settles it
  after a restart (or after a lost reply or result) by waiting for the result,
  else by observing the scene. It never re-sends a goal: the edge runs a goal id
  at most once, and a second copy of a motion is not idempotent.
* A plan made on an older scene is sent against the newest scene when nothing
  it relies on moved (:meth:`GoalRunner.revalidate`), since the edge refuses
  goals planned on scenes older than its limit.
* ``busy``, ``stale_scene``, ``no_scene`` and ``holding`` refusals are transient:
  they cost no failure; the planner re-observes and plans again, after a back-off that doubles with
  each transient refusal in a row (``refusal_backoff_s`` up to ``refusal_backoff_max_s``), each logged
  with the edge's reason, so an edge that cannot see does not use up the iterations in seconds.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

import numpy as np
from progvlm.cloud import outcomes
from progvlm.cloud.config import PlannerConfig
from progvlm.cloud.link import EdgeLink
from progvlm.cloud.memory import Outcome, TaskMemory
from progvlm.cloud.parsing import Plan
from progvlm.cloud.state import InflightRow, SubtaskRow
from progvlm.common.errors import QueryTimeoutError
from progvlm.common.messages import ActionGoal, ActionResult, SceneGraph

log = logging.getLogger(__name__)
TRANSIENT_REFUSALS = frozenset({"stale_scene", "no_scene", "busy", "holding"})


class GoalRunner:
    """Runs one goal at a time; ``take_scene`` hands any scene it observes back to the planner."""

    def __init__(self, memory: TaskMemory, link: EdgeLink, config: PlannerConfig,
                 take_scene: Callable[[SceneGraph], SceneGraph]) -> None:
        self.memory, self.link, self.config, self.take_scene = memory, link, config, take_scene
        self.refusals_in_a_row = 0
        """Transient refusals since the last accepted goal (the back-off doubles with each)."""

    def run(self, sub: SubtaskRow, mode: str, plan: Plan, scene: SceneGraph) -> ActionResult | None:
        """Send ``plan`` for ``sub``; the result once recorded, or None (refused, or outcome unknown)."""
        goal = ActionGoal(goal_id=self.memory.next_goal_id(), scene_seq=self.revalidate(sub, scene),
                          subtask_id=sub.id, mode=mode, calls=plan.action_calls())
        inflight = self.memory.prepare_goal(goal)
        self.memory.bump("goals_sent")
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
                self.resolve(inflight, ActionResult(goal_id=goal.goal_id, status="refused",
                                                    error_code=reply.reason_code, error=reply.reason))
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
        newest = self.link.wait_scene(scene.seq, 1e-3)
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

    def settle_unknown(self, inflight: InflightRow, wait_s: float, scene: SceneGraph | None) -> ActionResult | None:
        """No result for a goal that may have run: wait a little, else decide from a fresh scene."""
        res = self.link.wait_result(inflight.goal_id, wait_s) if wait_s > 0 else None
        if res is not None:
            self.resolve(inflight, res)
            return res
        self.memory.bump("reconciled")
        fresh = self.link.wait_scene(scene.seq if scene is not None else -1, self.config.scene_timeout_s)
        if fresh is not None:
            scene = self.take_scene(fresh)
        sub = self.memory.get(inflight.subtask_id)
        done = scene is not None and outcomes.observed_done(sub, scene)
        progress = outcomes.observed_progress(sub, scene) if scene is not None and not done else None
        self.memory.resolve_goal(inflight, "unknown", {}, Outcome("done" if done else sub.status, progress, False),
                                 "result not received; outcome taken from the scene")
        return None

    def reconcile(self, scene: SceneGraph | None) -> None:
        """Settle a goal left in flight by a previous process (killed between send and record)."""
        inflight = self.memory.inflight()
        if inflight is None:
            return
        wait = self.config.reconcile_wait_s * (3 if inflight.state == "accepted" else 1)
        log.warning("reconciling goal %s (%s) left in flight", inflight.goal_id, inflight.state)
        self.settle_unknown(inflight, min(wait, self.config.result_timeout_s), scene)

    def resolve(self, inflight: InflightRow, res: ActionResult) -> None:
        sub = self.memory.get(inflight.subtask_id)
        c = self.config
        out = outcomes.evaluate(sub, inflight, res, slip_mm_max=c.slip_mm_max, fine_limit=c.max_fine_attempts,
                                coarse_limit=c.max_coarse_failures)
        self.memory.bump("motions_ok" if out.success else "motions_failed")
        error = f"{res.error_code}: {res.error}" if res.error_code or res.error else ""
        self.memory.resolve_goal(inflight, res.status, dict(res.measured), out, error)
