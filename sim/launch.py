"""``progvlm sim``: whole episodes on one host, edge and cloud as separate processes over Zenoh.

    progvlm sim --task connector-docking --episodes 3 --seed 0 --vlm offline --out runs/dock

Each episode spawns the sim+edge process (:mod:`progvlm.sim.episode`) and the cloud
process (``progvlm cloud``), which talk over Zenoh on a loopback port exactly as they
would across machines; this launcher is the hub they connect to, records every message
into ``episode.mcap`` (:mod:`progvlm.common.recording`) and shows live progress. Under ``--out`` it leaves per episode
the recording, keyframes, ``episode.gif`` and ``episode.json``, plus ``summary.json``
with TSR, MSR, TPSR, SLPC, final insertion errors, VLM calls, tokens, wall and sim time.
"""

from __future__ import annotations

import argparse
import json
import logging
import multiprocessing as mp
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from contextlib import AbstractContextManager, nullcontext
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from progvlm.common import keys as K
from progvlm.common import streams
from progvlm.common.bus import Bus
from progvlm.common.demo import free_port
from progvlm.common.errors import ConfigError
from progvlm.common.messages import ActionResult, TaskMemorySnapshot
from progvlm.common.recorder import MessageRecorder
from progvlm.common.settings import SessionSettings
from progvlm.edge.control.config import SIM_DYNAMICS_FACTOR
from progvlm.edge.spatial.config import SpatialConfig
from progvlm.edge.spatial.masks import SEGMENTERS
from progvlm.sim.episode import EpisodeSpec, run_sim_edge
from progvlm.sim.faults import FaultConfig
from progvlm.sim.fleet_launch import run_fleet
from progvlm.sim.metrics import summarize
from progvlm.sim.tasks import check_seeds, task_names

ABLATIONS = ("no-memory", "no-dual-layer", "no-interaction")


log = logging.getLogger("progvlm.sim.launch")
CLOUD_EXIT_MARGIN_S = 5.0
"""After the cloud process exits, the edge has the episode's cloud grace plus this to end by itself before the
launcher stops it."""
EDGE_STOP_S = 60.0
"""How long a stopped edge gets to score and write its results (it idles the sim 1 s and renders a keyframe)."""
CLOUD_CMD = (sys.executable, "-m", "progvlm.common.cli", "cloud")
"""The cloud process is ``progvlm cloud`` itself: a plain subprocess, so it imports nothing of the simulator."""


class Progress:
    """One status line per episode: subtask, mode, attempt, goals, elapsed."""

    def __init__(self, label: str, quiet: bool) -> None:
        self.label, self.quiet = label, quiet
        self.t0 = time.monotonic()
        self.text = "waiting for edge and cloud"
        self.results = 0
        self._lock = threading.Lock()

    def on_memory(self, _k: str, snap: Any) -> None:
        assert isinstance(snap, TaskMemorySnapshot)
        n_done = sum(s.status == "done" for s in snap.subtasks)
        active = next((s for s in snap.subtasks if s.id == snap.active_subtask), None)
        mode = snap.history_tail[-1].mode if snap.history_tail else "coarse"
        bar = "#" * n_done + "." * (len(snap.subtasks) - n_done)
        sub = f"{active.id} attempt {active.attempts}" if active else ("done" if snap.done else "-")
        with self._lock:
            self.text = f"[{bar}] {sub} mode={mode}"

    def on_result(self, _k: str, res: Any) -> None:
        assert isinstance(res, ActionResult)
        with self._lock:
            self.results += 1

    def show(self, end: bool = False) -> None:
        if self.quiet:
            return
        with self._lock:
            line = f"\r{self.label} {self.text} goals={self.results} {time.monotonic() - self.t0:5.1f}s"
        sys.stdout.write(line.ljust(100)[:110] + ("\n" if end else ""))
        sys.stdout.flush()


def lockstep_cloud_timeouts(episode_timeout_s: float) -> list[str]:
    """The cloud's wall-clock timeouts for a lockstep episode. A goal's wall time there is only how fast
    this host simulates it (a fine insert took 60 s at load 7 and the 60 s result timeout canceled it),
    and nothing moves while the cloud waits: so wait as long as the episode may last. The same holds
    for a scene: the first one took over 60 s at load 20 (the edge's first frames), and the cloud then
    gave up on an episode that had not begun."""
    t = f"{episode_timeout_s:g}"
    return ["--goal-timeout", "30", "--result-timeout", t, "--scene-timeout", t]


def run_episode(spec: EpisodeSpec, out: Path, vlm: str, cloud_args: list[str], quiet: bool = False,
                label: str = "", edge_target: Callable[[dict[str, Any], str, str], None] = run_sim_edge,
                cloud_cmd: tuple[str, ...] = CLOUD_CMD, view: bool = False) -> dict[str, Any]:
    """One episode: ``edge_target(spec, endpoint, out)`` (the sim+edge process, spawned) and the cloud
    (``cloud_cmd`` plus its options, a subprocess). ``view``: log every stream to ``out/episode.rrd``
    (:class:`progvlm.view.live.LiveView`, with the edge's frame points after each scene)."""
    out.mkdir(parents=True, exist_ok=True)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    keys = K.RobotKeys(spec.robot_name)
    ctx = mp.get_context("spawn")  # never fork a process that may hold a Zenoh session
    progress = Progress(label or f"{spec.task} seed {spec.seed}", quiet)
    t0 = time.monotonic()
    hub_settings = SessionSettings(listen=[endpoint], lease_ms=spec.lease_ms)
    # A restarted sim+edge is a new world: the cloud must not resume its task there.
    argv = ["--robot", spec.robot_name, "--vlm", vlm, "--state-dir", str(out / "cloud-state"), "--connect",
            endpoint, "--lease-ms", str(spec.lease_ms), "--report", str(out / "cloud.json"),
            "--on-new-edge", "exit",
            *(lockstep_cloud_timeouts(spec.timeout_s) if spec.lockstep else []), *cloud_args]
    context = {"task": spec.task, "seed": str(spec.seed), "robot": spec.robot_name, "vlm": vlm,
               "cloud_args": json.dumps(cloud_args), "lockstep": str(spec.lockstep)}
    with Bus(hub_settings) as hub, MessageRecorder(hub, K.ALL, out / "episode.mcap", context), \
            _episode_view(hub, spec.robot_name, out / "episode.rrd" if view else None):
        hub.subscribe(streams.MEMORY, keys, progress.on_memory)
        hub.subscribe(streams.RESULT, keys, progress.on_result)
        edge = ctx.Process(target=edge_target, args=(asdict(spec), endpoint, str(out)), name="sim+edge")
        edge.start()
        hub.wait_alive(streams.EDGE_ALIVE, keys, timeout_s=120.0)
        cloud = subprocess.Popen([*cloud_cmd, *argv])
        cloud_exit_at: float | None = None
        stopped_for_cloud = False
        try:
            while edge.is_alive():
                progress.show()
                edge.join(0.5)
                if cloud_exit_at is None and cloud.poll() is not None:
                    cloud_exit_at = time.monotonic()
                    log.info("the cloud process exited (code %s); the episode ends if the edge has not ended "
                             "itself within %.0f s", cloud.returncode, spec.cloud_grace_s + CLOUD_EXIT_MARGIN_S)
                # A cloud seen alive ends the edge's episode after cloud_grace_s by its own logic; one that died
                # before it declared its presence never would (the edge would run to timeout_s).
                if (cloud_exit_at is not None and not stopped_for_cloud and edge.is_alive()
                        and time.monotonic() - cloud_exit_at > spec.cloud_grace_s + CLOUD_EXIT_MARGIN_S):
                    log.warning("the cloud exited %.0f s ago and the edge runs on: stopping it",
                                time.monotonic() - cloud_exit_at)
                    stopped_for_cloud = True
                    edge.terminate()  # SIGTERM: run_sim_edge ends, scores and writes episode.json
                    edge.join(EDGE_STOP_S)
        finally:
            try:
                cloud.wait(10)
            except subprocess.TimeoutExpired:
                cloud.terminate()
                try:
                    cloud.wait(5)
                except subprocess.TimeoutExpired:
                    cloud.kill()
                    cloud.wait(5)
            edge.join(0.1)
            if edge.is_alive():
                edge.terminate()
                edge.join(5)
        progress.show(end=True)
    ep = json.loads((out / "episode.json").read_text()) if (out / "episode.json").exists() else {"success": False}
    cl = json.loads((out / "cloud.json").read_text()) if (out / "cloud.json").exists() else {}
    if stopped_for_cloud:
        ep.update({"end_reason": "cloud_exited", "failure": f"the cloud process exited with code {cloud.returncode} "
                   "and the edge was stopped"})
    ep.update({"cloud": cl, "wall_time_total_s": time.monotonic() - t0, "edge_exit": edge.exitcode,
               "cloud_exit": cloud.returncode})
    (out / "episode.json").write_text(json.dumps(ep, indent=1))
    return ep


