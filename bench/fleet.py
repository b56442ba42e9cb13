"""``progvlm bench fleet``: how many robots ``progvlm cloud serve`` serves, and at what cost.

    progvlm bench fleet --robots 1,4,10,20 --samples 60 [--processes 1,2] [--goal-s 0.05] [--json]

For each N in ``--robots`` and each P in ``--processes`` (side by side: every P at one N before the next
N), rounds run until ``--samples`` plans were timed: a round starts N stub edges in this process
(:class:`~progvlm.bench.stub_edge.StubFleet`: each robot's scene every 0.2 s and after each goal, a goal run
in ``--goal-s``, 0.05 s by default, the real edge's lease) and a fresh ``progvlm cloud serve --processes P``
subprocess with the offline backend (P = 1: one worker; more: a supervisor and P workers), waits until the
workers hold every robot's lease, submits one docking task per robot at once, and waits for every task to
end. Measured per (N, P), the processes' figures summed (supervisor and workers):

* planning latency, from a scene handed to a robot's planner to its goal leaving (the worker's own
  figures, pooled over every robot of every round): p50, p99, and p99 over the single-robot p99 at the
  same P when N = 1 is in the list (the goal: at least 20 robots within 2x);
* the workers' CPU seconds after start-up (imports and discovery are not the robots' cost), per
  robot-task and as a share of one core over the rounds' wall time;
* the peak RSS (VmHWM, summed over the processes), and its growth per robot over the smallest N at the
  same P;
* the spread: the most robots one worker process planned for (N / P when they are shared evenly);
* the scene backlog: scenes the worker received per second while it served (from holding every lease to
  its stop; every robot's, each decoded on arrival), and scenes it missed (gaps in each edge's scene seq:
  lost, or dropped by a subscriber that could not keep up).

Every task should end ``done``; ``tasks_done`` says how many did. The machine's load average is printed
with each N: the worker shares the cores with the stub edges and anything else running.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path

from progvlm.bench.stub_edge import ENDED, StubFleet
from progvlm.cloud.fleet import MAX_PROCESSES
from progvlm.common.bus import Bus
from progvlm.common.demo import free_port
from progvlm.common.errors import ProgvlmError
from progvlm.common.settings import SessionSettings

START_TIMEOUT_S = 120.0
"""How long a round waits for the worker to hold every robot's lease."""
TASK_TIMEOUT_S = 600.0


@dataclass(frozen=True)
class Round:
    """One round: N robots, one task each."""

    states: list[str]
    wall_s: float
    cpu_s: float
    rss_mib: float
    plan_s: list[float]
    scenes_received: int
    scenes_missed: int
    life_s: float
    most_per_process: int
    """The most robots one worker process planned for."""


@dataclass(frozen=True)
class FleetFigure:
    """The figures for one N, over every round."""

    robots: int
    processes: int
    rounds: int
    tasks_done: int
    tasks: int
    plans: int
    plan_p50_s: float | None
    plan_p99_s: float | None
    worker_cpu_s_per_robot_task: float
    worker_cpu_share: float
    worker_peak_rss_mib: float
    scenes_per_s: float
    scenes_missed: int
    most_robots_per_process: int
    load: float


def proc_cpu_rss(pid: int) -> tuple[float, float]:
    """(utime + stime in s, VmHWM in MiB) of a live process, from /proc (Linux)."""
    stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    cpu = (int(stat[11]) + int(stat[12])) / os.sysconf("SC_CLK_TCK")
    hwm_kib = next(int(line.split()[1]) for line in Path(f"/proc/{pid}/status").read_text().splitlines()
                   if line.startswith("VmHWM"))
    return cpu, hwm_kib / 1024


def serve_cmd(port: int, state_dir: Path, report: Path, processes: int = 1) -> list[str]:
    """The service under test: ``progvlm cloud serve`` with the offline backend, connected to the stub edges."""
    return [sys.executable, "-m", "progvlm.cloud.node", "serve", "--worker", "bench", "--vlm", "offline",
            "--state-dir", str(state_dir), "--mode", "peer", "--connect", f"tcp/127.0.0.1:{port}",
            "--log-level", "WARNING", "--report", str(report), "--processes", str(processes)]


def _child_pids(proc: subprocess.Popen[str], pids: set[int]) -> None:
    """The supervisor's stdout: a ``{"pid", "serving"}`` line per worker it started."""
    assert proc.stdout is not None
    for line in proc.stdout:
        try:
            msg = json.loads(line)
        except ValueError:
            continue
        if isinstance(msg, dict) and msg.get("serving") and "pid" in msg:
            pids.add(int(msg["pid"]))


def cpu_rss(pids: set[int]) -> tuple[float, float]:
    """CPU s and VmHWM MiB summed over ``pids``."""
    figures = [proc_cpu_rss(pid) for pid in sorted(pids)]
    return sum(c for c, _ in figures), sum(r for _, r in figures)


