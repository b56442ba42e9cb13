"""Failover across machines: four robots' edges in one network namespace, two cloud workers in another; the
worker owning the robots is SIGKILLed mid-task and the other takes every robot over and finishes every task,
with no goal run twice and no motion repeated.

    [ns edge: 4 stub edges + leases] veth 192.0.2.1/24  <---->  192.0.2.2/24 veth [ns cloud: workers wa, wb]
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from netns_util import EDGE_ADDR, cannot_make_namespaces, ip

HERE = Path(__file__).resolve().parent
pytestmark = pytest.mark.netns
ROBOTS = ["fr3-0", "fr3-1", "fr3-2", "fr3-3"]


def _lines(proc: subprocess.Popen[str]) -> queue.Queue[dict[str, Any]]:
    q: queue.Queue[dict[str, Any]] = queue.Queue()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.startswith("{"):
                q.put(json.loads(line))

    threading.Thread(target=read, daemon=True).start()
    return q


def _next(q: queue.Queue[dict[str, Any]], key: str, timeout_s: float) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while True:
        item = q.get(timeout=max(0.01, deadline - time.monotonic()))
        if key in item:
            return item


def test_a_sigkilled_worker_s_four_robots_move_to_the_other_and_every_task_completes(namespaces: Any,
                                                                                   tmp_path: Path) -> None:
    edge_ns, cloud_ns, _ = namespaces
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    endpoint = f"tcp/{EDGE_ADDR}:7447"
    edges = subprocess.Popen(["ip", "netns", "exec", edge_ns, sys.executable, str(HERE / "fleet_edges.py"),
                              "--listen", endpoint, "--robots", ",".join(ROBOTS), "--timeout", "300"],
                             stdout=subprocess.PIPE, text=True, env=env)
    lines = _lines(edges)
    _next(lines, "ready", 60)

    def worker(name: str) -> subprocess.Popen[str]:
        return subprocess.Popen(["ip", "netns", "exec", cloud_ns, sys.executable, "-m", "progvlm.cloud.node", "serve",
                                 "--worker", name, "--state-dir", str(tmp_path / name), "--mode", "peer",
                                 "--connect", endpoint, "--log-level", "WARNING"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, text=True, env=env)

    wa = worker("wa")
    wb: subprocess.Popen[str] | None = None
    try:
        owners = _next(lines, "submitted", 120)["owners"]
        assert set(owners.values()) == {"wa"}, owners  # wb does not exist yet: wa owns every robot
        wb = worker("wb")
        mid = _next(lines, "midtask", 180)
        assert all(s == "running" for s in mid["states"].values()), mid
        t_kill = time.monotonic()
        wa.send_signal(signal.SIGKILL)  # ip netns exec execs the worker: this is its pid
        report = _next(lines, "report", 300)["report"]
    finally:
        for p in (wa, wb):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(20)
                except subprocess.TimeoutExpired:
                    p.kill()
        edges.wait(30)
    takeovers = []
    for robot in ROBOTS:
        r = report[robot]
        assert r["state"] == "done" and r["worker"] == "wb", (robot, r)
        assert len(r["goals"]) == len(set(r["goals"])), f"{robot}: a goal ran twice"
        assert Counter(r["events"]) == {"grasped": 1, "seated": 1, "released_seated": 1}, (robot, r["events"])
        assert [w for w, _ in r["grants"]] == ["wa", "wb"], r["grants"]
        takeovers.append(r["grants"][-1][1] - t_kill)
    assert all(t > 0 for t in takeovers)
    print("takeover after SIGKILL, s:", [round(t, 2) for t in takeovers])


@pytest.fixture
def three_namespaces() -> Iterator[tuple[str, str, str, str]]:
    """``(edge_ns, a_ns, b_ns, edge_side_of_a)``: the edge's namespace linked to each worker's by its own veth
    pair (192.0.2.0/30 to a, 192.0.2.4/30 to b), so one worker's link can be cut alone."""
    reason = cannot_make_namespaces()
    if reason:
        pytest.skip(reason)
    tag = uuid.uuid4().hex[:6]
    edge, a, b = f"pv-fe-{tag}", f"pv-fa-{tag}", f"pv-fb-{tag}"
    for ns in (edge, a, b):
        ip("netns", "add", ns)
    try:
        for peer_ns, n, e_addr, p_addr in ((a, "a", "192.0.2.1/30", "192.0.2.2/30"),
                                           (b, "b", "192.0.2.5/30", "192.0.2.6/30")):
            ve, vp = f"pf{n}e{tag}", f"pf{n}p{tag}"
            ip("link", "add", ve, "type", "veth", "peer", "name", vp)
            ip("link", "set", ve, "netns", edge)
            ip("link", "set", vp, "netns", peer_ns)
            ip("-n", edge, "addr", "add", e_addr, "dev", ve)
            ip("-n", peer_ns, "addr", "add", p_addr, "dev", vp)
            for ns, dev in ((edge, ve), (peer_ns, vp)):
                ip("-n", ns, "link", "set", dev, "up")
                ip("-n", ns, "link", "set", "lo", "up")
        yield edge, a, b, f"pfae{tag}"
    finally:
        for ns in (edge, a, b):
            pids = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True).stdout.split()
            for pid in pids:
                subprocess.run(["kill", "-9", pid], capture_output=True)
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def test_a_worker_cut_off_mid_task_loses_its_robots_and_sends_nothing_when_the_link_returns(
        three_namespaces: Any, tmp_path: Path) -> None:
    edge_ns, a_ns, b_ns, veth_a = three_namespaces
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    robots = ROBOTS[:2]
    edges = subprocess.Popen(["ip", "netns", "exec", edge_ns, sys.executable, str(HERE / "fleet_edges.py"),
                              "--listen", "tcp/0.0.0.0:7447", "--robots", ",".join(robots), "--timeout", "300",
                              "--await-refusal", "wa"],
                             stdout=subprocess.PIPE, text=True, env=env)
    lines = _lines(edges)
    _next(lines, "ready", 60)

    def worker(name: str, ns: str, addr: str) -> subprocess.Popen[str]:
        return subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, "-m", "progvlm.cloud.node", "serve",
                                 "--worker", name, "--state-dir", str(tmp_path / name), "--mode", "peer",
                                 "--connect", f"tcp/{addr}:7447", "--log-level", "INFO"],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)

    wa = worker("wa", a_ns, "192.0.2.1")
    said: list[str] = []  # wa's log, read as it comes (a full pipe would stall wa's logging, and wa with it)
    reader = threading.Thread(target=lambda: said.extend(wa.stdout or ()), daemon=True)
    reader.start()
    wb: subprocess.Popen[str] | None = None
    try:
        assert set(_next(lines, "submitted", 120)["owners"].values()) == {"wa"}
        wb = worker("wb", b_ns, "192.0.2.5")
        assert all(s == "running" for s in _next(lines, "midtask", 180)["states"].values())
        ip("-n", edge_ns, "link", "set", veth_a, "down")  # wa lives on, cut off
        assert set(_next(lines, "taken", 60)["owners"].values()) == {"wb"}
        ip("-n", edge_ns, "link", "set", veth_a, "up")  # wa is back while wb runs its robots' tasks
        report = _next(lines, "report", 300)["report"]
    finally:
        for p in (wa, wb):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(20)
                except subprocess.TimeoutExpired:
                    p.kill()
        edges.wait(30)
    for robot in robots:
        r = report[robot]
        assert r["state"] == "done" and r["worker"] == "wb", (robot, r)
        assert len(r["goals"]) == len(set(r["goals"])), f"{robot}: a goal ran twice"
        assert Counter(r["events"]) == {"grasped": 1, "seated": 1, "released_seated": 1}, (robot, r["events"])
        assert [w for w, _ in r["grants"]] == ["wa", "wb"], r["grants"]
        # wa came back still holding its robots' tasks: the edge refused the memory image it stores before a
        # goal leaves, so that goal never left (every goal above ran once, all of them wb's or wa's before the cut).
        assert ["wa", "wa does not hold the lease (wb does)"] in r["refused"], (robot, r["refused"])
    reader.join(30)  # wa has exited: its stdout is at its end
    for robot in robots:
        assert any(f"{robot}: wa does not hold the lease (wb does); no longer serving it" in ln for ln in said), \
            f"wa never learned it lost {robot}"
