"""The cloud as a service (``progvlm cloud serve``) on real Zenoh (loopback): edges discovered by their tokens,
tasks over the ``task`` queryable, robots planned concurrently, and the ownership lease with failover.

The edges are small stubs in this process (:class:`~progvlm.bench.stub_edge.StubFleet`, which
``progvlm bench fleet`` measures with) with the real edge's :class:`~progvlm.edge.owner_lease.OwnerLease`.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgspec
import pytest
from progvlm.bench.stub_edge import ENDED, StubFleet
from progvlm.cloud.fleet import FleetWorker
from progvlm.cloud.vlm.base import VLM, Messages, VLMResponse
from progvlm.cloud.vlm.registry import make_vlm
from progvlm.common import streams
from progvlm.common.bus import Bus
from progvlm.common.messages import ImageReply, LeaseRequest, MemoryImage
from progvlm.common.settings import SessionSettings
from progvlm.edge.owner_lease import OwnerLease
from test_cloud_node import free_port


def peer(port: int, listen: bool = False) -> SessionSettings:
    endpoint = [f"tcp/127.0.0.1:{port}"]
    return SessionSettings(mode="peer", listen=endpoint) if listen else SessionSettings(mode="peer", connect=endpoint)


class GatedVLM(VLM):
    """The offline backend behind a gate: every call blocks until the test opens it (a model call that takes
    as long as the test says)."""

    def __init__(self) -> None:
        self.inner = make_vlm("offline")
        self.name, self.accepts_images = self.inner.name, self.inner.accepts_images
        self.gate = threading.Event()
        self.entered = threading.Event()

    def complete(self, messages: Messages, tools: list[dict[str, Any]] | None = None) -> VLMResponse:
        self.entered.set()
        self.gate.wait(120.0)
        return self.inner.complete(messages, tools)


class RecordingLease(OwnerLease):
    """The edge's lease, keeping every memory image it stored (to check what a taken-over robot's memory held)."""

    def __init__(self, bus: Bus, robot: str) -> None:
        super().__init__(bus, robot)
        self.stored: list[bytes] = []

    def _on_image(self, req: MemoryImage) -> ImageReply:
        reply = super()._on_image(req)
        if reply.stored:
            self.stored.append(bytes(req.image))
        return reply


def images_keep_the_running_task_s_memory(lease: RecordingLease) -> bool:
    """Every image stored while a task ran carries that task's database."""
    for raw in lease.stored:
        image = msgspec.msgpack.decode(raw)
        if any(t["state"] == "running" for t in image["tasks"]) and not image["db"]:
            return False
    return bool(lease.stored)


class Edges(StubFleet):
    """The bench's stub fleet with leases that keep every memory image they stored."""

    leases: dict[str, RecordingLease]  # type: ignore[assignment]

    def __init__(self, bus: Bus, robots: list[str]) -> None:
        super().__init__(bus, robots, make_lease=RecordingLease)


@pytest.fixture
def edges(request: pytest.FixtureRequest) -> Iterator[tuple[int, Edges]]:
    port = free_port()
    with Bus(peer(port, listen=True)) as bus:
        e = Edges(bus, list(request.param))
        yield port, e
        e.stop()


def test_the_lease_goes_to_one_worker_at_a_time_and_frees_when_its_token_goes() -> None:
    port = free_port()
    with Bus(peer(port, listen=True)) as edge_bus:
        lease = OwnerLease(edge_bus, "r0").start()
        with Bus(peer(port)) as a, Bus(peer(port)) as b:
            a.declare_token(streams.CLOUD_ALIVE, None, at="wa")
            b.declare_token(streams.CLOUD_ALIVE, None, at="wb")
            assert edge_bus.wait_alive(streams.CLOUD_ALIVE, None, 5.0, at="wb")
            ra = a.query(streams.LEASE, "r0", LeaseRequest(worker="wa", epoch=str(a.epoch)), 2.0)
            rb = b.query(streams.LEASE, "r0", LeaseRequest(worker="wb", epoch=str(b.epoch)), 2.0)
            assert ra.granted and not rb.granted and rb.owner == "wa"
            stored = a.query(streams.MEMORY_IMAGE, "r0", MemoryImage(worker="wa", epoch=str(a.epoch), generation=1,
                                                                     image=b"memory"), 2.0)
            assert stored.stored
            refused = b.query(streams.MEMORY_IMAGE, "r0", MemoryImage(worker="wb", epoch=str(b.epoch), generation=2,
                                                                      image=b"forged"), 2.0)
            assert not refused.stored and "wa" in refused.reason
            a.close()
            deadline = time.monotonic() + 10
            while lease.owner is not None and time.monotonic() < deadline:
                time.sleep(0.05)  # deliberate: polling the edge's view of the owner's token
            rb = b.query(streams.LEASE, "r0", LeaseRequest(worker="wb", epoch=str(b.epoch)), 2.0)
            assert rb.granted and rb.image == b"memory" and rb.generation == 1