def _episode_view(hub: Bus, robot: str, rrd: Path | None) -> AbstractContextManager[object]:
    """The episode's Rerun view into ``rrd`` (imported only when asked: rerun is the ``view`` extra)."""
    if rrd is None:
        return nullcontext()
    from progvlm.view.live import LiveView, recording

    return LiveView(hub, robot, recording(rrd, None, name=f"progvlm {rrd.parent.name}"), points_every_s=0.5)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="progvlm sim", description=__doc__.split("\n\n")[0])
    p.add_argument("--task", required=True, choices=task_names())
    p.add_argument("--episodes", type=int, default=1)
    p.add_argument("--jobs", type=int, default=1,
                   help="episodes run at once (lockstep outcomes do not depend on load, so this only saves time)")
    p.add_argument("--seed", type=int, default=0, help="first seed; episode k uses seed + k")
    p.add_argument("--vlm", default="offline", help="offline (default) or litellm:MODEL (with --edge-only the "
                   "summary names the VLM the cloud reports in its stats)")
    p.add_argument("--api-base", default=None, help="with litellm: an OpenAI-compatible server (vLLM, Ollama)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default runs/<task>-<time>)")
    p.add_argument("--timeout", type=float, default=900.0, help="wall-time limit per episode, s")
    p.add_argument("--slip-mm", type=float, default=2.0, help="in-hand slip injected after each grasp (default 2)")
    p.add_argument("--depth-noise-scale", type=float, default=1.0)
    p.add_argument("--drop-frame-prob", type=float, default=0.0)
    p.add_argument("--nudge-mm", type=float, default=0.0, help="receptacle nudge during the fine phase")
    p.add_argument("--dynamics-factor", type=float, default=SIM_DYNAMICS_FACTOR,
                   help="fraction of the FR3's velocity, acceleration and jerk limits for coarse motion (default "
                        "%(default)s in the sim; a real robot's default is 0.3)")
    p.add_argument("--knob", action="append", default=[], metavar="K=V", help="task variation knob (repeatable)")
    p.add_argument("--fault", action="append", default=[], metavar="NAME=V",
                   help="sensor or world fault (repeatable), any field of sim/faults.py FaultConfig: "
                        + ", ".join(FaultConfig.model_fields))
    p.add_argument("--fault-rate", type=float, default=0.0, help="fraction of VLM answers corrupted")
    p.add_argument("--mask", default=SpatialConfig().mask, choices=SEGMENTERS.names(),
                   help="the edge's instance masks: rgbd (made from colour and depth) or oracle (the renderer's "
                        "segmentation: an ablation, no robot has it); default %(default)s")
    p.add_argument("--scene-camera", action="store_true",
                   help="the edge also folds the frames of a scene camera fixed in the base frame (WorldConfig."
                        "fixed_camera) beside the wrist camera's; default wrist only")
    for a in ABLATIONS:
        p.add_argument(f"--{a}", action="store_true", help=f"ablation: {a.replace('-', ' ')}")
    p.add_argument("--wall-clock", action="store_true",
                   help="run the edge on the wall clock as on hardware (default: lockstep with the sim, so a "
                        "seed's outcome does not depend on machine load)")
    p.add_argument("--edge-only", action="store_true",
                   help="run only the sim+edge process of one episode, here, on --connect/--listen; start the cloud "
                        "yourself (progvlm cloud ... --lease-ms 10000); the summary takes the cloud's counters "
                        "from its stats message")
    p.add_argument("--connect", default=None, metavar="EP", help="with --edge-only: endpoint to connect to")
    p.add_argument("--listen", default=None, metavar="EP", help="with --edge-only: endpoint to listen on")
    p.add_argument("--lease-ms", type=int, default=None, metavar="MS",
                   help="Zenoh link lease of the episode's sessions (default 10000 in lockstep, 1000 with "
                        "--wall-clock); with --edge-only give the cloud the same --lease-ms")
    p.add_argument("--robots", type=int, default=0, metavar="N",
                   help="a fleet: N robots fr3-0.. (seeds seed, seed+1, ...), each its own sim+edge process, served "
                        "by --workers long-lived cloud workers (progvlm cloud serve); one episode per robot")
    p.add_argument("--workers", type=int, default=1, metavar="W", help="with --robots: cloud workers (default 1)")
    p.add_argument("--held-out", action="store_true",
                   help="allow held-out family seeds (>= 10000): for progvlm bench tasks only")
    p.add_argument("--view", action="store_true",
                   help="log every stream to Rerun: episode.rrd in each episode's folder (the view extra; open it "
                        "with rerun FILE, or rerun --serve-web FILE for a browser)")
    p.add_argument("--no-keyframes", action="store_true")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--json", action="store_true", help="print summary.json as the last line")
    return p


