"""The scenes compile, sit still, are seeded deterministically and place frames as documented."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from progvlm.common.errors import ConfigError
from progvlm.sim.tasks import build_task, default_knobs, task_names
from progvlm.sim.tasks.base import LayoutError
from progvlm.sim.transforms import inv_T
from progvlm.sim.world import HAND_TCP_OFFSET_M, T_EE_CAM, World


def movable(world: World) -> list[str]:
    return [o.name for o in world.scene.objects if o.movable]


@pytest.mark.parametrize("task", task_names())
def test_scene_is_stable_for_5_s_idle(task: str) -> None:
    world = World(task, seed=1)
    p0 = {n: world.body_pose(n) for n in movable(world)}
    q0 = world.data.qpos[world.arm_qpos_adr].copy()
    world.step(5000)
    assert world.data.time == pytest.approx(5.0)
    for n, T0 in p0.items():
        drift = np.linalg.norm(world.body_pose(n)[:3, 3] - T0[:3, 3])
        assert drift < 1e-4, f"{n} drifted {drift * 1e3:.3f} mm"
    assert np.abs(world.data.qpos[world.arm_qpos_adr] - q0).max() < 1e-6


@pytest.mark.parametrize("task", task_names())
def test_same_seed_same_scene_other_seed_other_scene(task: str) -> None:
    a, b, c = World(task, 5), World(task, 5), World(task, 6)
    for n in movable(a):
        np.testing.assert_array_equal(a.body_pose(n), b.body_pose(n))
    assert any(not np.allclose(a.body_pose(n), c.body_pose(n)) for n in movable(a))


def test_receptacle_yaw_stays_in_knob_range() -> None:
    for seed in range(6):
        w = World("connector-docking", seed, receptacle_yaw_deg=10.0)
        R = w.body_pose("receptacle")[:3, :3]
        assert abs(np.degrees(np.arctan2(R[1, 0], R[0, 0]))) <= 10.0 + 1e-9


def test_unknown_task_and_knob_are_refused_with_choices() -> None:
    with pytest.raises(ConfigError, match="connector-docking"):
        World("peg-in-hole")
    with pytest.raises(ConfigError, match="receptacle_yaw_deg"):
        World("connector-docking", 0, colour=1.0)
    assert default_knobs("truss-assembly")["n_distractors"] >= 3


def test_tcp_is_hand_plus_franka_offset_and_camera_matches_T_ee_cam() -> None:
    w = World()
    T_base_hand = w.body_pose("hand")
    T_hand_ee = inv_T(T_base_hand) @ w.T_base_ee()
    np.testing.assert_allclose(T_hand_ee[:3, :3], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(T_hand_ee[:3, 3], [0, 0, HAND_TCP_OFFSET_M], atol=1e-12)
    cam = w.model.camera("wrist_cam").id
    T_base_mjcam = np.eye(4)
    T_base_mjcam[:3, :3] = w.data.cam_xmat[cam].reshape(3, 3)
    T_base_mjcam[:3, 3] = w.data.cam_xpos[cam]
    T_base_opt = w.T_base_ee() @ T_EE_CAM
    np.testing.assert_allclose(T_base_opt[:3, 3], T_base_mjcam[:3, 3], atol=1e-9)
    # MuJoCo cameras look along -z with y up; the optical frame looks along +z with y down.
    np.testing.assert_allclose(T_base_opt[:3, :3], T_base_mjcam[:3, :3] @ np.diag([1, -1, -1]), atol=1e-9)


def test_truss_slots_left_is_larger_y_and_targets_differ_from_distractors() -> None:
    for seed in range(3):
        w = World("truss-assembly", seed)
        assert w.body_pose("slot_left")[1, 3] > w.body_pose("slot_right")[1, 3]
        objs = {o.name: o for o in w.scene.objects}
        targets = [o for o in objs.values() if o.role == "target"]
        distractors = [o for o in objs.values() if o.role == "distractor"]
        assert len(distractors) >= 3
        for t in targets:
            # Each distractor shares colour or shape with some target, but none shares both
            # colour and size with this target: instruction + colour + length pick it out.
            assert not any(d.rgba == t.rgba and d.size_m == t.size_m and d.kind == t.kind for d in distractors)
        assert all(any(d.rgba == t.rgba or d.kind == t.kind for t in targets) for d in distractors)


def test_fingers_reach_the_plug_width() -> None:
    w = World()
    lo, hi = w.model.jnt_range[w.model.joint("finger_joint1").id]
    assert 2 * hi == pytest.approx(0.08)
    plug = w.scene.object("plug")
    assert plug.size_m[1] < 2 * hi
    assert mujoco.mj_name2id(w.model, mujoco.mjtObj.mjOBJ_SENSOR, "ft_force") >= 0


def test_knobs_change_the_scene() -> None:
    assert sum(o.role == "distractor" for o in World("truss-assembly", 0, n_distractors=3).scene.objects) == 3
    assert sum(o.role == "distractor" for o in World("connector-docking", 0, n_distractors=2).scene.objects) == 2
    # Radial clearance: the inner faces of the bore ring sit at plug radius + clearance.
    for clearance_mm in (0.2, 0.4):
        w = World("connector-docking", 0, clearance_mm=clearance_mm)
        g = w.model.geom("rec_wall6")  # the face at 90 deg
        inner = float(np.hypot(*g.pos[:2])) - g.size[0]
        assert inner == pytest.approx(0.008 + clearance_mm * 1e-3, abs=1e-9)


def test_a_seed_whose_first_layout_does_not_fit_is_redrawn_deterministically() -> None:
    """Truss seed 13's first draw leaves no room for its fourth distractor: the builder redraws."""
    a, b = World("truss-assembly", 13), World("truss-assembly", 13)
    assert len(a.scene.objects) == 8
    assert np.array_equal(a.data.qpos, b.data.qpos)
    with pytest.raises(LayoutError):
        build_task("truss-assembly", mujoco.MjSpec(), 13)  # the first draw alone does not fit