@pytest.mark.parametrize("edges", [("fr3-0", "fr3-1")], indirect=True)
def test_one_worker_plans_two_robots_and_a_stuck_model_call_holds_only_its_robot(edges: Any, tmp_path: Path) -> None:
    port, e = edges
    gated = GatedVLM()
    with Bus(peer(port)) as bus:
        worker = FleetWorker(bus, "w0", tmp_path, lambda robot: gated if robot == "fr3-1" else make_vlm("offline"))
        worker.start()
        try:
            e.submit("fr3-0", "a")
            e.submit("fr3-1", "b")
            e.submit("fr3-0", "c")  # queued behind "a"
            assert e.wait_state("fr3-0", "c", ("queued",), 20).state == "queued"
            assert gated.entered.wait(60)
            assert e.wait_state("fr3-0", "a", ENDED, 90).state == "done"
            assert e.wait_state("fr3-0", "c", ENDED, 90).state in ("done", "failed")
            # fr3-1's model call has not returned: its task is still running, nothing of it ran on its edge.
            assert e.status[("fr3-1", "b")].state == "running" and e.worlds["fr3-1"].log == []
            gated.gate.set()
            assert e.wait_state("fr3-1", "b", ENDED, 90).state == "done"
            assert worker.summary()["robots"]["fr3-1"]["owned"]
        finally:
            gated.gate.set()
            worker.stop()


def serve_cmd(port: int, state: Path, worker: str) -> list[str]:
    return [sys.executable, "-m", "progvlm.cloud.node", "serve", "--worker", worker, "--vlm", "offline",
            "--state-dir", str(state), "--mode", "peer", "--connect", f"tcp/127.0.0.1:{port}", "--log-level", "INFO"]


@pytest.mark.parametrize("edges", [("fr3-0", "fr3-1")], indirect=True)
def test_a_sigkilled_worker_s_robots_are_taken_over_and_resumed_with_no_motion_repeated(
        edges: Any, tmp_path: Path) -> None:
    port, e = edges
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    a = subprocess.Popen(serve_cmd(port, tmp_path / "a", "wa"), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, env=env)
    b: subprocess.Popen[str] | None = None
    try:
        for robot in e.leases:
            e.submit(robot, "t1", timeout_s=60)
        assert all(lease.owner is not None and lease.owner[0] == "wa" for lease in e.leases.values())
        b = subprocess.Popen(serve_cmd(port, tmp_path / "b", "wb"), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, env=env)
        goals = threading.Event()
        deadline = time.monotonic() + 60
        while not goals.is_set() and time.monotonic() < deadline:
            if all(len(w.log) >= 2 for w in e.worlds.values()):
                goals.set()
            time.sleep(0.05)  # deliberate: polling the stub worlds' goal logs for "mid-task"
        assert goals.is_set(), "the robots never got going"
        t_kill = time.monotonic()
        a.send_signal(signal.SIGKILL)
        a.wait(10)
        ran_before = {r: len(w.log) for r, w in e.worlds.items()}
        assert all(e.status[(r, "t1")].state == "running" for r in e.leases), "killed after the tasks ended"
        for robot, lease in e.leases.items():
            assert e.wait_state(robot, "t1", ENDED, 120).state == "done", robot
            grant = lease.grants[-1]
            assert grant.worker == "wb"
            lost = [t for (w, _), t in lease.lost_at.items() if w == "wa"]
            assert lost and t_kill <= lost[0] <= grant.t_s
            print(f"{robot}: taken over {grant.t_s - t_kill:.2f} s after the SIGKILL "
                  f"({grant.t_s - lost[0]:.2f} s after the edge saw the token go)")
            assert len(e.worlds[robot].log) > ran_before[robot], "the new owner ran nothing"
            ids = [g["goal_id"] for g in e.worlds[robot].log]
            assert len(ids) == len(set(ids)), f"{robot}: a goal ran twice"
            assert Counter(k for k, _ in e.worlds[robot].events) == {"grasped": 1, "seated": 1, "released_seated": 1}
            assert images_keep_the_running_task_s_memory(lease), robot
        assert e.status[("fr3-0", "t1")].worker == "wb"
    finally:
        for p in (a, b):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.communicate(timeout=15)
                except subprocess.TimeoutExpired:
                    p.kill()


@pytest.mark.parametrize("edges", [("fr3-0",)], indirect=True)
def test_progvlm_task_submits_queues_cancels_and_reports(edges: Any, tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    from progvlm.common.task_cli import main as task

    port, e = edges
    gated = GatedVLM()
    conn = ["--robot", "fr3-0", "--mode", "client", "--connect", f"tcp/127.0.0.1:{port}"]
    with Bus(peer(port)) as bus:
        worker = FleetWorker(bus, "w0", tmp_path, lambda _robot: gated).start()
        try:
            e.submit("fr3-0", "a")
            assert gated.entered.wait(60)  # "a" runs, its first model call held
            assert task(["submit", "--task-id", "b", "--instruction", "dock the plug", *conn]) == 0
            assert task(["submit", "--task-id", "b", *conn]) == 1  # ids are unique per robot
            # published while "a"'s model call still holds the planner thread
            assert e.wait_state("fr3-0", "b", ("queued",), 20).instruction == "dock the plug"
            assert task(["cancel", "--task-id", "b", *conn]) == 0
            assert task(["cancel", "--task-id", "a", *conn]) == 0
            gated.gate.set()
            assert e.wait_state("fr3-0", "a", ENDED, 60).state == "cancelled"
            assert e.wait_state("fr3-0", "b", ENDED, 60).state == "cancelled"
            capsys.readouterr()
            assert task(["status", *conn]) == 0
            reply = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
            assert {t["task_id"]: t["state"] for t in reply["tasks"]} == {"a": "cancelled", "b": "cancelled"}
            assert e.worlds["fr3-0"].log == []  # the cancelled plan's goal never left
            assert task(["status", "--robot", "nobody", "--mode", "client", "--connect", f"tcp/127.0.0.1:{port}",
                         "--timeout", "0.5"]) == 3
        finally:
            gated.gate.set()
            worker.stop()
