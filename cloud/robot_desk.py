"""One robot served by a fleet worker: its lease, its task queue, its planner thread, its memory image.

A :class:`RobotDesk` asks the robot's edge for the lease (:mod:`progvlm.edge.owner_lease`) until granted,
restores the task queue and the running task's memory from the image the edge hands over, answers the
robot's ``task`` queryable, and runs the queued tasks one after another on its own thread with its own
planner, VLM and task memory, so a slow model call or a failure of one robot never holds another.

The image is stored on the edge (``owner/memory``) whenever the queue changes and before every goal is sent
(after :meth:`~progvlm.cloud.memory.TaskMemory.prepare_goal` recorded it), so the edge never runs a goal
whose in-flight record it does not hold: the next owner reconciles that goal from the edge's result store
and never re-sends it. A refused store means the lease is gone: the desk stops serving the robot at once.
"""

from __future__ import annotations

import logging
import shutil
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgspec
from progvlm.cloud.config import PlannerConfig
from progvlm.cloud.decompose import RuleDecomposer
from progvlm.cloud.fleet_share import FleetShare
from progvlm.cloud.memory import TaskMemory
from progvlm.cloud.planner import Planner
from progvlm.cloud.stats_reporter import StatsReporter
from progvlm.cloud.store import MemoryStore
from progvlm.cloud.vlm.base import VLM
from progvlm.cloud.zenoh_link import ZenohEdgeLink
from progvlm.common import keys, streams
from progvlm.common.bus import Bus
from progvlm.common.errors import EdgeGoneError, QueryTimeoutError
from progvlm.common.messages import (
    ActionGoal,
    GoalReply,
    LeaseRequest,
    MemoryImage,
    SceneGraph,
    TaskReply,
    TaskRequest,
    TaskStatus,
)

log = logging.getLogger("progvlm.cloud.fleet")

CLAIM_PERIOD_S = 0.2
"""How often a desk without the lease asks again: takeover is the session lease plus at most this."""


class _Image(msgspec.Struct):
    """What the edge keeps for the robot's owner: the task queue and the running task's SQLite database."""

    tasks: list[dict[str, Any]]
    db: bytes = b""


class _SyncedLink:
    """The planner's link with the image stored on the edge before each goal leaves, and planning latency
    (scene handed to the planner -> its goal sent) recorded."""

    def __init__(self, link: ZenohEdgeLink, desk: RobotDesk) -> None:
        self._link, self._desk = link, desk
        self._scene_t: float | None = None

    def __getattr__(self, name: str) -> Any:
        return getattr(self._link, name)

    def _seen(self, scene: SceneGraph | None) -> SceneGraph | None:
        if scene is not None:
            self._scene_t = time.perf_counter()
        return scene

    def wait_scene(self, newer_than_seq: int, timeout_s: float) -> SceneGraph | None:
        return self._seen(self._link.wait_scene(newer_than_seq, timeout_s))

    def wait_scene_after(self, result: Any, timeout_s: float) -> SceneGraph | None:
        return self._seen(self._link.wait_scene_after(result, timeout_s))

    def request_scene(self, timeout_s: float) -> SceneGraph | None:
        return self._seen(self._link.request_scene(timeout_s))

    def send_goal(self, goal: ActionGoal, timeout_s: float) -> GoalReply:
        if self._scene_t is not None:
            self._desk.latencies_s.append(time.perf_counter() - self._scene_t)
            self._scene_t = None
        if not self._desk.sync():
            raise EdgeGoneError(f"goal {goal.goal_id} not sent: {self._desk.robot} is no longer this worker's")
        return self._link.send_goal(goal, timeout_s)


