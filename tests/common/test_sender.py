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

import pytest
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


def _puts_on_a_cut_link(namespaces: tuple[str, str, str], mode: str) -> dict[str, object]:
    """The probe's answer after its puts on a cut link (``mode``: queued or direct results)."""
    edge_ns, cloud_ns, veth_e = namespaces
    procs: list[subprocess.Popen[str]] = []

    def run(ns: str, *args: str) -> subprocess.Popen[str]:
        p = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, str(HERE / "netns_put_probe.py"), *args],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        procs.append(p)
        return p

    def line(p: subprocess.Popen[str], timeout_s: float) -> dict[str, object]:
        """The next JSON line of ``p``, or a "no answer" record after ``timeout_s`` (a hung probe)."""
        assert p.stdout is not None
        got: list[str] = []
        reader = threading.Thread(target=lambda: got.append(p.stdout.readline()), daemon=True)  # type: ignore[union-attr]
        reader.start()
        reader.join(timeout_s)
        return json.loads(got[0]) if got and got[0] else {"no_answer_within_s": timeout_s}

    try:
        cloud = run(cloud_ns, "cloud", "tcp/192.0.2.2:7447")
        assert line(cloud, 60) == {"ready": True}
        edge = run(edge_ns, "edge", "tcp/192.0.2.2:7447", "10000", mode)
        assert edge.stdin is not None
        assert line(edge, 60) == {"ready": True}
        ip("-n", edge_ns, "link", "set", veth_e, "down")
        edge.stdin.write("go\n")
        edge.stdin.flush()
        return line(edge, 120)  # past the 20 s lease that ends a blocked put
    finally:
        for p in procs:
            p.kill()
            p.wait(5)


def test_a_direct_block_put_does_wait_on_a_cut_link(namespaces) -> None:  # type: ignore[no-untyped-def]
    # The control for the test below: the same puts, results put on the caller's thread, do wait. The 8 MB
    # of results fill every buffer, and the blocked put returns only when the lease has ended the link. So the
    # load below is enough to block a publisher that waits on the network.
    assert _puts_on_a_cut_link(namespaces, "direct") == {"done": 10000, "linked": False, "queued": False}


@pytest.mark.xfail(strict=False, reason=(
    "known open bug (issue 16): in about 1 run of 4 (measured 1/3 and 1/4, also at the previous release) the "
    "puts end only when the 20 s lease has ended the link ('linked': False, the run 20 s longer), so some put on "
    "this path does wait on the network; which one is not found"))
def test_feedback_and_result_puts_do_not_block_on_a_cut_link(namespaces) -> None:  # type: ignore[no-untyped-def]
    # 10,000 feedback puts and 2,000 results (~8 MB) on a cut link that nothing closes while they run: the
    # puts end with the link still up and results still queued behind the sender's blocked put. A put that
    # waited on the network could not end before the link did (the control above).
    assert _puts_on_a_cut_link(namespaces, "queued") == {"done": 10000, "linked": True, "queued": True}
