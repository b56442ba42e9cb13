"""What a replay plays, read from a recording: the edge's side as a script cut at the cloud's goals, and how
a new cloud's goals compare with the recorded ones.

A recording (:mod:`progvlm.common.recording`) holds both sides of an episode in the order the recorder
received them. :func:`build_script` keeps the edge's puts a cloud reads (scene, state, camera preview,
feedback, result) and cuts them at each goal query the recorded cloud sent: ``steps[k]`` is what the edge
published after goal ``k-1`` and before goal ``k`` (``steps[0]``: before the first goal; the last step:
after the last goal). Each recorded goal is paired with the reply the edge gave it (the first unused ``reply``
entry of its goal id; None when the edge never answered).

:func:`compare_goals` holds a new cloud's goals against the recorded ones: equal when their payload bytes are
equal (a goal's envelope carries no clock: ``seq`` and ``stamp_ns`` are 0 unless its sender sets them), and
for each pair that is not, the fields that differ.
"""

from __future__ import annotations

import bisect
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from progvlm.common import codec, keys, streams
from progvlm.common.errors import RecordingError
from progvlm.common.messages import ActionGoal, GoalReply, SceneGraph, TaskMemorySnapshot
from progvlm.common.recording import Entry, read_entries, read_metadata

PLAYED: tuple[streams.Topic[Any], ...] = (streams.SCENE, streams.STATE, streams.CAMERA, streams.FEEDBACK,
                                          streams.RESULT)
"""The edge's puts a replay plays (its goal log and statistics are its own, and no cloud reads them)."""


@dataclass(frozen=True)
class Put:
    """One recorded edge sample: its stream, the key's parameters, bytes and receipt time."""

    stream: streams.Topic[Any]
    at: tuple[str, ...]
    raw: bytes
    log_time_ns: int


@dataclass(frozen=True)
class RecordedGoal:
    raw: bytes
    goal: ActionGoal
    reply: GoalReply | None


@dataclass
class Script:
    robot: str
    steps: list[list[Put]]
    goals: list[RecordedGoal]
    task_id: str = ""
    """The recorded cloud's task id (from its first task-memory snapshot): a replayed cloud given it makes the
    same goal ids."""
    metadata: dict[str, str] = field(default_factory=dict)

    @property
    def puts(self) -> int:
        return sum(len(s) for s in self.steps)


def _stream_of(robot: keys.RobotKeys, key: str) -> tuple[streams.Topic[Any], tuple[str, ...]] | None:
    for s in PLAYED:
        if not s.params and key == s.key(robot):
            return s, ()
    parts = key.split("/")
    if len(parts) == 5 and key == streams.CAMERA.key(robot, parts[3]):
        return streams.CAMERA, (parts[3],)
    return None


def _robot_of(entries: list[Entry], metadata: dict[str, str]) -> str:
    if metadata.get("robot"):
        return metadata["robot"]
    for e in entries:
        if e.kind == "query" and e.schema == ActionGoal.SCHEMA:
            return e.key.split("/")[1]
    for e in entries:
        if e.schema == "scene_graph":
            return e.key.split("/")[1]
    raise RecordingError("the recording holds no goal and no scene: no robot to replay")


def build_script(path: Path) -> Script:
    """Read ``path`` into a :class:`Script`; raises RecordingError when it holds nothing to replay.

    A goal is paired with the first unused reply of its id anywhere in the file: the recorder's queryable can
    see a query after the edge's goal log of it (two routes through the hub). Goal ``k`` cuts the edge side at
    the earlier of its query and its reply."""
    metadata = read_metadata(path)
    entries = list(read_entries(path))
    robot = _robot_of(entries, metadata)
    rk = keys.RobotKeys(robot)
    queries: list[tuple[int, Entry]] = []
    replies: list[tuple[int, GoalReply]] = []
    puts: list[tuple[int, Put]] = []
    task_id = ""
    for i, e in enumerate(entries):
        if e.error:
            continue
        if e.kind == "query" and e.key == rk.action_goal:
            queries.append((i, e))
        elif e.kind == "reply" and e.key == rk.action_goal:
            replies.append((i, codec.decode_as(e.raw, GoalReply)))
        elif e.kind == "put":
            if not task_id and e.key == rk.memory and e.schema == TaskMemorySnapshot.SCHEMA:
                task_id = codec.decode_as(e.raw, TaskMemorySnapshot).task_id
            hit = _stream_of(rk, e.key)
            if hit is not None:
                puts.append((i, Put(hit[0], hit[1], e.raw, e.log_time_ns)))
    if not queries and not puts:
        raise RecordingError(f"{path}: no goal and no edge sample of robot {robot!r} to replay")
    goals: list[RecordedGoal] = []
    cuts: list[int] = []
    used: set[int] = set()
    for i, q in queries:
        goal = codec.decode_as(q.raw, ActionGoal)
        reply, cut = None, i
        for n, (j, r) in enumerate(replies):
            if n not in used and r.goal_id == goal.goal_id:
                used.add(n)
                reply, cut = r, min(i, j)
                break
        goals.append(RecordedGoal(q.raw, goal, reply))
        cuts.append(max(cut, cuts[-1]) if cuts else cut)
    step_of = [bisect.bisect_left(cuts, i) for i, _ in puts]
    _planned_on_before_its_goal(puts, step_of, goals)
    steps: list[list[Put]] = [[] for _ in range(len(goals) + 1)]
    for (_, put), k in zip(puts, step_of, strict=True):
        steps[k].append(put)
    return Script(robot, steps, goals, task_id, metadata)


