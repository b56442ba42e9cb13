"""The cloud process: the progressive planner on Zenoh.

    progvlm cloud --robot fr3 --vlm offline --state-dir /var/lib/progvlm/cloud \\
        --config deploy/cloud.json5 --connect tcp/192.0.2.10:7447 \\
        --instruction "dock the plug into the receptacle"

I/O contract (rendered from the stream table, :mod:`progvlm.common.streams`; keys under ``progvlm/<robot>/``):

================================  =============  ==============================  ===================================
key                               how            schema                          QoS; rate; notes
================================  =============  ==============================  ===================================
scene                             sub (history)  scene_graph                     block, data; each new camera frame
                                                                                 while no goal runs, then once after
                                                                                 each goal; the edge checks and runs
                                                                                 goals against the scenes it made,
                                                                                 in process, never against this
                                                                                 stream
state                             sub            robot_state                     drop, data; --state-hz (30 Hz)
camera/<camera>/jpeg              sub            camera_preview                  drop, data; --preview-hz (1 Hz); in
                                                                                 lockstep one per scene, just before
                                                                                 it; the cloud reads it with
                                                                                 --camera and attaches it with
                                                                                 --image
action/goal                       query          action_goal -> goal_reply       block, interactive-high; one per
                                                                                 plan step; answered at once:
                                                                                 accepted, or refused with a reason
                                                                                 code; timeout --goal-timeout
action/cancel                     query          cancel_request -> cancel_reply  block, interactive-high; when a
                                                                                 result is overdue
action/result                     sub            action_result                   block, data; once per goal,
                                                                                 refusals included; every result is
                                                                                 followed by a fresh scene; sent
                                                                                 from the edge's sender thread, and
                                                                                 kept in its result store
                                                                                 (action/results)
action/results                    query          result_request -> result_reply  block, interactive-high; a
                                                                                 restarted or reconnected cloud,
                                                                                 once per goal left in flight; an
                                                                                 overdue result; the edge's record
                                                                                 of a goal id: unknown, running, or
                                                                                 done with its result (the last 256
                                                                                 goals)
action/scene                      query          scene_request -> scene_graph    block, interactive-high; at start
                                                                                 and whenever the cloud needs a
                                                                                 current view; answered with the
                                                                                 newest scene the edge published (an
                                                                                 idle edge publishes none by itself)
memory                            put            task_memory                     block, data; on every change; the
                                                                                 edge takes the task instruction
                                                                                 from it when given none
stats/cloud                       put            stats                           drop, data; 1 Hz; the cloud once
                                                                                 more at the end; counters and
                                                                                 gauges, each described under
                                                                                 Statistics in docs/wire.md
alive/edge/<epoch>                watch          (token)                         held while running; the launcher
                                                                                 waits on it before starting the
                                                                                 cloud; the cloud follows the newest
                                                                                 epoch and holds while its token is
                                                                                 gone
progvlm/cloud/alive/<id>/<epoch>  token          (token)                         held while running; with none alive
                                                                                 (after one was seen) the edge holds
                                                                                 and refuses goals
================================  =============  ==============================  ===================================

State: ``--state-dir`` holds the task memory (SQLite). Restarting with the same
directory resumes the task; a goal left in flight is reconciled first, before any new goal: from the edge's
result store (``action/results``), else by waiting for its result, else by observing the scene, never by
re-sending it.
Edge loss: the cloud watches the followed edge run's liveliness token; while it is gone every wait holds,
logged, and after ``--edge-timeout`` (30 s) the cloud ends. When the edge is back, the result of a goal in
flight is fetched from the edge's result store and a fresh scene is asked for. A new edge run (an edge
restart) is followed and the task resumes (a real robot keeps its world), or, with ``--on-new-edge exit``
(the simulator, whose world a restart resets), the cloud ends.
Exit code: 0 task done, 1 failed or out of iterations, 2 bad configuration or
instruction, 3 no scene from the edge, 4 the edge was gone longer than ``--edge-timeout``, or a new edge
run appeared with ``--on-new-edge exit``. The last stdout line is the run report (JSON).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Literal

from progvlm.cloud.config import PlannerConfig
from progvlm.cloud.decompose import RuleDecomposer, VLMDecomposer
from progvlm.cloud.follow import EdgeFollower
from progvlm.cloud.memory import TaskMemory
from progvlm.cloud.planner import Planner
from progvlm.cloud.store import MemoryStore
from progvlm.cloud.vlm.registry import VLMS, make_vlm
from progvlm.common import keys, streams
from progvlm.common.bus import Bus
from progvlm.common.cliargs import add_session_args, session_settings
from progvlm.common.epochs import Epoch
from progvlm.common.errors import EdgeGoneError, ProgvlmError, QueryTimeoutError
from progvlm.common.messages import (
    ActionGoal,
    ActionResult,
    CameraPreview,
    CancelRequest,
    GoalReply,
    ResultReply,
    ResultRequest,
    RobotStateMsg,
    SceneGraph,
    SceneRequest,
    Stats,
    TaskMemorySnapshot,
)

log = logging.getLogger("progvlm.cloud")
EXIT_CODES = {"done": 0, "no_scene": 3, "edge_gone": 4}
"""Run status -> exit code (the rest: 1); 2 is a bad configuration or instruction."""


class ZenohEdgeLink:
    """The planner's :class:`~progvlm.cloud.link.EdgeLink` over a :class:`Bus`, following one edge run.

    ``edge_epoch`` is the edge run followed (:class:`~progvlm.cloud.follow.EdgeFollower`: the newest edge
    presence token's epoch), ``edge_alive`` whether its token is present, and ``on_edge(epoch, alive)`` is
    called (on a Zenoh thread) when the followed run changes (``alive`` True) or its token goes or comes back.
    Scenes, state, camera previews and results count only from the followed run (the others are counted in
    ``ignored``); a goal is sent to it and only its reply counts; a result counts only for a goal this link
    sent (or waits for: a goal a previous process of this cloud sent, from its memory), from the run it was
    sent to. After a switch the new run's scenes are newer than any of the old run's, whatever their seq, and
    a goal planned on a scene of the old run is not sent (it comes back refused, ``stale_scene``).

    While the followed run's token is gone every wait holds (its own deadline paused), with a log line when the
    edge goes, every ``HOLD_LOG_S`` while it stays away, and when it is back; after ``edge_timeout_s`` away a
    wait raises :class:`EdgeGoneError`, as does any wait after a new edge run appeared when ``on_new_edge`` is
    ``exit``. When the edge is back, a result still awaited is fetched from the edge's result store (it may
    have been published while the link was cut) and a scene is asked for.
    """

    HOLD_LOG_S = 5.0

    def __init__(self, bus: Bus, robot: str, camera: str | None = None, keep_results: int = 256,
                 edge_timeout_s: float = 30.0, query_timeout_s: float = 1.0,
                 on_new_edge: Literal["resume", "exit"] = "resume") -> None:
        self.bus, self.k = bus, keys.RobotKeys(robot)
        self.edge_timeout_s, self.query_timeout_s, self.on_new_edge = edge_timeout_s, query_timeout_s, on_new_edge
        self._gone_at: float | None = None
        self.edge_returns = 0
        """How many times the edge came back (its run's token, or a new run's) after it was gone."""
        self._ended: str | None = None
        """Why every wait must end now (a new edge run with ``on_new_edge`` exit)."""
        self._cond = threading.Condition()
        self._follow = EdgeFollower()
        self._scene: SceneGraph | None = None
        self._scene_epoch: Epoch | None = None
        self._handed: Epoch | None = None
        """The run of the last scene handed to the planner: a scene of another run is newer than any seq."""
        self._returns_handed = 0
        """``edge_returns`` when the planner was last handed a scene: a plan made before the edge went away is
        never sent after it is back (the edge may have aborted a goal meanwhile; the view is old)."""
        self._handed_seqs: OrderedDict[int, Epoch] = OrderedDict()
        """The run each recently handed scene seq came from: a goal planned on an old run's scene is not sent."""
        self._early: OrderedDict[Epoch, SceneGraph] = OrderedDict()
        """The latest scene of each newer run whose token has not arrived yet (a cached scene can come first)."""
        self.state: RobotStateMsg | None = None
        self._image: bytes | None = None
        self._results: OrderedDict[str, tuple[ActionResult, Epoch]] = OrderedDict()
        self._seq_at_result: dict[str, int] = {}
        """The newest scene seq when each result arrived: a later seq was published after the result."""
        self._sent: OrderedDict[str, Epoch] = OrderedDict()
        """Each goal this link sent, and the edge run it was sent to."""
        self._keep = keep_results
        self.on_edge: Callable[[Epoch, bool], None] | None = None
        self._memory_pub = bus.publisher(streams.MEMORY, self.k)
        bus.watch_liveliness(streams.EDGE_ALIVE, self.k, self._on_edge_token)
        bus.subscribe_tagged(streams.SCENE, self.k, self._on_scene)
        bus.subscribe_tagged(streams.STATE, self.k, self._on_state)
        bus.subscribe_tagged(streams.RESULT, self.k, self._on_result)
        if camera:
            bus.subscribe_tagged(streams.CAMERA, self.k, self._on_image, at=camera)

    @property
    def edge_epoch(self) -> Epoch | None:
        """The edge run this link follows (None before any edge token was seen)."""
        return self._follow.epoch

    @property
    def edge_alive(self) -> bool:
        """The followed run's presence token is present."""
        return self._follow.alive

    @property
    def edge_epochs(self) -> int:
        """Edge runs followed so far: 1, plus one per restart seen."""
        return self._follow.switches

    @property
    def ignored(self) -> dict[str, int]:
        """Samples per stream that did not come from the followed edge run (a spoofer, an old run)."""
        with self._cond:
            return dict(self._follow.ignored)

    # --- callbacks (Zenoh threads) ---------------------------------------------------------------
    def _on_edge_token(self, key: str, alive: bool) -> None:
        with self._cond:
            was = self._follow.alive
            switched = self._follow.on_token(key, alive)
            epoch = self._follow.epoch
            if switched:
                assert epoch is not None
                # The old run's scene is no plan's base any more: goals on its seq would be refused.
                self._scene, self._scene_epoch = self._early.pop(epoch, None), epoch
                for old in [e for e in self._early if not e.newer_than(epoch)]:
                    del self._early[old]
                if self._follow.switches > 1 and self.on_new_edge == "exit":
                    self._ended = f"a new edge run {epoch} appeared (--on-new-edge exit)"
                    log.error("%s: ending", self._ended)
            self._track_presence()
            self._cond.notify_all()
        if self.on_edge is not None and epoch is not None and (switched or was != self._follow.alive):
            self.on_edge(epoch, self._follow.alive)

    def _on_scene(self, _key: str, msg: SceneGraph, epoch: Epoch | None) -> None:
        with self._cond:
            if not self._follow.follows("scene", epoch):
                if epoch is not None and epoch.newer_than(self._follow.epoch):
                    self._early[epoch] = msg
                    self._early.move_to_end(epoch)
                    while len(self._early) > 8:
                        self._early.popitem(last=False)
                return
            if self._scene is None or msg.seq > self._scene.seq or msg.stamp_ns > self._scene.stamp_ns:
                self._scene, self._scene_epoch = msg, epoch
                self._cond.notify_all()

    def _on_state(self, _key: str, msg: RobotStateMsg, epoch: Epoch | None) -> None:
        with self._cond:
            if self._follow.follows("state", epoch):
                self.state = msg

    def _on_image(self, _key: str, msg: CameraPreview, epoch: Epoch | None) -> None:
        with self._cond:
            if self._follow.follows("camera", epoch):
                self._image = msg.jpeg

    def _on_result(self, _key: str, msg: ActionResult, epoch: Epoch | None) -> None:
        with self._cond:
            if not self._follow.follows("result", epoch):
                return
            assert epoch is not None
            self._add_result(msg, epoch)

    def _add_result(self, msg: ActionResult, epoch: Epoch) -> None:
        """Keep ``msg`` from the followed run ``epoch`` (the caller holds the lock); a result is kept once."""
        sent_to = self._sent.get(msg.goal_id)
        if sent_to is not None and sent_to != epoch:
            self._follow.ignored["result"] += 1  # for a goal sent to another edge run
            return
        if msg.goal_id in self._results:
            return
        self._results[msg.goal_id] = (msg, epoch)
        self._seq_at_result[msg.goal_id] = -1 if self._scene is None else self._scene.seq
        while len(self._results) > self._keep:
            old, _ = self._results.popitem(last=False)
            self._seq_at_result.pop(old, None)
        self._cond.notify_all()

    def _track_presence(self) -> None:
        """Note when the followed run went and came back (the caller holds the lock)."""
        if not self._follow.alive:
            if self._gone_at is None and self._follow.epoch is not None:
                self._gone_at = time.monotonic()
                log.warning("the edge is gone; holding (at most %.0f s, --edge-timeout)", self.edge_timeout_s)
        elif self._gone_at is not None:
            self.edge_returns += 1
            log.warning("the edge is back after %.1f s", time.monotonic() - self._gone_at)
            self._gone_at = None

    @property
    def edge_gone(self) -> bool:
        """The followed edge run's token went and no run is back yet."""
        return self._gone_at is not None

    # --- holding ------------------------------------------------------------------------------------
    def _wait(self, ready: Callable[[], bool], timeout_s: float, on_return: Callable[[], object] | None = None) -> bool:
        """Wait (holding ``self._cond``) until ``ready()``, at most ``timeout_s``; the deadline pauses while the
        edge is gone, which raises :class:`EdgeGoneError` after ``edge_timeout_s`` away. ``on_return`` runs
        (lock released) each time the edge comes back during the wait."""
        deadline = time.monotonic() + max(0.0, timeout_s)
        returns = self.edge_returns
        next_log = time.monotonic() + self.HOLD_LOG_S
        while True:
            if self._ended is not None:
                raise EdgeGoneError(self._ended)
            if ready():
                return True
            now = time.monotonic()
            gone_at = self._gone_at
            if gone_at is not None:
                away = now - gone_at
                if away >= self.edge_timeout_s:
                    raise EdgeGoneError(f"the edge has been gone {away:.1f} s (--edge-timeout {self.edge_timeout_s:g})")
                if now >= next_log:
                    log.warning("edge gone %.1f s; holding (gives up at %.0f s)", away, self.edge_timeout_s)
                    next_log = now + self.HOLD_LOG_S
                step = min(0.5, self.edge_timeout_s - away)
                deadline += step  # paused while the edge is away
                self._cond.wait(step)
                continue
            if self.edge_returns != returns:
                returns = self.edge_returns
                if on_return is not None:
                    self._cond.release()
                    try:
                        on_return()
                    finally:
                        self._cond.acquire()
                    continue
            if now >= deadline:
                return False
            self._cond.wait(min(0.5, deadline - now))

    # --- EdgeLink ----------------------------------------------------------------------------------
    def _fresh(self, newer_than_seq: int) -> bool:
        s = self._scene
        return s is not None and (s.seq > newer_than_seq or self._scene_epoch != self._handed
                                  or self._returns_handed != self.edge_returns)

    def _hand(self) -> SceneGraph | None:
        self._handed = self._scene_epoch
        self._returns_handed = self.edge_returns
        if self._scene is not None and self._scene_epoch is not None:
            self._handed_seqs[self._scene.seq] = self._scene_epoch
            self._handed_seqs.move_to_end(self._scene.seq)
            while len(self._handed_seqs) > self._keep:
                self._handed_seqs.popitem(last=False)
        return self._scene

    def wait_scene(self, newer_than_seq: int, timeout_s: float) -> SceneGraph | None:
        with self._cond:
            self._wait(lambda: self._fresh(newer_than_seq), timeout_s,
                       on_return=lambda: self.request_scene(self.query_timeout_s))
            return self._hand() if self._fresh(newer_than_seq) else None

    def wait_scene_after(self, result: ActionResult, timeout_s: float) -> SceneGraph | None:
        with self._cond:
            seq0 = self._seq_at_result.get(result.goal_id, -1)
            _, result_epoch = self._results.get(result.goal_id, (None, None))

            def after() -> bool:
                s = self._scene
                if s is None or s.seq <= 0:
                    return False
                if result_epoch is not None and self._scene_epoch != result_epoch:
                    return True  # another run of the edge: observed after any result of the old one
                return s.stamp_ns >= result.stamp_ns > 0 or s.seq > seq0 >= 0

            self._wait(after, timeout_s, on_return=lambda: self.request_scene(self.query_timeout_s))
            return self._hand() if after() else None

    def send_goal(self, goal: ActionGoal, timeout_s: float) -> GoalReply:
        with self._cond:
            self._wait(lambda: not self.edge_gone, 0.0)  # never send into a known outage: hold first
            stale = self._returns_handed != self.edge_returns
        if stale:
            # Planned on a scene from before the edge went away: not sent. A "holding" refusal is transient:
            # the planner takes the scene asked for here and plans again.
            self.request_scene(self.query_timeout_s)
            log.warning("goal %s not sent: planned before the edge went away; planning again", goal.goal_id)
            return GoalReply(goal_id=goal.goal_id, accepted=False, reason_code="holding",
                             reason="planned on a scene from before the edge went away; not sent")
        with self._cond:
            edge = self._follow.epoch
            if edge is None:
                raise QueryTimeoutError(f"goal {goal.goal_id} not sent: no edge run is followed yet")
            planned_on = self._handed_seqs.get(goal.scene_seq)
            if planned_on is not None and planned_on != edge:
                # Planned on a scene of an edge run that is gone: the new run would refuse it, so it is not sent
                # (a transient refusal: the planner observes the new run's scene and plans again).
                self._follow.ignored["stale_goal"] += 1
                return GoalReply(goal_id=goal.goal_id, accepted=False, reason_code="stale_scene",
                                 reason=f"planned on scene {goal.scene_seq} of edge run {planned_on}; the edge "
                                        f"followed is now {edge}")
            # Before the query: the edge publishes a refusal's result before it replies.
            self._sent[goal.goal_id] = edge
            while len(self._sent) > self._keep:
                self._sent.popitem(last=False)
        return self.bus.query(streams.GOAL, self.k, goal, timeout_s, source=edge)

    def wait_result(self, goal_id: str, timeout_s: float) -> ActionResult | None:
        with self._cond:
            self._wait(lambda: goal_id in self._results, timeout_s,
                       on_return=lambda: self.fetch_result(goal_id, self.query_timeout_s))
            got = self._results.get(goal_id)
        if got is None and timeout_s > 0:
            fetched = self.fetch_result(goal_id, self.query_timeout_s)  # lost on the wire, kept by the edge?
            if fetched is not None and fetched.result is not None:
                return fetched.result
            self.cancel(goal_id)
        return None if got is None else got[0]

    def fetch_result(self, goal_id: str, timeout_s: float) -> ResultReply | None:
        with self._cond:
            edge = self._follow.epoch
        if edge is None:
            return None
        try:
            reply = self.bus.query(streams.RESULTS, self.k, ResultRequest(goal_id=goal_id), timeout_s, source=edge)
        except QueryTimeoutError as exc:
            log.warning("the edge's result store did not answer for %s: %s", goal_id, exc)
            return None
        if reply.result is not None:
            if reply.result.goal_id != goal_id:
                return None
            with self._cond:
                self._add_result(reply.result, edge)
        log.info("edge result store: goal %s is %s", goal_id, reply.state)
        return reply

    def request_scene(self, timeout_s: float) -> SceneGraph | None:
        with self._cond:
            edge = self._follow.epoch
            held = self._scene.seq if self._scene is not None else -1
        if edge is None:
            return None
        try:
            scene = self.bus.query(streams.SCENE_REQUEST, self.k, SceneRequest(newer_than_seq=held), timeout_s,
                                   source=edge)
        except QueryTimeoutError as exc:
            log.warning("no scene on request: %s", exc)
            return None
        self._on_scene("", scene, edge)
        return scene

    def cancel(self, goal_id: str) -> bool:
        with self._cond:
            edge = self._sent.get(goal_id, self._follow.epoch)
        if edge is None:
            return False
        try:
            reply = self.bus.query(streams.CANCEL, self.k, CancelRequest(goal_id=goal_id), 1.0, source=edge)
        except QueryTimeoutError:
            return False
        return reply.canceled

    def publish_memory(self, snapshot: TaskMemorySnapshot) -> None:
        self._memory_pub.put(snapshot)

    def latest_image(self) -> bytes | None:
        return self._image