def episode_specs(args: argparse.Namespace) -> list[EpisodeSpec]:
    faults = fault_settings(args).model_dump()
    knobs = {k: float(v) for k, _, v in (s.partition("=") for s in args.knob)}
    return [EpisodeSpec(args.task, args.seed + k, faults=faults, knobs=knobs, timeout_s=args.timeout,
                        keyframes=not args.no_keyframes, gif=not args.no_keyframes, lockstep=not args.wall_clock,
                        lease_ms=args.lease_ms or (1000 if args.wall_clock else 10_000),
                        dual_layer=not args.no_dual_layer, dynamics_factor=args.dynamics_factor,
                        mask=args.mask, scene_camera=args.scene_camera)
            for k in range(args.episodes)]


def fault_settings(args: argparse.Namespace) -> FaultConfig:
    """The episode's faults: the dedicated flags, then each ``--fault NAME=V``; raises ConfigError naming a
    bad field, its range and the value."""
    faults: dict[str, object] = {"slip_mm": args.slip_mm, "depth_noise_scale": args.depth_noise_scale,
                                 "drop_frame_prob": args.drop_frame_prob, "nudge_mm": args.nudge_mm}
    for item in args.fault:
        name, eq, value = item.partition("=")
        if not eq or name not in FaultConfig.model_fields:
            raise ConfigError(f"--fault {item!r}: expected NAME=VALUE with NAME one of "
                              f"{', '.join(FaultConfig.model_fields)}")
        try:
            faults[name] = float(value)
        except ValueError:
            raise ConfigError(f"--fault {name}: expected a number, got {value!r}") from None
    return FaultConfig(**faults)


def cloud_argv(args: argparse.Namespace) -> list[str]:
    out = [f"--{a}" for a in ABLATIONS if getattr(args, a.replace("-", "_"))]
    if args.fault_rate > 0:
        out += ["--fault-rate", str(args.fault_rate)]
    if args.api_base:
        out += ["--api-base", args.api_base]
    return out


def _edge_only(args: argparse.Namespace, specs: list[EpisodeSpec], out: Path) -> int:
    if len(specs) != 1 or (args.connect is None) == (args.listen is None):
        print("progvlm sim --edge-only: one episode, and exactly one of --connect / --listen", file=sys.stderr)
        return 2
    spec = specs[0]
    ep_dir = out / f"ep000-seed{spec.seed}"
    run_sim_edge(asdict(spec), args.connect or args.listen, str(ep_dir), listen=args.listen is not None)
    ep = json.loads((ep_dir / "episode.json").read_text())
    return _report(args, [ep], out, 1)


def _vlm_of(args: argparse.Namespace, episodes: list[dict[str, Any]]) -> str:
    """The VLM the episodes ran with: ours, or with --edge-only the one the cloud reports in its stats."""
    if not args.edge_only:
        return str(args.vlm)
    named = {str((e.get("cloud_stats") or {}).get("labels", {}).get("vlm", "")) for e in episodes} - {""}
    return ", ".join(sorted(named)) or "unknown (the cloud sent no stats)"


