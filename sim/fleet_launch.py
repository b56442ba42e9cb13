"""``progvlm sim --robots N``: a simulated fleet, N sim+edge processes served by long-lived cloud workers.

    progvlm sim --task connector-docking --robots 3 --workers 2 --seed 0 --out runs/fleet

Robot ``k`` is named ``fr3-k`` and simulates seed ``seed + k``, in its own sim+edge process
(:mod:`progvlm.sim.episode`); ``--workers`` ``progvlm cloud serve`` processes (``w0``, ...) discover the
edges, share the robots through the lease each edge grants, and plan them concurrently. This launcher is
the hub they connect to: it submits one task per robot (``task`` queryable, the instruction from the
robot's scene graph), follows each task's status, and writes under ``--out`` each robot's episode folder,
every worker's summary and ``summary.json``: the per-robot outcomes, the fleet's TSR/MSR/TPSR/SLPC and
the workers' planning latency (scene handed to the planner -> goal sent) per robot.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import subprocess
import threading
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from progvlm.common import streams
from progvlm.common.bus import Bus
from progvlm.common.demo import free_port
from progvlm.common.errors import QueryTimeoutError
from progvlm.common.messages import TaskRequest, TaskStatus
from progvlm.common.settings import SessionSettings
from progvlm.sim.episode import EpisodeSpec, run_sim_edge
from progvlm.sim.metrics import summarize

ENDED = ("done", "failed", "cancelled")


def robot_names(n: int) -> list[str]:
    return [f"fr3-{k}" for k in range(n)]


def _submit(hub: Bus, robot: str, task_id: str, timeout_s: float) -> bool:
    """Submit through whichever worker owns ``robot``, asking until one answers or ``timeout_s`` passes."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            if hub.query(streams.TASK, robot, TaskRequest(op="submit", task_id=task_id), 1.0).ok:
                return True
        except QueryTimeoutError:
            pass
        time.sleep(0.2)
    return False


def run_fleet(base: EpisodeSpec, n_robots: int, n_workers: int, out: Path, vlm: str,
              worker_args: list[str], cloud_cmd: tuple[str, ...], quiet: bool = False) -> dict[str, Any]:
    """Run one episode per robot, all at once, served by ``n_workers`` workers; the fleet summary."""
    out.mkdir(parents=True, exist_ok=True)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    ctx = mp.get_context("spawn")  # never fork a process that may hold a Zenoh session
    robots = robot_names(n_robots)
    specs = {r: replace(base, seed=base.seed + k, robot_name=r) for k, r in enumerate(robots)}
    statuses: dict[str, TaskStatus] = {}
    lock = threading.Lock()
    t0 = time.monotonic()

    def on_status(key: str, st: TaskStatus) -> None:
        with lock:
            statuses[key.split("/")[1]] = st

    with Bus(SessionSettings(listen=[endpoint], lease_ms=base.lease_ms)) as hub:
        seen = {r: threading.Event() for r in robots}
        for r in robots:
            hub.subscribe(streams.TASK_STATUS, r, on_status)
            hub.subscribe(streams.SCENE, r, lambda key, _scene: seen[key.split("/")[1]].set())
        edges = {r: ctx.Process(target=run_sim_edge, args=(asdict(specs[r]), endpoint, str(out / r)), name=r)
                 for r in robots}
        for p in edges.values():
            p.start()
        for r in robots:
            hub.wait_alive(streams.EDGE_ALIVE, r, timeout_s=180.0)
        # A task is submitted once its robot has seen: a first fold (numba compiling on a loaded host) can take
        # longer than a planner waits for a scene.
        for r in robots:
            seen[r].wait(600.0)
        workers = [subprocess.Popen([*cloud_cmd, "serve", "--worker", f"w{j}", "--vlm", vlm, "--state-dir",
                                     str(out / "fleet-state"), "--connect", endpoint, "--lease-ms", str(base.lease_ms),
                                     "--report", str(out / f"worker-w{j}.json"), "--on-new-edge", "exit",
                                     "--expect-workers", str(n_workers),  # so the first to connect takes its share
                                     "--log-level", "WARNING", *worker_args], stdout=subprocess.DEVNULL)
                   for j in range(n_workers)]
        submitted: dict[str, bool] = {}
        try:
            submitted.update({r: _submit(hub, r, "t0", 120.0) for r in robots})
            while any(p.is_alive() for p in edges.values()):
                if not quiet:
                    with lock:
                        line = "  ".join(f"{r}:{statuses[r].state if r in statuses else '-'}" for r in robots)
                    print(f"\r{line}  {time.monotonic() - t0:6.1f}s", end="", flush=True)
                for p in edges.values():
                    p.join(0.5 / max(1, len(edges)))
        finally:
            for w in workers:
                w.terminate()
            for w in workers:
                try:
                    w.wait(20)
                except subprocess.TimeoutExpired:
                    w.kill()
                    w.wait(5)
            for p in edges.values():
                if p.is_alive():
                    p.terminate()
                    p.join(5)
        if not quiet:
            print()
    episodes, per_robot = [], {}
    for r in robots:
        path = out / r / "episode.json"
        ep = json.loads(path.read_text()) if path.exists() else {"success": False}
        ep.update({"robot": r, "task_state": statuses[r].state if r in statuses else "never_submitted",
                   "worker": statuses[r].worker if r in statuses else "", "submitted": submitted.get(r, False),
                   "edge_exit": edges[r].exitcode})
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(ep, indent=1))
        episodes.append(ep)
        per_robot[r] = {k: ep.get(k) for k in ("seed", "success", "task_state", "worker", "wall_time_s", "slpc")}
    worker_summaries = {}
    for j in range(n_workers):
        report = out / f"worker-w{j}.json"
        worker_summaries[f"w{j}"] = json.loads(report.read_text()) if report.exists() else {}
    summary = summarize(episodes, task=base.task, vlm=vlm)
    summary.update({"robots": per_robot, "workers": worker_summaries, "fleet_wall_s": round(time.monotonic() - t0, 2),
                    "tasks_done": sum(ep["task_state"] == "done" for ep in episodes)})
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary
