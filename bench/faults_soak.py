"""Soak: many cloud sessions in a row against one plain edge; the edge's memory and descriptors stay flat.

    progvlm bench faults --only soak --soak-sessions 50

One ``progvlm edge --robot sim`` process listens on a loopback port. Each cloud session is a separate
process (``python -m progvlm.bench.faults_soak --session EP``) that opens the cloud's Zenoh link
(:class:`~progvlm.cloud.node.ZenohEdgeLink`: the same subscribers, cached memory publisher and
liveliness token as ``progvlm cloud``), waits for a scene, publishes a task memory snapshot, sends one
goal (refused at once as planned on an unknown scene, so nothing moves and every session costs the
same) and waits for its result, then exits. Before the first session and after each one, the edge's
resident memory (``VmRSS``), open descriptors and ``/dev/shm`` mappings are read from ``/proc``.

Figures: RSS growth from session 1 to the last (goal <= 5 %; the first session is the baseline,
because the first peer makes the edge allocate its transport and query machinery once), descriptors
and ``/dev/shm`` mappings first vs last (goal: equal).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from progvlm.common import streams
from progvlm.common.bus import Bus
from progvlm.common.demo import free_port
from progvlm.common.settings import SessionSettings

RSS_GROWTH_GOAL = 0.05
LEASE_MS = 10_000


def add_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("soak")
    g.add_argument("--soak-sessions", type=int, default=50, help="cloud sessions in a row (default 50)")
    g.add_argument("--soak-task", default="connector-docking")
    g.add_argument("--soak-seed", type=int, default=3)
    g.add_argument("--soak-cloud", choices=("link", "process"), default="link",
                   help="link (default): each session opens the cloud's Zenoh link and sends one goal the edge "
                        "refuses; process: each session is a whole `progvlm cloud` run of --soak-iterations")
    g.add_argument("--soak-iterations", type=int, default=2, help="with --soak-cloud process: planner iterations")


def proc_usage(pid: int) -> dict[str, int]:
    """A process's resident memory (kB), open descriptors and ``/dev/shm`` mappings, from ``/proc``."""
    rss_kb = 0
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            rss_kb = int(line.split()[1])
    fds = len(os.listdir(f"/proc/{pid}/fd"))
    maps = Path(f"/proc/{pid}/maps").read_text().splitlines()
    shm = len({ln.split()[-1] for ln in maps if "/dev/shm/" in ln})
    return {"rss_kb": rss_kb, "fds": fds, "shm_maps": shm}


def session(endpoint: str, robot: str = "fr3", timeout_s: float = 30.0) -> dict[str, Any]:
    """One cloud session against the edge at ``endpoint``: what ``progvlm cloud`` declares and does first."""
    from progvlm.cloud.zenoh_link import ZenohEdgeLink
    from progvlm.common.messages import ActionCall, ActionGoal, MotionRecord, SubtaskEntry, TaskMemorySnapshot

    pid = os.getpid()
    with Bus(SessionSettings(connect=[endpoint], lease_ms=LEASE_MS)) as bus:
        link = ZenohEdgeLink(bus, robot)
        bus.declare_token(streams.CLOUD_ALIVE, robot, at=f"soak{pid}")
        scene = link.wait_scene(-1, timeout_s)
        if scene is None:
            return {"ok": False, "error": "no scene"}
        # A task memory the size of a real one a few steps in (tens of subtasks and motion records: over
        # the few kB past which a Zenoh session on the same host may hand a payload over in shared memory).
        subtasks = [SubtaskEntry(id=f"s{i}", kind="move", objects=[str(i)]) for i in range(24)]
        history = [MotionRecord(subtask_id=f"s{i % 24}", goal_id=f"g{i}", mode="coarse", status="succeeded",
                                calls=[ActionCall(name="move_to", args={"x": 0.4, "y": 0.0, "z": 0.3})])
                   for i in range(32)]
        snapshot = TaskMemorySnapshot(task_id=f"soak{pid}", instruction=scene.instruction or "soak",
                                      subtasks=subtasks, history_tail=history)
        for _ in range(5):  # a few changes, spaced as a planner's are (Zenoh sets its shm transport up lazily)
            link.publish_memory(snapshot)
            time.sleep(0.1)
        # A long plan (a few kB, like a fine-phase goal with its search calls): refused as planned on a scene
        # the edge never published, so nothing moves.
        calls = [ActionCall(name="move_to", args={"x": 0.4 + 0.001 * i, "y": 0.0, "z": 0.3, "speed": 0.5})
                 for i in range(32)]
        goal = ActionGoal(goal_id=f"soak-{pid}-{time.time_ns()}", scene_seq=scene.seq + 10**9, subtask_id="s0",
                          mode="coarse", calls=calls)
        reply = link.send_goal(goal, timeout_s)
        res = link.wait_result(goal.goal_id, timeout_s) if not reply.accepted else None
        return {"ok": not reply.accepted and res is not None, "reason": reply.reason_code}


