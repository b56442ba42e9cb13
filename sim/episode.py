"""The sim+edge process of one episode: the simulator plays the hardware, the edge runs on it.

The edge node here is the same :class:`~progvlm.edge.node.EdgeNode` that runs on a
robot: it sees only ``Camera`` frames and ``Robot`` state. Ground truth is read
(from :mod:`progvlm.sim.scoring`) by this harness only: after the episode, to score it,
and at each scene the edge publishes, to score SLPC on the scenes the planner used
(those a goal names as its ``scene_seq``) against where the objects were in that view.
Nothing read from it is published to the edge or cloud.

By default the edge runs in **lockstep** with the simulator
(:class:`~progvlm.edge.loops.LockstepLoop` over an :class:`EdgeNode` with ``inline_goals=True``):
goals run on this process's main loop and perception folds one frame per observation, so sim
time advances only inside the robot commands of goals, and stands still while the cloud thinks.
A seed's physics and outcome then do not depend on machine load or on the cloud's latency.
``lockstep=False`` is the wall-clock loop a real robot runs.

The cloud's statistics (planning time, counters) are taken only from the cloud this harness follows: the
``stats/cloud`` publisher whose epoch is that of the newest cloud presence token (:class:`_CloudStats`), so
another client's ``stats/cloud`` cannot write the episode's figures.

Ends (``end_reason``) when the cloud's task memory says ``done``; ``failed`` when it marks a subtask
failed (the planner's run ends there), with ``failure`` saying which, after how many attempts and the
edge's last unsuccessful result; ``cloud_stopped`` when the cloud sent its final statistics without
either (out of iterations, no scene); ``cloud_gone`` when its liveliness goes without a word; ``stopped``
on SIGTERM (the launcher sends it when the cloud process has exited, seen or not); or ``timeout`` at the
wall-time limit. Every end writes
the episode's results. Writes ``episode.json`` and keyframes
(scene and wrist camera PNGs when a subtask finishes) into the episode folder.
"""

from __future__ import annotations

import json
import logging
import signal
import threading
import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image
from progvlm.common import epochs, streams
from progvlm.common.bus import Bus
from progvlm.common.epochs import Epoch
from progvlm.common.messages import ActionResult, Stats, SubtaskEntry, TaskMemorySnapshot
from progvlm.common.settings import SessionSettings
from progvlm.edge.control.config import SIM_DYNAMICS_FACTOR, at_dynamics
from progvlm.edge.control.executor import Executor
from progvlm.edge.loops import LockstepLoop, WallClockLoop
from progvlm.edge.node import EdgeNode
from progvlm.edge.spatial.config import SpatialConfig
from progvlm.edge.spatial.pipeline import SpatialPipeline
from progvlm.sim import scoring
from progvlm.sim.devices import SimFixedCamera, make_sim
from progvlm.sim.faults import FaultConfig
from progvlm.sim.metrics import rest_and_overlap
from progvlm.sim.render import CameraRenderer

log = logging.getLogger("progvlm.sim.episode")
CLOUD_GRACE_S = 10.0


@dataclass
class EpisodeSpec:
    task: str
    seed: int
    faults: dict[str, float] = field(default_factory=dict)
    knobs: dict[str, float] = field(default_factory=dict)
    timeout_s: float = 600.0
    robot_name: str = "fr3"
    keyframes: bool = True
    gif: bool = True
    lockstep: bool = True
    dual_layer: bool = True
    """False: the edge's perception runs the paper's w/o-dual-layer ablation (SpatialConfig.dual_layer)."""
    mask: str = SpatialConfig().mask
    """The edge's segmenter (SpatialConfig.mask): its own ``rgbd``, or ``oracle``, the renderer's (ablation)."""
    dynamics_factor: float = SIM_DYNAMICS_FACTOR
    """Fraction of the FR3's velocity, acceleration and jerk limits coarse motion uses (control.config.at_dynamics)."""
    lease_ms: int = 10_000
    """Zenoh link lease of every session of the episode. A loaded host can starve a process past the
    1 s default, which drops its link and the messages in flight; one host needs no fast loss detection."""
    scene_camera: bool = False
    """The edge folds a fixed scene camera's frames (``SimFixedCamera``) in beside the wrist camera's."""
    cloud_grace_s: float = CLOUD_GRACE_S
    """With no cloud alive this long (after one was seen) and no goal running, the episode ends as
    ``cloud_gone``. A campaign that restarts the cloud on purpose sets it above a restart's time."""


