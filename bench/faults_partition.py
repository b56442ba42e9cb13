"""``progvlm bench faults --only partition``: network partitions between edge and cloud at a 1 s lease.

    progvlm bench faults --only partition --partition-runs 5 --partition-seconds 5 30 --json

Needs root and iproute2 (it makes two network namespaces joined by a veth pair, TEST-NET-1 addresses, and
deletes them after each run; without them the campaign reports ``missing``)::

    [ns edge] progvlm router, progvlm sim --edge-only, progvlm tap   veth 192.0.2.1  <-->  192.0.2.2  [ns cloud] progvlm cloud

Every session uses a 1 s link lease, and the cloud and the tap are Zenoh clients of the router, as
deploy/cloud.json5 has it. As peers (the mode without ``--mode``), the cloud and the edge also open a direct
transport to each other after gossip, and when both connect at once it carries two TCP links; at a cut one
link expired at the lease but the other only 10 or 20 s later by Zenoh 1.10's own log ("expired after 1000
milliseconds"), and the edge's token stayed until then: the cloud saw the edge go 10.8-21 s after the cut,
or at the link's return. A client has one link, to the router.

A run starts a lockstep connector-docking episode, waits for the edge's first answered goal, cuts the veth
(``ip link set ... down``) after a random 0-3 s, restores it after the partition's length, and waits for both
processes to end, watching for progress: a scene, a goal logged, an action's feedback or result, as the tap
(on the edge's side of the cut) sees the edge send them. A run with no progress event for
``--partition-stall`` seconds is a ``hang`` (its processes are killed); one still progressing at
``--partition-deadline`` is ``slow``; each verdict is logged on stderr when it is reached. Figures per partition length:

* outcomes: the episode's success and end reason, the cloud's exit code (0 done; 4: the edge was gone past
  ``--edge-timeout``); the 5 s runs must succeed, the 30 s runs resume (succeed) or end with exit code 4;
* ``stale``: goals the edge accepted after the link was back that were planned on a scene older than the
  newest scene the edge had published before the link came back (goal 0);
* ``hangs``: runs with no progress for ``--partition-stall`` s (goal 0); ``slow``: runs still progressing at
  the deadline;
* ``presence``: how late each side logged the other's token going (after the cut) and coming back (after
  the restore), and the load average at each run's start and end.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import queue
import random
import select
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Any

from progvlm.sim.launch import lockstep_cloud_timeouts

EDGE_ADDR, CLOUD_ADDR = "192.0.2.1", "192.0.2.2"
PROGVLM = (sys.executable, "-m", "progvlm.common.cli")
LEASE_MS = "1000"


def add_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("partition")
    g.add_argument("--partition-runs", type=int, default=5, help="runs per partition length (default 5)")
    g.add_argument("--partition-seconds", type=float, nargs="+", default=[5.0, 30.0], metavar="S",
                   help="partition lengths, s (default 5 30)")
    g.add_argument("--partition-task", default="connector-docking")
    g.add_argument("--partition-edge-timeout", type=float, default=20.0,
                   help="the cloud's --edge-timeout: how long it holds for a gone edge, s (default 20)")
    g.add_argument("--partition-deadline", type=float, default=600.0,
                   help="a run still progressing by then is slow, s (default 600)")
    g.add_argument("--partition-stall", type=float, default=180.0,
                   help="a run with no progress event (scene, goal, motion) for this long is a hang, s (default 180)")
    g.add_argument("--partition-seed", type=int, default=0)


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)


def cannot_run() -> str | None:
    if shutil.which("ip") is None:
        return "iproute2 ('ip') is not installed"
    if os.geteuid() != 0:
        return "network namespaces need root"
    return None


class _Namespaces:
    def __init__(self) -> None:
        tag = uuid.uuid4().hex[:6]
        self.edge, self.cloud, self.veth_e, self.veth_c = f"pv-pe-{tag}", f"pv-pc-{tag}", f"pvpe{tag}", f"pvpc{tag}"

    def __enter__(self) -> _Namespaces:
        _ip("netns", "add", self.edge)
        _ip("netns", "add", self.cloud)
        _ip("link", "add", self.veth_e, "type", "veth", "peer", "name", self.veth_c)
        _ip("link", "set", self.veth_e, "netns", self.edge)
        _ip("link", "set", self.veth_c, "netns", self.cloud)
        for ns, dev, addr in [(self.edge, self.veth_e, EDGE_ADDR), (self.cloud, self.veth_c, CLOUD_ADDR)]:
            _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        return self

    def cut(self, down: bool) -> None:
        _ip("-n", self.edge, "link", "set", self.veth_e, "down" if down else "up")

    def __exit__(self, *_exc: object) -> None:
        for ns in (self.edge, self.cloud):
            pids = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True).stdout.split()
            for pid in pids:
                subprocess.run(["kill", "-9", pid], capture_output=True)
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


PROGRESS = frozenset({"scene_graph", "goal_log", "action_feedback", "action_result"})
"""What the edge sends as an episode advances: a scene, a goal accepted or refused, a motion's feedback or end."""


