"""The edge process: perception and the action server for one robot.

    progvlm edge --robot sim --task connector-docking --seed 3 --connect tcp/127.0.0.1:7447
    progvlm edge --robot franky --robot-arg host=172.16.0.2 --camera realsense --config deploy/edge.json5

I/O contract (keys from :class:`~progvlm.common.keys.RobotKeys`, msgpack payloads via the codec):

==================================  ==============  ======================  ==================================
key                                 how             schema                  rate / QoS
==================================  ==============  ======================  ==================================
progvlm/<robot>/scene               put             scene_graph             each new camera frame while no goal
                                                                            runs, then right after each goal;
                                                                            reliable, cached for late joiners
progvlm/<robot>/state               put             robot_state             --state-hz (30); drop
progvlm/<robot>/camera/wrist/jpeg   put             camera_preview          --preview-hz (1); drop
progvlm/<robot>/stats/edge          put             stats                   1 Hz; pipeline timings, counters
progvlm/<robot>/action/*            queryables/put  see edge/control/server.py
progvlm/<robot>/memory              subscribed      task_memory             the task instruction, when no
                                                                            --instruction is given
progvlm/<robot>/alive/edge          liveliness      (token)                 held while running
==================================  ==============  ======================  ==================================

Perception does not run while a goal moves the arm: the frame that follows a goal is
the re-observation the cloud waits for (the paper's feedback loop). Every timestamp is
the camera's clock (sim time in simulation), so staleness checks compare like with like.
"""

from __future__ import annotations

import argparse
import io
import logging
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from progvlm.common import keys as K
from progvlm.common.bus import Bus
from progvlm.common.cliargs import add_session_args, session_settings
from progvlm.common.errors import DeviceError, ProgvlmError, StaleFrameError
from progvlm.common.messages import (
    ActionGoal,
    ActionResult,
    CameraPreview,
    RobotStateMsg,
    SceneGraph,
    Stats,
    TaskMemorySnapshot,
)
from progvlm.common.vocabulary import canonical_category
from progvlm.edge.control.executor import Executor
from progvlm.edge.control.server import ActionServer
from progvlm.edge.interfaces import CAMERAS, ROBOTS, Camera, Robot, RobotState
from progvlm.edge.spatial.pipeline import SpatialPipeline

log = logging.getLogger("progvlm.edge")


def robot_state_msg(st: RobotState, holding: bool) -> RobotStateMsg:
    return RobotStateMsg(
        q=st.q, dq=st.dq, T_base_ee=st.T_base_ee, wrench_ee=st.wrench_ee, gripper_width_m=max(0.0, st.gripper.width_m),
        gripper_force_n=max(0.0, st.gripper.force_n), gripper_grasped=st.gripper.is_grasped, moving=st.moving,
        holding=holding, stamp_ns=st.stamp_ns,
    )


def jpeg_preview(rgb: np.ndarray, camera: str, stamp_ns: int, width: int = 320) -> CameraPreview:
    from PIL import Image

    img = Image.fromarray(rgb)
    if img.width > width:
        img = img.resize((width, int(img.height * width / img.width)))
    buf = io.BytesIO()
    img.save(buf, format="JPEG", quality=80)
    return CameraPreview(camera=camera, width=img.width, height=img.height, jpeg=buf.getvalue(), stamp_ns=stamp_ns)


def canonical_categories(graph: SceneGraph) -> SceneGraph:
    """Map the labeler's phrases onto the shared vocabulary (common/vocabulary.py) for the wire."""
    objs = [o.model_copy(update={"category": canonical_category(o.category), "label": o.label or o.category})
            for o in graph.objects]
    return graph.model_copy(update={"objects": objs})


OBSERVE_FRAMES = 4
"""Frames of the still scene an ``observe`` call waits for (near-zone views gather over them)."""


