"""The cloud process: the progressive planner on Zenoh.

    progvlm cloud --robot fr3 --vlm offline --state-dir /var/lib/progvlm/cloud \\
        --config deploy/cloud.json5 --connect tcp/192.0.2.10:7447 \\
        --instruction "dock the plug into the receptacle"

I/O contract (rendered from the stream table, :mod:`progvlm.common.streams`; keys under ``progvlm/<robot>/``):

========================  =============  ==============================  ===========================================
key                       how            schema                          QoS; rate; notes
========================  =============  ==============================  ===========================================
scene                     sub (history)  scene_graph                     block, data; each new camera frame while no
                                                                         goal runs, then once after each goal; the
                                                                         edge's action server reads it back: safety
                                                                         checks goals against it
state                     sub            robot_state                     drop, data; --state-hz (30 Hz)
camera/<camera>/jpeg      sub            camera_preview                  drop, data; --preview-hz (1 Hz); in
                                                                         lockstep one per scene, just before it; the
                                                                         cloud reads it with --camera and attaches
                                                                         it with --image
action/goal               query          action_goal -> goal_reply       block, interactive-high; one per plan step;
                                                                         answered at once: accepted, or refused with
                                                                         a reason code; timeout --goal-timeout
action/cancel             query          cancel_request -> cancel_reply  block, interactive-high; when a result is
                                                                         overdue
action/result             sub            action_result                   block, data; once per goal, refusals
                                                                         included; the edge reads it back: every
                                                                         result is followed by a fresh scene; sent
                                                                         from the edge's sender thread, and kept in
                                                                         its result store (action/results)
action/results            query          result_request -> result_reply  block, interactive-high; a restarted or
                                                                         reconnected cloud, once per goal left in
                                                                         flight; an overdue result; the edge's
                                                                         record of a goal id: unknown, running, or
                                                                         done with its result (the last 256 goals)
action/scene              query          scene_request -> scene_graph    block, interactive-high; at start and
                                                                         whenever the cloud needs a current view;
                                                                         answered with the newest scene the edge
                                                                         published (an idle edge publishes none by
                                                                         itself)
memory                    put            task_memory                     block, data; on every change; the edge
                                                                         takes the task instruction from it when
                                                                         given none
stats/cloud               put            stats                           drop, data; 1 Hz; the cloud once more at
                                                                         the end; counters and gauges, each
                                                                         described under Statistics in docs/wire.md
alive/edge                watch          (token)                         held while running; the launcher waits on
                                                                         it before starting the cloud; the cloud
                                                                         holds while it is gone
progvlm/cloud/alive/<id>  token          (token)                         held while running; with none alive (after
                                                                         one was seen) the edge holds and refuses
                                                                         goals
========================  =============  ==============================  ===========================================

State: ``--state-dir`` holds the task memory (SQLite). Restarting with the same
directory resumes the task; a goal left in flight is reconciled first, before any new goal: from the edge's
result store (``action/results``), else by waiting for its result, else by observing the scene, never by
re-sending it.
Edge loss: the cloud watches the edge's liveliness token; while it is gone every wait holds, logged, and
after ``--edge-timeout`` (30 s) the cloud ends. When the edge is back, the result of a goal in flight is
fetched from the edge's result store and a fresh scene is asked for.
Exit code: 0 task done, 1 failed or out of iterations, 2 bad configuration or
instruction, 3 no scene from the edge, 4 the edge was gone longer than ``--edge-timeout``.
The last stdout line is the run report (JSON).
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

from progvlm.cloud.config import PlannerConfig
from progvlm.cloud.decompose import RuleDecomposer, VLMDecomposer
from progvlm.cloud.memory import TaskMemory
from progvlm.cloud.planner import Planner
from progvlm.cloud.store import MemoryStore
from progvlm.cloud.vlm.registry import VLMS, make_vlm
from progvlm.common import keys, streams
from progvlm.common.bus import Bus
from progvlm.common.cliargs import add_session_args, session_settings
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
    """The planner's :class:`~progvlm.cloud.link.EdgeLink` over a :class:`Bus`.

    It watches the edge's liveliness token. While the edge is gone every wait holds (its own deadline paused),
    with a log line when the edge goes, every ``HOLD_LOG_S`` while it stays away, and when it is back; after
    ``edge_timeout_s`` away a wait raises :class:`EdgeGoneError`. When the edge is back, a result still awaited
    is fetched from the edge's result store (it may have been published while the link was cut)."""

    HOLD_LOG_S = 5.0

    def __init__(self, bus: Bus, robot: str, camera: str | None = None, keep_results: int = 256,
                 edge_timeout_s: float = 30.0, query_timeout_s: float = 1.0) -> None:
        self.bus, self.k = bus, keys.RobotKeys(robot)
        self.edge_timeout_s, self.query_timeout_s = edge_timeout_s, query_timeout_s
        self._cond = threading.Condition()
        self._scene: SceneGraph | None = None
        self.state: RobotStateMsg | None = None
        self._image: bytes | None = None
        self._results: OrderedDict[str, ActionResult] = OrderedDict()
        self._seq_at_result: dict[str, int] = {}
        """The newest scene seq when each result arrived: a later seq was published after the result."""
        self._keep = keep_results
        self._edge_up = False
        self._edge_gone_at: float | None = None
        self.edge_returns = 0
        """How many times the edge's token came back after it was gone."""
        self._memory_pub = bus.publisher(streams.MEMORY, self.k)
        bus.subscribe(streams.SCENE, self.k, self._on_scene)
        bus.subscribe(streams.STATE, self.k, self._on_state)
        bus.subscribe(streams.RESULT, self.k, self._on_result)
        bus.watch_liveliness(streams.EDGE_ALIVE, self.k, self._on_edge)
        if camera:
            bus.subscribe(streams.CAMERA, self.k, self._on_image, at=camera)

    # --- callbacks (Zenoh threads) ---------------------------------------------------------------
    def _on_scene(self, _key: str, msg: SceneGraph) -> None:
        with self._cond:
            if self._scene is None or msg.seq > self._scene.seq or msg.stamp_ns > self._scene.stamp_ns:
                self._scene = msg
                self._cond.notify_all()

    def _on_state(self, _key: str, msg: RobotStateMsg) -> None:
        self.state = msg

    def _on_image(self, _key: str, msg: CameraPreview) -> None:
        self._image = msg.jpeg

    def _on_result(self, _key: str, msg: ActionResult) -> None:
        with self._cond:
            self._add_result(msg)

    def _add_result(self, msg: ActionResult) -> None:
        if msg.goal_id in self._results:
            return
        self._results[msg.goal_id] = msg
        self._seq_at_result[msg.goal_id] = -1 if self._scene is None else self._scene.seq
        while len(self._results) > self._keep:
            old, _ = self._results.popitem(last=False)
            self._seq_at_result.pop(old, None)
        self._cond.notify_all()

    def _on_edge(self, key: str, alive: bool) -> None:
        with self._cond:
            was_gone = self._edge_gone_at is not None
            self._edge_up = alive
            if alive:
                if was_gone:
                    self.edge_returns += 1
                    log.warning("edge %s is back after %.1f s", key, time.monotonic() - (self._edge_gone_at or 0.0))
                self._edge_gone_at = None
            else:
                self._edge_gone_at = time.monotonic()
                log.warning("edge %s is gone; holding (at most %.0f s)", key, self.edge_timeout_s)
            self._cond.notify_all()

    @property
    def edge_gone(self) -> bool:
        return self._edge_gone_at is not None

    # --- holding ------------------------------------------------------------------------------------
    def _wait(self, ready: Callable[[], bool], timeout_s: float, on_return: Callable[[], object] | None = None) -> bool:
        """Wait (holding ``self._cond``) until ``ready()``; the deadline pauses while the edge is gone, which
        raises :class:`EdgeGoneError` after ``edge_timeout_s`` away. ``on_return`` runs (lock released) each
        time the edge comes back during the wait."""
        deadline = time.monotonic() + max(0.0, timeout_s)
        returns = self.edge_returns
        next_log = 0.0
        while not ready():
            now = time.monotonic()
            gone_at = self._edge_gone_at
            if gone_at is not None:
                away = now - gone_at
                if away >= self.edge_timeout_s:
                    raise EdgeGoneError(f"the edge has been gone {away:.1f} s (--edge-timeout {self.edge_timeout_s:g})")
                if now >= next_log:
                    log.warning("edge gone %.1f s; holding (gives up at %.0f s)", away, self.edge_timeout_s)
                    next_log = now + self.HOLD_LOG_S
                deadline += min(0.5, self.edge_timeout_s - away)  # paused while the edge is away
                self._cond.wait(min(0.5, self.edge_timeout_s - away))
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
        return True

    # --- EdgeLink ----------------------------------------------------------------------------------
    def wait_scene(self, newer_than_seq: int, timeout_s: float) -> SceneGraph | None:
        def fresh() -> bool:
            s = self._scene
            return s is not None and s.seq > newer_than_seq

        with self._cond:
            self._wait(fresh, timeout_s, on_return=lambda: self.request_scene(self.query_timeout_s))
            return self._scene if fresh() else None

    def wait_scene_after(self, result: ActionResult, timeout_s: float) -> SceneGraph | None:
        with self._cond:
            seq0 = self._seq_at_result.get(result.goal_id, -1)

            def after() -> bool:
                s = self._scene
                return s is not None and s.seq > 0 and (s.stamp_ns >= result.stamp_ns > 0 or s.seq > seq0 >= 0)

            self._wait(after, timeout_s, on_return=lambda: self.request_scene(self.query_timeout_s))
            return self._scene if after() else None

    def send_goal(self, goal: ActionGoal, timeout_s: float) -> GoalReply:
        with self._cond:
            self._wait(lambda: not self.edge_gone, 0.0)  # never send into a known outage: hold first
        return self.bus.query(streams.GOAL, self.k, goal, timeout_s)

    def wait_result(self, goal_id: str, timeout_s: float) -> ActionResult | None:
        with self._cond:
            self._wait(lambda: goal_id in self._results, timeout_s,
                       on_return=lambda: self.fetch_result(goal_id, self.query_timeout_s))
            res = self._results.get(goal_id)
        if res is None and timeout_s > 0:
            fetched = self.fetch_result(goal_id, self.query_timeout_s)  # lost on the wire, kept by the edge?
            if fetched is not None and fetched.result is not None:
                return fetched.result
            self.cancel(goal_id)
        return res

    def fetch_result(self, goal_id: str, timeout_s: float) -> ResultReply | None:
        try:
            reply = self.bus.query(streams.RESULTS, self.k, ResultRequest(goal_id=goal_id), timeout_s)
        except QueryTimeoutError as exc:
            log.warning("result store did not answer for %s: %s", goal_id, exc)
            return None
        if reply.result is not None and reply.result.goal_id == goal_id:
            with self._cond:
                self._add_result(reply.result)
        log.info("edge result store: goal %s is %s", goal_id, reply.state)
        return reply

    def request_scene(self, timeout_s: float) -> SceneGraph | None:
        try:
            scene = self.bus.query(streams.SCENE_REQUEST, self.k, SceneRequest(
                newer_than_seq=self._scene.seq if self._scene is not None else -1), timeout_s)
        except QueryTimeoutError as exc:
            log.warning("no scene on request: %s", exc)
            return None
        self._on_scene("", scene)
        return scene

    def cancel(self, goal_id: str) -> bool:
        try:
            reply = self.bus.query(streams.CANCEL, self.k, CancelRequest(goal_id=goal_id), 1.0)
        except QueryTimeoutError:
            return False
        return reply.canceled

    def publish_memory(self, snapshot: TaskMemorySnapshot) -> None:
        self._memory_pub.put(snapshot)

    def latest_image(self) -> bytes | None:
        return self._image


