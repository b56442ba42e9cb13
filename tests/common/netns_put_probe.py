"""A process for the partition test, run inside a network namespace.

``cloud ENDPOINT``: listens, holds a cloud presence token, subscribes to feedback and results, and idles.
``edge ENDPOINT N``: connects, publishes as the edge's action server does (feedback on its drop stream, results
queued on the bus's sender thread), prints ``{"ready": true}`` once the cloud is seen and matched, then on a
``go`` line on stdin makes N feedback puts and N/100 result puts, as a goal's control loop would, and prints
``{"done": N, "cloud_gone": <did the cloud's token go meanwhile>}``. Both sessions use a 60 s lease, so a put
that waits on the cut link would wait until long after the cloud's token went.
"""

from __future__ import annotations

import json
import sys
import threading
import time

import numpy as np
from progvlm.common import keys, streams
from progvlm.common.bus import Bus
from progvlm.common.messages import ActionFeedback, ActionResult
from progvlm.common.settings import SessionSettings

K = keys.RobotKeys("fr3")
LEASE_MS = 60_000


def cloud(endpoint: str) -> None:
    with Bus(SessionSettings(mode="peer", listen=[endpoint], lease_ms=LEASE_MS)) as bus:
        bus.declare_token(streams.CLOUD_ALIVE, K, at="c1")
        bus.subscribe(streams.FEEDBACK, K, lambda _k, _m: None)
        bus.subscribe(streams.RESULT, K, lambda _k, _m: None)
        print(json.dumps({"ready": True}), flush=True)
        time.sleep(600)  # deliberate: the listening cloud's lifetime; the test ends it


def edge(endpoint: str, n: int) -> None:
    gone = threading.Event()
    seen = threading.Event()

    def on_cloud(_key: str, alive: bool) -> None:
        (seen if alive else gone).set()

    with Bus(SessionSettings(mode="peer", connect=[endpoint], lease_ms=LEASE_MS)) as bus:
        feedback = bus.publisher(streams.FEEDBACK, K)
        result = bus.publisher(streams.RESULT, K, queued=True)
        bus.watch_liveliness(streams.CLOUD_ALIVE, K, on_cloud)
        if not (seen.wait(30) and feedback.wait_matched(30)):
            print(json.dumps({"error": "no cloud"}), flush=True)
            return
        print(json.dumps({"ready": True}), flush=True)
        sys.stdin.readline()  # the test cuts the link, then says go
        wrench, p = np.zeros(6), np.zeros(3)
        for i in range(n):
            feedback.put(ActionFeedback(goal_id="g", call_index=0, call_name="insert", phase="push",
                                        progress=0.5, wrench_ee=wrench, p_base_ee=p))
            if i % 100 == 0:
                result.put(ActionResult(goal_id=f"g{i}", status="aborted", error="x" * 4000))
        print(json.dumps({"done": n, "cloud_gone": gone.is_set()}), flush=True)
        sys.stdout.flush()
        bus.sender.close(timeout_s=0.1)  # the link is still cut: do not wait for the queued results


if __name__ == "__main__":
    if sys.argv[1] == "cloud":
        cloud(sys.argv[2])
    else:
        edge(sys.argv[2], int(sys.argv[3]))
