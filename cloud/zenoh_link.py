"""The cloud's :class:`~progvlm.cloud.link.EdgeLink` over Zenoh: it follows one edge run (its epoch), keeps
that run's newest scene and results, asks the edge's result store and scene service, and holds while the edge
is gone. The process around it is :mod:`progvlm.cloud.node`."""

from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from typing import Literal

from progvlm.cloud.follow import EdgeFollower
from progvlm.common import keys, streams
from progvlm.common.bus import Bus
from progvlm.common.epochs import Epoch
from progvlm.common.errors import EdgeGoneError, QueryTimeoutError
from progvlm.common.messages import (
    ActionGoal,
    ActionResult,
    CameraPreview,
    CancelRequest,
    GoalReply,
    ResultReply,
    ResultRequest,
    RobotStateMsg,
    SceneGraph,
    SceneRequest,
    TaskMemorySnapshot,
)

log = logging.getLogger("progvlm.cloud")


class ZenohEdgeLink:
    """The planner's :class:`~progvlm.cloud.link.EdgeLink` over a :class:`Bus`, following one edge run.

    ``edge_epoch`` is the edge run followed (:class:`~progvlm.cloud.follow.EdgeFollower`: the newest edge
    presence token's epoch), ``edge_alive`` whether its token is present, and ``on_edge(epoch, alive)`` is
    called (on a Zenoh thread) when the followed run changes (``alive`` True) or its token goes or comes back.
    Scenes, state, camera previews and results count only from the followed run (the others are counted in
    ``ignored``); a goal is sent to it and only its reply counts; a result counts only for a goal this link
    sent (or waits for: a goal a previous process of this cloud sent, from its memory), from the run it was
    sent to. After a switch the new run's scenes are newer than any of the old run's, whatever their seq, and
    a goal planned on a scene of the old run is not sent (it comes back refused, ``stale_scene``).

    While the followed run's token is gone every wait holds (its own deadline paused), with a log line when the
    edge goes, every ``HOLD_LOG_S`` while it stays away, and when it is back; after ``edge_timeout_s`` away a
    wait raises :class:`EdgeGoneError`, as does any wait after a new edge run appeared when ``on_new_edge`` is
    ``exit``. When the edge is back, a result still awaited is fetched from the edge's result store (it may
    have been published while the link was cut) and a scene is asked for.
    """

    HOLD_LOG_S = 5.0

    def __init__(self, bus: Bus, robot: str, camera: str | None = None, keep_results: int = 256,
                 edge_timeout_s: float = 30.0, query_timeout_s: float = 1.0,
                 on_new_edge: Literal["resume", "exit"] = "resume") -> None:
        self.bus, self.k = bus, keys.RobotKeys(robot)
        self.edge_timeout_s, self.query_timeout_s, self.on_new_edge = edge_timeout_s, query_timeout_s, on_new_edge
        self._gone_at: float | None = None
        self.edge_returns = 0
        """How many times the edge came back (its run's token, or a new run's) after it was gone."""
        self._ended: str | None = None
        """Why every wait must end now (a new edge run with ``on_new_edge`` exit)."""
        self._cond = threading.Condition()
        self._follow = EdgeFollower()
        self._scene: SceneGraph | None = None
        self._scene_epoch: Epoch | None = None
        self._handed: Epoch | None = None
        """The run of the last scene handed to the planner: a scene of another run is newer than any seq."""
        self._returns_handed = 0
        """``edge_returns`` when the planner was last handed a scene: a plan made before the edge went away is
        never sent after it is back (the edge may have aborted a goal meanwhile; the view is old)."""
        self._handed_seqs: OrderedDict[int, Epoch] = OrderedDict()
        """The run each recently handed scene seq came from: a goal planned on an old run's scene is not sent."""
        self._early: OrderedDict[Epoch, SceneGraph] = OrderedDict()
        """The latest scene of each newer run whose token has not arrived yet (a cached scene can come first)."""
        self.state: RobotStateMsg | None = None
        self._image: bytes | None = None
        self._results: OrderedDict[str, tuple[ActionResult, Epoch]] = OrderedDict()
        self._seq_at_result: dict[str, int] = {}
        """The newest scene seq when each result arrived: a later seq was published after the result."""
        self._sent: OrderedDict[str, Epoch] = OrderedDict()
        """Each goal this link sent, and the edge run it was sent to."""
        self._keep = keep_results
        self.on_edge: Callable[[Epoch, bool], None] | None = None
        self.scenes_received = 0
        """Scenes received from the followed run (each decoded once, on its Zenoh thread)."""
        self.scenes_missed = 0
        """Scenes of the followed run never received: the gaps in their publisher's seq (a sample lost, or
        dropped by a subscriber that could not keep up)."""
        self._last_scene_seq: tuple[Epoch | None, int] = (None, 0)
        self._memory_pub = bus.publisher(streams.MEMORY, self.k)
        bus.watch_liveliness(streams.EDGE_ALIVE, self.k, self._on_edge_token)
        bus.subscribe_tagged(streams.SCENE, self.k, self._on_scene)
        bus.subscribe_tagged(streams.STATE, self.k, self._on_state)
        bus.subscribe_tagged(streams.RESULT, self.k, self._on_result)
        if camera:
            bus.subscribe_tagged(streams.CAMERA, self.k, self._on_image, at=camera)

    @property
    def edge_epoch(self) -> Epoch | None:
        """The edge run this link follows (None before any edge token was seen)."""
        return self._follow.epoch

    @property
    def edge_alive(self) -> bool:
        """The followed run's presence token is present."""
        return self._follow.alive

    @property
    def edge_epochs(self) -> int:
        """Edge runs followed so far: 1, plus one per restart seen."""
        return self._follow.switches

    @property
    def ignored(self) -> dict[str, int]:
        """Samples per stream that did not come from the followed edge run (a spoofer, an old run)."""
        with self._cond:
            return dict(self._follow.ignored)

    # --- callbacks (Zenoh threads) ---------------------------------------------------------------
    def _on_edge_token(self, key: str, alive: bool) -> None:
        with self._cond:
            was = self._follow.alive
            switched = self._follow.on_token(key, alive)
            epoch = self._follow.epoch
            if switched:
                assert epoch is not None
                # The old run's scene is no plan's base any more: goals on its seq would be refused.
                self._scene, self._scene_epoch = self._early.pop(epoch, None), epoch
                for old in [e for e in self._early if not e.newer_than(epoch)]:
                    del self._early[old]
                if self._follow.switches > 1 and self.on_new_edge == "exit":
                    self._ended = f"a new edge run {epoch} appeared (--on-new-edge exit)"
                    log.error("%s: ending", self._ended)
            self._track_presence()
            self._cond.notify_all()
        if self.on_edge is not None and epoch is not None and (switched or was != self._follow.alive):
            self.on_edge(epoch, self._follow.alive)

    def _on_scene(self, key: str, msg: SceneGraph, epoch: Epoch | None) -> None:
        with self._cond:
            if not self._follow.follows("scene", epoch):
                if epoch is not None and epoch.newer_than(self._follow.epoch):
                    self._early[epoch] = msg
                    self._early.move_to_end(epoch)
                    while len(self._early) > 8:
                        self._early.popitem(last=False)
                return
            if key:  # published (a scene asked for comes back on a reply, outside the seq order)
                self.scenes_received += 1
                last_epoch, last_seq = self._last_scene_seq
                if last_epoch == epoch and msg.seq > last_seq + 1:
                    self.scenes_missed += msg.seq - last_seq - 1
                if last_epoch != epoch or msg.seq > last_seq:
                    self._last_scene_seq = (epoch, msg.seq)
            if self._scene is None or msg.seq > self._scene.seq or msg.stamp_ns > self._scene.stamp_ns:
                self._scene, self._scene_epoch = msg, epoch
                self._cond.notify_all()

    def _on_state(self, _key: str, msg: RobotStateMsg, epoch: Epoch | None) -> None:
        with self._cond:
            if self._follow.follows("state", epoch):
                self.state = msg

    def _on_image(self, _key: str, msg: CameraPreview, epoch: Epoch | None) -> None:
        with self._cond:
            if self._follow.follows("camera", epoch):
                self._image = msg.jpeg

    def _on_result(self, _key: str, msg: ActionResult, epoch: Epoch | None) -> None:
        with self._cond:
            if not self._follow.follows("result", epoch):
                return
            assert epoch is not None
            self._add_result(msg, epoch)

    def _add_result(self, msg: ActionResult, epoch: Epoch) -> None:
        """Keep ``msg`` from the followed run ``epoch`` (the caller holds the lock); a result is kept once."""
        sent_to = self._sent.get(msg.goal_id)
        if sent_to is not None and sent_to != epoch:
            self._follow.ignored["result"] += 1  # for a goal sent to another edge run
            return
        if msg.goal_id in self._results:
            return
        self._results[msg.goal_id] = (msg, epoch)
        self._seq_at_result[msg.goal_id] = -1 if self._scene is None else self._scene.seq
        while len(self._results) > self._keep:
            old, _ = self._results.popitem(last=False)
            self._seq_at_result.pop(old, None)
        self._cond.notify_all()

    def _track_presence(self) -> None:
        """Note when the followed run went and came back (the caller holds the lock)."""
        if not self._follow.alive:
            if self._gone_at is None and self._follow.epoch is not None:
                self._gone_at = time.monotonic()
                log.warning("the edge is gone; holding (at most %.0f s, --edge-timeout)", self.edge_timeout_s)
        elif self._gone_at is not None:
            self.edge_returns += 1
            log.warning("the edge is back after %.1f s", time.monotonic() - self._gone_at)
            self._gone_at = None

    def end(self, reason: str | None) -> None:
        """Make every wait raise :class:`EdgeGoneError` with ``reason`` (a cancelled task, a lost lease), or,
        with None, let waits run again (the next task on this link)."""
        with self._cond:
            self._ended = reason
            self._cond.notify_all()

    @property
    def edge_gone(self) -> bool:
        """The followed edge run's token went and no run is back yet."""
        return self._gone_at is not None

    # --- holding ------------------------------------------------------------------------------------
    def _wait(self, ready: Callable[[], bool], timeout_s: float, on_return: Callable[[], object] | None = None) -> bool:
        """Wait (holding ``self._cond``) until ``ready()``, at most ``timeout_s``; the deadline pauses while the
        edge is gone, which raises :class:`EdgeGoneError` after ``edge_timeout_s`` away. ``on_return`` runs
        (lock released) each time the edge comes back during the wait."""
        deadline = time.monotonic() + max(0.0, timeout_s)
        returns = self.edge_returns
        next_log = time.monotonic() + self.HOLD_LOG_S
        while True:
            if self._ended is not None:
                raise EdgeGoneError(self._ended)
            if ready():
                return True
            now = time.monotonic()
            gone_at = self._gone_at
            if gone_at is not None:
                away = now - gone_at
                if away >= self.edge_timeout_s:
                    raise EdgeGoneError(f"the edge has been gone {away:.1f} s (--edge-timeout {self.edge_timeout_s:g})")
                if now >= next_log:
                    log.warning("edge gone %.1f s; holding (gives up at %.0f s)", away, self.edge_timeout_s)
                    next_log = now + self.HOLD_LOG_S
                step = min(0.5, self.edge_timeout_s - away)
                deadline += step  # paused while the edge is away
                self._cond.wait(step)
                continue
            if self.edge_returns != returns:
                returns = self.edge_returns
                if on_return is not None:
                    self._cond.release()
                    try:
                        on_return()
                    finally:
                        self._cond.acquire()
                    continue
            if now >= deadline:
                return False
            self._cond.wait(min(0.5, deadline - now))

    # --- EdgeLink ----------------------------------------------------------------------------------
    def _fresh(self, newer_than_seq: int) -> bool:
        s = self._scene
        return s is not None and (s.seq > newer_than_seq or self._scene_epoch != self._handed
                                  or self._returns_handed != self.edge_returns)

    def _hand(self) -> SceneGraph | None:
        self._handed = self._scene_epoch
        self._returns_handed = self.edge_returns
        if self._scene is not None and self._scene_epoch is not None:
            self._handed_seqs[self._scene.seq] = self._scene_epoch
            self._handed_seqs.move_to_end(self._scene.seq)
            while len(self._handed_seqs) > self._keep:
                self._handed_seqs.popitem(last=False)
        return self._scene

    def wait_scene(self, newer_than_seq: int, timeout_s: float) -> SceneGraph | None:
        with self._cond:
            self._wait(lambda: self._fresh(newer_than_seq), timeout_s,
                       on_return=lambda: self.request_scene(self.query_timeout_s))
            return self._hand() if self._fresh(newer_than_seq) else None

    def wait_scene_after(self, result: ActionResult, timeout_s: float) -> SceneGraph | None:
        with self._cond:
            seq0 = self._seq_at_result.get(result.goal_id, -1)
            _, result_epoch = self._results.get(result.goal_id, (None, None))

            def after() -> bool:
                s = self._scene
                if s is None or s.seq <= 0:
                    return False
                if result_epoch is not None and self._scene_epoch != result_epoch:
                    return True  # another run of the edge: observed after any result of the old one
                return s.stamp_ns >= result.stamp_ns > 0 or s.seq > seq0 >= 0

            self._wait(after, timeout_s, on_return=lambda: self.request_scene(self.query_timeout_s))
            return self._hand() if after() else None

    def send_goal(self, goal: ActionGoal, timeout_s: float) -> GoalReply:
        with self._cond:
            self._wait(lambda: not self.edge_gone, 0.0)  # never send into a known outage: hold first
            stale = self._returns_handed != self.edge_returns
        if stale:
            # Planned on a scene from before the edge went away: not sent. A "holding" refusal is transient:
            # the planner takes the scene asked for here and plans again.
            self.request_scene(self.query_timeout_s)
            log.warning("goal %s not sent: planned before the edge went away; planning again", goal.goal_id)
            return GoalReply(goal_id=goal.goal_id, accepted=False, reason_code="holding",
                             reason="planned on a scene from before the edge went away; not sent")
        with self._cond:
            edge = self._follow.epoch
            if edge is None:
                raise QueryTimeoutError(f"goal {goal.goal_id} not sent: no edge run is followed yet")
            planned_on = self._handed_seqs.get(goal.scene_seq)
            if planned_on is not None and planned_on != edge:
                # Planned on a scene of an edge run that is gone: the new run would refuse it, so it is not sent
                # (a transient refusal: the planner observes the new run's scene and plans again).
                self._follow.ignored["stale_goal"] += 1
                return GoalReply(goal_id=goal.goal_id, accepted=False, reason_code="stale_scene",
                                 reason=f"planned on scene {goal.scene_seq} of edge run {planned_on}; the edge "
                                        f"followed is now {edge}")
            # Before the query: the edge publishes a refusal's result before it replies.
            self._sent[goal.goal_id] = edge
            while len(self._sent) > self._keep:
                self._sent.popitem(last=False)
        return self.bus.query(streams.GOAL, self.k, goal, timeout_s, source=edge)

    def wait_result(self, goal_id: str, timeout_s: float) -> ActionResult | None:
        with self._cond:
            self._wait(lambda: goal_id in self._results, timeout_s,
                       on_return=lambda: self.fetch_result(goal_id, self.query_timeout_s))
            got = self._results.get(goal_id)
        if got is None and timeout_s > 0:
            fetched = self.fetch_result(goal_id, self.query_timeout_s)  # lost on the wire, kept by the edge?
            if fetched is not None and fetched.result is not None:
                return fetched.result
            self.cancel(goal_id)
        return None if got is None else got[0]

    def fetch_result(self, goal_id: str, timeout_s: float) -> ResultReply | None:
        with self._cond:
            edge = self._follow.epoch
        if edge is None:
            return None
        try:
            reply = self.bus.query(streams.RESULTS, self.k, ResultRequest(goal_id=goal_id), timeout_s, source=edge)
        except QueryTimeoutError as exc:
            log.warning("the edge's result store did not answer for %s: %s", goal_id, exc)
            return None
        if reply.result is not None:
            if reply.result.goal_id != goal_id:
                return None
            with self._cond:
                self._add_result(reply.result, edge)
        log.info("edge result store: goal %s is %s", goal_id, reply.state)
        return reply

    def request_scene(self, timeout_s: float) -> SceneGraph | None:
        with self._cond:
            edge = self._follow.epoch
            held = self._scene.seq if self._scene is not None else -1
        if edge is None:
            return None
        try:
            scene = self.bus.query(streams.SCENE_REQUEST, self.k, SceneRequest(newer_than_seq=held), timeout_s,
                                   source=edge)
        except QueryTimeoutError as exc:
            log.warning("no scene on request: %s", exc)
            return None
        self._on_scene("", scene, edge)
        return scene

    def cancel(self, goal_id: str) -> bool:
        with self._cond:
            edge = self._sent.get(goal_id, self._follow.epoch)
        if edge is None:
            return False
        try:
            reply = self.bus.query(streams.CANCEL, self.k, CancelRequest(goal_id=goal_id), 1.0, source=edge)
        except QueryTimeoutError:
            return False
        return reply.canceled

    def publish_memory(self, snapshot: TaskMemorySnapshot) -> None:
        self._memory_pub.put(snapshot)

    def latest_image(self) -> bytes | None:
        return self._image


def trust_counters(bus: Bus, link: ZenohEdgeLink) -> dict[str, int]:
    """What the link ignored and the bus dropped as forged, and the edge runs followed (docs/wire.md, Statistics)."""
    return {**{f"ignored.{k}": v for k, v in link.ignored.items()}, "edge_epochs": link.edge_epochs,
            "forged_epoch": bus.counters["forged_epoch"]}
