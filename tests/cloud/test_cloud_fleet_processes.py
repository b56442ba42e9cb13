"""``progvlm cloud serve --processes 2`` on real Zenoh (loopback) with stub edges: the robots spread over the
two worker processes, a SIGKILLed child's robots are taken over with no motion repeated, the supervisor
restarts the child, and SIGTERM stops every child."""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
from progvlm.bench.stub_edge import ENDED, StubFleet
from progvlm.common.bus import Bus
from progvlm.common.settings import SessionSettings
from test_cloud_node import free_port

ROBOTS = ["fr3-0", "fr3-1", "fr3-2", "fr3-3"]


def _lines(proc: subprocess.Popen[str], out: queue.Queue[dict[str, Any]]) -> None:
    assert proc.stdout is not None
    for line in proc.stdout:
        try:
            out.put(json.loads(line))
        except ValueError:
            pass


def _next(out: queue.Queue[dict[str, Any]], want: Any, timeout_s: float) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while True:
        msg = out.get(timeout=max(0.01, deadline - time.monotonic()))
        if want(msg):
            return msg


def _wait(cond: Any, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, what
        time.sleep(0.05)  # deliberate: polling the stub edges' leases and goal logs


@pytest.mark.slow  # ~35 s: a supervisor, two workers, a SIGKILL and a restart; keeps the default run under 8 min
def test_two_processes_share_the_robots_and_a_killed_child_s_robots_are_taken_over(tmp_path: Path) -> None:
    port = free_port()
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    with Bus(SessionSettings(mode="peer", listen=[f"tcp/127.0.0.1:{port}"])) as bus:
        e = StubFleet(bus, ROBOTS, exec_s=0.3)
        sup = subprocess.Popen([sys.executable, "-m", "progvlm.cloud.node", "serve", "--worker", "w", "--processes",
                                "2", "--vlm", "offline", "--state-dir", str(tmp_path / "state"), "--mode", "peer",
                                "--connect", f"tcp/127.0.0.1:{port}", "--log-level", "INFO"],
                               stdout=subprocess.PIPE, text=True, env=env)
        out: queue.Queue[dict[str, Any]] = queue.Queue()
        threading.Thread(target=_lines, args=(sup, out), daemon=True).start()
        try:
            pids: dict[str, int] = {}
            while len(pids) < 2:
                msg = _next(out, lambda m: m.get("serving"), 240)
                pids[msg["worker"]] = msg["pid"]
            assert set(pids) == {"w-0", "w-1"}
            _wait(e.owned, 60, "the workers never held every robot")
            owners = {r: lease.owner for r, lease in e.leases.items()}
            assert Counter(o[0] for o in owners.values() if o) == {"w-0": 2, "w-1": 2}, owners
            for r in ROBOTS:
                e.submit(r, "t1", timeout_s=60)
            _wait(lambda: all(len(w.log) >= 2 for w in e.worlds.values()), 120, "the robots never got going")
            victim = owners["fr3-0"]
            assert victim is not None
            t_kill = time.monotonic()
            os.kill(pids[victim[0]], signal.SIGKILL)
            assert all(e.status[(r, "t1")].state == "running" for r in ROBOTS), "killed after the tasks ended"
            for r in ROBOTS:
                assert e.wait_state(r, "t1", ENDED, 180).state == "done", r
                ids = [g["goal_id"] for g in e.worlds[r].log]
                assert len(ids) == len(set(ids)), f"{r}: a goal ran twice"
                assert Counter(k for k, _ in e.worlds[r].events) == {"grasped": 1, "seated": 1, "released_seated": 1}
            for r, owner in owners.items():
                grants = e.leases[r].grants
                if owner == victim:
                    assert (grants[-1].worker, grants[-1].epoch) != victim and grants[-1].t_s > t_kill, r
                else:
                    assert len(grants) == 1, f"{r} changed hands though its worker lived"
            again = _next(out, lambda m: m.get("serving") and m["worker"] == victim[0], 240)
            assert again["start"] == 2 and again["pid"] != pids[victim[0]]
            live = [pids[w] for w in pids if w != victim[0]] + [again["pid"]]
        finally:
            sup.send_signal(signal.SIGTERM)
            try:
                sup.wait(60)
            except subprocess.TimeoutExpired:
                sup.kill()
                sup.wait(10)
            e.stop()
        assert sup.returncode == 0
        summary = _next(out, lambda m: "robots" in m, 10)
        assert set(summary["robots"]) == set(ROBOTS) and summary["starts"][victim[0]] == 2
        for pid in live:
            assert not Path(f"/proc/{pid}").exists() or "zombie" in Path(f"/proc/{pid}/status").read_text(), pid