def trust_counters(bus: Bus, link: ZenohEdgeLink) -> dict[str, int]:
    """What the link ignored and the bus dropped as forged, and the edge runs followed (docs/wire.md, Statistics)."""
    return {**{f"ignored.{k}": v for k, v in link.ignored.items()}, "edge_epochs": link.edge_epochs,
            "forged_epoch": bus.counters["forged_epoch"]}


class StatsReporter:
    """Publishes the planner's counters and wall-time accumulators on ``stats/cloud`` at 1 Hz, and once at the end."""

    def __init__(self, bus: Bus, robot: str, planner: Planner, link: ZenohEdgeLink | None = None) -> None:
        self.bus, self.planner, self.link = bus, planner, link
        self._pub = bus.publisher(streams.STATS, robot, at="cloud")
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="cloud-stats", daemon=True)

    def __enter__(self) -> StatsReporter:
        self._thread.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.publish(final=True)

    def _loop(self) -> None:
        while not self._stop.wait(1.0):
            self.publish()

    def publish(self, final: bool = False) -> None:
        try:
            counters = {k[:128]: int(v) for k, v in self.planner.memory.counters().items() if int(v) >= 0}
        except Exception:  # noqa: BLE001 - no task yet, or the store is busy on another thread
            counters = {}
        for mode in ("coarse", "fine"):
            counters[f"prompt_tokens.{mode}"] = sum(int(n) for m, n in list(self.planner.tokens) if m == mode)
        if self.link is not None:
            counters.update(trust_counters(self.bus, self.link))
        gauges = {"t_planning_s": self.planner.planning_s, "t_transport_s": self.bus.transport_s,
                  "final": 1.0 if final else 0.0}
        try:
            self._pub.put(Stats(process="cloud", counters=counters, gauges=gauges,
                                labels={"vlm": str(self.planner.vlm.name)[:128]}))
        except Exception:  # noqa: BLE001 - statistics must never stop the task
            log.debug("stats publish failed", exc_info=True)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="progvlm cloud", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robot", default="fr3", help="robot name (one key chunk), default fr3")
    p.add_argument("--vlm", default="offline", help=f"backend: offline, litellm:<model>, replay:<file> (registered: "
                                                    f"{', '.join(VLMS.names())})")
    p.add_argument("--api-base", default=None, help="OpenAI-compatible server for litellm (vLLM, Ollama)")
    p.add_argument("--vlm-timeout", type=float, default=60.0, help="litellm request timeout, s")
    p.add_argument("--vlm-decompose", action="store_true", help="ask the VLM for the TTP instead of the rule decomposer")
    p.add_argument("--fault-rate", type=float, default=0.0, help="corrupt this fraction of VLM answers (recovery tests)")
    p.add_argument("--fault-seed", type=int, default=0)
    p.add_argument("--state-dir", type=Path, required=True, help="task-memory directory; reuse it to resume")
    p.add_argument("--instruction", default="", help="task; default: the instruction in the edge's scene graph")
    p.add_argument("--task-id", default=None)
    p.add_argument("--cloud-id", default="cloud0", help="liveliness token name")
    p.add_argument("--camera", default=None, help="camera name whose JPEG preview is attached (with --image)")
    p.add_argument("--image", action="store_true", help="attach the camera crop when the backend accepts images")
    p.add_argument("--tau", type=float, default=0.06, help="coarse/fine switch distance tau, m (= the edge r1)")
    p.add_argument("--max-iterations", type=int, default=60)
    p.add_argument("--max-fine-attempts", type=int, default=6)
    p.add_argument("--goal-timeout", type=float, default=2.0)
    p.add_argument("--result-timeout", type=float, default=60.0)
    p.add_argument("--scene-timeout", type=float, default=10.0)
    p.add_argument("--edge-timeout", type=float, default=30.0,
                   help="hold this long for an edge whose liveliness went, then end with exit code 4, s")
    p.add_argument("--on-new-edge", choices=("resume", "exit"), default="resume",
                   help="a new edge run appeared: follow it and resume (a real robot keeps its world), or end "
                        "with exit code 4 (the simulator: a restarted edge is a new world)")
    p.add_argument("--reconcile-wait", type=float, default=2.0,
                   help="after a restart, wait this long for the result of a goal left in flight, s")
    p.add_argument("--no-memory", action="store_true", help="ablation: no SS history or MSH in prompts")
    p.add_argument("--no-dual-layer", action="store_true", help="ablation: 2D pixel centroids + depth only")
    p.add_argument("--no-interaction", action="store_true", help="ablation: single-shot fine motion")
    p.add_argument("--report", type=Path, default=None, help="write the run report as JSON here")
    p.add_argument("--log-level", default="INFO")
    add_session_args(p)
    return p


