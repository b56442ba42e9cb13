"""The progressive planner: Algorithm 1 of the paper, without transport.

    while the TTP is not done and iterations < max_iterations:
        take the newest scene; update G
        if |target - ee| > tau:  coarse prompt -> VLM -> validate -> goal -> result
        else: repeat fine prompt -> VLM -> validate -> goal -> result, re-observing after
              every attempt, until the subtask succeeds or its attempt limit is reached
        M <- Update(M, R_t, S_t)

The planner talks to the edge only through :class:`~progvlm.cloud.link.EdgeLink` (the cloud node
implements it over Zenoh; tests use an in-process edge), and sends goals through
the crash-safe protocol of :mod:`progvlm.cloud.goals`.

target: a pick's object (``mean`` + ``pick_height_m``) or an insert's entry (bore or
slot centre, else the envelope top, + ``insert_height_m``); a seated part stays fine.
Subtasks name scene-graph ids. When the edge reports an object under a new id the
TTP follows it (:func:`~progvlm.cloud.topology.associate`); a required object that
stays out of view is looked for where it was last seen, and its subtask fails after
``max_unseen_steps``. Ablations: ``memory`` (no SS history, no MSH), ``dual_layer``
(pixels + depth only), ``interaction`` (single-shot fine motion, no re-observation).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
from progvlm.cloud import outcomes
from progvlm.cloud import sections as sec
from progvlm.cloud.answer_schema import SceneCheck
from progvlm.cloud.config import PlannerConfig
from progvlm.cloud.decompose import Decomposer, RuleDecomposer
from progvlm.cloud.goals import GoalRunner
from progvlm.cloud.link import EdgeLink
from progvlm.cloud.memory import TaskMemory
from progvlm.cloud.parsing import Plan, request_plan
from progvlm.cloud.plan_ledger import PlanLedger
from progvlm.cloud.prompts import Prompt, build_prompt, crop_jpeg
from progvlm.cloud.state import SubtaskKind, SubtaskRow
from progvlm.cloud.topology import TopologyGraph, associate
from progvlm.cloud.vlm.base import VLM
from progvlm.common.actions import validate_call
from progvlm.common.errors import CloudError, DecompositionError, EdgeGoneError
from progvlm.common.messages import ActionCall, ActionGoal, ActionResult, GoalMode, SceneGraph, SceneObject, SubtaskStatus

log = logging.getLogger(__name__)


RunStatus = Literal["done", "failed", "max_iterations", "no_scene", "edge_gone"]


@dataclass(frozen=True)
class SubtaskSummary:
    """A subtask's line in the run report."""

    id: str
    kind: SubtaskKind
    status: SubtaskStatus
    attempts: int
    failures: int


@dataclass
class RunReport:
    status: RunStatus
    counters: dict[str, int]
    subtasks: list[SubtaskSummary]
    tokens: list[tuple[GoalMode, int]] = field(default_factory=list)
    duration_s: float = 0.0
    by_subtask: dict[str, dict[str, int]] = field(default_factory=dict)
    """Per subtask id: model ``calls`` (re-asks included), ``plans`` (prompts built) and ``prompt_tokens``."""

    @property
    def tpsr(self) -> float:
        return self.counters["plan_valid"] / max(1, self.counters["plan_attempts"])

    @property
    def msr(self) -> float:
        n = self.counters["motions_ok"] + self.counters["motions_failed"]
        return self.counters["motions_ok"] / max(1, n)


def required_objects(sub: SubtaskRow) -> list[int]:
    """The objects a subtask must see: the part to pick, or the target to insert into (a part in the
    gripper is often occluded by it, and the edge may stop reporting it)."""
    held, target = sec.subtask_ids(sub)
    return [held] if sub.kind == "pick" or target is None else [target]


WORKSPACE_LOOKS: tuple[tuple[float, float, float], ...] = ((0.50, 0.0, 0.50), (0.50, 0.18, 0.45), (0.50, -0.18, 0.45))
"""Tool positions (base frame, m) to look over the workspace from when the task cannot be decomposed."""