class _SlpcRecorder:
    """SLPC on the scenes the planner used: each published scene is paired with the ground truth at
    the moment it was folded (the objects move during a task), and scored if a goal was planned on it."""

    def __init__(self, world: Any, tol_m: float = 0.01) -> None:
        self.world, self.tol_m = world, tol_m
        self.by_seq: dict[int, tuple[int, int]] = {}
        self.planned_on: set[int] = set()

    def on_scene(self, scene: Any) -> None:
        truth = scoring.slpc_ground_truth(self.world)
        predicted = [(o.label or o.category, o.mean) for o in scene.objects if o.task_relevant]
        self.by_seq[scene.seq] = (scoring.count_slpc(predicted, truth, self.tol_m), len(truth))

    def on_goal(self, goal: Any) -> None:
        self.planned_on.add(int(goal.scene_seq))

    def result(self) -> dict[str, Any]:
        seqs = sorted(s for s in self.planned_on if s in self.by_seq) or sorted(self.by_seq)[:1]
        correct = sum(self.by_seq[s][0] for s in seqs)
        pairs = sum(self.by_seq[s][1] for s in seqs)
        return {"slpc": correct / pairs if pairs else 0.0, "pairs": pairs, "correct": correct,
                "slpc_scenes": [[s, *self.by_seq[s]] for s in seqs]}


class _CloudStats:
    """The statistics of the cloud followed: the newest cloud presence token's epoch; a ``stats/cloud`` sample
    of any other epoch (another client, an older run) is counted in ``ignored`` and dropped."""

    def __init__(self, owner: Callable[[], tuple[str, str] | None] = lambda: None) -> None:
        self.owner = owner
        """The cloud worker holding the robot's lease (``progvlm cloud serve``): its statistics count too."""
        self.followed: Epoch | None = None
        self.stats: list[Stats] = []
        self.ignored = 0
        self._lock = threading.Lock()

    def on_token(self, key: str, alive: bool) -> None:
        epoch = epochs.from_key(key)
        with self._lock:
            if alive and epoch is not None and epoch.newer_than(self.followed):
                if self.followed is not None:
                    log.info("a new cloud run appeared: taking statistics from %s (was %s)", epoch, self.followed)
                self.followed = epoch

    def on_stats(self, _key: str, msg: Stats, epoch: Epoch | None) -> None:
        with self._lock:
            owner = self.owner()
            if epochs.same(epoch, self.followed) or (owner is not None and str(epoch) == owner[1]):
                self.stats.append(msg)
            else:
                self.ignored += 1

    @property
    def latest(self) -> Stats | None:
        with self._lock:
            return self.stats[-1] if self.stats else None


class _Frames:
    """Scene-camera keyframes and a GIF, rendered on the thread that owns the GL context."""

    def __init__(self, world: Any, out: Path, gif: bool) -> None:
        self.world, self.out, self.gif = world, out, gif
        self.renderer = CameraRenderer(world.model, "scene_cam", 480, 360)
        self.frames: list[np.ndarray] = []
        self.render_s = 0.0

    def grab(self) -> np.ndarray:
        t0 = time.perf_counter()
        with self.world.lock:
            self.renderer.update(self.world.data)
            img = self.renderer.render_rgb()
        self.render_s += time.perf_counter() - t0
        return img

    def keyframe(self, name: str, wrist_rgb: np.ndarray | None) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        img = self.grab()
        Image.fromarray(img).save(self.out / f"{name}_scene.png")
        if wrist_rgb is not None:
            Image.fromarray(wrist_rgb).save(self.out / f"{name}_wrist.png")
        if self.gif:
            self.frames.append(img)

    def close(self) -> None:
        if self.gif and len(self.frames) >= 2:
            imgs = [Image.fromarray(f) for f in self.frames]
            imgs[0].save(self.out.parent / "episode.gif", save_all=True, append_images=imgs[1:], duration=600, loop=0)
        self.renderer.close()


def describe_failure(sub: SubtaskEntry, last: ActionResult | None) -> str:
    """Why an episode failed, in one line: the failed subtask and the edge's last unsuccessful result."""
    text = f"subtask {sub.id} ({sub.kind}) failed after {sub.attempts} attempt(s)"
    if last is not None:
        text += f"; last unsuccessful result: {last.status}"
        if last.error_code or last.error:
            text += f" ({last.error_code}: {last.error[:300]})"
    return text


