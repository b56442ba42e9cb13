"""Epochs: every bus tags what it sends with its run, and a reader can tell runs apart (real Zenoh, loopback)."""

from __future__ import annotations

import threading
import time

import pytest
from progvlm.common import codec, epochs, keys, streams
from progvlm.common import messages as m
from progvlm.common.bus import Bus
from progvlm.common.epochs import Epoch
from progvlm.common.errors import QueryTimeoutError
from progvlm.common.settings import SessionSettings

K = keys.RobotKeys("fr3")


def _wait(cond: object, timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < deadline:  # type: ignore[operator]
        time.sleep(0.02)
    return bool(cond())  # type: ignore[operator]


def test_an_epoch_spells_itself_as_a_key_chunk_and_orders_by_start() -> None:
    a, b = Epoch("ab12", 5), Epoch("0f", 6)
    assert Epoch.parse(str(a)) == a and Epoch.parse(a.wire) == a
    assert keys.chunk(str(a)) == str(a)
    assert b.newer_than(a) and not a.newer_than(b) and a.newer_than(None)
    assert epochs.from_key(K.edge_alive(str(a))) == a and epochs.from_key(K.edge_alive()) is None
    assert epochs.same(a, Epoch("ab12", 5)) and not epochs.same(a, b) and not epochs.same(None, None)
    for bad in ("", "xyz-1", "ab-", "AB-1", "ab-1-2", b"\xff"):
        assert Epoch.parse(bad) is None
    with pytest.raises(ValueError, match="epoch"):
        Epoch("not hex", 1)


def test_samples_replies_and_tokens_carry_the_sender_s_epoch_and_a_forged_tag_is_dropped(port: int) -> None:
    ep = f"tcp/127.0.0.1:{port}"
    with Bus(SessionSettings(listen=[ep])) as edge, Bus(SessionSettings(connect=[ep])) as cloud, \
            Bus(SessionSettings(connect=[ep])) as third:
        assert edge.epoch != cloud.epoch and edge.epoch.zid == str(edge.session.zid())
        got: list[tuple[int, Epoch | None]] = []
        lock = threading.Lock()

        def on_state(_k: str, msg: m.RobotStateMsg, epoch: Epoch | None) -> None:
            with lock:
                got.append((msg.seq, epoch))

        cloud.subscribe_tagged(streams.STATE, K, on_state)
        edge.declare_token(streams.EDGE_ALIVE, K)
        assert cloud.wait_alive(streams.EDGE_ALIVE, K, timeout_s=10.0)
        assert [epochs.from_key(k) for k in cloud.alive(streams.EDGE_ALIVE, K)] == [edge.epoch]
        pub = edge.publisher(streams.STATE, K)
        state = m.RobotStateMsg(q=[0.0] * 7, dq=[0.0] * 7, T_base_ee=[[1.0 if i == j else 0.0 for j in range(4)]
                                                                         for i in range(4)],
                                wrench_ee=[0.0] * 6, gripper_width_m=0.0)
        assert pub.wait_matched(10.0)
        deadline = time.monotonic() + 10.0
        while not got and time.monotonic() < deadline:  # a latest-only stream may drop the first sample
            pub.put(state)
            time.sleep(0.05)
        assert got[0][1] == edge.epoch
        # A third client copies the edge's tag onto its own sample: its session id gives it away.
        n = len(got)
        third.session.put(K.state, codec.encode(state, 10**6, 1), attachment=edge.epoch.wire)
        assert _wait(lambda: cloud.counters["forged_epoch"] == 1)
        # An untagged sample reaches the callback with no epoch.
        third.session.put(K.state, codec.encode(state, 10**6 + 1, 1))
        assert _wait(lambda: len(got) > n)
        assert all(e == edge.epoch for s, e in got if s < 10**6) and (10**6, edge.epoch) not in got
        assert (10**6 + 1, None) in got


def test_a_query_from_a_source_takes_only_that_run_s_reply(port: int) -> None:
    ep = f"tcp/127.0.0.1:{port}"
    with Bus(SessionSettings(listen=[ep])) as edge, Bus(SessionSettings(connect=[ep])) as cloud, \
            Bus(SessionSettings(connect=[ep])) as third:
        # deliberate: the real edge answers after the impostor
        edge.queryable(streams.GOAL, K, lambda g: (time.sleep(0.3), m.GoalReply(goal_id=g.goal_id, accepted=False,
                                                                                reason_code="busy"))[1])
        # The impostor answers at once that every goal is accepted.
        third.queryable(streams.GOAL, K, lambda g: m.GoalReply(goal_id=g.goal_id, accepted=True))
        edge.declare_token(streams.EDGE_ALIVE, K)
        third.declare_token(streams.BENCH_READY, None, at="impostor")
        assert cloud.wait_alive(streams.EDGE_ALIVE, K, 10.0) and cloud.wait_alive(streams.BENCH_READY, None, 10.0)
        goal = m.ActionGoal(goal_id="g1", scene_seq=1, calls=[m.ActionCall(name="observe")])
        assert _wait(lambda: cloud.query(streams.GOAL, K, goal, 2.0).accepted)  # whoever answers first
        reply = cloud.query(streams.GOAL, K, goal, 2.0, source=edge.epoch)
        assert not reply.accepted and reply.reason_code == "busy"
        assert cloud.counters["foreign_reply"] >= 1
        with pytest.raises(QueryTimeoutError, match="not from"):
            cloud.query(streams.GOAL, K, goal, 1.0, source=Epoch("abc", 1))