def say(text: str) -> None:
    """A line on stderr for whoever watches the campaign run (the figures come at the end)."""
    print(f"partition: {text}", file=sys.stderr, flush=True)


def verdict(now: float, last_progress: float, deadline: float, stall_s: float) -> str | None:
    """Whether a run whose processes are still up is over: ``hang`` (no progress event for more than
    ``stall_s``), ``slow`` (progressing, but ``deadline`` passed), or None (keep waiting)."""
    if now - last_progress > stall_s:
        return "hang"
    if now >= deadline:
        return "slow"
    return None


def _readline(proc: subprocess.Popen[str], timeout_s: float) -> str:
    """A process's next stdout line, or "" after ``timeout_s``."""
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
    return proc.stdout.readline() if ready else ""


class _Tap:
    """``progvlm tap`` lines, stamped on arrival."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.last_progress = time.monotonic()
        """When the tap last saw a :data:`PROGRESS` message (monotonic)."""
        self.lines: list[tuple[float, dict[str, Any]]] = []
        self.q: queue.Queue[dict[str, Any]] = queue.Queue()
        self.lock = threading.Lock()
        threading.Thread(target=self._read, args=(proc,), daemon=True).start()

    def _read(self, proc: subprocess.Popen[str]) -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if not line.startswith("{"):
                continue
            try:
                entry = json.loads(line)
            except json.JSONDecodeError:
                continue
            now = time.monotonic()
            with self.lock:
                self.lines.append((now, entry))
                if entry.get("schema") in PROGRESS:
                    self.last_progress = now
            self.q.put(entry)

    def of(self, schema: str) -> list[tuple[float, dict[str, Any]]]:
        with self.lock:
            return [(t, e) for t, e in self.lines if e.get("schema") == schema]


def _stale(tap: _Tap, t_restored: float) -> list[str]:
    """Goals accepted after ``t_restored`` planned on a scene older than the newest one published before it."""
    before = [e["seq"] for t, e in tap.of("scene_graph") if t <= t_restored]
    newest = max(before) if before else -1
    return [e["body"]["goal_id"] for t, e in tap.of("goal_log")
            if t > t_restored and e["body"].get("accepted") and int(e["body"]["scene_seq"]) < newest]


_EVENTS = {"cloud_saw_edge_gone": "the edge is gone", "cloud_saw_edge_back": "the edge is back",
           "edge_saw_cloud_gone": "went away; holding", "edge_saw_cloud_back": "is back; holding ends"}
"""What each side logs when the other's presence token goes or comes back (cloud/zenoh_link.py,
edge/control/server.py)."""


def presence_delays(log_path: Path, cut_at: float, restored_at: float) -> dict[str, float | None]:
    """Seconds from the cut (a ``gone`` line) or the restore (a ``back`` line) to the first such line of
    each process's log after it: how late each side saw the other's liveliness token go or come back."""
    out: dict[str, float | None] = dict.fromkeys(_EVENTS)
    if not log_path.exists():
        return out
    for line in log_path.read_text(errors="replace").splitlines():
        for name, text in _EVENTS.items():
            if out[name] is not None or text not in line:
                continue
            try:
                t = datetime.datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f").timestamp()
            except ValueError:
                continue
            ref = cut_at if name.endswith("gone") else restored_at
            if t >= ref - 0.05:  # logs stamp to the ms; the cut's own stamp is taken right after the ip call
                out[name] = round(t - ref, 2)
    return out


def one_run(seconds: float, seed: int, args: argparse.Namespace, rng: random.Random, out: Path) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    procs: list[subprocess.Popen[str]] = []
    logs = (out / "processes.log").open("w")

    def run(ns: str, *cmd: str, stdout: Any = None) -> subprocess.Popen[str]:
        p = subprocess.Popen(["ip", "netns", "exec", ns, *cmd], stdout=stdout or logs, stderr=logs, text=True,
                             env={**os.environ, "PYTHONUNBUFFERED": "1"})
        procs.append(p)
        return p

    result: dict[str, Any] = {"seconds": seconds, "seed": seed, "load_start": round(os.getloadavg()[0], 1)}
    with _Namespaces() as ns:
        try:
            router = run(ns.edge, *PROGVLM, "router", "--listen", "tcp/0.0.0.0:7447", "--lease-ms", LEASE_MS,
                         stdout=subprocess.PIPE)
            if "listening" not in _readline(router, 60.0):
                raise RuntimeError("the router did not say it was listening within 60 s")
            tap = _Tap(run(ns.edge, *PROGVLM, "tap", "progvlm/**", "--connect", "tcp/127.0.0.1:7447",
                           "--mode", "client", "--lease-ms", LEASE_MS, stdout=subprocess.PIPE))
            edge = run(ns.edge, *PROGVLM, "sim", "--task", args.partition_task, "--seed", str(seed), "--edge-only",
                       "--connect", "tcp/127.0.0.1:7447", "--lease-ms", LEASE_MS, "--out", str(out / "edge"),
                       "--no-keyframes", "--quiet", "--timeout", str(args.partition_deadline))
            cloud = run(ns.cloud, *PROGVLM, "cloud", "--vlm", "offline", "--state-dir", str(out / "cloud-state"),
                        "--connect", f"tcp/{EDGE_ADDR}:7447", "--mode", "client", "--lease-ms", LEASE_MS,
                        "--on-new-edge", "exit",
                        "--edge-timeout", str(args.partition_edge_timeout), "--report", str(out / "cloud.json"),
                        *lockstep_cloud_timeouts(args.partition_deadline),
                        # The first scene took 45-60 s of wall at load 10-25 (perception on a shared host), past
                        # the lockstep 60 s; a lockstep world does not move while the cloud waits.
                        "--scene-timeout", "240")
            t0 = time.monotonic()
            deadline = t0 + args.partition_deadline
            while not any(e["body"].get("accepted") for _, e in tap.of("goal_log")):
                if time.monotonic() > min(deadline, t0 + 300) or cloud.poll() is not None or edge.poll() is not None:
                    raise RuntimeError("no goal was accepted within 300 s before the partition")
                time.sleep(0.05)  # polling the tap's lines
            time.sleep(rng.uniform(0.0, 3.0))
            ns.cut(True)
            t_cut, cut_at = time.monotonic(), time.time()
            say(f"{seconds:g} s seed {seed}: link cut {t_cut - t0:.1f} s after start (load {os.getloadavg()[0]:.1f})")
            time.sleep(seconds)  # deliberate: the partition's length
            ns.cut(False)
            t_restored, restored_at = time.monotonic(), time.time()
            say(f"{seconds:g} s seed {seed}: link restored; waiting for both processes to end (hang: no progress "
                f"for {args.partition_stall:g} s; slow: still progressing {args.partition_deadline:g} s after start)")
            over = "ended"
            while any(p.poll() is None for p in (cloud, edge)):
                now = time.monotonic()
                v = verdict(now, max(tap.last_progress, t_restored), deadline, args.partition_stall)
                if v is not None:
                    over = v
                    quiet = now - max(tap.last_progress, t_restored)
                    say(f"{seconds:g} s seed {seed}: {v}: the last progress event was {quiet:.0f} s ago, "
                        f"{now - t_restored:.0f} s after the restore; ending the run")
                    break
                time.sleep(1.0)  # polling the processes and the tap's progress stamp
            hang = over == "hang"
            ep_dir = next((out / "edge").glob("ep*"), None)
            ep = json.loads((ep_dir / "episode.json").read_text()) if ep_dir and (ep_dir / "episode.json").exists() \
                else {}
            result.update({
                # The edge's own --timeout is the deadline too: an episode it ended as "timeout" was slow.
                "hang": hang, "slow": over == "slow" or (not hang and ep.get("end_reason") == "timeout"),
                "cloud_exit": cloud.returncode, "edge_exit": edge.returncode,
                "success": ep.get("success"), "end_reason": ep.get("end_reason"),
                "stale": _stale(tap, t_restored), "cut_after_s": round(t_cut - t0, 1),
                "ended_after_restore_s": round(time.monotonic() - t_restored, 1),
                "load_end": round(os.getloadavg()[0], 1),
            })
            logs.flush()
            result["presence"] = presence_delays(out / "processes.log", cut_at, restored_at)
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
                    p.wait(5)
            logs.close()
    return result


def ok(r: dict[str, Any]) -> bool:
    """The run's outcome meets the goal: 5 s runs succeed; longer runs succeed or end clearly (exit 4)."""
    if r.get("hang") or r.get("slow") or r.get("stale") or "error" in r:
        return False
    if r["seconds"] <= 5.0:
        return bool(r.get("success")) and r.get("cloud_exit") == 0
    return (bool(r.get("success")) and r.get("cloud_exit") == 0) or r.get("cloud_exit") == 4


