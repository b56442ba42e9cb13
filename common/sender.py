"""A bus's sender thread: the puts of queued publishers leave from here, in the order they were made, so the
thread that made them (the edge's control loop, its action worker) never waits on the network.

A reliable ``block`` put waits while Zenoh's transmission queue is full: during a partition, before the link
lease expires, that is until the link closes. Queued here, the wait falls on this thread only. The queue is
bounded; when it is full the oldest put is dropped, logged and counted (``sender_dropped``), so a long outage
costs memory only up to the bound. Nothing that must not be lost travels only through here: the edge keeps
every result in its result store as well.

    sender = Sender(counters, capacity=1024)
    sender.submit(handle.put, raw)   # returns at once
    sender.close(timeout_s=2.0)      # sends what is queued, then stops
"""

from __future__ import annotations

import collections
import logging
import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from collections import Counter

log = logging.getLogger(__name__)


class Sender:
    """One FIFO thread of queued calls; ``capacity`` bounds the queue (the oldest call is dropped past it).

    Hand-written rather than a ``ThreadPoolExecutor(1)``: that queue is unbounded and cannot drop its oldest
    entry, which is what a long outage needs."""

    def __init__(self, counters: Counter[str], capacity: int = 1024, name: str = "bus-sender") -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be at least 1, got {capacity}")
        self._counters = counters
        self._queue: collections.deque[tuple[Callable[..., Any], tuple[Any, ...]]] = collections.deque()
        self._capacity = capacity
        self._cond = threading.Condition()
        self._busy = False
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, fn: Callable[..., Any], *args: Any) -> None:
        """Queue ``fn(*args)``; never blocks."""
        with self._cond:
            if self._closed:
                raise RuntimeError("sender is closed")
            if len(self._queue) >= self._capacity:
                self._queue.popleft()
                self._counters["sender_dropped"] += 1
                log.warning("sender queue full (%d): dropped the oldest put", self._capacity)
            self._queue.append((fn, args))
            self._cond.notify_all()

    @property
    def pending(self) -> int:
        """Calls queued or running now."""
        with self._cond:
            return len(self._queue) + (1 if self._busy else 0)

    def flush(self, timeout_s: float) -> bool:
        """Wait until every queued call ran; False at the timeout."""
        with self._cond:
            return self._cond.wait_for(lambda: not self._queue and not self._busy, timeout=timeout_s)

    def close(self, timeout_s: float = 2.0) -> None:
        """Send what is queued (up to ``timeout_s``), then stop the thread; calls still queued are dropped."""
        if not self.flush(timeout_s):
            log.warning("sender closed with %d put(s) unsent after %.1f s", self.pending, timeout_s)
        with self._cond:
            self._closed = True
            self._queue.clear()
            self._cond.notify_all()
        self._thread.join(timeout=0.5)

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._queue or self._closed)
                if self._closed and not self._queue:
                    return
                fn, args = self._queue.popleft()
                self._busy = True
            try:
                fn(*args)
            except Exception:  # noqa: BLE001 - one failed put must not stop the ones after it
                log.exception("queued put failed")
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()