def one_round(n: int, tmp: Path, goal_s: float = 0.05, processes: int = 1) -> Round:
    port = free_port()
    robots = [f"fr3-{k}" for k in range(n)]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    with Bus(SessionSettings(mode="peer", listen=[f"tcp/127.0.0.1:{port}"])) as bus:
        fleet = StubFleet(bus, robots, exec_s=goal_s)
        worker = subprocess.Popen(serve_cmd(port, tmp / "state", tmp / "report.json", processes),
                                  stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env, text=True)
        pids = {worker.pid}
        threading.Thread(target=_child_pids, args=(worker, pids), daemon=True).start()
        born = time.monotonic()
        try:
            deadline = time.monotonic() + START_TIMEOUT_S
            while not fleet.owned() or (processes > 1 and len(pids) < processes + 1):
                if worker.poll() is not None or time.monotonic() > deadline:
                    raise ProgvlmError(f"the workers did not take all {n} robots (exit code {worker.poll()})")
                time.sleep(0.05)  # polling the leases
            pids = set(pids)  # the workers serving now: a restarted one would be a failure, not a cost
            cpu0, _ = cpu_rss(pids)
            t0 = time.monotonic()
            born = t0  # serving from here (its desks subscribed while they claimed: their few scenes count too)
            for r in robots:
                fleet.submit(r, "t", timeout_s=START_TIMEOUT_S)
            states: list[str] = [fleet.wait_state(r, "t", ENDED, TASK_TIMEOUT_S).state for r in robots]
            wall = time.monotonic() - t0
            cpu, rss = cpu_rss(pids)
        finally:
            life = time.monotonic() - born
            worker.send_signal(signal.SIGTERM)
            try:
                worker.wait(60)
            except subprocess.TimeoutExpired:
                worker.kill()
                worker.wait(10)
            fleet.stop()
    report = json.loads((tmp / "report.json").read_text())
    served = report["robots"].values()
    per_worker = Counter(str(r.get("worker", "bench")) for r in served if r["plans"])
    plan_s = [float(x) for r in served for x in r["plan_s"]]
    return Round(states=states, wall_s=wall, cpu_s=cpu - cpu0, rss_mib=rss, plan_s=plan_s,
                 scenes_received=sum(int(r["scenes_received"]) for r in served),
                 scenes_missed=sum(int(r["scenes_missed"]) for r in served), life_s=life,
                 most_per_process=max(per_worker.values(), default=0))


def quantile(sorted_xs: list[float], f: float) -> float:
    """The ``f`` quantile of sorted values (nearest rank, no interpolation)."""
    return sorted_xs[min(len(sorted_xs) - 1, int(f * len(sorted_xs)))]


def measure(n: int, samples: int, goal_s: float = 0.05, processes: int = 1) -> FleetFigure:
    """Rounds of N robots on P processes until ``samples`` plans were timed (at least one round)."""
    rounds: list[Round] = []
    while not rounds or sum(len(r.plan_s) for r in rounds) < samples:
        with tempfile.TemporaryDirectory(prefix="progvlm-fleet-") as d:
            rounds.append(one_round(n, Path(d), goal_s, processes))
    lat = sorted(x for r in rounds for x in r.plan_s)
    tasks = n * len(rounds)
    cpu, wall = sum(r.cpu_s for r in rounds), sum(r.wall_s for r in rounds)
    return FleetFigure(
        robots=n, processes=processes, rounds=len(rounds),
        tasks_done=sum(s == "done" for r in rounds for s in r.states), tasks=tasks,
        plans=len(lat), plan_p50_s=round(quantile(lat, 0.5), 4) if lat else None,
        plan_p99_s=round(quantile(lat, 0.99), 4) if lat else None,
        worker_cpu_s_per_robot_task=round(cpu / tasks, 3), worker_cpu_share=round(cpu / wall, 3),
        worker_peak_rss_mib=round(max(r.rss_mib for r in rounds), 1),
        scenes_per_s=round(sum(r.scenes_received for r in rounds) / sum(r.life_s for r in rounds), 1),
        scenes_missed=sum(r.scenes_missed for r in rounds),
        most_robots_per_process=max(r.most_per_process for r in rounds), load=round(os.getloadavg()[0], 1))