def config_from_args(args: argparse.Namespace) -> PlannerConfig:
    return PlannerConfig(
        tau_m=args.tau, max_iterations=args.max_iterations, max_fine_attempts=args.max_fine_attempts,
        goal_timeout_s=args.goal_timeout, result_timeout_s=args.result_timeout, scene_timeout_s=args.scene_timeout,
        reconcile_wait_s=args.reconcile_wait,
        memory=not args.no_memory, dual_layer=not args.no_dual_layer, interaction=not args.no_interaction,
        attach_image=args.image,
    )


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        config = config_from_args(args)
        options = {}
        if args.vlm.startswith("litellm:"):
            options = {"api_base": args.api_base, "timeout_s": args.vlm_timeout}
        vlm = make_vlm(args.vlm, fault_rate=args.fault_rate, fault_seed=args.fault_seed, **options)
        settings = session_settings(args)
        with MemoryStore(args.state_dir) as store, Bus(settings) as bus:
            link = ZenohEdgeLink(bus, args.robot, camera=args.camera, edge_timeout_s=args.edge_timeout,
                                 on_new_edge=args.on_new_edge)
            bus.declare_token(streams.CLOUD_ALIVE, args.robot, at=args.cloud_id)
            decomposer = VLMDecomposer(vlm) if args.vlm_decompose else RuleDecomposer()
            planner = Planner(vlm, TaskMemory(store), link, config, decomposer)
            with StatsReporter(bus, args.robot, planner, link):
                report = planner.run(args.instruction, args.task_id)
            time.sleep(0.1)  # let the last memory snapshot and statistics leave
    except ProgvlmError as exc:
        print(f"progvlm cloud: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    summary = {"status": report.status, "tpsr": round(report.tpsr, 4), "msr": round(report.msr, 4),
               "duration_s": round(report.duration_s, 3),
               "counters": {**report.counters, **trust_counters(bus, link)},
               "subtasks": [asdict(s) for s in report.subtasks],
               "tokens": report.tokens, "planning_s": round(planner.planning_s, 4),
               "transport_s": round(bus.transport_s, 4)}
    print(json.dumps(summary), flush=True)
    if args.report is not None:
        args.report.write_text(json.dumps(summary, indent=1))
    return EXIT_CODES.get(report.status, 1)


if __name__ == "__main__":
    raise SystemExit(main())