def _span(values: list[float | None]) -> list[float] | None:
    """[min, max] of the values that are there, or None."""
    got = [v for v in values if v is not None]
    return [min(got), max(got)] if got else None


def run(args: argparse.Namespace) -> dict[str, Any]:
    reason = cannot_run()
    if reason:
        return {"status": "missing", "reason": reason}
    rng = random.Random(args.partition_seed)
    root = Path(tempfile.mkdtemp(prefix="progvlm-partition-"))
    runs: list[dict[str, Any]] = []
    for seconds in args.partition_seconds:
        for k in range(args.partition_runs):
            try:
                r = one_run(seconds, k, args, rng, root / f"p{seconds:g}s-{k}")
            except Exception as exc:  # noqa: BLE001 - a broken run is this campaign's figure
                r = {"seconds": seconds, "seed": k, "error": f"{type(exc).__name__}: {exc}"}
            r["ok"] = ok(r)
            runs.append(r)
            say(f"{seconds:g} s seed {k}: " + json.dumps(r, default=str))  # each run's figures as it ends
    by_len = {}
    for seconds in args.partition_seconds:
        rs = [r for r in runs if r["seconds"] == seconds]
        by_len[f"{seconds:g}s"] = {
            "runs": len(rs), "ok": sum(r["ok"] for r in rs), "success": sum(bool(r.get("success")) for r in rs),
            "ended_clearly": sum(r.get("cloud_exit") == 4 for r in rs), "hangs": sum(bool(r.get("hang")) for r in rs),
            "slow": sum(bool(r.get("slow")) for r in rs),
            "stale": sum(len(r.get("stale", [])) for r in rs), "errors": sum("error" in r for r in rs),
            "presence_s": {k: _span([r.get("presence", {}).get(k) for r in rs]) for k in _EVENTS},
            "load": _span([x for r in rs for x in (r.get("load_start"), r.get("load_end"))]),
        }
    return {"by_length": by_len, "runs": runs, "runs_dir": str(root), "pass": all(r["ok"] for r in runs)}


def figures(result: dict[str, Any]) -> list[str]:
    lines = [f"partition {k} at a 1 s lease: {v['ok']}/{v['runs']} as required (succeeded {v['success']}, ended "
             f"with exit 4 {v['ended_clearly']}), stale goals executed {v['stale']}, hangs {v['hangs']}, "
             f"slow {v['slow']}, errors {v['errors']}; token gone/back seen after (s, min-max) {v['presence_s']}; "
             f"load {v['load']}" for k, v in result["by_length"].items()]
    lines += [f"partition:   {r['seconds']:g} s seed {r['seed']}: " + "  ".join(
        f"{k}={r[k]}" for k in ("success", "end_reason", "cloud_exit", "hang", "slow", "stale", "error", "presence",
                                "ended_after_restore_s", "load_start", "load_end")
        if k in r)
        for r in result["runs"]]
    return lines


def main(argv: list[str] | None = None) -> int:
    from progvlm.bench.faults import campaign_main  # the verb's module, which loads this one by name

    return campaign_main("partition", argv)


if __name__ == "__main__":
    raise SystemExit(main())