def _stage_times(wall_s: float, render_s: float, node: EdgeNode, robot: Any, cloud: Stats | None,
                 startup_s: float) -> dict[str, Any]:
    """Wall seconds per stage, each from the process that owns it, and their shares of the episode's wall time.

    rendering: wrist frames (render + depth-noise model) and keyframes, sim+edge process; perception: the
    spatial pipeline, edge; planning: prompts, VLM calls, parsing (cloud ``t_planning_s``); transport: codec
    and Zenoh calls of both processes' buses (a query counts until its reply); control_physics: executing
    goals on the edge (IK, trajectories, the robot's commands; ``physics_s`` of it is ``mj_step``) less the
    transport meanwhile and less the frames an ``observe`` call renders and folds (rendering, perception);
    startup: until the cloud's liveliness first appears (the cloud process starting). ``other`` is the rest:
    waiting, Python between stages, the harness. Stages of different processes may overlap in wall time (the
    cloud decodes feedback while the edge moves; the edge folds its first view while the cloud starts); when
    they sum past the wall time, ``other`` is 0 and ``overlap`` is the excess.
    """
    gauges = cloud.gauges if cloud is not None else {}
    stage_s = {
        "rendering": render_s,
        "perception": node.timings["perception_s"],
        "planning": float(gauges.get("t_planning_s", 0.0)),
        "transport": node.bus.transport_s + float(gauges.get("t_transport_s", 0.0)),
        "control_physics": node.server.execute_s - node.timings["seeing_in_goals_s"],
        "startup": startup_s,
    }
    shares = {k: v / wall_s for k, v in stage_s.items()} if wall_s > 0 else {}
    if shares:
        shares.update(rest_and_overlap(shares))
    counters = dict(cloud.counters) if cloud is not None else {}
    tokens = [[m, counters.pop(f"prompt_tokens.{m}", 0)] for m in ("coarse", "fine")]
    return {"stage_wall_s": {**stage_s, "physics": robot.physics_s}, "wall_share": shares,
            "cloud_stats": {"counters": counters, "tokens": tokens, "gauges": dict(gauges),
                            "labels": dict(cloud.labels) if cloud is not None else {}}}


