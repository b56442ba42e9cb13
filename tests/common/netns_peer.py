"""A test peer run inside a network namespace: holds its role's liveliness token and
prints one JSON line per liveliness change of the other role (with a monotonic stamp)."""

from __future__ import annotations

import json
import sys
import threading
import time

from progvlm.common import keys, streams
from progvlm.common.bus import Bus
from progvlm.common.settings import SessionSettings

K = keys.RobotKeys("fr3")


def main() -> None:
    role, endpoint, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
    mine, other = (streams.EDGE_ALIVE, streams.CLOUD_ALIVE) if role == "edge" else (streams.CLOUD_ALIVE, streams.EDGE_ALIVE)
    lock = threading.Lock()  # a liveliness callback (zenoh's thread) and main both print: one line at a time

    def emit(entry: dict[str, object]) -> None:
        with lock:
            print(json.dumps(entry), flush=True)

    with Bus(SessionSettings(mode="client", connect=[endpoint])) as bus:
        bus.declare_token(mine, K, at=("c1",) if mine is streams.CLOUD_ALIVE else ())

        def on_change(key: str, alive: bool) -> None:
            emit({"t": time.monotonic(), "key": key, "alive": alive})

        bus.watch_liveliness(other, K, on_change, at=("c1",) if other is streams.CLOUD_ALIVE else ())
        emit({"t": time.monotonic(), "ready": role})
        time.sleep(seconds)  # deliberate: the peer's lifetime, while the test cuts and restores its link


if __name__ == "__main__":
    main()
