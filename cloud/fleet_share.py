"""A worker's fair share of the robots it sees: how many leases it may hold or be claiming at once.

Several workers (``progvlm cloud serve --processes P`` starts P of them; more run on other machines) all see
every edge, and each edge grants its lease to the first worker that asks. Left at that, the worker that
connects first takes every robot. A :class:`FleetShare` caps each worker at ``ceil(N / W)`` robots, N the
edges whose presence token it sees, W the cloud workers whose presence token it sees (itself included): a
desk reserves a slot before it asks for a lease and gives it back if refused or when the lease is lost.
Workers that count the same N and W split the robots evenly, and as a worker dies (its token goes, W falls)
the cap of the others rises at once, so its robots are taken over by the existing lease path.

Workers started together see each other's tokens only after their sessions connect, and the first to start
would otherwise claim everything in that window: ``expected_workers`` (P, from the supervisor) holds W at
least that high until that many workers were seen at once, or ``grace_s`` passed (a sibling that never
comes must not strand its share).

A lease is never given back while its holder lives (the edge has no release), so a worker that restarts
after its robots were taken over finds them held and serves only robots not yet owned: the spread is even at
start and after a cut, not re-balanced after a takeover.
"""

from __future__ import annotations

import math
import threading
import time


class FleetShare:
    """Counts edges and workers seen; hands out at most ``ceil(N / W)`` claim slots."""

    def __init__(self, expected_workers: int = 1, grace_s: float = 30.0) -> None:
        self.expected_workers, self._until = expected_workers, time.monotonic() + grace_s
        self._lock = threading.Lock()
        self._edges: set[tuple[str, str]] = set()
        """(robot, epoch) of every edge presence token alive: an edge restarting has two for a moment."""
        self._workers: set[tuple[str, str]] = set()
        self._held: set[str] = set()
        self._settled = expected_workers <= 1

    def edge(self, robot: str, epoch: str, alive: bool) -> None:
        """An edge's presence token came (or went: the robot is no longer counted)."""
        with self._lock:
            (self._edges.add if alive else self._edges.discard)((robot, epoch))

    def worker(self, worker: str, epoch: str, alive: bool) -> None:
        """A cloud worker's presence token (this worker's own included) came or went."""
        with self._lock:
            (self._workers.add if alive else self._workers.discard)((worker, epoch))
            if len(self._workers) >= self.expected_workers:
                self._settled = True

    def cap(self) -> int:
        """How many robots this worker may hold now (at least one while it sees an edge)."""
        with self._lock:
            return self._cap()

    def _cap(self) -> int:
        if not self._settled and time.monotonic() >= self._until:
            self._settled = True
        workers = max(1, len(self._workers), 0 if self._settled else self.expected_workers)
        return math.ceil(len({robot for robot, _ in self._edges}) / workers)

    def reserve(self, robot: str) -> bool:
        """Take a slot to ask for ``robot``'s lease (True if already held or one was free)."""
        with self._lock:
            if robot in self._held:
                return True
            if len(self._held) >= self._cap():
                return False
            self._held.add(robot)
            return True

    def release(self, robot: str) -> None:
        """The lease was refused or lost: the slot is free for another robot."""
        with self._lock:
            self._held.discard(robot)

    def held(self) -> int:
        with self._lock:
            return len(self._held)