def run_sim_edge(spec_dict: dict[str, Any], endpoint: str, out_dir: str, listen: bool = False) -> None:
    """Spawned-process target: build the world, run the edge on it, score, write episode.json.
    The session connects to ``endpoint`` (listens on it with ``listen=True``)."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s sim+edge %(levelname)s %(message)s")
    spec = EpisodeSpec(**spec_dict)
    out = Path(out_dir)
    robot, camera = make_sim(spec.task, spec.seed, faults=FaultConfig(**spec.faults), **spec.knobs)  # type: ignore[arg-type]
    world = robot.world
    instruction = world.scene.instruction
    memory: list[TaskMemorySnapshot] = []
    cloud_seen, cloud_gone = threading.Event(), threading.Event()
    t0 = time.monotonic()
    result: dict[str, Any] = {"task": spec.task, "seed": spec.seed, "instruction": instruction}

    gone_since: list[float] = []
    seen_at: list[float] = []
    # SIGTERM ends the episode at the loop's next turn, scored and written like any other end; the launcher
    # sends it when the cloud process exits before the episode ends.
    stop = threading.Event()
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda _sig, _frame: stop.set())

    clouds_alive: set[str] = set()

    def on_cloud(key: str, alive: bool) -> None:
        # A loaded host can miss the 1 s lease; only a cloud that stays away ends the episode. Several cloud
        # workers (progvlm cloud serve) may serve the fleet: the cloud is gone when none is left.
        if alive:
            clouds_alive.add(key)
        else:
            clouds_alive.discard(key)
        if alive or clouds_alive:
            if not cloud_seen.is_set():
                seen_at.append(time.monotonic())
            cloud_seen.set()
            cloud_gone.clear()
            gone_since.clear()
        else:
            gone_since[:] = [time.monotonic()]
            cloud_gone.set()

    settings = SessionSettings(**{"listen" if listen else "connect": [endpoint]}, lease_ms=spec.lease_ms)
    scene_camera = SimFixedCamera(world=world) if spec.scene_camera else None
    with robot, camera, scene_camera or nullcontext(), Bus(settings, clock=camera.now_ns) as bus:
        pipeline = SpatialPipeline(SpatialConfig(dual_layer=spec.dual_layer, mask=spec.mask), instruction=instruction)
        executor = Executor(robot, at_dynamics(spec.dynamics_factor))
        node = EdgeNode(bus, spec.robot_name, robot, camera, pipeline, executor,
                        instruction=instruction, inline_goals=spec.lockstep, scene_camera=scene_camera).start()
        loop = LockstepLoop(node) if spec.lockstep else WallClockLoop(node)
        slpc = _SlpcRecorder(world)
        node.on_scene = slpc.on_scene
        on_accept = node.server.on_accept

        def accepted(goal: Any) -> None:
            slpc.on_goal(goal)
            if on_accept is not None:
                on_accept(goal)

        node.server.on_accept = accepted
        bus.subscribe(streams.MEMORY, node.keys, lambda _k, m: memory.append(m))
        cloud_stats = _CloudStats(lambda: node.lease.owner)
        bus.watch_liveliness(streams.CLOUD_ALIVE, node.keys, cloud_stats.on_token)
        bus.subscribe_tagged(streams.STATS, node.keys, cloud_stats.on_stats, at="cloud")
        bus.watch_liveliness(streams.CLOUD_ALIVE, node.keys, on_cloud)
        unsuccessful: list[ActionResult] = []
        bus.subscribe(streams.RESULT, node.keys,
                      lambda _k, r: unsuccessful.append(r) if r.status != "succeeded" else None)
        failure = ""
        frames = _Frames(world, out / "keyframes", spec.gif) if spec.keyframes else None
        done_seen: set[str] = set()
        reason = "timeout"
        try:
            if frames:
                frames.keyframe("000_start", None)
            while time.monotonic() - t0 < spec.timeout_s:
                loop.step()
                snap = memory[-1] if memory else None
                if snap is not None and frames is not None and not node.busy:
                    for st in snap.subtasks:
                        if st.status in ("done", "failed") and st.id not in done_seen:
                            done_seen.add(st.id)
                            # the frame perception last saw: reading the camera here would render (and
                            # number) frames on the harness's own timing
                            wrist = node.latest_frame.rgb if node.latest_frame is not None else None
                            frames.keyframe(f"{len(done_seen):03d}_{st.id}_{st.status}", wrist)
                if snap is not None and snap.done and not node.busy:
                    reason = "done"
                    break
                failed = [st for st in snap.subtasks if st.status == "failed"] if snap is not None else []
                if failed and not node.busy:
                    reason, failure = "failed", describe_failure(failed[0], unsuccessful[-1] if unsuccessful else None)
                    break
                final = cloud_stats.latest
                if final is not None and final.gauges.get("final") and not node.busy:
                    reason = "cloud_stopped"
                    failure = (f"the cloud ended its run after {final.counters.get('iterations', 0)} "
                               f"iterations without finishing the task")
                    break
                if (cloud_seen.is_set() and cloud_gone.is_set() and not node.busy and gone_since
                        and time.monotonic() - gone_since[0] > spec.cloud_grace_s):
                    reason = "cloud_gone"
                    break
                if stop.is_set():
                    reason, failure = "stopped", "SIGTERM: the harness stopped the episode"
                    log.warning("SIGTERM: ending the episode at %.1f s", time.monotonic() - t0)
                    break
                time.sleep(0.002)
            robot.idle(1.0)  # the plug must stay put once let go
            report = scoring.check_success(world)
            if frames:
                frames.keyframe("999_end", camera.capture().rgb)
            wall_s = time.monotonic() - t0
            deadline = time.monotonic() + 3.0  # the cloud's final statistics follow its last memory snapshot
            while cloud_seen.is_set() and not ((last := cloud_stats.latest) is not None and last.gauges.get("final")) \
                    and time.monotonic() < deadline:
                time.sleep(0.05)
        finally:
            node.close()
            if frames:
                frames.close()
    result.update({
        "end_reason": reason,
        "failure": failure,
        "success": bool(report.success),
        "released": bool(report.released),
        "at_rest": bool(report.at_rest),
        "seated": [asdict(s) for s in report.seated],
        "lateral_err_mm": [s.lateral_err_m * 1e3 for s in report.seated],
        "depth_err_mm": [s.depth_err_m * 1e3 for s in report.seated],
        "yaw_err_deg": [s.yaw_err_deg for s in report.seated],
        "sim_time_s": world.sim_time_ns / 1e9,
        "robot_time": node.server.robot_time.summary(),
        "wall_time_s": wall_s,
        **_stage_times(wall_s, camera.render_s + (scene_camera.render_s if scene_camera else 0.0)
                       + (frames.render_s if frames else 0.0), node, robot,
                       cloud_stats.latest, (seen_at[0] - t0) if seen_at else 0.0),
        "edge_counters": dict(node.counters),
        "perception_s": {k: float(v) for k, v in node.pipeline.timings.items()},
        **slpc.result(),
    })
    out.mkdir(parents=True, exist_ok=True)
    (out / "episode.json").write_text(json.dumps(result, indent=1, default=float))
