"""Stub edges (each with its :class:`~progvlm.edge.owner_lease.OwnerLease`) in one process, for the fleet's
failover test in network namespaces: it listens, submits one task per robot to whichever worker owns it,
and prints JSON lines: ``{"ready"}``, ``{"submitted"}`` (with each robot's owner), ``{"midtask"}`` once
every robot ran ``--midtask`` goals, ``{"taken"}`` once every robot was granted a second time, and at
the end ``{"report": ...}`` with each robot's task state, goal log, grants, owner losses (monotonic s) and
every memory image its edge refused (worker, reason). With ``--await-refusal W`` the report waits (within
``--timeout``) until every robot's edge refused a memory image from worker ``W``: a worker cut off that
comes back still believing it owns the robots stores its image before its next goal, and that is refused.

    python tests/cloud/fleet_edges.py --listen tcp/192.0.2.1:7447 --robots fr3-0,fr3-1 --timeout 300
"""

from __future__ import annotations

import argparse
import json
import time

from progvlm.bench.stub_edge import ENDED, StubFleet
from progvlm.common.bus import Bus
from progvlm.common.errors import QueryTimeoutError
from progvlm.common.messages import ImageReply, MemoryImage
from progvlm.common.settings import SessionSettings
from progvlm.edge.owner_lease import OwnerLease


class RefusalLease(OwnerLease):
    """The edge's lease, keeping every memory image it refused: (worker, reason)."""

    def __init__(self, bus: Bus, robot: str) -> None:
        super().__init__(bus, robot)
        self.refused: list[tuple[str, str]] = []

    def _on_image(self, req: MemoryImage) -> ImageReply:
        reply = super()._on_image(req)
        if not reply.stored:
            self.refused.append((req.worker, reply.reason))
        return reply


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--listen", required=True)
    p.add_argument("--robots", required=True)
    p.add_argument("--midtask", type=int, default=2)
    p.add_argument("--timeout", type=float, default=300.0)
    p.add_argument("--await-refusal", default="", help="before the report, wait for an image refused from this worker")
    args = p.parse_args()
    robots = args.robots.split(",")
    with Bus(SessionSettings(mode="peer", listen=[args.listen])) as bus:
        e = StubFleet(bus, robots, make_lease=RefusalLease)
        leases: dict[str, RefusalLease] = e.leases  # type: ignore[assignment]
        print(json.dumps({"ready": True}), flush=True)
        for r in robots:
            e.submit(r, "t1", timeout_s=args.timeout)
        owners = {r: lease.owner[0] if lease.owner else "" for r, lease in e.leases.items()}
        print(json.dumps({"submitted": True, "owners": owners}), flush=True)
        deadline = time.monotonic() + args.timeout
        while time.monotonic() < deadline and not all(len(w.log) >= args.midtask for w in e.worlds.values()):
            time.sleep(0.02)
        states = {r: e.status[(r, "t1")].state for r in robots}
        print(json.dumps({"midtask": True, "states": states, "goals": {r: len(w.log) for r, w in e.worlds.items()}}),
              flush=True)
        while time.monotonic() < deadline and not all(len(lease.grants) >= 2 for lease in e.leases.values()):
            time.sleep(0.02)
        print(json.dumps({"taken": True, "owners": {r: lease.grants[-1].worker for r, lease in e.leases.items()}}),
              flush=True)
        for r in robots:
            try:
                e.wait_state(r, "t1", ENDED, max(1.0, deadline - time.monotonic()))
            except QueryTimeoutError:
                pass
        while args.await_refusal and time.monotonic() < deadline and not all(
                any(w == args.await_refusal for w, _ in lease.refused) for lease in leases.values()):
            time.sleep(0.02)
        report = {r: {"state": e.status[(r, "t1")].state, "worker": e.status[(r, "t1")].worker,
                      "goals": [g["goal_id"] for g in e.worlds[r].log],
                      "events": [k for k, _ in e.worlds[r].events],
                      "grants": [[g.worker, g.t_s] for g in e.leases[r].grants],
                      "lost": [[w, t] for (w, _), t in e.leases[r].lost_at.items()],
                      "refused": [list(x) for x in leases[r].refused]} for r in robots}
        print(json.dumps({"report": report}), flush=True)
        e.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