def _report(args: argparse.Namespace, episodes: list[dict[str, Any]], out: Path, n_specs: int) -> int:
    summary = summarize(episodes, task=args.task, vlm=_vlm_of(args, episodes))
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(f"{args.task}: TSR {summary['TSR']:.1%}  MSR {summary['MSR']:.1%}  TPSR {summary['TPSR']:.1%}  "
          f"SLPC {summary['SLPC']:.1%}  over {summary['episodes']} episode(s); wrote {out / 'summary.json'}")
    if summary["wall_share"]:
        print("wall time: " + "  ".join(f"{k} {v:.1%}" for k, v in summary["wall_share"].items() if k != "physics")
              + f"  (physics {summary['wall_share']['physics']:.1%} of it in mj_step)")
    if args.json:
        print(json.dumps(summary))
    return 0 if summary["episodes"] == n_specs else 1


def _fleet(args: argparse.Namespace, spec: EpisodeSpec, out: Path) -> int:
    if cloud_argv(args) or args.workers < 1 or args.episodes != 1:
        print("progvlm sim --robots: one episode per robot (no --episodes), --workers >= 1, and no cloud "
              "ablations or --fault-rate (the workers run the full method)", file=sys.stderr)
        return 2
    check_seeds(args.task, range(args.seed, args.seed + args.robots), held_out=args.held_out)
    worker_args = lockstep_cloud_timeouts(spec.timeout_s) if spec.lockstep else []
    summary = run_fleet(replace(spec, keyframes=False, gif=False), args.robots, args.workers, out, args.vlm,
                        worker_args, CLOUD_CMD, args.quiet)
    for robot, r in summary["robots"].items():
        print(f"    {robot} seed {r['seed']}: success={r['success']} task={r['task_state']} worker={r['worker']}")
    print(f"fleet of {args.robots}: {summary['tasks_done']} task(s) done; TSR {summary['TSR']:.1%}  "
          f"TPSR {summary['TPSR']:.1%}  in {summary['fleet_wall_s']:.0f} s; wrote {out / 'summary.json'}")
    if args.json:
        print(json.dumps(summary))
    return 0 if summary["tasks_done"] == args.robots else 1


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        check_seeds(args.task, range(args.seed, args.seed + args.episodes), held_out=args.held_out)
        fault_settings(args)
    except ConfigError as e:
        parser.error(str(e))
    out = args.out or Path("runs") / f"{args.task}-{time.strftime('%Y%m%d-%H%M%S')}"
    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    episodes: list[dict[str, Any]] = []
    specs = episode_specs(args)
    if args.edge_only:
        return _edge_only(args, specs, out)
    if args.robots > 0:
        return _fleet(args, specs[0], out)

    def one(k: int, spec: EpisodeSpec, quiet: bool) -> dict[str, Any]:
        ep = run_episode(spec, out / f"ep{k:03d}-seed{spec.seed}", args.vlm, cloud_argv(args), quiet,
                         f"[{k + 1}/{len(specs)}] {spec.task} seed {spec.seed}", view=args.view)
        if not args.quiet:
            print(f"    seed {spec.seed}: success={ep.get('success')} "
                  f"lateral_mm={[round(x, 3) for x in ep.get('lateral_err_mm', [])]} slpc={ep.get('slpc')} "
                  f"wall={ep.get('wall_time_s', 0):.1f}s sim={ep.get('sim_time_s', 0):.1f}s", flush=True)
        return ep

    try:
        if args.jobs > 1:
            pool = ThreadPoolExecutor(args.jobs)  # each episode is its own hub and processes
            try:
                futures = [pool.submit(one, k, spec, True) for k, spec in enumerate(specs)]
                for f in futures:
                    episodes.append(f.result())
            finally:  # on Ctrl-C: start no further episode; the running ones end with their processes
                pool.shutdown(wait=True, cancel_futures=True)
        else:
            for k, spec in enumerate(specs):
                episodes.append(one(k, spec, args.quiet))
    except KeyboardInterrupt:
        print("\ninterrupted; summarising finished episodes", file=sys.stderr)
    return _report(args, episodes, out, len(specs))


if __name__ == "__main__":
    sys.exit(main())
