from __future__ import annotations

import time

import numpy as np
from progvlm.common import keys, streams
from progvlm.common import messages as m
from progvlm.common.bus import Bus
from progvlm.common.recorder import MessageRecorder, read_log
from progvlm.common.settings import SessionSettings

K = keys.RobotKeys("fr3")


def test_recorder_logs_and_log_redecodes(tmp_path, port) -> None:
    ep = f"tcp/127.0.0.1:{port}"
    log = tmp_path / "messages.jsonl"
    with Bus(SessionSettings(listen=[ep])) as rec_bus, Bus(SessionSettings(connect=[ep])) as pub_bus:
        with MessageRecorder(rec_bus, K.all, log) as rec:
            pub_bus.declare_token(streams.EDGE_ALIVE, K)
            time.sleep(0.5)
            pub = pub_bus.publisher(streams.STATE, K)
            for _ in range(3):
                pub.put(m.RobotStateMsg(q=np.zeros(7), dq=np.zeros(7), T_base_ee=np.eye(4), wrench_ee=np.zeros(6),
                                        gripper_width_m=0.0))
            pub_bus.session.put(K.scene, b"not msgpack at all \xc1")
            rec_bus.queryable(streams.GOAL, K, lambda g: m.GoalReply(goal_id=g.goal_id, accepted=True))
            time.sleep(0.3)
            goal = m.ActionGoal(goal_id="g1", scene_seq=1, calls=[m.ActionCall(name="observe")])
            assert pub_bus.query(streams.GOAL, K, goal, timeout_s=2.0).accepted
            deadline = time.monotonic() + 5
            while rec.count < 5 and time.monotonic() < deadline:
                time.sleep(0.05)
    entries = list(read_log(log))
    states = [msg for e, msg in entries if isinstance(msg, m.RobotStateMsg)]
    assert [s.seq for s in states] == [1, 2, 3]
    assert any(e.get("error") for e, _ in entries)
    assert any(e["kind"] == "query" and isinstance(msg, m.ActionGoal) and msg.goal_id == "g1" for e, msg in entries)
    assert any(e["kind"] == "liveliness" and e["alive"] for e, _ in entries)
