"""Two real Zenoh sessions in separate processes on tcp loopback exchange every stream."""

from __future__ import annotations

import multiprocessing as mp
import threading
import time
from typing import Any

import numpy as np
import pytest
from progvlm.common import compiled, epochs, keys, streams
from progvlm.common import messages as m
from progvlm.common.bus import Bus
from progvlm.common.errors import QueryTimeoutError
from progvlm.common.settings import SessionSettings

K = keys.RobotKeys("fr3")


def _samples() -> list[tuple[streams.Topic[Any], str | tuple[str, ...], m.Message]]:
    """(stream, key parameters, message) for every put stream the edge and cloud speak."""
    T = np.eye(4)
    return [
        (streams.SCENE, (), m.SceneGraph(focus=[0, 0, 0.3], T_base_ee=T, objects=[
            m.SceneObject(id=1, category="plug", mean=[0.4, 0, 0.02], cov=np.eye(3) * 1e-5, zone="near")])),
        (streams.STATE, (), m.RobotStateMsg(q=np.zeros(7), dq=np.zeros(7), T_base_ee=T, wrench_ee=np.zeros(6),
                                            gripper_width_m=0.04)),
        (streams.CAMERA, "wrist", m.CameraPreview(camera="wrist", width=2, height=2, jpeg=b"\xff\xd8\xff\xd9")),
        (streams.FEEDBACK, (), m.ActionFeedback(goal_id="g1", call_index=0, call_name="insert", wrench_ee=np.zeros(6),
                                             p_base_ee=np.zeros(3))),
        (streams.RESULT, (), m.ActionResult(goal_id="g1", status="succeeded", measured={"achieved_depth_m": 0.012})),
        (streams.GOAL_LOG, (), m.GoalLog(goal_id="g1", scene_seq=3, calls=[m.ActionCall(name="observe")],
                                         accepted=False, reason_code="stale_scene", reason="scene 3 is old")),
        (streams.MEMORY, (), m.TaskMemorySnapshot(task_id="t", instruction="dock",
                                                  subtasks=[m.SubtaskEntry(id="s", kind="dock")])),
        (streams.STATS, "edge", m.Stats(process="edge", counters={"frames": 3})),
    ]


def edge_process(endpoint: str, stop: mp.synchronize.Event, slow: bool,
                 released: mp.synchronize.Event | None = None) -> None:
    """The far side: serves goal/cancel queryables, publishes every stream until ``stop``, then releases its
    token and keeps its session open until ``released`` (the other side saw the token go)."""
    with Bus(SessionSettings(connect=[endpoint])) as bus:
        def on_goal(goal: m.ActionGoal) -> m.GoalReply:
            if slow:
                time.sleep(2.0)  # deliberate: a replier slower than the query's timeout
            ok = goal.calls[0].name != "forbidden"
            return m.GoalReply(goal_id=goal.goal_id, accepted=ok, reason_code="" if ok else "unknown_function")

        bus.queryable(streams.GOAL, K, on_goal)
        bus.queryable(streams.CANCEL, K, lambda c: m.CancelReply(goal_id=c.goal_id, canceled=True))
        pubs = {stream.name: bus.publisher(stream, K, at=at) for stream, at, _ in _samples()}
        token = bus.declare_token(streams.EDGE_ALIVE, K)
        while not stop.wait(0.05):  # again until stopped: the other side may join after the first round
            for stream, _, msg in _samples():
                pubs[stream.name].put(msg)
            bus.session.put(K.scene, b"\x93garbage")  # a bad payload among good ones
        token.undeclare()
        if released is not None:
            released.wait(10.0)  # the token's own undeclaration, not the session's close, must reach the cloud


def test_two_processes_exchange_every_stream_and_liveliness(port, spawn) -> None:
    endpoint = f"tcp/127.0.0.1:{port}"
    stop, released = mp.get_context("spawn").Event(), mp.get_context("spawn").Event()
    with Bus(SessionSettings(listen=[endpoint])) as cloud:
        got: dict[str, list[m.Message]] = {}
        lock = threading.Lock()
        alive_events: list[tuple[str, bool]] = []

        def on_msg(key: str, msg: m.Message) -> None:
            with lock:
                got.setdefault(key, []).append(msg)

        cloud.subscribe_any(K.all, on_msg)
        cloud.watch_liveliness(streams.EDGE_ALIVE, K, lambda k, a: alive_events.append((k, a)))
        proc = spawn(edge_process, endpoint, stop, False, released)
        assert cloud.wait_alive(streams.EDGE_ALIVE, K, timeout_s=20.0)

        deadline = time.monotonic() + 10
        want = {stream.key(K, *((at,) if isinstance(at, str) else at)) for stream, at, _ in _samples()}
        while time.monotonic() < deadline and not want <= set(got):
            time.sleep(0.05)
        assert want <= set(got), f"missing streams: {want - set(got)}"
        for stream, at, msg in _samples():
            key = stream.key(K, *((at,) if isinstance(at, str) else at))
            assert type(got[key][0]) is type(msg)
            assert [x.seq for x in got[key][:3]] == sorted(x.seq for x in got[key][:3])
        assert cloud.decode_errors["MalformedPayloadError"] + cloud.decode_errors["TruncatedPayloadError"] > 0

        goal = m.ActionGoal(goal_id="g7", scene_seq=1, calls=[m.ActionCall(name="observe")])
        reply = cloud.query(streams.GOAL, K, goal, timeout_s=3.0)
        assert reply.accepted and reply.goal_id == "g7" and reply.seq >= 1
        refused = cloud.query(streams.GOAL, K, goal.model_copy(update={"calls": [m.ActionCall(name="forbidden")]}),
                              timeout_s=3.0)
        assert not refused.accepted and refused.reason_code == "unknown_function"
        cancel = cloud.query(streams.CANCEL, K, m.CancelRequest(goal_id="g7"), timeout_s=3.0)
        assert cancel.canceled

        stop.set()
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and not any(not a for _, a in alive_events):
            time.sleep(0.05)
        released.set()
        appeared = [k for k, a in alive_events if a]
        assert len(appeared) == 1 and (appeared[0], False) in alive_events
        assert epochs.from_key(appeared[0]) is not None  # the token names the edge's run
        proc.join(10)


