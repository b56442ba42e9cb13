"""Control-path puts never wait on the network: the bus's sender thread, and feedback on a cut link.

The partition case runs in network namespaces the test makes (root and iproute2; skipped otherwise).
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

from netns_util import ip
from progvlm.common import keys, streams
from progvlm.common.bus import Bus
from progvlm.common.demo import free_port
from progvlm.common.messages import ActionResult
from progvlm.common.sender import Sender
from progvlm.common.settings import SessionSettings

HERE = Path(__file__).resolve().parent
K = keys.RobotKeys("fr3")


def test_queued_puts_return_while_the_sender_waits_and_arrive_in_order() -> None:
    port = free_port()
    got: list[str] = []
    all_in = threading.Event()
    release = threading.Event()
    with Bus(SessionSettings(listen=[f"tcp/127.0.0.1:{port}"])) as edge, \
            Bus(SessionSettings(connect=[f"tcp/127.0.0.1:{port}"])) as cloud:
        def on_result(_k: str, m: ActionResult) -> None:
            got.append(m.goal_id)
            if len(got) == 50:
                all_in.set()

        cloud.subscribe(streams.RESULT, K, on_result)
        pub = edge.publisher(streams.RESULT, K, queued=True)
        assert pub.wait_matched(10)
        edge.sender.submit(release.wait, 30.0)  # a put stuck on the network, as during an outage
        putter = threading.Thread(target=lambda: [pub.put(ActionResult(goal_id=f"g{i}", status="succeeded"))
                                                  for i in range(50)])
        putter.start()
        putter.join(10)
        assert not putter.is_alive(), "a queued put waited for the network"
        assert edge.sender.pending == 51 and got == []
        release.set()
        assert all_in.wait(10)
    assert got == [f"g{i}" for i in range(50)]


def test_a_full_sender_drops_its_oldest_put_and_counts_it() -> None:
    counters: Counter[str] = Counter()
    release = threading.Event()
    ran: list[int] = []
    sender = Sender(counters, capacity=3)
    sender.submit(release.wait, 30.0)
    deadline = time.monotonic() + 10
    while sender.pending != 1 or sender._queue:  # the blocker runs; the queue is empty
        assert time.monotonic() < deadline
        time.sleep(0.01)
    for i in range(5):
        sender.submit(ran.append, i)
    assert counters["sender_dropped"] == 2
    release.set()
    assert sender.flush(10)
    sender.close()
    assert ran == [2, 3, 4]


def test_feedback_and_result_puts_do_not_block_on_a_cut_link(namespaces) -> None:  # type: ignore[no-untyped-def]
    edge_ns, cloud_ns, veth_e = namespaces
    procs: list[subprocess.Popen[str]] = []

    def run(ns: str, *args: str) -> subprocess.Popen[str]:
        p = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, str(HERE / "netns_put_probe.py"), *args],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        procs.append(p)
        return p

    try:
        cloud = run(cloud_ns, "cloud", "tcp/192.0.2.2:7447")
        assert cloud.stdout is not None and json.loads(cloud.stdout.readline()) == {"ready": True}
        edge = run(edge_ns, "edge", "tcp/192.0.2.2:7447", "40000")
        assert edge.stdout is not None and edge.stdin is not None
        assert json.loads(edge.stdout.readline()) == {"ready": True}
        ip("-n", edge_ns, "link", "set", veth_e, "down")
        edge.stdin.write("go\n")
        edge.stdin.flush()
        line = edge.stdout.readline()  # bounded: the fixture kills every process in the namespaces
        done = json.loads(line)
        # 40,000 feedback puts (~10 MB) and 400 results (~1.6 MB) on a cut link with a 60 s lease: a put that
        # waited on the network would still be waiting when the link's lease expired and the cloud's token went.
        assert done == {"done": 40000, "cloud_gone": False}, done
    finally:
        for p in procs:
            p.kill()
            p.wait(5)