def summarise(figures: list[FleetFigure], samples: int) -> dict[str, object]:
    """The JSON object: every (N, P)'s figures and, per P (the outer key), each N's p99 over the single-robot
    p99 (when N = 1 was measured) and its peak RSS growth per robot over the smallest N."""
    out: dict[str, object] = {"samples": samples, "fleet": [asdict(f) for f in figures]}
    ratios: dict[str, dict[str, float]] = {}
    per_robot: dict[str, dict[str, float]] = {}
    for procs in sorted({f.processes for f in figures}):
        at_p = [f for f in figures if f.processes == procs]
        single = next((f for f in at_p if f.robots == 1), None)
        if single is not None and single.plan_p99_s:
            ratios[str(procs)] = {str(f.robots): round(f.plan_p99_s / single.plan_p99_s, 2)
                                  for f in at_p if f.plan_p99_s is not None}
        smallest = min(at_p, key=lambda f: f.robots)
        per_robot[str(procs)] = {str(f.robots): round((f.worker_peak_rss_mib - smallest.worker_peak_rss_mib)
                                                      / (f.robots - smallest.robots), 2)
                                 for f in at_p if f.robots > smallest.robots}
    if ratios:
        out["p99_over_single"] = ratios
    out["rss_mib_per_robot"] = per_robot
    return out


def _ms(x: float | None) -> str:
    return "-" if x is None else f"{x * 1e3:.0f}"


def _num(x: object) -> str:
    return "-" if x is None else f"{x:.2f}"


def parse_robots(text: str) -> list[int]:
    try:
        counts = [int(x) for x in text.split(",")]
    except ValueError:
        counts = []
    if not counts or min(counts) < 1:
        raise argparse.ArgumentTypeError(f"--robots must be positive counts like 1,4,10,20, got {text!r}")
    return counts


def parse_processes(text: str) -> list[int]:
    try:
        counts = [int(x) for x in text.split(",")]
    except ValueError:
        counts = []
    if not counts or min(counts) < 1 or max(counts) > MAX_PROCESSES:
        raise argparse.ArgumentTypeError(f"--processes must be counts within [1, {MAX_PROCESSES}] like 1,2, "
                                         f"got {text!r}")
    return counts


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="progvlm bench fleet", description=__doc__.split("\n\n")[0])
    p.add_argument("--robots", type=parse_robots, default=[1, 4, 10, 20], help="robot counts, comma-separated")
    p.add_argument("--samples", type=int, default=60, help="plans timed per robot count (whole rounds, at least one)")
    p.add_argument("--processes", type=parse_processes, default=[1],
                   help="worker process counts (progvlm cloud serve --processes), comma-separated")
    p.add_argument("--goal-s", type=float, default=0.05, help="how long each stub edge takes to run a goal, s")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    args = p.parse_args(argv)
    if args.samples < 1:
        p.error(f"--samples must be at least 1, got {args.samples}")
    if not 0 <= args.goal_s <= 60:
        p.error(f"--goal-s must be within [0, 60] s, got {args.goal_s}")
    # Every round ends by stopping its worker, so each edge's "owner is gone: the lease is free" is expected.
    logging.getLogger("progvlm.edge.lease").setLevel(logging.ERROR)
    figures = [measure(n, args.samples, args.goal_s, procs) for n in args.robots for procs in args.processes]
    res = summarise(figures, args.samples)
    ratio: dict[str, dict[str, float]] = res.get("p99_over_single", {})  # type: ignore[assignment]
    per_robot: dict[str, dict[str, float]] = res["rss_mib_per_robot"]  # type: ignore[assignment]
    print(f"progvlm cloud serve --processes P (offline backend), N stub edges (goals of {args.goal_s:g} s), "
          "one docking task per robot at once;")
    print("plan latency = scene handed to a robot's planner -> its goal sent, pooled over robots and rounds; "
          "CPU and RSS summed over the processes")
    print(f"  {'robots':>6} {'P':>2} {'tasks done':>10} {'plans':>5} {'p50 ms':>6} {'p99 ms':>6} {'p99/1':>5} "
          f"{'CPU s/task':>10} {'CPU share':>9} {'RSS MiB':>7} {'MiB/robot':>9} {'scenes/s':>8} "
          f"{'missed':>6} {'most/P':>6} {'load':>5}")
    for f in figures:
        n, procs = str(f.robots), str(f.processes)
        print(f"  {f.robots:>6} {f.processes:>2} {f'{f.tasks_done}/{f.tasks}':>10} {f.plans:>5} "
              f"{_ms(f.plan_p50_s):>6} {_ms(f.plan_p99_s):>6} {_num(ratio.get(procs, {}).get(n)):>5} "
              f"{f.worker_cpu_s_per_robot_task:>10.2f} {f.worker_cpu_share:>9.2f} {f.worker_peak_rss_mib:>7.0f} "
              f"{_num(per_robot.get(procs, {}).get(n)):>9} {f.scenes_per_s:>8.1f} {f.scenes_missed:>6} "
              f"{f.most_robots_per_process:>6} {f.load:>5.1f}")
    print("  goal: >= 20 robots with p99 within 2x the single-robot p99 and every task done")
    if args.json:
        print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
