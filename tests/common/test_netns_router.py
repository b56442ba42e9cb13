"""Edge and cloud in two network namespaces the test creates, talking through ``progvlm router``.

Topology (TEST-NET-1 addresses, only inside namespaces this test makes), the router on either side::

    [ns edge] veth 192.0.2.1/24  <---->  192.0.2.2/24 veth [ns cloud: progvlm router + cloud client]
    [ns edge: progvlm router + edge client] veth 192.0.2.1/24  <---->  192.0.2.2/24 veth [ns cloud]

Both are Zenoh clients, as deploy/ has them, at the default 1 s lease. Cutting the veth makes each side's
liveliness vanish for the other within the lease and a margin (2 s); bringing it back reconnects by itself.
"""

from __future__ import annotations

import json
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from netns_util import ip as _ip

HERE = Path(__file__).resolve().parent
pytestmark = pytest.mark.netns


class Lines:
    """Reads a subprocess's JSON lines on a thread."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.q: queue.Queue[dict[str, object]] = queue.Queue()
        threading.Thread(target=self._read, args=(proc,), daemon=True).start()

    def _read(self, proc: subprocess.Popen[str]) -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.startswith("{"):
                self.q.put(json.loads(line))

    def wait(self, pred, timeout: float) -> dict[str, object]:  # type: ignore[no-untyped-def]
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError("expected line did not arrive in time")
            try:
                item = self.q.get(timeout=left)
            except queue.Empty:
                continue
            if pred(item):
                return item


@pytest.mark.parametrize("router_side", ["cloud", "edge"])
def test_link_cut_drops_liveliness_and_restore_reconnects(namespaces, router_side: str) -> None:
    edge_ns, cloud_ns, veth_e = namespaces
    router_ns, router_ip = (cloud_ns, "192.0.2.2") if router_side == "cloud" else (edge_ns, "192.0.2.1")
    endpoint = f"tcp/{router_ip}:7447"  # one client reaches it across the veth, the other inside its namespace
    procs: list[subprocess.Popen[str]] = []

    def run(ns: str, *cmd: str) -> subprocess.Popen[str]:
        p = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, *cmd], stdout=subprocess.PIPE,
                             stderr=subprocess.DEVNULL, text=True)
        procs.append(p)
        return p

    try:
        router = run(router_ns, "-m", "progvlm.common.cli", "router", "--listen", endpoint, "--duration", "60")
        assert router.stdout is not None and "listening" in router.stdout.readline()
        cloud = Lines(run(cloud_ns, str(HERE / "netns_peer.py"), "cloud", endpoint, "60"))
        edge = Lines(run(edge_ns, str(HERE / "netns_peer.py"), "edge", endpoint, "60"))
        cloud.wait(lambda e: e.get("alive") is True, 20)
        edge.wait(lambda e: e.get("alive") is True, 20)

        _ip("-n", edge_ns, "link", "set", veth_e, "down")
        t_cut = time.monotonic()
        lost_c = cloud.wait(lambda e: e.get("alive") is False, 5)
        lost_e = edge.wait(lambda e: e.get("alive") is False, 5)
        assert float(lost_c["t"]) - t_cut < 2.0, "cloud saw the edge go too late"
        assert float(lost_e["t"]) - t_cut < 2.0, "edge saw the cloud go too late"

        _ip("-n", edge_ns, "link", "set", veth_e, "up")
        cloud.wait(lambda e: e.get("alive") is True, 20)
        edge.wait(lambda e: e.get("alive") is True, 20)
    finally:
        for p in procs:
            p.kill()
            p.wait(5)