class RobotDesk:
    """Serves one robot for one worker. ``make_vlm(robot)`` builds the robot's own backend."""

    def __init__(self, bus: Bus, robot: str, worker: str, state_dir: Path, make_vlm: Callable[[str], VLM],
                 config: PlannerConfig, on_new_edge: str = "resume", share: FleetShare | None = None) -> None:
        self.bus, self.robot, self.worker = bus, robot, worker
        self.share = share or FleetShare()
        self.k = keys.RobotKeys(robot)
        self.state_dir = state_dir / robot
        self.make_vlm, self.config = make_vlm, config
        self._on_new_edge = "exit" if on_new_edge == "exit" else "resume"
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self.tasks: dict[str, TaskStatus] = {}
        self._dirty: set[str] = set()
        self._db: Callable[[], bytes] | None = None
        self._generation = 0
        self._sync_lock = threading.Lock()
        self.owned = threading.Event()
        self.lost = False
        self.latencies_s: list[float] = []
        self._pubs: dict[str, Any] = {}
        self._link: ZenohEdgeLink | None = None
        self._thread = threading.Thread(target=self._serve, name=f"desk-{robot}", daemon=True)
        self._keeper = threading.Thread(target=self._keep, name=f"desk-{robot}-keeper", daemon=True)

    def start(self) -> RobotDesk:
        self._thread.start()
        self._keeper.start()
        return self

    def _keep(self) -> None:
        """Store and publish a change at once, even while the planner thread is inside a model call."""
        while not self._stop.is_set():
            with self._cond:
                if not (self._dirty and self.owned.is_set() and not self.lost):
                    self._cond.wait(0.5)
                    continue
            self.sync()

    def stop(self) -> None:
        self._stop.set()
        if self._link is not None:
            self._link.end("the worker is stopping")
        with self._cond:
            self._cond.notify_all()
        self._thread.join(5.0)
        self._keeper.join(2.0)

    # --- lease and image --------------------------------------------------------------------------
    def _claim(self) -> bytes | None:
        """Ask for the lease until granted (the image) or stopped (None)."""
        req = LeaseRequest(worker=self.worker, epoch=str(self.bus.epoch))
        while not self._stop.is_set():
            if not self.share.reserve(self.robot):
                self._stop.wait(CLAIM_PERIOD_S)  # this worker holds its share: a sibling takes this robot
                continue
            t0 = time.monotonic()
            try:
                reply = self.bus.query(streams.LEASE, self.k, req, 1.0)
            except QueryTimeoutError as exc:
                log.debug("%s: lease query unanswered after %.2f s: %s", self.robot, time.monotonic() - t0, exc)
                reply = None
            if reply is not None and reply.granted:
                self._generation = reply.generation
                return bytes(reply.image)
            self.share.release(self.robot)
            self._stop.wait(CLAIM_PERIOD_S)
        return None

    def _restore(self, raw: bytes) -> str | None:
        """Load the queue from the image; write the running task's database. The task to resume, if any."""
        self._db = None
        if not raw:
            return None
        image = msgspec.msgpack.decode(raw, type=_Image)
        resume = None
        with self._cond:
            for d in image.tasks:
                st = TaskStatus.model_validate(d)
                self.tasks[st.task_id] = st
                if st.state == "running":
                    resume = st.task_id
        if resume is not None and image.db:
            MemoryStore.from_image(self.state_dir / resume, image.db, working_copy=True).close()
        # Until the resumed task's store is open, a store of the image (a queue change) carries the database
        # as it came: never an image without it, which would lose the task's memory.
        self._db = (lambda db=image.db: db) if resume is not None else None
        return resume

    def sync(self) -> bool:
        """Store the image on the edge and publish changed statuses; False: the lease is lost (or the edge did
        not answer, which ends nothing: the next goal waits for the edge like any other)."""
        with self._sync_lock:
            if self.lost:
                return False
            with self._cond:
                tasks = [t.model_dump() for t in self.tasks.values()]
                dirty, self._dirty = self._dirty, set()
                changed = [self.tasks[t] for t in dirty if t in self.tasks]
            db = self._db() if self._db is not None else b""
            raw = msgspec.msgpack.encode(_Image(tasks=tasks, db=db))
            self._generation += 1
            msg = MemoryImage(worker=self.worker, epoch=str(self.bus.epoch), generation=self._generation, image=raw)
            try:
                reply = self.bus.query(streams.MEMORY_IMAGE, self.k, msg, 2.0)
            except QueryTimeoutError as exc:
                # It may still land: the next store takes a newer generation, never this one again.
                log.warning("%s: memory image not stored (%s)", self.robot, exc)
                with self._cond:
                    self._dirty |= dirty
                return True
            if not reply.stored:
                log.error("%s: %s; no longer serving it", self.robot, reply.reason)
                self.lost = True
                if self._link is not None:
                    self._link.end(f"lease lost: {reply.reason}")
                return False
            for st in changed:
                self._publish(st)
            return True

    def _publish(self, st: TaskStatus) -> None:
        pub = self._pubs.get(st.task_id)
        if pub is None:
            pub = self._pubs[st.task_id] = self.bus.publisher(streams.TASK_STATUS, self.k, at=st.task_id)
        pub.put(st.model_copy())

    def _set(self, task_id: str, **fields: Any) -> None:
        with self._cond:
            self.tasks[task_id] = self.tasks[task_id].model_copy(update=fields)
            self._dirty.add(task_id)
            self._cond.notify_all()

    # --- task queryable (Zenoh thread: state changes only; the desk thread stores and publishes) -----
    def _on_task(self, req: TaskRequest) -> TaskReply:
        with self._cond:
            if req.op == "status":
                chosen = [t for t in self.tasks.values() if not req.task_id or t.task_id == req.task_id]
                if req.task_id and not chosen:
                    return TaskReply(ok=False, reason=f"no task {req.task_id!r} on {self.robot}")
                return TaskReply(ok=True, tasks=chosen)
            if req.op == "submit":
                task_id = req.task_id or f"t{time.time_ns() // 1_000_000}"
                if task_id in self.tasks:
                    return TaskReply(ok=False, reason=f"{self.robot} already has a task {task_id!r}")
                self.tasks[task_id] = TaskStatus(task_id=task_id, instruction=req.instruction, worker=self.worker)
                self._dirty.add(task_id)
                self._cond.notify_all()
                return TaskReply(ok=True, tasks=[self.tasks[task_id]])
            st = self.tasks.get(req.task_id)
            if st is None or st.state not in ("queued", "running"):
                return TaskReply(ok=False, reason=f"no queued or running task {req.task_id!r} on {self.robot}")
            if st.state == "queued":
                self.tasks[st.task_id] = st.model_copy(update={"state": "cancelled"})
                self._dirty.add(st.task_id)
                self._cond.notify_all()
            elif self._link is not None:
                self._cancel = st.task_id
                self._link.end(f"task {st.task_id} cancelled")
            return TaskReply(ok=True, tasks=[self.tasks[st.task_id]])

    _cancel: str | None = None

    @property
    def link(self) -> ZenohEdgeLink | None:
        """The robot's link (None until the desk thread made it): its scene counters."""
        return self._link

    # --- the desk thread ----------------------------------------------------------------------------
    def _serve(self) -> None:
        """Claim, serve until the lease is lost (a new edge run knows no owner, or a cut ended it), claim again."""
        while not self._stop.is_set():
            raw = self._claim()
            if raw is None:
                return
            if self._link is None:
                # Made on the first grant, not before: a worker sees every robot of the fleet, and following
                # the scenes of robots a sibling holds would decode them all in every worker process.
                self._link = ZenohEdgeLink(self.bus, self.robot, on_new_edge=self._on_new_edge)  # type: ignore[arg-type]
            with self._cond:
                self.tasks.clear()
                self.lost = False
            resume = self._restore(raw)
            log.info("%s: owned by %s%s", self.robot, self.worker, f"; resuming {resume}" if resume else "")
            self._link.end(None)
            task_q = self.bus.queryable(streams.TASK, self.k, self._on_task)  # only the lease holder answers
            self.owned.set()
            with self._cond:
                self._dirty |= set(self.tasks)
            while not self._stop.is_set() and not self.lost:
                with self._cond:
                    nxt = next((t for t in self.tasks.values() if t.state in ("running", "queued")), None)
                    if nxt is None:
                        self._cond.wait(0.5)
                        continue
                self._run(nxt)
            self.owned.clear()
            self.share.release(self.robot)
            task_q.undeclare()  # (the bus's close then logs, at debug, that it was undeclared already)

    def _run(self, st: TaskStatus) -> None:
        assert self._link is not None
        task_dir = self.state_dir / st.task_id
        if st.state == "queued" and task_dir.exists():
            shutil.rmtree(task_dir)  # a stale local copy: the edge's image is the memory
        self._link.end(None)
        self._cancel = None
        with MemoryStore(task_dir, working_copy=True) as store:  # the edge's image is the durable copy
            self._db = store.image
            self._set(st.task_id, state="running", worker=self.worker)
            if not self.sync():
                return
            planner = Planner(self.make_vlm(self.robot), TaskMemory(store), _SyncedLink(self._link, self),
                              self.config, RuleDecomposer())
            status: str
            reporter = StatsReporter(self.bus, self.robot, planner, self._link, labels={"worker": self.worker})
            with reporter:
                try:
                    report = planner.run(st.instruction, st.task_id)
                    status, tpsr = report.status, round(report.tpsr, 4)
                except Exception as exc:  # noqa: BLE001 - one task's failure ends that task, not the robot
                    log.exception("%s: task %s failed", self.robot, st.task_id)
                    status, tpsr = f"error:{type(exc).__name__}"[:32], 0.0
                reporter.final_on_exit = not (self.lost or self._stop.is_set())
            if self.lost or self._stop.is_set():
                return  # not ours to end: the next owner resumes it from the image
            cancelled = self._cancel == st.task_id
            state = "done" if status == "done" else "cancelled" if cancelled else "failed"
            self._db = None
            self._set(st.task_id, state=state, run_status=status, tpsr=min(1.0, max(0.0, tpsr)))
        self.sync()
        log.info("%s: task %s %s (%s)", self.robot, st.task_id, state, status)
