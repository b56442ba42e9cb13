"""The edge node: perception and the action server for one robot (``progvlm edge`` starts it,
see :mod:`progvlm.edge.launch`).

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

Two timing modes. **Wall clock** (default, real hardware): goals run on the action
server's worker thread while :meth:`EdgeNode.step` polls the camera; a frame is folded
whenever a new one exists. **Lockstep** (``lockstep=True``, chosen by the sim launcher
for a simulator whose clock advances only inside robot commands): goals run inside
:meth:`EdgeNode.step`, on its thread, and perception folds exactly one frame at each
observation point -- at start and after every result (refusals included) -- so what the
edge perceives, and the physics it drives, is a function of the seed and the goals
alone, not of how fast the edge, the cloud or the transport happen to be. While the
edge waits for the cloud, no command runs and sim time stands still. Robot state is
then published from the executor's progress at ``state_hz`` of the robot's clock.
"""

from __future__ import annotations

import io
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from progvlm.common import codec
from progvlm.common import keys as K
from progvlm.common.bus import Bus
from progvlm.common.errors import DeviceError, StaleFrameError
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
from progvlm.edge.interfaces import Camera, RGBDFrame, Robot, RobotState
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
                 preview_hz: float = 1.0, instruction: str = "", lockstep: bool = False) -> None:
        self.bus, self.keys = bus, K.RobotKeys(robot_name)
        self.robot, self.camera, self.pipeline, self.executor = robot, camera, pipeline, executor
        self.max_frame_age_ms, self.state_period, self.preview_period = max_frame_age_ms, 1 / state_hz, 1 / preview_hz
        self.lockstep = lockstep
        self.server = ActionServer(bus, self.keys, executor, inline=lockstep)
        self.server.on_accept = self._focus_on_goal
        self.latest_frame: RGBDFrame | None = None
        """The frame the latest scene was folded from."""
        self.on_scene: Callable[[SceneGraph], None] | None = None
        """Called with each scene right after it is published, on the thread that folded it."""
        self.timings: dict[str, float] = {"perception_s": 0.0, "seeing_in_goals_s": 0.0}
        """Wall seconds this node spent in perception (pipeline update and vocabulary mapping), and the part of
        goals' time spent reading and folding frames (an ``observe`` call's still frames, lockstep)."""
        self._observe = True  # lockstep: an observation is due (at start, and after every result)
        self._t_state_ns = -(2**62)
        self._pending_focus: int | None = None
        self._last_graph: SceneGraph | None = None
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
        if self.lockstep:
            self.server.on_result = self._observe_after
            feedback = self.executor.on_progress

            def on_progress(p: Any) -> None:
                if feedback is not None:
                    feedback(p)
                self._state_at(p.state)

            self.executor.on_progress = on_progress
        return self

    def _observe_after(self, _res: ActionResult) -> None:
        self._observe = True

    def _state_at(self, st: RobotState) -> None:
        """Lockstep: robot state at ``state_hz`` of the robot's own clock."""
        if st.stamp_ns - self._t_state_ns >= self.state_period * 1e9:
            self.pub_state.put(robot_state_msg(st, holding=self.server.holding or not self.busy))
            self._t_state_ns = st.stamp_ns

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
            ids = [v for c in goal.calls if isinstance(v := c.args.get(key), int) and not isinstance(v, bool)]
            if ids:
                if self.lockstep:  # applied on the stepping thread, before the next fold
                    self._pending_focus = ids[0]
                else:
                    self.pipeline.set_focus_object(ids[0])
                return

    def _wait_for_still_frames(self, n: int = OBSERVE_FRAMES, timeout_s: float = 5.0) -> None:
        """Block an ``observe`` call until ``n`` new frames of the still scene were folded, so what it
        observes does not depend on how fast this machine happens to be (wall timeout: a dead camera).
        In lockstep the call runs on this node's own thread: it folds the ``n`` frames itself, holding the
        arm still until each next camera frame exists (at most 1 s of robot time per frame)."""
        if self.lockstep:
            self._fold_still_frames(n)
            return
        with self._folded:
            goal = self._n_folded + n
            self._folded.wait_for(lambda: self._n_folded >= goal, timeout=timeout_s)

    def _fold_still_frames(self, n: int, max_wait_s: float = 1.0) -> None:
        dt = self.robot.control_period_s()
        for _ in range(n):
            for _ in range(int(max_wait_s / dt)):
                t0, tx0 = time.perf_counter(), self.bus.transport_s
                try:
                    frame: RGBDFrame | None = self.camera.read_latest(self.max_frame_age_ms)
                except StaleFrameError:
                    frame = None
                folded = frame is not None and frame.seq != self._last_frame_seq
                if folded:
                    self._fold(frame)  # type: ignore[arg-type]
                # seeing, not moving: the goal's control time excludes it (its transport is counted apart)
                self.timings["seeing_in_goals_s"] += time.perf_counter() - t0 - (self.bus.transport_s - tx0)
                if folded:
                    break
                self.executor.hold(dt)
            else:
                self.counters["stale_frames"] += 1
                return

    def _on_result(self, _key: str, _res: Any) -> None:
        if not self.lockstep:  # lockstep re-observes from the server's own hook, in order
            self._relabel = True

    @property
    def busy(self) -> bool:
        return self.server._current is not None  # noqa: SLF001 - the server's own goal slot

    def step(self) -> SceneGraph | None:
        """One cycle: publish state; if no goal runs, fold a new frame into the scene graph and publish it.
        In lockstep, first run the goal the cloud sent, if any, then observe once if an observation is due."""
        if self.lockstep:
            return self._step_lockstep()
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
                self._relabel = False
                scene = self._fold(frame)
        self._was_busy = busy
        if now - self._t_stats >= 1.0:
            self._publish_stats()
            self._t_stats = now
        return scene

    def _step_lockstep(self) -> SceneGraph | None:
        scene = self._observe_due()  # a refusal's observation comes before the next goal runs
        if self.server.run_pending():
            scene = self._observe_due() or scene
        now = time.monotonic()
        if now - self._t_stats >= 1.0:
            self._publish_stats()
            self._t_stats = now
        return scene

    def _observe_due(self) -> SceneGraph | None:
        if not (self._observe or self._relabel):
            return None
        self._state_at(self.robot.state())
        try:
            frame = self.camera.read_latest(self.max_frame_age_ms)
        except StaleFrameError:  # a dropped tick: the next read lets the sim run to the next one
            self.counters["stale_frames"] += 1
            return None
        self._observe = False
        if (frame.seq == self._last_frame_seq and self._last_graph is not None and self._pending_focus is None
                and not self._relabel):
            # No time passed since this frame was folded (an observe call ended the goal, or the goal was
            # refused): publish the same view again, after the result. Folding it twice would move the
            # envelopes, and the cloud could plan on either copy, whichever reached it first.
            return self._publish(self._last_graph)
        self._relabel = False
        return self._fold(frame)

    def _fold(self, frame: RGBDFrame) -> SceneGraph:
        """Fold ``frame`` into the scene graph and publish it (and, at most at ``preview_hz``, a preview)."""
        self._last_frame_seq, self.latest_frame = frame.seq, frame
        if self._pending_focus is not None:
            self.pipeline.set_focus_object(self._pending_focus)
            self._pending_focus = None
        held = self.executor.held
        self.pipeline.set_held(held.object_id if held else None, held.T_base_tcp_grasp if held else None)
        t0 = time.perf_counter()
        graph = canonical_categories(self.pipeline.update(frame, self.robot.state()))
        self.timings["perception_s"] += time.perf_counter() - t0
        self._last_graph = graph
        if self.lockstep or time.monotonic() - self._t_preview >= self.preview_period:
            # lockstep: one preview per fold, sent before its scene, so the image a cloud attaches
            # to a prompt is the view that scene came from
            self.pub_preview.put(jpeg_preview(frame.rgb, "wrist", frame.stamp_ns))
            self._t_preview = time.monotonic()
        scene = self._publish(graph)
        with self._folded:
            self._n_folded += 1
            self._folded.notify_all()
        return scene

    def _publish(self, graph: SceneGraph) -> SceneGraph:
        scene = self.pub_scene.put(graph.model_copy(update={"limits": self.server.safety.limits}))
        if self.lockstep:
            # Act on the scene as it crossed the wire (float32 on the wire), which is what the cloud planned
            # on and what the action server's own subscription stores too: else which copy the executor got
            # depended on when the loopback sample arrived.
            scene = codec.decode_as(codec.encode(scene), SceneGraph)
        self.server.safety.scenes.update(scene)
        self.latest_scene = scene
        self.counters["scenes"] += 1
        if self.on_scene is not None:
            self.on_scene(scene)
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
