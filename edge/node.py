"""The edge node: perception and the action server for one robot (``progvlm edge`` starts it,
see :mod:`progvlm.edge.launch`).

I/O contract (rendered from the stream table, :mod:`progvlm.common.streams`; keys under ``progvlm/<robot>/``):

================================  =============  ==============================  ===================================
key                               how            schema                          QoS; rate; notes
================================  =============  ==============================  ===================================
scene                             put            scene_graph                     block, data; each new camera frame
                                                                                 while no goal runs, then once after
                                                                                 each goal; the edge checks and runs
                                                                                 goals against the scenes it made,
                                                                                 in process, never against this
                                                                                 stream
state                             put            robot_state                     drop, data; --state-hz (30 Hz)
camera/<camera>/jpeg              put            camera_preview                  drop, data; --preview-hz (1 Hz); in
                                                                                 lockstep one per scene, just before
                                                                                 it; the cloud reads it with
                                                                                 --camera and attaches it with
                                                                                 --image
action/goal                       queryable      action_goal -> goal_reply       block, interactive-high; one per
                                                                                 plan step; answered at once:
                                                                                 accepted, or refused with a reason
                                                                                 code; timeout --goal-timeout
action/cancel                     queryable      cancel_request -> cancel_reply  block, interactive-high; when a
                                                                                 result is overdue
action/feedback                   put            action_feedback                 drop, data; about 20 Hz while a
                                                                                 goal runs; drop: a put from the
                                                                                 control loop never waits on the
                                                                                 network
action/result                     put            action_result                   block, data; once per goal,
                                                                                 refusals included; every result is
                                                                                 followed by a fresh scene; sent
                                                                                 from the edge's sender thread, and
                                                                                 kept in its result store
                                                                                 (action/results)
action/results                    queryable      result_request -> result_reply  block, interactive-high; a
                                                                                 restarted or reconnected cloud,
                                                                                 once per goal left in flight; an
                                                                                 overdue result; the edge's record
                                                                                 of a goal id: unknown, running, or
                                                                                 done with its result (the last 256
                                                                                 goals)
action/scene                      queryable      scene_request -> scene_graph    block, interactive-high; at start
                                                                                 and whenever the cloud needs a
                                                                                 current view; answered with the
                                                                                 newest scene the edge published (an
                                                                                 idle edge publishes none by itself)
action/points                     queryable      points_request -> frame_points  block, data-low; on demand: a
                                                                                 viewer (progvlm view --points); the
                                                                                 newest folded frame's points in the
                                                                                 base frame, downsampled, its
                                                                                 instance mask and the near-zone
                                                                                 points of each object's components;
                                                                                 nothing on the control path asks it
action/log                        put            goal_log                        block, data; once per goal
                                                                                 answered; each goal the edge
                                                                                 answered with its reply, so a tap
                                                                                 sees what queries carry
memory                            sub (history)  task_memory                     block, data; on every change; the
                                                                                 edge takes the task instruction
                                                                                 from it when given none
stats/edge                        put            stats                           drop, data; 1 Hz; the cloud once
                                                                                 more at the end; counters and
                                                                                 gauges, each described under
                                                                                 Statistics in docs/wire.md
alive/edge/<epoch>                token          (token)                         held while running; the launcher
                                                                                 waits on it before starting the
                                                                                 cloud; the cloud follows the newest
                                                                                 epoch and holds while its token is
                                                                                 gone
progvlm/cloud/alive/<id>/<epoch>  watch          (token)                         held while running; with none alive
                                                                                 (after one was seen) the edge holds
                                                                                 and refuses goals; fleet workers
                                                                                 count each other by it to share the
                                                                                 robots
task                              query          task_request -> task_reply      block, interactive-high; when a
                                                                                 person or a program submits,
                                                                                 cancels or asks; answered by the
                                                                                 cloud worker that owns the robot
                                                                                 (progvlm cloud serve); tasks queue
                                                                                 per robot
owner/lease                       queryable      lease_request -> lease_reply    block, interactive-high; a worker
                                                                                 that sees the robot and does not
                                                                                 own it; the edge grants the robot
                                                                                 to one worker at a time, while that
                                                                                 worker's presence token lives, and
                                                                                 hands it the task memory image it
                                                                                 keeps
owner/memory                      queryable      memory_image -> image_reply     block, interactive-high; before
                                                                                 each goal, and when a task is
                                                                                 queued or ends; stored only from
                                                                                 the lease holder; a refusal means
                                                                                 the worker lost the robot and stops
                                                                                 serving it
================================  =============  ==============================  ===================================

The action keys are served by :mod:`progvlm.edge.control.server`, in this process.

Perception does not run while a goal moves the arm: the frame that follows a goal is
the re-observation the cloud waits for (the paper's feedback loop). Every timestamp is
the camera's clock (sim time in simulation), so staleness checks compare like with like.

The node does what either clock does: fold a frame and publish its scene, publish state and
statistics, point perception at the goal's object. When it does them is its loop's
(:mod:`progvlm.edge.loops`): :class:`~progvlm.edge.loops.WallClockLoop` on real hardware,
:class:`~progvlm.edge.loops.LockstepLoop` for a simulator whose clock advances only inside
robot commands (the node is then built with ``inline_goals=True``, so goals run on the loop's
thread).
"""

