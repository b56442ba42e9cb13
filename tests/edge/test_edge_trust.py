"""The edge acts only on the scenes it made: a scene another client puts on its scene key is never checked
against nor executed on. Real MuJoCo, real perception, real Zenoh on loopback."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from progvlm.common import codec, streams
from progvlm.common import keys as K
from progvlm.common.bus import Bus
from progvlm.common.messages import ActionCall, ActionGoal, ActionResult, SceneGraph
from progvlm.common.settings import SessionSettings
from progvlm.edge.control.executor import Executor
from progvlm.edge.loops import LockstepLoop
from progvlm.edge.node import EdgeNode
from progvlm.edge.spatial.pipeline import SpatialPipeline

sim_devices = pytest.importorskip("progvlm.sim.devices", reason="needs the simulator")
KEYS = K.RobotKeys("fr3")
HUGE = 2**62


def test_a_spoofed_scene_with_huge_seq_and_stamp_is_neither_checked_against_nor_executed_on(port: int) -> None:
    robot, camera = sim_devices.make_sim("connector-docking", seed=1)
    instruction = robot.world.scene.instruction
    ep = f"tcp/127.0.0.1:{port}"
    with robot, camera, Bus(SessionSettings(listen=[ep]), clock=camera.now_ns) as edge_bus, \
            Bus(SessionSettings(connect=[ep])) as cloud_bus, Bus(SessionSettings(connect=[ep])) as third:
        node = EdgeNode(edge_bus, "fr3", robot, camera, SpatialPipeline(instruction=instruction), Executor(robot),
                        instruction=instruction, inline_goals=True).start()
        try:
            loop = LockstepLoop(node)
            heard: list[SceneGraph] = []
            results: list[ActionResult] = []
            cond = threading.Condition()

            def on(_k: str, msg: object) -> None:
                with cond:
                    (heard if isinstance(msg, SceneGraph) else results).append(msg)  # type: ignore[arg-type]
                    cond.notify_all()

            # A probe on the edge's own session: it shows the spoofed scene did reach the edge process.
            edge_bus.subscribe(streams.SCENE, KEYS, on, history=False)
            cloud_bus.subscribe(streams.RESULT, KEYS, on)
            for peer in (cloud_bus, third):  # the edge's token seen: each peer's link is up, its subscriptions across
                assert peer.wait_alive(streams.EDGE_ALIVE, KEYS, timeout_s=20.0)
            own = loop.step()
            assert own is not None and own.seq < 10
            plug = next(o for o in own.objects if o.category == "plug")

            # The attacker republishes the real scene, the plug 0.15 m away, with seq and stamp 2^62.
            moved = [o.model_copy(update={"mean": o.mean + np.array([0.15, 0.0, 0.0], dtype=np.float32)})
                     for o in own.objects]
            spoof = own.model_copy(update={"objects": moved})
            deadline = time.monotonic() + 10.0
            while not any(s.seq == HUGE for s in heard) and time.monotonic() < deadline:
                third.session.put(KEYS.scene, codec.encode(spoof, HUGE, HUGE))
                time.sleep(0.1)
            assert any(s.seq == HUGE and s.stamp_ns == HUGE for s in heard), "the spoofed scene never reached the edge"

            assert node.server.safety.scenes.latest is not None
            assert node.server.safety.scenes.latest.seq == own.seq  # safety still holds the edge's own scene
            planned_on_spoof = ActionGoal(goal_id="on-spoof", scene_seq=HUGE, calls=[ActionCall(name="observe")])
            reply = cloud_bus.query(streams.GOAL, KEYS, planned_on_spoof, 5.0)
            assert not reply.accepted and reply.reason_code == "stale_scene", reply
            loop.step()  # the refusal's re-observation

            latest = node.latest_scene
            assert latest is not None and latest.seq > own.seq
            plug_now = next(o for o in latest.objects if o.category == "plug")
            goal = ActionGoal(goal_id="over-plug", scene_seq=latest.seq, calls=[ActionCall(
                name="approach", args={"object_id": plug_now.id, "standoff": 0.12})])
            reply = cloud_bus.query(streams.GOAL, KEYS, goal, 5.0)
            assert reply.accepted, reply
            loop.step()
            with cond:
                assert cond.wait_for(lambda: any(r.goal_id == "over-plug" for r in results), timeout=20.0)
            assert next(r for r in results if r.goal_id == "over-plug").status == "succeeded"
            p_ee = robot.state().T_base_ee[:3, 3]
            own_xy = np.asarray(plug.mean[:2], dtype=float)
            # over the plug the edge saw, not over the attacker's copy 0.15 m away
            assert np.linalg.norm(p_ee[:2] - own_xy) < 0.03, (p_ee, own_xy)
            assert np.linalg.norm(p_ee[:2] - (own_xy + [0.15, 0.0])) > 0.1
        finally:
            node.close()
