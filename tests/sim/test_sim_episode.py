"""The episode harness's SLPC: scored on the scenes the planner used, against where the objects were then."""

from __future__ import annotations

import mujoco
import numpy as np
from progvlm.common.messages import ActionCall, ActionGoal, SceneGraph, SceneObject
from progvlm.sim import scoring
from progvlm.sim.episode import _SlpcRecorder
from progvlm.sim.world import World


def _scene(seq: int, world: World, shift: float = 0.0) -> SceneGraph:
    objs = [SceneObject(id=i, category=p.category, label=p.label, mean=p.p_base + shift, cov=np.eye(3) * 1e-4,
                        zone="mid") for i, p in enumerate(scoring.slpc_ground_truth(world))]
    return SceneGraph(seq=seq, focus=np.zeros(3), T_base_ee=np.eye(4), objects=objs)


def _goal(scene_seq: int) -> ActionGoal:
    return ActionGoal(goal_id=f"g{scene_seq}", scene_seq=scene_seq, calls=[ActionCall(name="observe", args={"hold_s": 0.1})])


def test_slpc_uses_ground_truth_at_view_time_and_only_scenes_goals_were_planned_on() -> None:
    world = World("connector-docking", 3)
    rec = _SlpcRecorder(world)
    rec.on_scene(_scene(1, world))  # a perfect view of the start
    rec.on_goal(_goal(1))
    rec.on_scene(_scene(2, world, shift=0.05))  # a bad view no goal was planned on: not scored
    plug = world.model.body("plug")
    adr = int(world.model.jnt_qposadr[plug.jntadr[0]])
    world.data.qpos[adr:adr + 3] += [0.0, 0.1, 0.05]  # the plug moves after the view (picked up)
    mujoco.mj_forward(world.model, world.data)
    out = rec.result()
    assert out["slpc"] == 1.0 and out["pairs"] == 2 and out["slpc_scenes"] == [[1, 2, 2]]
    rec.on_scene(_scene(3, world, shift=0.02))  # all 2 cm off
    rec.on_goal(_goal(3))
    assert rec.result()["slpc"] == 0.5 and rec.result()["correct"] == 2


def test_the_cloud_s_statistics_come_only_from_the_cloud_followed(port: int) -> None:
    """A third client's ``stats/cloud`` (here: final, with a huge planning time) does not become the episode's."""
    import time

    from progvlm.common import keys, streams
    from progvlm.common.bus import Bus
    from progvlm.common.messages import Stats
    from progvlm.common.settings import SessionSettings
    from progvlm.sim.episode import _CloudStats

    k = keys.RobotKeys("fr3")
    ep = f"tcp/127.0.0.1:{port}"
    rec = _CloudStats()
    with Bus(SessionSettings(listen=[ep])) as edge, Bus(SessionSettings(connect=[ep])) as cloud, \
            Bus(SessionSettings(connect=[ep])) as third:
        edge.watch_liveliness(streams.CLOUD_ALIVE, k, rec.on_token)
        edge.subscribe_tagged(streams.STATS, k, rec.on_stats, at="cloud")
        cloud.declare_token(streams.CLOUD_ALIVE, None, at="cloud0")
        deadline = time.monotonic() + 10
        while rec.followed != cloud.epoch and time.monotonic() < deadline:
            time.sleep(0.02)
        assert rec.followed == cloud.epoch
        spoof, real = third.publisher(streams.STATS, k, at="cloud"), cloud.publisher(streams.STATS, k, at="cloud")
        deadline = time.monotonic() + 10
        while not (rec.ignored and rec.latest is not None) and time.monotonic() < deadline:
            spoof.put(Stats(process="cloud", counters={"goals_sent": 10**6}, gauges={"t_planning_s": 1e9, "final": 1.0}))
            real.put(Stats(process="cloud", counters={"goals_sent": 3}, gauges={"t_planning_s": 1.5, "final": 0.0}))
            time.sleep(0.05)
        assert rec.ignored > 0 and rec.latest is not None
        assert {s.counters["goals_sent"] for s in rec.stats} == {3}
        assert rec.latest.gauges["t_planning_s"] == 1.5