def test_query_times_out(port, spawn) -> None:
    endpoint = f"tcp/127.0.0.1:{port}"
    stop = mp.get_context("spawn").Event()
    with Bus(SessionSettings(listen=[endpoint])) as cloud:
        spawn(edge_process, endpoint, stop, True)
        assert cloud.wait_alive(streams.EDGE_ALIVE, K, timeout_s=20.0)
        goal = m.ActionGoal(goal_id="g8", scene_seq=1, calls=[m.ActionCall(name="observe")])
        t0 = time.monotonic()
        try:
            cloud.query(streams.GOAL, K, goal, timeout_s=0.5)
            raise AssertionError("query should have timed out")
        except QueryTimeoutError:
            pass
        assert time.monotonic() - t0 < 1.5
        stop.set()


def test_query_to_nobody_times_out_fast() -> None:
    with Bus(SessionSettings()) as bus:
        t0 = time.monotonic()
        try:
            bus.query(streams.CANCEL, K, m.CancelRequest(goal_id="x"), timeout_s=0.3)
            raise AssertionError("expected QueryTimeoutError")
        except QueryTimeoutError:
            pass
        assert time.monotonic() - t0 < 1.0


def test_views_travel_both_ways(port) -> None:
    """A subscriber with view=True gets the compiled view; re-published, it arrives as the same model; a
    queryable with view=True answers a model query with a view reply."""
    endpoint = f"tcp/127.0.0.1:{port}"
    scene = _samples()[0][2]
    with Bus(SessionSettings(listen=[endpoint])) as a, Bus(SessionSettings(connect=[endpoint])) as b:
        views: list[object] = []
        back: list[m.Message] = []
        # Declared first: once a sample crossed the link, the queryable (sent before it on the same link) has too.
        ViewReply = compiled.view_type(m.GoalReply)
        b.queryable(streams.GOAL, K, lambda g: ViewReply(goal_id=g.goal_id, accepted=True), view=True)
        forward = b.publisher(streams.BENCH_SCENE, None, at="view_back")
        b.subscribe(streams.SCENE, K, lambda _k, v: (views.append(v), forward.put(v)), view=True)
        a.subscribe(streams.BENCH_SCENE, None, lambda _k, msg: back.append(msg), at="view_back")
        pub = a.publisher(streams.SCENE, K)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not back:
            pub.put(scene)
            time.sleep(0.1)
        assert back and views
        view = views[0]
        assert type(view) is compiled.view_type(m.SceneGraph) and view.seq >= 1  # type: ignore[attr-defined]
        assert view.objects[0].category == "plug" and len(view.objects[0].cov) == 6  # type: ignore[attr-defined]
        assert np.allclose(back[0].objects[0].cov, scene.objects[0].cov) and back[0].seq >= 1
        goal = m.ActionGoal(goal_id="g9", scene_seq=1, calls=[m.ActionCall(name="observe")])
        reply = a.query(streams.GOAL, K, goal, timeout_s=3.0)
        assert isinstance(reply, m.GoalReply) and reply.accepted and reply.goal_id == "g9"
        reply_view = a.query(streams.GOAL, K, goal, timeout_s=3.0, view=True)
        assert type(reply_view) is ViewReply and reply_view.goal_id == "g9"
        with pytest.raises(TypeError):
            pub.put(reply_view)  # a view of another schema


def test_streams_carry_the_msgpack_encoding_and_wildcard_queryables_reply_on_the_asked_key(port) -> None:
    """The encoding is set once on each publisher (plain and cached) and reaches a raw subscriber; a queryable
    declared for every value of its key's parameter answers on the key that was asked, and counts it there."""
    endpoint = f"tcp/127.0.0.1:{port}"
    with Bus(SessionSettings(listen=[endpoint])) as a, Bus(SessionSettings(connect=[endpoint])) as b:
        seen: dict[str, str] = {}
        # Declared first: once a sample crossed the link, the queryable (sent before it on the same link) has too.
        b.queryable(streams.BENCH_GOAL, None, lambda g: m.GoalReply(goal_id=g.goal_id, accepted=True))
        for key in (keys.bench("enc_plain"), K.scene):
            b.subscribe_raw(key, lambda smp: seen.setdefault(str(smp.key_expr), str(smp.encoding)))
        plain = a.publisher(streams.BENCH_SCENE, None, at="enc_plain")
        cached = a.publisher(streams.SCENE, K)  # the one stream with a late-joiner cache
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and len(seen) < 2:
            plain.put(_samples()[0][2])
            cached.put(_samples()[0][2])
            time.sleep(0.1)
        assert seen == {keys.bench("enc_plain"): "application/msgpack", K.scene: "application/msgpack"}
        goal = m.ActionGoal(goal_id="g1", scene_seq=1, calls=[m.ActionCall(name="observe")])
        assert a.query(streams.BENCH_GOAL, None, goal, timeout_s=3.0, at="goal_x").goal_id == "g1"
        assert b.counters[f"query:{keys.bench('goal_x')}"] == 1
