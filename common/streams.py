"""The wire contract as one table: every stream progvlm speaks, with its key, schema, direction, QoS, rate
and late-joiner cache. :class:`~progvlm.common.bus.Bus` declares publishers, subscribers, queryables,
queries and liveliness tokens from these entries, so no call site chooses QoS; docs/wire.md, the README's
wire table and the nodes' I/O contracts are rendered from it (:mod:`progvlm.common.wire_docs`) and a test
holds them equal. Keys are built in :mod:`progvlm.common.keys` only; each entry points at its builder.

    bus.publisher(streams.SCENE, robot_keys).put(graph)
    bus.subscribe(streams.CAMERA, robot_keys, on_image, "wrist")
    reply = bus.query(streams.GOAL, robot_keys, goal, timeout_s=2.0)

Every put stream of the edge shares one priority (``data``): Zenoh keeps the order of samples between two
sessions only within a priority, and the cloud relies on that order (a result before the scene that follows
it; in lockstep, a camera preview before the scene it was taken with).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import ClassVar, Generic, Literal, TypeVar

from progvlm.common import keys
from progvlm.common.errors import KeyExprError
from progvlm.common.messages import (
    ActionFeedback,
    ActionGoal,
    ActionResult,
    CameraPreview,
    CancelReply,
    CancelRequest,
    FramePoints,
    GoalLog,
    GoalReply,
    ImageReply,
    LeaseReply,
    LeaseRequest,
    MemoryImage,
    Message,
    PointsRequest,
    ResultReply,
    ResultRequest,
    RobotStateMsg,
    SceneGraph,
    SceneRequest,
    Stats,
    TaskMemorySnapshot,
    TaskReply,
    TaskRequest,
    TaskStatus,
)

M = TypeVar("M", bound=Message)
R = TypeVar("R", bound=Message)

Process = Literal["edge", "cloud"]
Direction = Literal["edge->cloud", "cloud->edge", "viewer->edge", "any"]
"""Put: writer -> readers; query: querier -> queryable; liveliness: token holder -> watchers. ``any``: every
process writes its own key. ``viewer``: a tool outside the loop (``progvlm view``), neither edge nor cloud."""
Priority = Literal["real-time", "interactive-high", "interactive-low", "data-high", "data", "data-low", "background"]
KeyBuilder = Callable[..., str]
"""``(robot_keys, *params) -> key``: a function of :mod:`progvlm.common.keys`."""


@dataclass(frozen=True)
class QoS:
    """How Zenoh carries a stream: ``block`` waits for room in the transmission queue, ``drop`` drops the
    sample instead (a latest-only stream must never stall its writer)."""

    congestion: Literal["block", "drop"] = "block"
    priority: Priority = "data"
    reliable: bool = True

    def describe(self) -> str:
        return ", ".join(("reliable" if self.reliable else "best effort", self.congestion, self.priority))


@dataclass(frozen=True, eq=False)
class Stream:
    """One row of the contract. ``params`` name the key's variable chunks (``<camera>``), in order. Each stream
    is one object, equal only to itself (``eq=False``: hashing it is free, as the Bus caches keys by stream)."""

    name: str
    title: str
    key_of: KeyBuilder
    direction: Direction
    rate: str
    qos: QoS = QoS()
    params: tuple[str, ...] = ()
    readers: tuple[Process, ...] = ()
    """The processes of this project that read it (a tap reads everything)."""
    note: str = ""
    robot_scoped: bool = True

    kind: ClassVar[Literal["put", "query", "liveliness"]] = "put"

    def key(self, robot: keys.RobotKeys | str | None, *params: str) -> str:
        """The concrete key; a missing trailing parameter becomes the wildcard ``*`` (for readers only)."""
        if len(params) > len(self.params):
            raise KeyExprError(f"{self.name} has key parameters {list(self.params)}, got {list(params)}")
        if self.robot_scoped and robot is None:
            raise KeyExprError(f"{self.name} is a per-robot stream: give the robot")
        rk = keys.RobotKeys(robot) if isinstance(robot, str) else robot
        filled = (*params, *[keys.ANY] * (len(self.params) - len(params)))
        return self.key_of(rk, *filled)

    @property
    def template(self) -> str:
        """The key with its variable chunks as ``<robot>``, ``<camera>``..."""
        names = ("robot", *self.params)
        key = self.key_of(keys.RobotKeys("__robot__"), *(f"__{p}__" for p in self.params))
        for n in names:
            key = key.replace(f"__{n}__", f"<{n}>")
        return key

    @property
    def writers(self) -> tuple[Process, ...]:
        if self.direction == "any":
            return ("edge", "cloud")
        writer = self.direction.split("->")[0]
        return ("edge",) if writer == "edge" else ("cloud",) if writer == "cloud" else ()


@dataclass(frozen=True, eq=False)
class Topic(Stream, Generic[M]):
    """A put stream of one schema. ``cache`` > 0: the writer keeps its newest ``cache`` samples for late
    joiners, which only an advanced subscriber fetches (the Bus declares one for every reader of such a
    stream)."""

    schema: type[M] = field(kw_only=True)
    cache: int = field(kw_only=True, default=0)


@dataclass(frozen=True, eq=False)
class Service(Stream, Generic[M, R]):
    """A query: the request schema travels in the query, the reply schema in its one reply. The querier gives
    the timeout."""

    schema: type[M] = field(kw_only=True)
    reply: type[R] = field(kw_only=True)
    kind: ClassVar[Literal["put", "query", "liveliness"]] = "query"


@dataclass(frozen=True, eq=False)
class Presence(Stream):
    """A liveliness token: present while its holder's session lives (the link lease, 1 s, bounds the loss)."""

    kind: ClassVar[Literal["put", "query", "liveliness"]] = "liveliness"