class StatsReporter:
    """Publishes the planner's counters and wall-time accumulators on ``stats/cloud`` at 1 Hz, and once at the end."""

    def __init__(self, bus: Bus, robot: str, planner: Planner) -> None:
        self.bus, self.planner = bus, planner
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
        gauges = {"t_planning_s": self.planner.planning_s, "t_transport_s": self.bus.transport_s,
                  "final": 1.0 if final else 0.0}
        try:
            self._pub.put(Stats(process="cloud", counters=counters, gauges=gauges))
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
            link = ZenohEdgeLink(bus, args.robot, camera=args.camera, edge_timeout_s=args.edge_timeout)
            bus.declare_token(streams.CLOUD_ALIVE, args.robot, at=args.cloud_id)
            decomposer = VLMDecomposer(vlm) if args.vlm_decompose else RuleDecomposer()
            planner = Planner(vlm, TaskMemory(store), link, config, decomposer)
            with StatsReporter(bus, args.robot, planner):
                report = planner.run(args.instruction, args.task_id)
            time.sleep(0.1)  # let the last memory snapshot and statistics leave
    except ProgvlmError as exc:
        print(f"progvlm cloud: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    summary = {"status": report.status, "tpsr": round(report.tpsr, 4), "msr": round(report.msr, 4),
               "duration_s": round(report.duration_s, 3), "counters": report.counters,
               "subtasks": [asdict(s) for s in report.subtasks],
               "tokens": report.tokens, "planning_s": round(planner.planning_s, 4),
               "transport_s": round(bus.transport_s, 4)}
    print(json.dumps(summary), flush=True)
    if args.report is not None:
        args.report.write_text(json.dumps(summary, indent=1))
    return EXIT_CODES.get(report.status, 1)


if __name__ == "__main__":
    raise SystemExit(main())
