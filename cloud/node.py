"""The cloud process: the progressive planner on Zenoh.

    progvlm cloud --robot fr3 --vlm offline --state-dir /var/lib/progvlm/cloud \\
        --config deploy/cloud.json5 --connect tcp/192.0.2.10:7447 \\
        --instruction "dock the plug into the receptacle"

I/O contract (rendered from the stream table, :mod:`progvlm.common.streams`; keys under ``progvlm/<robot>/``):

================================  ================  ==============================  ================================
key                               how               schema                          QoS; rate; notes
================================  ================  ==============================  ================================
scene                             sub (history)     scene_graph                     block, data; each new camera
                                                                                    frame while no goal runs, then
                                                                                    once after each goal; the edge
                                                                                    checks and runs goals against
                                                                                    the scenes it made, in process,
                                                                                    never against this stream
state                             sub               robot_state                     drop, data; --state-hz (30 Hz)
camera/<camera>/jpeg              sub               camera_preview                  drop, data; --preview-hz (1 Hz);
                                                                                    in lockstep one per scene, just
                                                                                    before it; the cloud reads it
                                                                                    with --camera and attaches it
                                                                                    with --image
action/goal                       query             action_goal -> goal_reply       block, interactive-high; one per
                                                                                    plan step; answered at once:
                                                                                    accepted, or refused with a
                                                                                    reason code; timeout --goal-
                                                                                    timeout
action/cancel                     query             cancel_request -> cancel_reply  block, interactive-high; when a
                                                                                    result is overdue
action/result                     sub               action_result                   block, data; once per goal,
                                                                                    refusals included; every result
                                                                                    is followed by a fresh scene;
                                                                                    sent from the edge's sender
                                                                                    thread, and kept in its result
                                                                                    store (action/results)
action/results                    query             result_request -> result_reply  block, interactive-high; a
                                                                                    restarted or reconnected cloud,
                                                                                    once per goal left in flight; an
                                                                                    overdue result; the edge's
                                                                                    record of a goal id: unknown,
                                                                                    running, or done with its result
                                                                                    (the last 256 goals)
action/scene                      query             scene_request -> scene_graph    block, interactive-high; at
                                                                                    start and whenever the cloud
                                                                                    needs a current view; answered
                                                                                    with the newest scene the edge
                                                                                    published (an idle edge
                                                                                    publishes none by itself)
memory                            put               task_memory                     block, data; on every change;
                                                                                    the edge takes the task
                                                                                    instruction from it when given
                                                                                    none
stats/cloud                       put               stats                           drop, data; 1 Hz; the cloud once
                                                                                    more at the end; counters and
                                                                                    gauges, each described under
                                                                                    Statistics in docs/wire.md
alive/edge/<epoch>                watch             (token)                         held while running; the launcher
                                                                                    waits on it before starting the
                                                                                    cloud; the cloud follows the
                                                                                    newest epoch and holds while its
                                                                                    token is gone
progvlm/cloud/alive/<id>/<epoch>  token, watch      (token)                         held while running; with none
                                                                                    alive (after one was seen) the
                                                                                    edge holds and refuses goals;
                                                                                    fleet workers count each other
                                                                                    by it to share the robots
task                              query, queryable  task_request -> task_reply      block, interactive-high; when a
                                                                                    person or a program submits,
                                                                                    cancels or asks; answered by the
                                                                                    cloud worker that owns the robot
                                                                                    (progvlm cloud serve); tasks
                                                                                    queue per robot
task/status/<task_id>             put               task_status                     block, data; on every change of
                                                                                    a task's state; queued, running,
                                                                                    then done, failed or cancelled,
                                                                                    with the worker that ran it
owner/lease                       query             lease_request -> lease_reply    block, interactive-high; a
                                                                                    worker that sees the robot and
                                                                                    does not own it; the edge grants
                                                                                    the robot to one worker at a
                                                                                    time, while that worker's
                                                                                    presence token lives, and hands
                                                                                    it the task memory image it
                                                                                    keeps
owner/memory                      query             memory_image -> image_reply     block, interactive-high; before
                                                                                    each goal, and when a task is
                                                                                    queued or ends; stored only from
                                                                                    the lease holder; a refusal
                                                                                    means the worker lost the robot
                                                                                    and stops serving it
================================  ================  ==============================  ================================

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
import time
from dataclasses import asdict
from pathlib import Path

from progvlm.cloud.answer_schema import CONSTRAIN_MODES
from progvlm.cloud.config import PlannerConfig
from progvlm.cloud.decompose import RuleDecomposer, VLMDecomposer
from progvlm.cloud.memory import TaskMemory
from progvlm.cloud.planner import Planner
from progvlm.cloud.stats_reporter import StatsReporter
from progvlm.cloud.store import MemoryStore
from progvlm.cloud.vlm.prompt_log import PromptRecorder
from progvlm.cloud.vlm.registry import VLMS, make_vlm
from progvlm.cloud.zenoh_link import ZenohEdgeLink, trust_counters
from progvlm.common import streams
from progvlm.common.bus import Bus
from progvlm.common.cliargs import add_session_args, session_settings
from progvlm.common.errors import ProgvlmError

log = logging.getLogger("progvlm.cloud")
EXIT_CODES = {"done": 0, "no_scene": 3, "edge_gone": 4}
"""Run status -> exit code (the rest: 1); 2 is a bad configuration or instruction."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="progvlm cloud", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robot", default="fr3", help="robot name (one key chunk), default fr3")
    p.add_argument("--vlm", default="offline", help=f"backend: offline, litellm:<model>, replay:<file>, local, "
                                                    f"local:<file.gguf> (registered: {', '.join(VLMS.names())})")
    p.add_argument("--constrain", choices=CONSTRAIN_MODES, default="auto",
                   help="constrained decoding of answers: schema (response_format json_schema strict), grammar "
                        "(llguidance, llama.cpp), off, or auto (grammar for local, schema where litellm says the "
                        "model takes one); default %(default)s")
    p.add_argument("--record-prompts", type=Path, default=None, metavar="FILE",
                   help="append every planner request (prompt, scene check, answer) to this JSONL file "
                        "(progvlm bench prompts replays them)")
    p.add_argument("--api-base", default=None, help="OpenAI-compatible server for litellm (vLLM, Ollama)")
    p.add_argument("--vlm-timeout", type=float, default=None,
                   help="request timeout, s (default 60 for litellm, 600 for local: a CPU model)")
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
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["serve"]:
        from progvlm.cloud.fleet import main as serve

        return serve(argv[1:])
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        config = config_from_args(args)
        options: dict[str, object] = {}
        if args.vlm.startswith("litellm:"):
            options = {"api_base": args.api_base, "timeout_s": args.vlm_timeout or 60.0, "constrain": args.constrain}
        elif args.vlm.partition(":")[0] == "local":
            options = {"timeout_s": args.vlm_timeout or 600.0, "constrain": args.constrain}
        vlm = make_vlm(args.vlm, fault_rate=args.fault_rate, fault_seed=args.fault_seed, **options)
        if args.record_prompts is not None:
            vlm = PromptRecorder(vlm, args.record_prompts)
        if vlm.first_scene_wait_s > max(config.scene_timeout_s, config.first_scene_timeout_s):
            log.info("first scene timeout %.0f s for %s", vlm.first_scene_wait_s, vlm.name)
            config = config.model_copy(update={"first_scene_timeout_s": vlm.first_scene_wait_s})
        settings = session_settings(args)
        t_main = time.monotonic()
        with MemoryStore(args.state_dir) as store, Bus(settings) as bus:
            log.info("startup: store and session open after %.3f s", time.monotonic() - t_main)
            link = ZenohEdgeLink(bus, args.robot, camera=args.camera, edge_timeout_s=args.edge_timeout,
                                 on_new_edge=args.on_new_edge)
            bus.declare_token(streams.CLOUD_ALIVE, args.robot, at=args.cloud_id)
            log.info("startup: presence token declared after %.3f s", time.monotonic() - t_main)
            decomposer = VLMDecomposer(vlm) if args.vlm_decompose else RuleDecomposer()
            planner = Planner(vlm, TaskMemory(store), link, config, decomposer)
            try:
                with StatsReporter(bus, args.robot, planner, link):
                    report = planner.run(args.instruction, args.task_id)
            finally:
                close = getattr(vlm, "close", None)  # a local backend stops its model server
                if callable(close):
                    close()
            time.sleep(0.1)  # let the last memory snapshot and statistics leave
    except ProgvlmError as exc:
        print(f"progvlm cloud: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    summary = {"status": report.status, "tpsr": round(report.tpsr, 4), "msr": round(report.msr, 4),
               "duration_s": round(report.duration_s, 3),
               "counters": {**report.counters, **trust_counters(bus, link)},
               "subtasks": [asdict(s) for s in report.subtasks],
               "tokens": report.tokens, "by_subtask": report.by_subtask, "planning_s": round(planner.planning_s, 4),
               "transport_s": round(bus.transport_s, 4)}
    print(json.dumps(summary), flush=True)
    if args.report is not None:
        args.report.write_text(json.dumps(summary, indent=1))
    return EXIT_CODES.get(report.status, 1)


if __name__ == "__main__":
    raise SystemExit(main())