_LATEST = QoS(congestion="drop")
_QUERY = QoS(priority="interactive-high")

SCENE = Topic(
    "scene", "scene graph", lambda k: k.scene, "edge->cloud",
    "each new camera frame while no goal runs, then once after each goal",
    schema=SceneGraph, cache=1, readers=("cloud",),
    note="the edge checks and runs goals against the scenes it made, in process, never against this stream",
)
STATE = Topic("state", "robot state", lambda k: k.state, "edge->cloud", "--state-hz (30 Hz)", _LATEST,
              schema=RobotStateMsg, readers=("cloud",))
CAMERA = Topic(
    "camera", "camera preview", lambda k, camera: k.camera_jpeg(camera), "edge->cloud",
    "--preview-hz (1 Hz); in lockstep one per scene, just before it", _LATEST, ("camera",),
    schema=CameraPreview, readers=("cloud",), note="the cloud reads it with --camera and attaches it with --image",
)
GOAL = Service(
    "goal", "action goal", lambda k: k.action_goal, "cloud->edge", "one per plan step", _QUERY,
    schema=ActionGoal, reply=GoalReply, readers=("edge",),
    note="answered at once: accepted, or refused with a reason code; timeout --goal-timeout",
)
CANCEL = Service(
    "cancel", "action cancel", lambda k: k.action_cancel, "cloud->edge", "when a result is overdue", _QUERY,
    schema=CancelRequest, reply=CancelReply, readers=("edge",),
)
FEEDBACK = Topic("feedback", "action feedback", lambda k: k.action_feedback, "edge->cloud",
                 "about 20 Hz while a goal runs", _LATEST, schema=ActionFeedback,
                 note="drop: a put from the control loop never waits on the network")
RESULT = Topic("result", "action result", lambda k: k.action_result, "edge->cloud",
               "once per goal, refusals included", schema=ActionResult, readers=("cloud",),
               note="every result is followed by a fresh scene; sent from the edge's sender thread, and kept in "
                    "its result store (action/results)")
RESULTS = Service(
    "results", "result store", lambda k: k.action_results, "cloud->edge",
    "a restarted or reconnected cloud, once per goal left in flight; an overdue result", _QUERY,
    schema=ResultRequest, reply=ResultReply, readers=("edge",),
    note="the edge's record of a goal id: unknown, running, or done with its result (the last 256 goals)",
)
SCENE_REQUEST = Service(
    "scene_request", "scene request", lambda k: k.scene_request, "cloud->edge",
    "at start and whenever the cloud needs a current view", _QUERY,
    schema=SceneRequest, reply=SceneGraph, readers=("edge",),
    note="answered with the newest scene the edge published (an idle edge publishes none by itself)",
)
POINTS = Service(
    "points", "frame points", lambda k: k.frame_points, "viewer->edge", "on demand: a viewer (progvlm view --points)",
    QoS(priority="data-low"), schema=PointsRequest, reply=FramePoints, readers=("edge",),
    note="the newest folded frame's points in the base frame, downsampled, its instance mask and the near-zone "
         "points of each object's components; nothing on the control path asks it",
)
GOAL_LOG = Topic(
    "goal_log", "goal log", lambda k: k.action_log, "edge->cloud", "once per goal answered", schema=GoalLog,
    note="each goal the edge answered with its reply, so a tap sees what queries carry",
)
MEMORY = Topic("memory", "task memory", lambda k: k.memory, "cloud->edge", "on every change", schema=TaskMemorySnapshot,
               cache=1, readers=("edge",), note="the edge takes the task instruction from it when given none")