class Planner:
    def __init__(self, vlm: VLM, memory: TaskMemory, link: EdgeLink, config: PlannerConfig | None = None,
                 decomposer: Decomposer | None = None) -> None:
        self.vlm, self.memory, self.link = vlm, memory, link
        self.config = config or PlannerConfig()
        self.decomposer = decomposer or RuleDecomposer()
        self.topology = TopologyGraph()
        self.view = sec.View(dual_layer=self.config.dual_layer, memory=self.config.memory)
        self.scene: SceneGraph | None = None
        self.ledger = PlanLedger()
        self.prompts: list[Prompt] = []
        self.last_seen: dict[int, tuple[SceneObject, int]] = {}
        """Where each object was last seen: the spatio-temporal memory for objects that drop out of view."""
        self.goals = GoalRunner(memory, link, self.config, self._take)
        self.planning_s = 0.0
        """Wall seconds planning: prompt sections and text, the VLM call(s), parsing and validation."""
        self._acted: ActionResult | None = None
        """The result of a goal run since the last observation: the next step must see a scene after it."""

    @property
    def tokens(self) -> list[tuple[GoalMode, int]]:
        """Each prompt's mode and tokens, in order (:class:`~progvlm.cloud.plan_ledger.PlanLedger`)."""
        return self.ledger.tokens

    @property
    def by_subtask(self) -> dict[str, dict[str, int]]:
        """Model calls, prompts built and prompt tokens per subtask id (see ``RunReport.by_subtask``)."""
        return self.ledger.by_subtask

    # --- scenes ------------------------------------------------------------------------------
    def observe(self, newer_than_seq: int = -1, timeout_s: float | None = None) -> SceneGraph:
        wait_s = timeout_s or self.config.scene_timeout_s
        scene = self.link.wait_scene(newer_than_seq, wait_s)
        if scene is None:
            raise CloudError(f"no scene newer than seq {newer_than_seq} within {wait_s} s")
        return self._take(scene)

    def _take(self, scene: SceneGraph) -> SceneGraph:
        self.scene = scene
        for o in scene.objects:
            self.last_seen[o.id] = (o, scene.seq)
        self._acted = None
        for v in self.topology.update_scene(scene):
            if not v.kept:
                log.info("edge %s-%s %s dropped: %s", v.relation.i, v.relation.j, v.relation.type, v.reason)
        return scene

    def observe_after(self, result: ActionResult) -> SceneGraph:
        """Re-observe after a goal. If the edge publishes nothing new in time, plan on the newest scene
        there is: the edge refuses goals on scenes it considers stale, so this cannot act on old data."""
        scene = self.link.wait_scene_after(result, self.config.scene_timeout_s)
        if scene is None:
            self.memory.bump("scene_timeouts")
            log.warning("no scene after the result of %s within %.1f s; planning on the newest one",
                        result.goal_id, self.config.scene_timeout_s)
            scene = self.link.wait_scene(-1, 0.01) or self.scene
        if scene is None:
            raise CloudError("no scene from the edge")
        return self._take(scene)

    # --- task ----------------------------------------------------------------------------------
    def ensure_task(self, instruction: str, task_id: str | None = None) -> None:
        """Start the task from the current scene, or resume the one in memory."""
        if self.memory.has_task():
            log.info("resuming task %s (%s)", self.memory.task_id, self.memory.instruction)
            return
        assert self.scene is not None
        if not instruction:
            raise CloudError("no instruction: pass one, or let the edge publish it in the scene graph")
        for k in range(len(WORKSPACE_LOOKS) + 1):
            try:
                ttp = self.decomposer.decompose(instruction, self.scene)
                break
            except DecompositionError as exc:
                if k == len(WORKSPACE_LOOKS):
                    raise
                # From the ready pose a part at the workspace's edge is far-zone (no extent, a
                # guessed label): look over the workspace from closer and decompose again.
                log.warning("cannot decompose yet (%s); looking over the workspace from %s", exc, WORKSPACE_LOOKS[k])
                self._look_from(WORKSPACE_LOOKS[k])
        self.memory.start_task(task_id or f"task-{time.time_ns() // 1_000_000}", instruction, ttp)

    def _look_from(self, xyz: tuple[float, float, float]) -> None:
        assert self.scene is not None
        goal = ActionGoal(goal_id=f"look-{time.time_ns() // 1_000}", scene_seq=self.scene.seq, mode="coarse",
                          calls=[ActionCall(name="move_to", args={"x": xyz[0], "y": xyz[1], "z": xyz[2], "speed": 0.6}),
                                 ActionCall(name="observe", args={"hold_s": 0.3})])
        reply = self.link.send_goal(goal, self.config.goal_timeout_s)
        res = self.link.wait_result(goal.goal_id, self.config.result_timeout_s) if reply.accepted else None
        if res is not None:
            self.observe_after(res)
        else:
            self.observe(self.scene.seq)

    def run(self, instruction: str = "", task_id: str | None = None) -> RunReport:
        """Run the task to its end; an edge gone longer than the link holds for it ends the run as ``edge_gone``."""
        t0 = time.monotonic()
        try:
            return self._run(instruction, task_id, t0)
        except EdgeGoneError as exc:
            log.error("ending: %s", exc)
            return self.report("edge_gone", t0)

    def _run(self, instruction: str, task_id: str | None, t0: float) -> RunReport:
        try:
            self.observe(timeout_s=max(self.config.scene_timeout_s, self.config.first_scene_timeout_s))
        except EdgeGoneError:
            raise
        except CloudError:
            return self.report("no_scene", t0)
        assert self.scene is not None
        log.info("startup: first scene (seq %d) after %.3f s", self.scene.seq, time.monotonic() - t0)
        self.ensure_task(instruction or self.scene.instruction, task_id)
        self.reconcile()  # before anything else: a goal left in flight is settled from the edge's result store
        log.info("startup: task and reconcile done after %.3f s", time.monotonic() - t0)
        self._publish()
        status: RunStatus = "max_iterations"
        while True:
            if self.memory.done:
                status = "done"
                break
            sub = self.memory.next_subtask()
            if self.memory.failed or sub is None:
                status = "failed"
                break
            if self.memory.counters()["iterations"] >= self.config.max_iterations:
                break
            self.memory.bump("iterations")
            try:
                if self._acted is not None:  # Algorithm 1, stage 1: observe after acting
                    self.observe_after(self._acted)
                self.step(sub)
            except EdgeGoneError:
                raise
            except CloudError as exc:
                log.error("iteration failed: %s", exc)
                status = "no_scene"
                break
            self._publish()
        self._publish()
        return self.report(status, t0)

    def report(self, status: RunStatus, t0: float) -> RunReport:
        subs = [SubtaskSummary(s.id, s.kind, s.status, s.attempts, s.failures) for s in self.memory.subtasks()]
        return RunReport(status, self.memory.counters(), subs, list(self.tokens), time.monotonic() - t0,
                         self.by_subtask)

    # --- one iteration ---------------------------------------------------------------------------
    def track_objects(self, sub: SubtaskRow) -> SubtaskRow | None:
        """Follow the edge's re-identifications; None (and the subtask failed) if its objects stay lost."""
        assert self.scene is not None
        visible = {o.id for o in self.scene.objects}
        rows = [r for r in self.memory.subtasks() if r.status in ("pending", "active")]
        named = {int(o) for r in rows for o in r.objects}
        lost = {oid: self.last_seen[oid][0] for oid in named - visible if oid in self.last_seen}
        for old, new in associate(lost, self.scene, named, self.config.rebind_radius_m).items():
            log.warning("object %d is now reported as %d; subtasks %s follow it", old, new, self.memory.rebind(old, new))
        sub = self.memory.get(sub.id)
        missing = [o for o in required_objects(sub) if o not in visible]
        if not missing:
            if sub.progress.unseen_steps:
                sub = self.memory.set_status(sub.id, sub.status, replace(sub.progress, unseen_steps=0))
            return sub
        n = sub.progress.unseen_steps + 1
        if n >= self.config.max_unseen_steps:
            self.memory.set_status(sub.id, "failed", replace(sub.progress, unseen_steps=n,
                                                             reason=f"objects {missing} lost from view"))
            return None
        return self.memory.set_status(sub.id, sub.status, replace(sub.progress, unseen_steps=n))

    def step(self, sub: SubtaskRow) -> None:
        assert self.scene is not None
        tracked = self.track_objects(sub)
        if tracked is None:
            return
        sub = tracked
        if self.observed_done(sub, self.scene):
            self.memory.set_status(sub.id, "done")
            return
        sub = self.memory.mark_active(sub.id)  # the row as marked: its progress is written with "active"
        self.note_progress(sub, self.scene)
        if self.choose_mode(sub, self.scene) == "coarse":
            self._attempt(self.memory.get(sub.id), "coarse")
            return
        while True:  # the fine loop
            res = self._attempt(self.memory.get(sub.id), "fine")
            sub = self.memory.get(sub.id)
            if sub.status in ("done", "failed") or res is None:
                return
            if not self.config.interaction and not (res.status == "succeeded"):
                self.memory.set_status(sub.id, "failed", replace(sub.progress, reason="single-shot fine motion failed"))
                return
            if self.config.interaction:
                self.observe_after(res)
            else:
                self._acted = None  # single-shot: no re-observation inside the fine loop
            if self.observed_done(sub, self.scene):
                self.memory.set_status(sub.id, "done")
                return
            if self.choose_mode(sub, self.scene) == "coarse":
                return

    def choose_mode(self, sub: SubtaskRow, scene: SceneGraph) -> GoalMode:
        if sub.kind == "insert" and sub.progress.seated:
            return "fine"  # the part is in its target: what is left (release) happens there
        p = outcomes.target_point(sub, scene, self.config.pick_height_m, self.config.insert_height_m)
        if p is None:
            return "coarse"
        ee = np.asarray(scene.T_base_ee)[:3, 3]
        dist = float(np.linalg.norm(p - ee))
        return "fine" if dist <= self.config.tau_m else "coarse"

    def observed_done(self, sub: SubtaskRow, scene: SceneGraph) -> bool:
        """The scene's word is taken only where no result speaks: before any motion, or after a lost result.
        (Perception may call a part "grasped" right after a grasp that failed on a collision.)"""
        last = self.memory.history(subtask_id=sub.id, limit=1)
        return (not last or last[0].status == "unknown") and outcomes.observed_done(sub, scene)

    def note_progress(self, sub: SubtaskRow, scene: SceneGraph) -> None:
        progress = outcomes.observed_progress(sub, scene)
        if progress is not None:
            self.memory.set_status(sub.id, sub.status, progress)

    # --- prompt -> plan -> goal -> result ------------------------------------------------------------
    def sections(self, sub: SubtaskRow, mode: GoalMode) -> dict[str, Any]:
        """The prompt's JSON sections (free JSON: what the VLM reads)."""
        assert self.scene is not None
        rows = self.memory.subtasks()
        common = {"TTP_motion": sec.ttp_motion(sub, rows, self.memory.instruction),
                  "SS_motion": sec.ss_motion(sub, rows, self.view),
                  "MSH_similar": sec.msh_similar(self.memory, sub, self.view)}
        if mode == "coarse":
            visible = {o.id for o in self.scene.objects}
            unseen = [self.last_seen[i] for i in required_objects(sub) if i not in visible and i in self.last_seen]
            return {**common, "E_motion": sec.e_motion(self.topology, sub, self.view),
                    "S_global": sec.s_global(self.scene, self.view, unseen,
                                             max(0, sub.progress.unseen_steps - 1))}
        dt = sec.d_t(self.memory, sub, self.scene) if self.config.interaction else {}
        return {**common, "S_local": sec.s_local(self.scene, sub, self.view), "D_t": dt}

    def plan(self, sub: SubtaskRow, mode: GoalMode) -> Plan | None:
        t0 = time.perf_counter()
        try:
            return self._plan(sub, mode)
        finally:
            self.planning_s += time.perf_counter() - t0

    def _plan(self, sub: SubtaskRow, mode: GoalMode) -> Plan | None:
        assert self.scene is not None
        raw = self.link.latest_image() if self.config.attach_image and self.vlm.accepts_images else None
        image = crop_jpeg(raw, mode) if raw else None
        limits = self.scene.limits  # the edge's own bounds; None (an older edge): its defaults
        prompt = build_prompt(mode, self.sections(sub, mode), image_jpeg=image, with_tools=self.config.with_tools,
                              limits=limits)
        self.ledger.prompt_built(mode, prompt, sub.id)
        self.prompts = [*self.prompts[-7:], prompt]
        check = SceneCheck(frozenset(o.id for o in self.scene.objects), self.allowed_ids(sub), limits)
        plan, stats = request_plan(self.vlm, prompt.messages, prompt.tools, mode, check, self.config.max_reasks)
        self.memory.bump("plan_attempts", stats.attempts)
        self.ledger.answered(sub.id, stats.attempts)
        self.memory.bump("plan_valid", stats.valid)
        if plan is not None:
            for v in self.topology.propose_all(list(plan.relations)):
                log.debug("SR %s: %s", v.relation, v.reason)
            for oid, feats in plan.features.items():
                self.topology.set_features(oid, feats)
        return plan

    def allowed_ids(self, sub: SubtaskRow) -> dict[str, frozenset[int]]:
        """The ids each object argument may name in ``sub`` (``fn.arg`` before ``arg``): ``grasp`` only the
        subtask's part; ``approach`` the part, or in an insert its target; ``align``/``insert`` only the
        target; ``look_at`` the part, or its target(s) (a pick looks at where the part will go)."""
        held, target = sec.subtask_ids(sub)
        if sub.kind == "pick":
            targets = {sec.subtask_ids(r)[1] for r in self.memory.subtasks()
                       if r.kind == "insert" and r.status in ("pending", "active") and sec.subtask_ids(r)[0] == held}
        else:
            targets = {target}
        goals = frozenset(t for t in targets if t is not None)
        return {"object_id": frozenset({held}), "approach.object_id": frozenset({held}) | (goals if sub.kind != "pick"
                                                                                            else frozenset()),
                "target_id": goals, "look_at.target_id": frozenset({held}) | goals}

    def _attempt(self, sub: SubtaskRow, mode: GoalMode) -> ActionResult | None:
        assert self.scene is not None
        rest = self.goals.take_rest(sub.id)
        if rest is not None:  # an outage cut the last goal short: its rest first (an observe, the release...)
            mode = rest[0]
            plan: Plan | None = Plan(calls=tuple(validate_call(c, mode) for c in rest[1]),
                                     reason="the rest of a goal an outage aborted")
        else:
            plan = self.plan(sub, mode)
        if plan is None:
            n = sub.progress.plan_failures + 1
            status = "failed" if n >= self.config.max_plan_failures else sub.status
            self.memory.set_status(sub.id, status, replace(sub.progress, plan_failures=n))
            return None
        res = self.goals.run(sub, mode, plan, self.scene)
        if res is not None:
            self._acted = res
        return res

    def reconcile(self) -> None:
        res = self.goals.reconcile(self.scene)
        if res is not None:  # a goal that ended while this process started: plan on a scene after it
            self._acted = res

    def _publish(self) -> None:
        try:
            self.link.publish_memory(self.memory.snapshot())
        except Exception:  # noqa: BLE001 - publishing memory must never stop the task
            log.exception("publishing the memory snapshot failed")
