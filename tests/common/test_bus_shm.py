"""A long-lived process keeps no trace of the peers that came and went: no shared-memory pool of theirs
stays mapped (Zenoh's shm transport, on by default, did that for every session that sent a payload over
3 kB), and its descriptors return to where they were."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

from progvlm.common.bus import Bus, make_config
from progvlm.common.demo import free_port
from progvlm.common.settings import SessionSettings

PEER = """
import sys, time
from progvlm.common.bus import Bus
from progvlm.common.settings import SessionSettings
with Bus(SessionSettings(connect=[sys.argv[1]])) as bus:
    pub = bus.session.declare_publisher("soak/big")
    while not pub.matching_status.matching:  # the listener's subscriber is known: the put reaches it
        time.sleep(0.01)
    for _ in range(5):  # spaced out, as a cloud's memory snapshots are: Zenoh sets up shm lazily
        pub.put(b"x" * 20000)
        time.sleep(0.1)
"""


def _shm_maps() -> int:
    return len({ln.split()[-1] for ln in Path("/proc/self/maps").read_text().splitlines() if "/dev/shm/" in ln})


def test_the_session_config_turns_shared_memory_off() -> None:
    assert make_config(SessionSettings()).get_json("transport/shared_memory/enabled") == "false"


def test_peers_that_sent_large_payloads_leave_no_mapping_behind() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    got = threading.Semaphore(0)
    with Bus(SessionSettings(listen=[endpoint])) as bus:
        bus.session.declare_subscriber("soak/**", lambda _s: got.release())

        def peer() -> None:  # a separate process that sends five large samples and goes
            subprocess.run([sys.executable, "-c", PEER, endpoint], check=True, timeout=60)
            for _ in range(5):
                assert got.acquire(timeout=10.0), "a large sample from the peer never arrived"

        peer()  # the first peer makes the session start its I/O workers (their epoll descriptors), once
        maps0, fds0 = _shm_maps(), len(os.listdir("/proc/self/fd"))
        for _ in range(3):
            peer()
        assert _shm_maps() == maps0
        deadline = time.monotonic() + 10.0  # the last peer's link closes when its process is gone
        while len(os.listdir("/proc/self/fd")) > fds0 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert len(os.listdir("/proc/self/fd")) == fds0