def run(args: argparse.Namespace) -> dict[str, Any]:
    n = int(args.soak_sessions)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    edge_cmd = [sys.executable, "-m", "progvlm.common.cli", "edge", "--robot", "sim", "--task", args.soak_task,
                "--seed", str(args.soak_seed), "--listen", endpoint, "--lease-ms", str(LEASE_MS),
                "--log-level", "WARNING"]
    samples: list[dict[str, int]] = []
    failed = 0
    with tempfile.TemporaryFile("w+") as edge_log:
        edge = subprocess.Popen(edge_cmd, stdout=edge_log, stderr=subprocess.STDOUT)
        try:
            with Bus(SessionSettings(connect=[endpoint], lease_ms=LEASE_MS)) as probe:
                if not probe.wait_alive(streams.EDGE_ALIVE, "fr3", timeout_s=180.0):
                    edge_log.seek(0)
                    raise RuntimeError(f"the edge did not come up: {edge_log.read()[-2000:]}")
            samples.append(proc_usage(edge.pid))
            for _ in range(n):
                if args.soak_cloud == "process":
                    with tempfile.TemporaryDirectory() as state:
                        out = subprocess.run([sys.executable, "-m", "progvlm.common.cli", "cloud", "--vlm", "offline",
                                              "--state-dir", state, "--connect", endpoint, "--lease-ms", str(LEASE_MS),
                                              "--max-iterations", str(args.soak_iterations), "--log-level", "WARNING"],
                                             capture_output=True, text=True, timeout=600)
                    ok = out.returncode in (0, 1)  # done, or out of iterations: the session ran
                else:
                    out = subprocess.run([sys.executable, "-m", "progvlm.bench.faults_soak", "--session", endpoint],
                                         capture_output=True, text=True, timeout=120)
                    lines = out.stdout.strip().splitlines()
                    ok = out.returncode == 0 and bool(lines) and json.loads(lines[-1]).get("ok", False)
                failed += not ok
                time.sleep(0.2)  # the edge drops the session's state on the link's close, not before
                samples.append(proc_usage(edge.pid))
        finally:
            edge.terminate()
            try:
                edge.wait(15)
            except subprocess.TimeoutExpired:
                edge.kill()
                edge.wait(5)
    base, last = samples[1] if n >= 2 else samples[0], samples[-1]
    growth = (last["rss_kb"] - base["rss_kb"]) / base["rss_kb"]
    return {
        "sessions": n, "sessions_failed": failed,
        "rss_mb_before": round(samples[0]["rss_kb"] / 1024, 1), "rss_mb_after_first": round(base["rss_kb"] / 1024, 1),
        "rss_mb_after_last": round(last["rss_kb"] / 1024, 1), "rss_growth": round(growth, 4),
        "fds_after_first": base["fds"], "fds_after_last": last["fds"],
        "shm_maps_after_first": base["shm_maps"], "shm_maps_after_last": last["shm_maps"],
        "rss_mb_series": [round(s["rss_kb"] / 1024, 1) for s in samples],
        "pass": failed == 0 and growth <= RSS_GROWTH_GOAL and last["fds"] <= base["fds"]
        and last["shm_maps"] <= base["shm_maps"],
    }


def figures(r: dict[str, Any]) -> list[str]:
    return [f"soak: {r['sessions']} cloud sessions ({r['sessions_failed']} failed), edge RSS "
            f"{r['rss_mb_after_first']} -> {r['rss_mb_after_last']} MB ({r['rss_growth']:+.1%}, goal <= "
            f"{RSS_GROWTH_GOAL:.0%}), descriptors {r['fds_after_first']} -> {r['fds_after_last']}, /dev/shm maps "
            f"{r['shm_maps_after_first']} -> {r['shm_maps_after_last']}"]


if __name__ == "__main__":
    if sys.argv[1:2] == ["--session"]:
        print(json.dumps(session(sys.argv[2])))
        raise SystemExit(0)
    raise SystemExit("usage: python -m progvlm.bench.faults_soak --session ENDPOINT (or: progvlm bench faults)")
