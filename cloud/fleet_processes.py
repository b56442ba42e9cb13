"""``progvlm cloud serve --processes P``: P worker processes supervised by one command.

One Python interpreter plans every robot it serves under one GIL, so at 20 robots planning in step the last
plan waits for the other nineteen. With ``--processes P`` the command starts P normal workers
(``<worker>-0`` ... ``<worker>-<P-1>``, each its own Zenoh session, presence token and leases, told to expect
P workers so that none takes every robot before its siblings connect; :mod:`progvlm.cloud.fleet_share`) and
supervises them:

* a child that exits, or does not report serving within :data:`START_DEADLINE_S`, is logged and started
  again after a back-off (:data:`BACKOFF_S`, doubling to :data:`BACKOFF_MAX_S`; back to the first step once
  a child served :data:`STEADY_S`). Its robots are not handed over by the supervisor: their edges see its
  presence token go and grant them to the first sibling that asks (the existing lease path, with the memory
  image the edge keeps, so no goal is repeated or lost);
* SIGTERM/SIGINT stops every child (SIGTERM, then SIGKILL after :data:`STOP_TIMEOUT_S`); a child also gets
  SIGTERM if the supervisor dies (``PR_SET_PDEATHSIG`` on Linux).

stdout: one JSON line per child start (``{"worker", "pid", "serving": true}``), and at the end one JSON
summary: every child's robots merged, as one worker's summary is.
"""

from __future__ import annotations

import ctypes
import json
import logging
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

log = logging.getLogger("progvlm.cloud.fleet")

START_DEADLINE_S = 180.0
"""A child must print its serving line within this (imports and the token counter's encoding load first)."""
BACKOFF_S = 0.5
BACKOFF_MAX_S = 30.0
STEADY_S = 60.0
"""A child that served this long before it died is restarted after the first back-off step again."""
STOP_TIMEOUT_S = 30.0
SUPERVISOR_ONLY = ("--processes", "--worker", "--report")
"""Options the supervisor sets per child instead of passing them on."""


def child_argv(argv: list[str]) -> list[str]:
    """``argv`` without the options the supervisor sets per child (``--opt value`` or ``--opt=value``)."""
    out: list[str] = []
    skip = False
    for arg in argv:
        if skip:
            skip = False
            continue
        name = arg.split("=", 1)[0]
        if name in SUPERVISOR_ONLY:
            skip = "=" not in arg
            continue
        out.append(arg)
    return out


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM when the supervisor dies (Linux), so no worker outlives it."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # 1 = PR_SET_PDEATHSIG
    except OSError:
        pass


@dataclass
class Child:
    """One supervised worker process."""

    worker: str
    report: Path
    proc: subprocess.Popen[str] | None = None
    started_s: float = 0.0
    serving: threading.Event = field(default_factory=threading.Event)
    backoff_s: float = BACKOFF_S
    next_start_s: float = 0.0
    starts: int = 0


class Supervisor:
    """Starts, watches and restarts ``processes`` children of ``progvlm cloud serve``."""

    def __init__(self, worker: str, processes: int, argv: list[str], report_dir: Path) -> None:
        self.argv = child_argv(argv)
        self.processes = processes
        self.children = [Child(f"{worker}-{k}", report_dir / f"{worker}-{k}.json") for k in range(processes)]
        self._out = threading.Lock()

    def _cmd(self, c: Child) -> list[str]:
        return [sys.executable, "-m", "progvlm.cloud.node", "serve", *self.argv, "--worker", c.worker,
                "--expect-workers", str(self.processes), "--report", str(c.report)]

    def _start(self, c: Child) -> None:
        c.serving.clear()
        c.proc = subprocess.Popen(self._cmd(c), stdout=subprocess.PIPE, text=True, preexec_fn=_die_with_parent)
        c.started_s, c.starts = time.monotonic(), c.starts + 1
        threading.Thread(target=self._read, args=(c, c.proc), name=f"out-{c.worker}", daemon=True).start()

    def _read(self, c: Child, proc: subprocess.Popen[str]) -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            try:
                msg = json.loads(line)
            except ValueError:
                continue
            if isinstance(msg, dict) and msg.get("serving"):
                c.serving.set()
                with self._out:
                    print(json.dumps({"worker": c.worker, "pid": proc.pid, "epoch": msg.get("epoch"),
                                      "start": c.starts, "serving": True}), flush=True)

    def _check(self, c: Child, stopping: threading.Event) -> None:
        now = time.monotonic()
        if c.proc is None:
            if now >= c.next_start_s and not stopping.is_set():
                self._start(c)
            return
        code = c.proc.poll()
        if code is None and not c.serving.is_set() and now - c.started_s > START_DEADLINE_S:
            log.error("worker %s did not start serving within %.0f s: killing it", c.worker, START_DEADLINE_S)
            c.proc.kill()
            code = c.proc.wait()
        if code is None or stopping.is_set():
            return
        lived = now - c.started_s
        c.backoff_s = BACKOFF_S if lived >= STEADY_S else c.backoff_s
        log.error("worker %s (pid %d) exited with code %s after %.1f s: restarting it in %.1f s", c.worker,
                  c.proc.pid, code, lived, c.backoff_s)
        c.proc, c.next_start_s = None, now + c.backoff_s
        c.backoff_s = min(BACKOFF_MAX_S, 2 * c.backoff_s)

    def run(self, stopping: threading.Event) -> None:
        """Supervise until ``stopping`` is set, then stop every child."""
        while not stopping.is_set():
            for c in self.children:
                self._check(c, stopping)
            stopping.wait(0.1)
        self.stop()

    def stop(self) -> None:
        live = [c.proc for c in self.children if c.proc is not None and c.proc.poll() is None]
        for proc in live:
            proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + STOP_TIMEOUT_S
        for proc in live:
            try:
                proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.error("worker pid %d did not stop within %.0f s: killing it", proc.pid, STOP_TIMEOUT_S)
                proc.kill()
                proc.wait(10)

    def summary(self, worker: str) -> dict[str, Any]:
        """Every child's report merged: a robot is the entry of the child that planned most for it (with its
        ``worker``), carrying every child's plan latencies for it (a takeover splits them)."""
        robots: dict[str, Any] = {}
        workers: list[str] = []
        for c in self.children:
            if not c.report.exists():
                continue  # it died before it could write one
            report = json.loads(c.report.read_text())
            workers.append(c.worker)
            for robot, entry in report["robots"].items():
                entry["worker"] = c.worker
                prev = robots.get(robot)
                if prev is None:
                    robots[robot] = entry
                    continue
                # Every child has a desk for every robot it sees; the one that planned most served it.
                keep, other = (entry, prev) if entry["plans"] > prev["plans"] else (prev, entry)
                keep["plan_s"] = [*other["plan_s"], *keep["plan_s"]]
                keep["plans"] = len(keep["plan_s"])
                robots[robot] = keep
        return {"worker": worker, "processes": self.processes, "workers": workers,
                "starts": {c.worker: c.starts for c in self.children}, "robots": robots}


def supervise(worker: str, processes: int, argv: list[str], report: Path | None) -> int:
    """Run P children until SIGTERM/SIGINT; print (and write to ``report``) the merged summary."""
    stopping = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stopping.set())
    with tempfile.TemporaryDirectory(prefix="progvlm-serve-") as d:
        sup = Supervisor(worker, processes, argv, Path(d))
        sup.run(stopping)
        summary = sup.summary(worker)
    print(json.dumps(summary), flush=True)
    if report is not None:
        report.write_text(json.dumps(summary, indent=1))
    return 0
