"""Network namespaces for tests: made here, under TEST-NET-1 addresses, always deleted afterwards.

    [ns edge] veth 192.0.2.1/24  <---->  192.0.2.2/24 veth [ns cloud]
"""

from __future__ import annotations

import os
import shutil
import subprocess
import uuid
from collections.abc import Iterator

import pytest

EDGE_ADDR, CLOUD_ADDR = "192.0.2.1", "192.0.2.2"


def ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)


def cannot_make_namespaces() -> str | None:
    """Why namespaces cannot be made here, or None if they can."""
    if shutil.which("ip") is None:
        return "iproute2 ('ip') is not installed"
    if os.geteuid() != 0:
        return "creating network namespaces needs root"
    name = f"pvprobe{uuid.uuid4().hex[:6]}"
    try:
        ip("netns", "add", name)
        ip("netns", "del", name)
    except (subprocess.CalledProcessError, OSError) as exc:
        return f"'ip netns add' failed here: {getattr(exc, 'stderr', exc)!r}"
    return None


@pytest.fixture
def namespaces() -> Iterator[tuple[str, str, str]]:
    """``(edge_ns, cloud_ns, edge_veth)``, linked by one veth pair; every process in them is killed after."""
    reason = cannot_make_namespaces()
    if reason:
        pytest.skip(reason)
    tag = uuid.uuid4().hex[:6]
    edge, cloud, veth_e, veth_c = f"pv-e-{tag}", f"pv-c-{tag}", f"pve{tag}", f"pvc{tag}"
    ip("netns", "add", edge)
    ip("netns", "add", cloud)
    try:
        ip("link", "add", veth_e, "type", "veth", "peer", "name", veth_c)
        ip("link", "set", veth_e, "netns", edge)
        ip("link", "set", veth_c, "netns", cloud)
        for ns, dev, addr in [(edge, veth_e, f"{EDGE_ADDR}/24"), (cloud, veth_c, f"{CLOUD_ADDR}/24")]:
            ip("-n", ns, "addr", "add", addr, "dev", dev)
            ip("-n", ns, "link", "set", dev, "up")
            ip("-n", ns, "link", "set", "lo", "up")
        yield edge, cloud, veth_e
    finally:
        for ns in (edge, cloud):
            pids = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True).stdout.split()
            for pid in pids:
                subprocess.run(["kill", "-9", pid], capture_output=True)
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