class EdgeNode:
    """Wires a robot, a camera, the spatial pipeline and the action server onto one bus."""

    def __init__(self, bus: Bus, robot_name: str, robot: Robot, camera: Camera, pipeline: SpatialPipeline,
                 executor: Executor, *, max_frame_age_ms: float = 500.0, state_hz: float = 30.0,
                 preview_hz: float = 1.0, instruction: str = "") -> None:
        self.bus, self.keys = bus, K.RobotKeys(robot_name)
        self.robot, self.camera, self.pipeline, self.executor = robot, camera, pipeline, executor
        self.max_frame_age_ms, self.state_period, self.preview_period = max_frame_age_ms, 1 / state_hz, 1 / preview_hz
        self.server = ActionServer(bus, self.keys, executor)
        self.server.on_accept = self._focus_on_goal
        self._folded = threading.Condition()
        self._n_folded = 0
        executor.on_observe = self._wait_for_still_frames
        self.latest_scene: SceneGraph | None = None
        self.latest_memory: TaskMemorySnapshot | None = None
        self.counters: dict[str, int] = {"scenes": 0, "stale_frames": 0, "device_errors": 0}
        self._fixed_instruction = instruction
        if instruction:
            pipeline.instruction = instruction
        self._last_frame_seq = -1
        self._was_busy = False
        self._relabel = False
        self._t_state = self._t_preview = self._t_stats = 0.0

    def start(self) -> EdgeNode:
        self.server.start()
        self.pub_scene = self.bus.publisher(self.keys.scene, SceneGraph, cache_last=True)
        self.pub_state = self.bus.publisher(self.keys.state, RobotStateMsg, drop=True)
        self.pub_preview = self.bus.publisher(self.keys.camera_jpeg("wrist"), CameraPreview, drop=True)
        self.pub_stats = self.bus.publisher(self.keys.stats("edge"), Stats, drop=True)
        self.bus.subscribe(self.keys.memory, self._on_memory, TaskMemorySnapshot, history=True)
        # Every result (even one that took no time, or a refusal) is followed by a fresh scene:
        # that is the re-observation the cloud plans its next step on.
        self.bus.subscribe(self.keys.action_result, self._on_result, ActionResult)
        self.bus.declare_token(self.keys.edge_alive)
        return self

    def _on_memory(self, _key: str, snap: Any) -> None:
        self.latest_memory = snap
        if not self._fixed_instruction and snap.instruction and snap.instruction != self.pipeline.instruction:
            log.info("task instruction from the cloud: %s", snap.instruction)
            self.pipeline.instruction = snap.instruction
            self._relabel = True  # fold the current frame again so labels follow the new instruction

    def _focus_on_goal(self, goal: ActionGoal) -> None:
        """Centre perception's zones on the object the goal works on (an insert's target, else the
        part it approaches or grasps), so that object gets the near-zone analysis (bore, keyway, rib)
        while the arm works at it; a goal that names no object keeps the focus."""
        for key in ("target_id", "object_id"):
            ids = [c.args[key] for c in goal.calls if isinstance(c.args.get(key), int)]
            if ids:
                self.pipeline.set_focus_object(int(ids[0]))
                return

    def _wait_for_still_frames(self, n: int = OBSERVE_FRAMES, timeout_s: float = 5.0) -> None:
        """Block an ``observe`` call until ``n`` new frames of the still scene were folded, so what it
        observes does not depend on how fast this machine happens to be (wall timeout: a dead camera)."""
        with self._folded:
            goal = self._n_folded + n
            self._folded.wait_for(lambda: self._n_folded >= goal, timeout=timeout_s)

    def _on_result(self, _key: str, _res: Any) -> None:
        self._relabel = True

    @property
    def busy(self) -> bool:
        return self.server._current is not None  # noqa: SLF001 - the server's own goal slot

    def step(self) -> SceneGraph | None:
        """One cycle: publish state; if no goal runs, fold a new frame into the scene graph and publish it."""
        now = time.monotonic()
        busy = self.busy
        st = self.robot.state()
        if now - self._t_state >= self.state_period:
            self.pub_state.put(robot_state_msg(st, holding=self.server.holding or not busy))
            self._t_state = now
        scene = None
        # Perception does not run while a goal moves the arm (control owns the CPU and frames taken
        # in motion blur); it does while an ``observe`` call holds the arm still.
        if not busy or self.executor.observing.is_set():
            try:
                frame = self.camera.read_latest(self.max_frame_age_ms)
            except StaleFrameError:
                self.counters["stale_frames"] += 1
                frame = None
            if frame is not None and (frame.seq != self._last_frame_seq or self._was_busy or self._relabel):
                self._last_frame_seq, self._relabel = frame.seq, False
                held = self.executor.held
                self.pipeline.set_held(held.object_id if held else None, held.T_base_tcp_grasp if held else None)
                graph = canonical_categories(self.pipeline.update(frame, self.robot.state()))
                scene = self.pub_scene.put(graph)
                self.server.safety.scenes.update(scene)
                self.latest_scene = scene
                self.counters["scenes"] += 1
                with self._folded:
                    self._n_folded += 1
                    self._folded.notify_all()
                if now - self._t_preview >= self.preview_period:
                    self.pub_preview.put(jpeg_preview(frame.rgb, "wrist", frame.stamp_ns))
                    self._t_preview = now
        self._was_busy = busy
        if now - self._t_stats >= 1.0:
            self._publish_stats()
            self._t_stats = now
        return scene

    def _publish_stats(self) -> None:
        counters = {**self.counters, **{k.replace("/", "."): int(v) for k, v in self.pipeline.counters.items()}}
        counters.update({f"decode_errors.{k}": v for k, v in self.bus.decode_errors.items()})
        gauges = {f"t_{k}_s": float(v) for k, v in self.pipeline.timings.items()}
        self.pub_stats.put(Stats(process="edge", counters={k[:128]: v for k, v in counters.items()},
                                 gauges={k[:128]: v for k, v in gauges.items()}))

    def run(self, stop: threading.Event, idle_s: float = 0.01, until: Callable[[EdgeNode], bool] | None = None) -> None:
        while not stop.is_set():
            try:
                self.step()
            except DeviceError as exc:
                self.counters["device_errors"] += 1
                log.warning("device error: %s", exc)
            if until is not None and until(self):
                return
            stop.wait(idle_s)

    def close(self) -> None:
        self.server.close()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="progvlm edge", description=__doc__.split("\n\n")[0])
    p.add_argument("--robot", default="sim", help=f"robot backend ({', '.join(ROBOTS.names())})")
    p.add_argument("--camera", default=None, help="camera backend (default: same name as --robot)")
    p.add_argument("--robot-arg", action="append", default=[], metavar="K=V", help="robot backend option (repeatable)")
    p.add_argument("--camera-arg", action="append", default=[], metavar="K=V",
                   help="camera backend option (repeatable), e.g. T_ee_cam='1 0 0 0.05 ...' for realsense")
    p.add_argument("--task", default=None, help="sim backend: task name (shorthand for --robot-arg task=...)")
    p.add_argument("--seed", type=int, default=None, help="sim backend: seed (shorthand for --robot-arg seed=...)")
    p.add_argument("--name", default="fr3", help="robot name in the key expressions (default fr3)")
    p.add_argument("--instruction", default="", help="task instruction for the labeler (default: from the cloud's memory)")
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many wall seconds (0: until signalled)")
    p.add_argument("--log-level", default="INFO")
    add_session_args(p)
    return p