ORDERED: tuple[streams.Topic[Any], ...] = (streams.SCENE, streams.RESULT, streams.CAMERA)
"""The edge's puts that leave in order on one priority (a result, then the scene that follows it)."""


def _planned_on_before_its_goal(puts: list[tuple[int, Put]], step_of: list[int], goals: list[RecordedGoal]) -> None:
    """Move into step ``k`` the scene goal ``k`` was planned on (its ``scene_seq``) and the ordered puts the
    edge made before it, when the recorder received that scene after the goal. A goal is a query, on another
    Zenoh priority than the edge's puts, and nothing orders the two: under load the recorder can see a goal
    before the result and scene that caused it, and played after the goal they would be missing when the
    replayed cloud plans it."""
    for k, goal in enumerate(goals):
        if any(step_of[n] == k and put.stream is streams.SCENE
               and codec.decode_as(put.raw, SceneGraph).seq == goal.goal.scene_seq for n, (_, put) in enumerate(puts)):
            continue  # received before its goal, as usual
        nxt = [n for n, (_, put) in enumerate(puts) if step_of[n] == k + 1 and put.stream in ORDERED]
        hit = next((i for i, n in enumerate(nxt) if puts[n][1].stream is streams.SCENE
                    and codec.decode_as(puts[n][1].raw, SceneGraph).seq == goal.goal.scene_seq), None)
        for n in nxt[: (hit + 1) if hit is not None else 0]:
            step_of[n] = k


@dataclass
class GoalComparison:
    recorded: int
    sent: int
    identical: int
    differences: list[dict[str, Any]]
    """One row per differing pair: ``index``, both goal ids and ``fields`` -> ``[recorded, new]``; a goal only one
    side sent has ``fields`` None."""

    @property
    def same(self) -> bool:
        return self.recorded == self.sent == self.identical

    def as_json(self) -> dict[str, Any]:
        return {"recorded": self.recorded, "sent": self.sent, "identical": self.identical, "same": self.same,
                "differences": self.differences}


def _call_text(call: dict[str, Any]) -> str:
    args = ", ".join(f"{k}={v!r}" for k, v in sorted(call.get("args", {}).items()))
    return f"{call['name']}({args})"


def _flat(obj: Any, prefix: str = "") -> dict[str, Any]:
    """Leaves by path (``calls[1]``, ``mode``); an action call is one leaf, written as a call."""
    if isinstance(obj, dict) and set(obj) == {"name", "args"}:
        return {prefix: _call_text(obj)}
    if isinstance(obj, dict):
        out: dict[str, Any] = {}
        for k, v in obj.items():
            out.update(_flat(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    if isinstance(obj, list):
        out = {f"{prefix}.len": len(obj)}
        for n, v in enumerate(obj):
            out.update(_flat(v, f"{prefix}[{n}]"))
        return out
    return {prefix: obj}


def diff_goals(recorded: bytes, new: bytes) -> dict[str, list[Any]]:
    """The fields in which two goal payloads differ (``mode``, ``calls[1]`` as ``move_to(x=0.4, ...)``), each as
    ``[recorded, new]``."""
    a = _flat(codec.decode_as(recorded, ActionGoal).model_dump(mode="json"))
    b = _flat(codec.decode_as(new, ActionGoal).model_dump(mode="json"))
    return {k: [a.get(k), b.get(k)] for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)}


def compare_goals(recorded: Iterable[bytes], sent: Iterable[bytes]) -> GoalComparison:
    rec, new = list(recorded), list(sent)
    identical, rows = 0, []
    for k in range(max(len(rec), len(new))):
        a = rec[k] if k < len(rec) else None
        b = new[k] if k < len(new) else None
        if a is not None and b is not None and a == b:
            identical += 1
            continue
        row: dict[str, Any] = {
            "index": k,
            "recorded_goal_id": codec.decode_as(a, ActionGoal).goal_id if a is not None else None,
            "new_goal_id": codec.decode_as(b, ActionGoal).goal_id if b is not None else None,
            "fields": diff_goals(a, b) if a is not None and b is not None else None,
        }
        rows.append(row)
    return GoalComparison(len(rec), len(new), identical, rows)
