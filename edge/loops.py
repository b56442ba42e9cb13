"""The edge node's two clocks: when it folds frames, runs goals and publishes state.

    loop = WallClockLoop(EdgeNode(bus, "fr3", robot, camera, pipeline, Executor(robot)).start())
    loop.run(stop)                       # until stop is set; a DeviceError is counted and logged

**Wall clock** (:class:`WallClockLoop`, real hardware): goals run on the action server's
worker thread while :meth:`WallClockLoop.step` polls the camera; a frame is folded whenever a
new one exists and no goal moves the arm (an ``observe`` call holds it still, so its frames are
folded), and once more after each goal (the next frame: one already folded is never sent again as a new
scene). Robot state is published at ``state_hz`` of the wall clock.

**Lockstep** (:class:`LockstepLoop`, chosen by the sim launcher for a simulator whose clock
advances only inside robot commands; the node is built with ``inline_goals=True``): goals run
inside :meth:`LockstepLoop.step`, on its thread, and perception folds exactly one frame at each
observation point -- at start and after every result (refusals included) -- so what the edge
perceives, and the physics it drives, is a function of the seed and the goals alone, not of how
fast the edge, the cloud or the transport happen to be. While the edge waits for the cloud, no
command runs and sim time stands still. Robot state is then published from the executor's
progress at ``state_hz`` of the robot's clock.

Both publish the node's statistics at 1 Hz of the wall clock.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

from progvlm.common.errors import CanceledError, ConfigError, DeviceError
from progvlm.common.messages import ActionResult, SceneGraph
from progvlm.edge.interfaces import RGBDFrame, RobotState
from progvlm.edge.node import EdgeNode

log = logging.getLogger("progvlm.edge")
OBSERVE_FRAMES = 4
"""Frames of the still scene an ``observe`` call waits for (near-zone views gather over them)."""
STATS_PERIOD_S = 1.0


class _Loop:
    """What both clocks share: statistics at 1 Hz and the run loop."""

    def __init__(self, node: EdgeNode) -> None:
        self.node = node
        self._t_stats = 0.0

    def step(self) -> SceneGraph | None:
        raise NotImplementedError

    def _stats_if_due(self) -> None:
        now = time.monotonic()
        if now - self._t_stats >= STATS_PERIOD_S:
            self.node.publish_stats()
            self._t_stats = now

    def run(self, stop: threading.Event, idle_s: float = 0.01, until: Callable[[EdgeNode], bool] | None = None) -> None:
        """Step until ``stop`` is set or ``until(node)`` holds, ``idle_s`` apart."""
        while not stop.is_set():
            try:
                self.step()
            except DeviceError as exc:
                self.node.counters["device_errors"] += 1
                log.warning("device error: %s", exc)
            if until is not None and until(self.node):
                return
            stop.wait(idle_s)


class WallClockLoop(_Loop):
    """Real hardware: goals on the action server's worker, frames folded as they come."""

    def __init__(self, node: EdgeNode) -> None:
        if node.server.inline:
            raise ConfigError("EdgeNode inline_goals must be False for a WallClockLoop (goals run on the "
                              "action server's worker), got True")
        super().__init__(node)
        node.executor.on_observe = self._wait_for_still_frames
        node.on_result = self._on_result
        self._was_busy = False
        self._t_state = 0.0

    def _on_result(self, _res: ActionResult) -> None:
        self.node.refold = True  # the goal's re-observation, even if no new frame came yet

    def _wait_for_still_frames(self, n: int = OBSERVE_FRAMES, timeout_s: float = 5.0) -> None:
        """Hold an ``observe`` call's arm still until ``n`` new frames of the still scene were folded (by
        :meth:`step`, on its thread), so what it observes does not depend on how fast this machine
        happens to be (wall timeout: a dead camera). Holding is a command: a simulator's clock, which
        advances only inside commands, makes its camera's next frames meanwhile."""
        node = self.node
        target, deadline, dt = node.folds + n, time.monotonic() + timeout_s, node.robot.control_period_s()
        q_hold = node.robot.state().q
        while node.folds < target and time.monotonic() < deadline:
            node.executor.hold(dt, q_hold)

    def step(self) -> SceneGraph | None:
        """One cycle: publish state; if no goal runs, fold a new frame into the scene graph and publish it."""
        node = self.node
        now = time.monotonic()
        busy = node.busy
        st = node.robot.state()
        if now - self._t_state >= node.state_period:
            node.publish_state(st, busy)
            self._t_state = now
        scene = None
        # Perception does not run while a goal moves the arm (control owns the CPU and frames taken
        # in motion blur); it does while an ``observe`` call holds the arm still.
        observing = node.executor.observing.is_set()
        if not busy or observing:
            frame = node.read_frame()
            if frame is not None and frame.seq == node.last_frame_seq:
                # This frame was folded (or refused) already; folding it again would publish nothing new.
                # A re-observation, a refold or an observe call wants the camera's next frame.
                frame = node.read_newer_frame() if (self._was_busy or node.refold or observing) else None
            if frame is not None:
                node.refold = False
                scene = node.fold(frame)
        self._was_busy = busy
        self._stats_if_due()
        return scene