from __future__ import annotations

import io
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from progvlm.common import keys as K
from progvlm.common import streams
from progvlm.common.bus import Bus
from progvlm.common.errors import PerceptionError, StaleFrameError
from progvlm.common.messages import (
    ActionGoal,
    ActionResult,
    CameraPreview,
    FramePoints,
    PointsRequest,
    RobotStateMsg,
    SceneGraph,
    SceneRequest,
    Stats,
    TaskMemorySnapshot,
)
from progvlm.edge.control.executor import Executor
from progvlm.edge.control.server import ActionServer
from progvlm.edge.interfaces import Camera, RGBDFrame, Robot, RobotState, fixed_camera_pose
from progvlm.edge.owner_lease import OwnerLease
from progvlm.edge.spatial.frame_points import frame_points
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


def goal_object(goal: ActionGoal) -> int | None:
    """The object a goal works on: an insert's target, else the part it approaches or grasps; None
    when it names none."""
    for key in ("target_id", "object_id"):
        ids = [v for c in goal.calls if isinstance(v := c.args.get(key), int) and not isinstance(v, bool)]
        if ids:
            return ids[0]
    return None


class EdgeNode:
    """Wires a robot, a camera, the spatial pipeline and the action server onto one bus."""

    def __init__(self, bus: Bus, robot_name: str, robot: Robot, camera: Camera, pipeline: SpatialPipeline,
                 executor: Executor, *, max_frame_age_ms: float = 500.0, state_hz: float = 30.0,
                 preview_hz: float = 1.0, instruction: str = "", inline_goals: bool = False,
                 memory_dir: Path | None = None, scene_camera: Camera | None = None) -> None:
        self.bus, self.keys = bus, K.RobotKeys(robot_name)
        self.robot, self.camera, self.pipeline, self.executor = robot, camera, pipeline, executor
        self.scene_camera = scene_camera
        """A camera fixed in the base frame beside the wrist camera, or None: each fold first folds its newest
        frame into the same pipeline (perception only), then the wrist frame, whose scene is published."""
        self._scene_camera_seq = -1
        self.max_frame_age_ms, self.state_period, self.preview_period = max_frame_age_ms, 1 / state_hz, 1 / preview_hz
        self.server = ActionServer(bus, self.keys, executor, inline=inline_goals)
        self.lease = OwnerLease(bus, robot_name, memory_dir)
        """The robot's ownership lease among cloud workers, and the task memory image it keeps for them."""
        self.server.on_accept = self._focus_on_goal
        self.server.on_result = self._on_result
        self.latest_frame: RGBDFrame | None = None
        """The frame the latest scene was folded from."""
        self.latest_scene: SceneGraph | None = None
        self.latest_memory: TaskMemorySnapshot | None = None
        self.last_graph: SceneGraph | None = None
        """The graph the latest fold made (before the publisher stamped it)."""
        self.last_frame_seq = -1
        self.on_scene: Callable[[SceneGraph], None] | None = None
        """Called with each scene right after it is published, on the thread that folded it."""
        self.on_result: Callable[[ActionResult], None] | None = None
        """Called with each result the action server published, refusals included, on the thread that
        published it (both loops re-observe on it). In process: a result another client puts is not ours."""
        self.refold = False
        """Fold the current frame again, even if it was folded: labels follow a new instruction (the loop
        clears it when it folds)."""
        self.timings: dict[str, float] = {"perception_s": 0.0, "seeing_in_goals_s": 0.0}
        """Wall seconds this node spent in perception (the pipeline's update), and the part of
        goals' time spent reading and folding frames (an ``observe`` call's still frames, lockstep)."""
        self.counters: dict[str, int] = {"scenes": 0, "stale_frames": 0, "device_errors": 0,
                                         "scene_camera_frames": 0, "scene_camera_stale": 0}
        self._bad_streak = 0
        self._stale_streak = 0
        self._fixed_instruction = instruction
        if instruction:
            pipeline.instruction = instruction
        self._pending_focus: int | None = None
        self._folded = threading.Condition()
        self._n_folded = 0
        self._t_preview = 0.0

    def start(self) -> EdgeNode:
        self.server.start()
        self.lease.start()
        # Queued: a scene leaves through the bus's sender thread, after the result it follows (same thread,
        # same order), and the loop that folded it never waits on the network.
        self.pub_scene = self.bus.publisher(streams.SCENE, self.keys, queued=True)
        self.pub_state = self.bus.publisher(streams.STATE, self.keys)
        self.pub_preview = self.bus.publisher(streams.CAMERA, self.keys, at="wrist")
        self.pub_stats = self.bus.publisher(streams.STATS, self.keys, at="edge")
        self.bus.subscribe(streams.MEMORY, self.keys, self._on_memory)
        self.bus.queryable(streams.SCENE_REQUEST, self.keys, self._on_scene_request)
        self.bus.queryable(streams.POINTS, self.keys, self._on_points_request)
        self.bus.declare_token(streams.EDGE_ALIVE, self.keys)
        return self

    def close(self) -> None:
        self.server.close()

    @property
    def busy(self) -> bool:
        """A goal runs (or is accepted and about to)."""
        return self.server.busy

    # --- inputs ---------------------------------------------------------------------------
    def _on_memory(self, _key: str, snap: Any) -> None:
        self.latest_memory = snap
        if not self._fixed_instruction and snap.instruction and snap.instruction != self.pipeline.instruction:
            log.info("task instruction from the cloud: %s", snap.instruction)
            self.pipeline.instruction = snap.instruction
            self.refold = True  # fold the current frame again so labels follow the new instruction

    def _on_result(self, res: ActionResult) -> None:
        # Every result (even one that took no time, or a refusal) is followed by a fresh scene:
        # that is the re-observation the cloud plans its next step on.
        if self.on_result is not None:
            self.on_result(res)

    def _on_scene_request(self, _req: SceneRequest) -> SceneGraph:
        """The newest published scene, with its own seq: in lockstep an idle edge publishes none by itself,
        and on the wall clock a new one follows with the next frame anyway."""
        scene = self.latest_scene
        if scene is None:
            raise PerceptionError("no scene folded yet")
        return scene

    def _on_points_request(self, req: PointsRequest) -> FramePoints:
        """The frame the latest scene was folded from, as points for a viewer (read on Zenoh's thread: the
        frame, mask and component points are replaced whole by a fold, never changed in place)."""
        frame, scene = self.latest_frame, self.latest_scene
        if frame is None or scene is None:
            raise PerceptionError("no frame folded yet")
        T_base_ee = frame.T_base_ee if frame.T_base_ee is not None else np.asarray(scene.T_base_ee, dtype=np.float64)
        return frame_points(frame, T_base_ee, req, self.pipeline.last_mask, dict(self.pipeline.last_component_points))

    def _focus_on_goal(self, goal: ActionGoal) -> None:
        """Centre perception's zones on the object the goal works on, so that object gets the near-zone
        analysis (bore, keyway, rib) while the arm works at it; applied at the next fold, on the thread
        that folds. A goal that names no object keeps the focus."""
        target = goal_object(goal)
        if target is not None:
            self._pending_focus = target

    def read_frame(self, count_stale: bool = True) -> RGBDFrame | None:
        """The camera's newest frame, or None when it is older than ``max_frame_age_ms`` (counted in
        ``stale_frames`` if ``count_stale``)."""
        try:
            frame = self.camera.read_latest(self.max_frame_age_ms)
        except StaleFrameError as exc:
            if count_stale:
                self.counters["stale_frames"] += 1
                if self._stale_streak % 100 == 0:  # the first of a run of stale reads, then every 100th
                    log.warning("no fresh camera frame (%d in a row): %s", self._stale_streak + 1, exc)
                self._stale_streak += 1
            return None
        self._stale_streak = 0
        return frame

    def read_newer_frame(self) -> RGBDFrame | None:
        """A frame newer than the one last read, if the camera has one now (a simulator whose clock stands
        still lets it pass to the next camera tick, the robot holding still); else None."""
        try:
            frame = self.camera.read_latest(0.0)
        except StaleFrameError:
            return None
        return frame if frame.seq != self.last_frame_seq else None

    # --- outputs --------------------------------------------------------------------------
    def fold(self, frame: RGBDFrame, preview: bool | None = None) -> SceneGraph | None:
        """Fold ``frame`` into the scene graph and publish it, after a preview of the frame if ``preview``
        (None: at most at ``preview_hz`` of the wall clock). None, and nothing published, when perception
        could not use the frame (the reason is logged; the pipeline counts it in ``bad_frames``): the previous scene
        is not sent again as if it were new."""
        self.last_frame_seq, self.latest_frame = frame.seq, frame
        if self._pending_focus is not None:
            self.pipeline.set_focus_object(self._pending_focus)
            self._pending_focus = None
        held = self.executor.held
        self.pipeline.set_held(held.object_id if held else None, held.T_base_tcp_grasp if held else None)
        t0 = time.perf_counter()
        self._fold_scene_camera()
        graph = self.pipeline.update(frame, self.robot.state())
        self.timings["perception_s"] += time.perf_counter() - t0
        if self.pipeline.last_bad_frame:  # counted by the pipeline (bad_frames, bad_frame.<class>)
            if self._bad_streak % 50 == 0:
                log.warning("frame %d not used: %s (%d in a row); no new scene", frame.seq,
                            self.pipeline.last_bad_frame, self._bad_streak + 1)
            self._bad_streak += 1
            return None
        self._bad_streak = 0
        self.last_graph = graph
        if preview or (preview is None and time.monotonic() - self._t_preview >= self.preview_period):
            self.pub_preview.put(jpeg_preview(frame.rgb, "wrist", frame.stamp_ns))
            self._t_preview = time.monotonic()
        scene = self.publish(graph)
        with self._folded:
            self._n_folded += 1
            self._folded.notify_all()
        return scene

    def _fold_scene_camera(self) -> None:
        """Fold the scene camera's newest frame, if there is one not yet folded; its graph is not published (the
        wrist frame folded next makes the scene), and a frame perception cannot use is only counted."""
        if self.scene_camera is None:
            return
        try:
            frame = self.scene_camera.read_latest(self.max_frame_age_ms)
        except StaleFrameError:
            self.counters["scene_camera_stale"] += 1
            return
        if frame.seq == self._scene_camera_seq:
            return
        self._scene_camera_seq = frame.seq
        state = self.robot.state()
        if frame.T_base_cam is not None and frame.T_base_ee is None:  # a camera that cannot sample the robot
            frame = replace(frame, T_base_ee=state.T_base_ee, T_ee_cam=fixed_camera_pose(frame.T_base_cam,
                                                                                          state.T_base_ee))
        self.pipeline.update(frame, state)
        self.counters["scene_camera_frames"] += 1

    @property
    def focus_pending(self) -> bool:
        """A goal's object is to become the focus at the next fold."""
        return self._pending_focus is not None

    def publish(self, graph: SceneGraph) -> SceneGraph:
        """Publish ``graph`` (already as the wire carries it) and hand the stamped copy to safety and ``on_scene``:
        the only way a scene reaches safety and the executor (they never read it back from the bus)."""
        scene = self.pub_scene.put(graph.model_copy(update={"limits": self.server.safety.limits}))
        self.server.safety.scenes.update(scene)
        self.latest_scene = scene
        self.counters["scenes"] += 1
        if self.on_scene is not None:
            self.on_scene(scene)
        return scene

    def publish_state(self, st: RobotState, busy: bool) -> None:
        self.pub_state.put(robot_state_msg(st, holding=self.server.holding or not busy))

    def publish_stats(self) -> None:
        counters = {**self.counters, **{k.replace("/", "."): int(v) for k, v in self.pipeline.counters.items()}}
        counters.update({f"decode_errors.{k}": v for k, v in self.bus.decode_errors.items()})
        gauges = {f"t_{k}_s": float(v) for k, v in self.pipeline.timings.items()}
        self.pub_stats.put(Stats(process="edge", counters={k[:128]: v for k, v in counters.items()},
                                 gauges={k[:128]: v for k, v in gauges.items()}))

    @property
    def folds(self) -> int:
        """Frames folded into a published scene since start."""
        with self._folded:
            return self._n_folded