STATS = Topic(
    "stats", "statistics", lambda k, process: k.stats(process), "any", "1 Hz; the cloud once more at the end",
    _LATEST, ("process",), schema=Stats, note="counters and gauges, each described under Statistics in docs/wire.md",
)
EDGE_ALIVE = Presence("edge_alive", "edge presence", lambda k, epoch: k.edge_alive(epoch), "edge->cloud",
                      "held while running", params=("epoch",), readers=("cloud",),
                      note="the launcher waits on it before starting the cloud; the cloud follows the newest epoch "
                           "and holds while its token is gone")
CLOUD_ALIVE = Presence(
    "cloud_alive", "cloud presence", lambda _k, cloud_id, epoch: keys.cloud_alive(cloud_id, epoch), "cloud->edge",
    "held while running", params=("id", "epoch"), readers=("edge", "cloud"), robot_scoped=False,
    note="with none alive (after one was seen) the edge holds and refuses goals; fleet workers count each "
         "other by it to share the robots",
)

TASK = Service(
    "task", "task request", lambda k: k.task, "any", "when a person or a program submits, cancels or asks", _QUERY,
    schema=TaskRequest, reply=TaskReply, readers=("cloud",),
    note="answered by the cloud worker that owns the robot (progvlm cloud serve); tasks queue per robot",
)
TASK_STATUS = Topic(
    "task_status", "task status", lambda k, task_id: k.task_status(task_id), "cloud->edge",
    "on every change of a task's state", params=("task_id",), schema=TaskStatus, cache=1,
    note="queued, running, then done, failed or cancelled, with the worker that ran it",
)
LEASE = Service(
    "lease", "ownership lease", lambda k: k.lease, "cloud->edge", "a worker that sees the robot and does not own it",
    _QUERY, schema=LeaseRequest, reply=LeaseReply, readers=("edge",),
    note="the edge grants the robot to one worker at a time, while that worker's presence token lives, and "
         "hands it the task memory image it keeps",
)
MEMORY_IMAGE = Service(
    "memory_image", "task memory image", lambda k: k.memory_image, "cloud->edge",
    "before each goal, and when a task is queued or ends", _QUERY, schema=MemoryImage, reply=ImageReply,
    readers=("edge",),
    note="stored only from the lease holder; a refusal means the worker lost the robot and stops serving it",
)

STREAMS: tuple[Stream, ...] = (SCENE, STATE, CAMERA, GOAL, CANCEL, FEEDBACK, RESULT, RESULTS, SCENE_REQUEST,
                               POINTS, GOAL_LOG, MEMORY, STATS, EDGE_ALIVE, CLOUD_ALIVE, TASK, TASK_STATUS, LEASE,
                               MEMORY_IMAGE)
"""The wire contract, in the order the docs list it."""

BENCH_SCENE = Topic("bench_scene", "bench scene echo", lambda _k, name: keys.bench(name), "any",
                    "as fast as the echo runs", params=("name",), schema=SceneGraph, robot_scoped=False)
BENCH_GOAL = Service("bench_goal", "bench goal query", lambda _k, name: keys.bench(name), "any",
                     "as fast as the echo runs", _QUERY, ("name",), schema=ActionGoal, reply=GoalReply,
                     robot_scoped=False)
BENCH_READY = Presence("bench_ready", "bench echo ready", lambda _k, name: keys.bench(name), "any",
                       "held while the echo runs", params=("name",), robot_scoped=False)
BENCH_STREAMS: tuple[Stream, ...] = (BENCH_SCENE, BENCH_GOAL, BENCH_READY)
"""Used only by ``progvlm bench transport`` (and the Bus's own tests), never by the edge or cloud."""


def by_name(name: str) -> Stream:
    for s in (*STREAMS, *BENCH_STREAMS):
        if s.name == name:
            return s
    raise KeyError(f"no stream {name!r}; streams: {[s.name for s in STREAMS]}")