class LockstepLoop(_Loop):
    """A simulator whose time advances only inside robot commands: goals and observations on one thread."""

    def __init__(self, node: EdgeNode) -> None:
        if not node.server.inline:
            raise ConfigError("EdgeNode inline_goals must be True for a LockstepLoop (goals run on the loop's "
                              "thread), got False")
        super().__init__(node)
        self._observe = True  # an observation is due (at start, and after every result)
        self._t_state_ns = -(2**62)
        node.on_result = self._observe_after
        node.executor.on_observe = self._fold_still_frames
        feedback = node.executor.on_progress

        def on_progress(p: Any) -> None:
            if feedback is not None:
                feedback(p)
            self._state_at(p.state)

        node.executor.on_progress = on_progress

    def _observe_after(self, _res: ActionResult) -> None:
        self._observe = True

    def _state_at(self, st: RobotState) -> None:
        """Robot state at ``state_hz`` of the robot's own clock."""
        if st.stamp_ns - self._t_state_ns >= self.node.state_period * 1e9:
            self.node.publish_state(st, self.node.busy)
            self._t_state_ns = st.stamp_ns

    def step(self) -> SceneGraph | None:
        """Run the goal the cloud sent, if any, then observe once if an observation is due."""
        scene = self._observe_due()  # a refusal's observation comes before the next goal runs
        if self.node.server.run_pending():
            scene = self._observe_due() or scene
        self._stats_if_due()
        return scene

    def _observe_due(self) -> SceneGraph | None:
        node = self.node
        if not (self._observe or node.refold):
            return None
        self._state_at(node.robot.state())
        frame = node.read_frame()
        if frame is None:  # a dropped tick: the next read lets the sim run to the next one
            return None
        seen = frame.seq == node.last_frame_seq
        if seen and (node.last_graph is None or node.last_graph.frame_seq != frame.seq):
            # Perception could not use this frame (fold said why): its scene would be the previous one,
            # whose stamp ages while the cloud plans on it. Hold still until the camera's next frame.
            frame = self._next_frame()
            if frame is None:
                return None
        elif seen and node.last_graph is not None and not node.focus_pending and not node.refold:
            # No time passed since this frame was folded (an observe call ended the goal, or the goal was
            # refused): publish the same, current view again, after the result. Folding it twice would move
            # the envelopes, and the cloud could plan on either copy, whichever reached it first.
            self._observe = False
            return node.publish(node.last_graph)
        node.refold = False
        # One preview per fold, sent before its scene, so the image a cloud attaches to a prompt is
        # the view that scene came from.
        scene = node.fold(frame, preview=True)
        if scene is not None:
            self._observe = False
        return scene

    def _next_frame(self, max_wait_s: float = 1.0) -> RGBDFrame | None:
        """Hold the arm still until the camera has a frame newer than the last one read (at most
        ``max_wait_s`` of robot time: a dead camera); None if none came (counted in ``stale_frames``)."""
        node = self.node
        dt, q_hold = node.robot.control_period_s(), node.robot.state().q
        try:
            for _ in range(int(max_wait_s / dt)):
                frame = node.read_frame(count_stale=False)
                if frame is not None and frame.seq != node.last_frame_seq:
                    return frame
                node.executor.hold(dt, q_hold)
        except CanceledError:  # the edge is closing
            return None
        node.counters["stale_frames"] += 1
        return None

    def _fold_still_frames(self, n: int = OBSERVE_FRAMES, max_wait_s: float = 1.0) -> None:
        """An ``observe`` call, on this loop's thread: fold ``n`` new frames of the still scene, holding
        the arm still until each next camera frame exists (at most ``max_wait_s`` of robot time per frame)."""
        node = self.node
        dt, q_hold = node.robot.control_period_s(), node.robot.state().q
        for _ in range(n):
            for _ in range(int(max_wait_s / dt)):
                t0, tx0 = time.perf_counter(), node.bus.transport_s
                frame: RGBDFrame | None = node.read_frame(count_stale=False)
                folded = frame is not None and frame.seq != node.last_frame_seq
                if folded:
                    node.fold(frame, preview=True)  # type: ignore[arg-type]
                # seeing, not moving: the goal's control time excludes it (its transport is counted apart)
                node.timings["seeing_in_goals_s"] += time.perf_counter() - t0 - (node.bus.transport_s - tx0)
                if folded:
                    break
                node.executor.hold(dt, q_hold)
            else:
                node.counters["stale_frames"] += 1
                return
