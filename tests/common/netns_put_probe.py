"""A process for the partition test, run inside a network namespace.

``cloud ENDPOINT``: listens, holds a cloud presence token, subscribes to feedback and results, and idles.
``edge ENDPOINT N queued|direct``: connects, publishes as the edge's action server and node do (feedback and
robot state on their drop streams from the caller's thread, results queued on the bus's sender thread;
``direct``: results put on the caller's thread, as a plain reliable ``block`` publisher does), prints
``{"ready": true}`` once the cloud is seen and matched, then on a ``go`` line on stdin makes N feedback puts,
N/5 state puts and N/5 result puts of ~4 kB each, as a goal's control loop would, and prints what held when
the last put returned: ``{"done": N, "linked": <the cloud still a peer of this session>, "queued": <puts
waiting on the sender thread>, "slowest": <the put class whose longest put was the longest>}``. A put in
progress for over 3 s gets every thread's Python stack written to stderr (which put waits, and on what).

N/5 results are ~8 MB for N = 10,000: more than Zenoh's transmission queue (2 batches of 64 kB per priority)
and the largest TCP send buffer (``net.ipv4.tcp_wmem``, 4 MB here) hold, so on the cut link a ``block`` put
must wait. Both sessions use a 20 s lease, and the edge's ``wait_before_close`` (how long a ``block`` put may
wait before Zenoh closes its link; 5 s by default) is set to the lease: a blocked put returns only when the
lease has ended the link, and nothing else ends it while the puts run.
"""

from __future__ import annotations

import faulthandler
import json
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from progvlm.common import keys, streams
from progvlm.common.bus import Bus
from progvlm.common.messages import ActionFeedback, ActionResult, RobotStateMsg
from progvlm.common.settings import SessionSettings

K = keys.RobotKeys("fr3")
LEASE_MS = 20_000


def cloud(endpoint: str) -> None:
    with Bus(SessionSettings(mode="peer", listen=[endpoint], lease_ms=LEASE_MS)) as bus:
        bus.declare_token(streams.CLOUD_ALIVE, K, at="c1")
        bus.subscribe(streams.FEEDBACK, K, lambda _k, _m: None)
        bus.subscribe(streams.RESULT, K, lambda _k, _m: None)
        print(json.dumps({"ready": True}), flush=True)
        time.sleep(600)  # deliberate: the listening cloud's lifetime; the test ends it


def edge(endpoint: str, n: int, queued: bool) -> None:
    seen = threading.Event()
    # A blocked put may wait as long as the lease (Zenoh's default closes the link after 5 s of it): then it
    # returns only when the lease ends the link.
    config = Path(tempfile.mkdtemp()) / "zenoh.json5"
    config.write_text(json.dumps({"transport": {"link": {"tx": {"queue": {"congestion_control": {
        "block": {"wait_before_close": LEASE_MS * 1000}}}}}}}))
    with Bus(SessionSettings(mode="peer", connect=[endpoint], lease_ms=LEASE_MS, config_file=config)) as bus:
        feedback = bus.publisher(streams.FEEDBACK, K)
        state = bus.publisher(streams.STATE, K)
        result = bus.publisher(streams.RESULT, K, queued=queued)
        bus.watch_liveliness(streams.CLOUD_ALIVE, K, lambda _k, alive: seen.set() if alive else None)
        if not (seen.wait(30) and feedback.wait_matched(30)):
            print(json.dumps({"error": "no cloud"}), flush=True)
            return
        peers = set(bus.session.info.peers_zid())
        print(json.dumps({"ready": True}), flush=True)
        sys.stdin.readline()  # the test cuts the link, then says go
        wrench, p = np.zeros(6), np.zeros(3)
        longest = {"feedback": 0.0, "state": 0.0, "result": 0.0}
        state_msg = RobotStateMsg(q=np.zeros(7), dq=np.zeros(7), T_base_ee=np.eye(4), wrench_ee=wrench,
                                  gripper_width_m=0.04)

        def timed(name: str, put: Callable[[Any], object], msg: Any) -> None:
            # Diagnosis only (nothing asserts on it): a put still running after 3 s dumps every stack.
            faulthandler.dump_traceback_later(3.0, file=sys.stderr)
            t0 = time.perf_counter()
            put(msg)
            longest[name] = max(longest[name], time.perf_counter() - t0)
            faulthandler.cancel_dump_traceback_later()

        for i in range(n):
            timed("feedback", feedback.put, ActionFeedback(goal_id="g", call_index=0, call_name="insert",
                                                           phase="push", progress=0.5, wrench_ee=wrench, p_base_ee=p))
            if i % 5 == 0:
                timed("state", state.put, state_msg)
                timed("result", result.put, ActionResult(goal_id=f"g{i}", status="aborted", error="x" * 4000))
        linked = peers <= set(bus.session.info.peers_zid())
        print(json.dumps({"done": n, "linked": linked, "queued": bus.sender.pending > 0,
                          "slowest": max(longest, key=longest.__getitem__)}), flush=True)
        sys.stdout.flush()
        bus.sender.close(timeout_s=0.1)  # the link is still cut: do not wait for the queued results


if __name__ == "__main__":
    if sys.argv[1] == "cloud":
        cloud(sys.argv[2])
    else:
        edge(sys.argv[2], int(sys.argv[3]), queued=sys.argv[4] == "queued")
