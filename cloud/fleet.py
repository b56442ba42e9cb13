"""``progvlm cloud serve``: a long-lived cloud worker serving every robot whose edge it sees.

    progvlm cloud serve --worker w0 --vlm offline --state-dir /var/lib/progvlm/fleet \\
        --connect tcp/192.0.2.10:7447
    progvlm task submit --robot fr3-0 --instruction "dock the plug into the receptacle"

Discovery: the worker watches every edge's presence token (``progvlm/<robot>/alive/edge/<epoch>``) and opens
a :class:`~progvlm.cloud.robot_desk.RobotDesk` for each robot it sees: the desk asks the robot's edge for
the ownership lease (``owner/lease``, granted to one worker at a time while its presence token
``progvlm/cloud/alive/<worker>/<epoch>`` lives), and once granted answers the robot's ``task`` queryable
(submit, cancel, status), queues its tasks, publishes each task's status (``task/status/<task_id>``) and
plans them one after another on the desk's own thread. Robots are planned concurrently, each with its own
VLM backend and task memory. Several workers may run: the first to ask holds a robot, the others keep
asking and take it over within the session lease (1 s) plus :data:`~progvlm.cloud.robot_desk.CLAIM_PERIOD_S`
after it dies, resuming from the task memory the edge keeps. ``--state-dir`` holds local working copies
only; the memory is the edge's.

Robots are shared among the workers: each holds at most ``ceil(robots seen / workers seen)`` leases
(:mod:`~progvlm.cloud.fleet_share`). ``--processes P`` runs P such workers on this machine, supervised
(:mod:`~progvlm.cloud.fleet_processes`), so planning is spread over P interpreters.

The worker runs until SIGTERM/SIGINT; the last stdout line is a JSON summary per robot served.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from progvlm.cloud.config import PlannerConfig
from progvlm.cloud.fleet_processes import supervise
from progvlm.cloud.fleet_share import FleetShare
from progvlm.cloud.prompts import counting_method
from progvlm.cloud.robot_desk import RobotDesk
from progvlm.cloud.vlm.base import VLM
from progvlm.cloud.vlm.registry import VLMS, make_vlm
from progvlm.common import keys, streams
from progvlm.common.bus import Bus
from progvlm.common.cliargs import add_session_args, session_settings
from progvlm.common.errors import ProgvlmError

log = logging.getLogger("progvlm.cloud.fleet")

MAX_PROCESSES = 64


class FleetWorker:
    """One worker: a presence token, edge discovery, and one :class:`RobotDesk` per robot seen."""

    def __init__(self, bus: Bus, worker: str, state_dir: Path, make_vlm: Callable[[str], VLM],
                 config: PlannerConfig | None = None, on_new_edge: str = "resume",
                 share: FleetShare | None = None) -> None:
        self.bus, self.worker, self.state_dir = bus, keys.chunk(worker, "worker id"), state_dir / worker
        self.make_vlm, self.config, self.on_new_edge = make_vlm, config or PlannerConfig(), on_new_edge
        self.share = share or FleetShare()
        self.desks: dict[str, RobotDesk] = {}
        self._lock = threading.Lock()

    def start(self) -> FleetWorker:
        self.bus.watch_liveliness(streams.CLOUD_ALIVE, None, self._on_worker)
        self.bus.declare_token(streams.CLOUD_ALIVE, None, at=self.worker)
        self.bus.watch_liveliness(streams.EDGE_ALIVE, keys.ANY, self._on_edge)
        return self

    def _on_worker(self, key: str, alive: bool) -> None:
        parts = key.split("/")
        self.share.worker(parts[-2], parts[-1], alive)

    def _on_edge(self, key: str, alive: bool) -> None:
        parts = key.split("/")
        robot = parts[1]
        self.share.edge(robot, parts[-1], alive)
        if not alive:
            return  # the desk's link holds while its edge is away
        with self._lock:
            if robot in self.desks:
                return
            log.info("%s: discovered robot %s", self.worker, robot)
            self.desks[robot] = RobotDesk(self.bus, robot, self.worker, self.state_dir, self.make_vlm, self.config,
                                          self.on_new_edge, self.share).start()

    def stop(self) -> None:
        with self._lock:
            desks = list(self.desks.values())
        for desk in desks:
            desk.stop()

    def summary(self) -> dict[str, Any]:
        with self._lock:
            desks = dict(self.desks)
        out: dict[str, Any] = {}
        for robot, desk in sorted(desks.items()):
            lat = sorted(desk.latencies_s)
            out[robot] = {
                "owned": desk.owned.is_set() and not desk.lost,
                "tasks": {t.task_id: t.state for t in desk.tasks.values()},
                "plans": len(lat),
                "plan_p50_s": round(lat[len(lat) // 2], 4) if lat else None,
                "plan_p99_s": round(lat[min(len(lat) - 1, int(0.99 * len(lat)))], 4) if lat else None,
                "plan_s": [round(x, 4) for x in desk.latencies_s[-1000:]],
                "scenes_received": desk.link.scenes_received if desk.link is not None else 0,
                "scenes_missed": desk.link.scenes_missed if desk.link is not None else 0,
            }
        return {"worker": self.worker, "robots": out}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="progvlm cloud serve", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--worker", default="w0", help="this worker's id (one key chunk), unique in the fleet")
    p.add_argument("--vlm", default="offline", help=f"backend for every robot (registered: {', '.join(VLMS.names())})")
    p.add_argument("--api-base", default=None, help="OpenAI-compatible server for litellm (vLLM, Ollama)")
    p.add_argument("--vlm-timeout", type=float, default=60.0, help="litellm request timeout, s")
    p.add_argument("--state-dir", type=Path, required=True, help="local working copies of the task memories")
    p.add_argument("--on-new-edge", choices=("resume", "exit"), default="resume",
                   help="a robot's edge restarted: resume its task (a real robot), or end it as failed (the sim)")
    p.add_argument("--max-iterations", type=int, default=60)
    p.add_argument("--goal-timeout", type=float, default=2.0)
    p.add_argument("--result-timeout", type=float, default=60.0)
    p.add_argument("--scene-timeout", type=float, default=10.0)
    p.add_argument("--reconcile-wait", type=float, default=2.0,
                   help="on taking a robot over, wait this long for the result of its goal in flight, s")
    p.add_argument("--processes", type=int, default=1,
                   help=f"worker processes to run and supervise (1-{MAX_PROCESSES}): each a worker <worker>-<k>, "
                        "the robots shared among them")
    p.add_argument("--expect-workers", type=int, default=1,
                   help="workers starting together (set by --processes): none takes more than its share of "
                        "the robots before it has seen this many")
    p.add_argument("--report", type=Path, default=None, help="write the summary as JSON here at exit")
    p.add_argument("--log-level", default="INFO")
    add_session_args(p)
    return p


def config_from_args(args: argparse.Namespace) -> PlannerConfig:
    return PlannerConfig(max_iterations=args.max_iterations, goal_timeout_s=args.goal_timeout,
                         result_timeout_s=args.result_timeout, scene_timeout_s=args.scene_timeout,
                         reconcile_wait_s=args.reconcile_wait)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    for name, value in (("--processes", args.processes), ("--expect-workers", args.expect_workers)):
        if not 1 <= value <= MAX_PROCESSES:
            parser.error(f"{name} must be within [1, {MAX_PROCESSES}], got {value}")
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s")
    options: dict[str, Any] = {}
    if args.vlm.startswith("litellm:"):
        options = {"api_base": args.api_base, "timeout_s": args.vlm_timeout}
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    try:
        config_from_args(args)
        make_vlm(args.vlm, **options)  # a bad backend is a configuration error now, not one per robot later
        if args.processes > 1:
            return supervise(args.worker, args.processes, sys.argv[1:] if argv is None else argv, args.report)
        # The token counter's encoding costs ~2 s of CPU to load: paid here, before any robot is served, not
        # on the first statistics tick while every robot's planner wants the same core.
        counting_method()
        with Bus(session_settings(args)) as bus:
            worker = FleetWorker(bus, args.worker, args.state_dir, lambda _robot: make_vlm(args.vlm, **options),
                                 config_from_args(args), args.on_new_edge,
                                 FleetShare(expected_workers=args.expect_workers)).start()
            print(json.dumps({"worker": args.worker, "epoch": str(bus.epoch), "serving": True}), flush=True)
            stop.wait()
            worker.stop()
            summary = worker.summary()
    except ProgvlmError as exc:
        print(f"progvlm cloud serve: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(summary), flush=True)
    if args.report is not None:
        args.report.write_text(json.dumps(summary, indent=1))
    return 0
