"""Safety refuses bad goals before anything moves: the robot's joints and clock are unchanged."""

from __future__ import annotations

import math

import numpy as np
import pytest
from control_scene_standin import PLUG_ID, perceived_scene_standin
from progvlm.common.errors import SafetyRefusal
from progvlm.common.messages import ActionCall, ActionGoal
from progvlm.edge.control.config import ControlConfig
from progvlm.edge.control.safety import Safety

sim_devices = pytest.importorskip("progvlm.sim.devices", reason="needs the simulator (issue 3)")


@pytest.fixture
def rig():  # type: ignore[no-untyped-def]
    robot, _ = sim_devices.make_sim("connector-docking", seed=0)
    with robot:
        safety = Safety(ControlConfig())
        scene = perceived_scene_standin(robot.world, seq=5, stamp_ns=robot.state().stamp_ns)
        safety.scenes.update(scene)
        yield robot, safety


def _goal(calls: list[dict], goal_id: str = "g1", scene_seq: int = 5, mode: str = "coarse") -> ActionGoal:
    # model_construct: the wire decoder already rejects NaN; safety must not rely on it.
    return ActionGoal.model_construct(goal_id=goal_id, scene_seq=scene_seq, mode=mode, seq=0, stamp_ns=0,
                                      subtask_id="", calls=[ActionCall.model_construct(**c) for c in calls])


def _check(robot, safety, goal: ActionGoal, now_ns: int | None = None) -> list:  # type: ignore[no-untyped-def]
    st = robot.state()
    return safety.check_goal(goal, st.stamp_ns if now_ns is None else now_ns, st.q, st.T_base_ee, None)


def _move(**args: float) -> dict:
    return {"name": "move_to", "args": {"x": 0.45, "y": 0.0, "z": 0.3, **args}}


CASES = [
    ("out-of-workspace", [_move(x=0.85)], "workspace"),
    ("below-the-table", [_move(z=-0.05)], "workspace"),
    ("nan", [_move(x=math.nan)], "non_finite"),
    ("inf", [_move(y=math.inf)], "non_finite"),
    ("huge-position", [_move(x=1e9)], "workspace"),
    ("huge-speed", [_move(speed=50.0)], "speed"),
    ("huge-force", [{"name": "grasp", "args": {"object_id": PLUG_ID, "force": 1e6}}], "force"),
    ("unknown-function", [{"name": "teleport", "args": {}}], "unknown_function"),
    ("fine-only-in-coarse-mode", [{"name": "insert", "args": {"target_id": 2, "depth": 0.01}}], "unknown_function"),
    ("unknown-object", [{"name": "approach", "args": {"object_id": 99}}], "unknown_object"),
    ("unreachable", [_move(x=0.8, y=0.6, z=0.01)], "unreachable"),
    ("second-call-bad", [_move(), _move(x=0.85)], "workspace"),
]


@pytest.mark.parametrize(("calls", "code"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_refuses_and_nothing_moves(rig, calls: list[dict], code: str) -> None:  # type: ignore[no-untyped-def]
    robot, safety = rig
    before = robot.state()
    with pytest.raises(SafetyRefusal) as info:
        _check(robot, safety, _goal(calls))
    assert info.value.code == code, info.value
    after = robot.state()
    assert after.stamp_ns == before.stamp_ns
    np.testing.assert_array_equal(after.q, before.q)


def test_force_above_the_configured_cap_is_refused(rig) -> None:  # type: ignore[no-untyped-def]
    robot, _ = rig
    safety = Safety(ControlConfig(caps={"max_insert_force_n": 10.0}))
    safety.scenes.update(perceived_scene_standin(robot.world, seq=5, stamp_ns=robot.state().stamp_ns))
    goal = _goal([{"name": "insert", "args": {"target_id": 2, "depth": 0.01, "max_force": 20.0}}], mode="fine")
    with pytest.raises(SafetyRefusal, match="exceeds the cap") as info:
        _check(robot, safety, goal)
    assert info.value.code == "force"


def test_stale_scene_is_refused(rig) -> None:  # type: ignore[no-untyped-def]
    robot, safety = rig
    now = robot.state().stamp_ns + int(2.5e9)  # 2.5 s later, limit 2 s
    with pytest.raises(SafetyRefusal, match="old") as info:
        _check(robot, safety, _goal([_move()]), now_ns=now)
    assert info.value.code == "stale_scene"
    with pytest.raises(SafetyRefusal, match="unknown here") as info:
        _check(robot, safety, _goal([_move()], goal_id="g2", scene_seq=4))
    assert info.value.code == "stale_scene"


def test_duplicate_goal_id_is_refused_even_after_a_refusal(rig) -> None:  # type: ignore[no-untyped-def]
    robot, safety = rig
    assert [c.name for c in _check(robot, safety, _goal([_move()]))] == ["move_to"]
    with pytest.raises(SafetyRefusal) as info:
        _check(robot, safety, _goal([_move()]))
    assert info.value.code == "duplicate_goal"
    with pytest.raises(SafetyRefusal):
        _check(robot, safety, _goal([_move(x=0.85)], goal_id="bad"))
    with pytest.raises(SafetyRefusal) as info:
        _check(robot, safety, _goal([_move()], goal_id="bad"))
    assert info.value.code == "duplicate_goal"


def test_a_goal_that_names_objects_needs_a_scene(rig) -> None:  # type: ignore[no-untyped-def]
    robot, _ = rig
    safety = Safety(ControlConfig())
    with pytest.raises(SafetyRefusal) as info:
        _check(robot, safety, _goal([{"name": "approach", "args": {"object_id": PLUG_ID}}]))
    assert info.value.code == "no_scene"


def test_valid_goal_passes_with_defaults_filled(rig) -> None:  # type: ignore[no-untyped-def]
    robot, safety = rig
    calls = _check(robot, safety, _goal([{"name": "approach", "args": {"object_id": PLUG_ID}},
                                         {"name": "grasp", "args": {"object_id": PLUG_ID, "width": 0.016}}]))
    assert calls[1].args["force"] == 20.0