def _options(items: list[str]) -> dict[str, Any]:
    kw: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise ProgvlmError(f"backend options must be KEY=VALUE, got {item!r}")
        kw[key] = int(value) if value.lstrip("-").isdigit() else value
    return kw


def _backend_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    kw = _options(args.robot_arg)
    if args.task is not None:
        kw["task"] = args.task
    if args.seed is not None:
        kw["seed"] = args.seed
    return kw


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(asctime)s edge %(levelname)s %(message)s")
    robot = ROBOTS.resolve(args.robot)(**_backend_kwargs(args))
    camera = CAMERAS.resolve(args.camera or args.robot)(**_options(args.camera_arg))
    instruction = args.instruction or str(getattr(robot, "instruction", "") or "")
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    deadline = time.monotonic() + args.duration if args.duration > 0 else None
    with robot, camera, Bus(session_settings(args), clock=camera.now_ns) as bus:
        node = EdgeNode(bus, args.name, robot, camera, SpatialPipeline(instruction=instruction), Executor(robot),
                        instruction=instruction).start()
        log.info("edge up: robot=%s camera=%s keys=%s", args.robot, args.camera or args.robot, node.keys.all)
        try:
            node.run(stop, until=(lambda _n: time.monotonic() > deadline) if deadline else None)
        except KeyboardInterrupt:
            pass
        finally:
            node.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
