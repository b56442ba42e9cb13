"""The spatial pipeline on the MuJoCo scenes, scored against simulator ground truth.

Default depth noise is on. Perception sees only frames and robot state; ``progvlm.sim.perception_scoring``
and ``progvlm.sim.scoring`` are read afterwards to score it.
"""

from __future__ import annotations

import numpy as np
import pytest
from progvlm.common.errors import ConfigError
from progvlm.edge.control.kinematics import Fr3Kinematics
from progvlm.edge.spatial.pipeline import SpatialPipeline
from progvlm.sim import scoring
from progvlm.sim.devices import make_sim
from progvlm.sim.perception_scoring import envelope_centre, match_objects, relation_agreement
from progvlm.sim.survey import NEAR_VIEW_YAWS, SURVEY, frames_along, look_near, move_to, survey, tool_down


def _slpc(task: str, seed: int) -> float:
    robot, camera = make_sim(task, seed)
    with robot, camera:
        pipe = SpatialPipeline(instruction=robot.world.scene.instruction)
        graph = survey(robot, camera, pipe)
        pred = [(o.label, o.mean) for o in graph.objects if o.task_relevant]
        return scoring.score_slpc(pred, scoring.slpc_ground_truth(robot.world), tol_m=0.01)


@pytest.mark.parametrize("task", ["connector-docking", "truss-assembly"])
def test_slpc_and_mid_zone_centres(task: str) -> None:
    robot, camera = make_sim(task, 3)
    with robot, camera:
        pipe = SpatialPipeline(instruction=robot.world.scene.instruction)
        graph = survey(robot, camera, pipe)
        pred = [(o.label, o.mean) for o in graph.objects if o.task_relevant]
        assert scoring.score_slpc(pred, scoring.slpc_ground_truth(robot.world), tol_m=0.01) == 1.0
        ids = match_objects(robot.world, graph)
        objs = {o.id: o for o in graph.objects}
        for name, oid in ids.items():
            if objs[oid].zone == "mid" and objs[oid].n_points > 0:
                err = np.linalg.norm(objs[oid].mean - envelope_centre(robot.world, name))
                assert err <= 0.005, (name, err)
        # Relation classes against contact states: nothing touches before the task starts.
        agree, total = relation_agreement(robot.world, graph, ids)
        assert agree / total >= 0.95


@pytest.mark.parametrize("seed", [2, 9, 14])
def test_home_view_names_every_task_object_among_four_distractors(seed: int) -> None:
    """The first frame, from the home view, among the 4 distractors: the cloud binds each phrase to
    the track it names there. Truss seeds 2, 9 and 14 once named a blue bar "left slot" (the far slot
    was sampled to 16 points and read 5 cm long), a solid red bar "right slot" (its top read half
    empty), and the long blue bar "short blue truss bar" (the short one's shaded blue read as indigo)."""
    robot, camera = make_sim("truss-assembly", seed, n_distractors=4)
    with robot, camera:
        pipe = SpatialPipeline(instruction=robot.world.scene.instruction)
        graph = pipe.update(camera.capture(), robot.state())
        ids = match_objects(robot.world, graph)  # scoring only: which track is which body
    labels = {o.id: o.label for o in graph.objects if o.task_relevant}
    for obj in robot.world.scene.objects:
        if obj.role == "distractor":
            assert labels.get(ids.get(obj.name, -1)) is None, (obj.name, labels)
        else:
            assert labels.get(ids[obj.name]) == obj.label, (obj.name, labels)


def test_near_zone_receptacle_bore_and_plug() -> None:
    """Each part looked at from 5 cm over it twice, the wrist turned a half turn between the looks, so
    the camera (65 mm behind the tool) sees it from opposite sides; the near-zone envelope is fit over
    the union of the two looks (view_union)."""
    robot, camera = make_sim("connector-docking", 0)
    with robot, camera:
        pipe = SpatialPipeline(instruction=robot.world.scene.instruction)
        survey(robot, camera, pipe, poses=SURVEY[:1], frames_per_pose=1)
        kin = Fr3Kinematics()
        poses = scoring.object_poses(robot.world)
        T_rec = poses["receptacle"].T_base_obj
        for name in ("receptacle", "plug"):
            graph = look_near(robot, camera, pipe, kin, poses[name].center_base, NEAR_VIEW_YAWS, frames=3)
            obj = next(o for o in graph.objects if o.zone == "near" and name in o.category)
            # Both looks are in the fit, not the last one alone: a plug's key rib (at its bottom, within
            # 60 deg of its +x) faces one way, and from the approach side alone its envelope is 1.0-1.6 mm
            # off (seeds 0-19). Over both looks, seeds 0-19 (progvlm bench near-zone):
            # plug 0.25 mean / 0.50 max mm, receptacle 0.10 / 0.21. Goal 1.5 mm.
            assert pipe.views.frames_of(obj.id) == 2 * 3
            assert np.linalg.norm(obj.mean - envelope_centre(robot.world, name)) <= 0.0015
            if name == "receptacle":
                bore = next(cpt for cpt in obj.components if cpt.kind == "bore")
                angle = np.degrees(np.arccos(abs(float(bore.axis @ T_rec[:3, 2]))))
                assert angle <= 1.0
                top = T_rec[:3, 3] + T_rec[:3, 2] * 0.020
                assert np.linalg.norm(bore.center[:2] - top[:2]) <= 0.0005
                assert abs(bore.radius_m - 0.0083) <= 0.0006
                assert bore.key_dir is not None
                assert np.degrees(np.arccos(float(bore.key_dir @ T_rec[:3, 0]))) <= 3.0
                # the floor seen down the bore: rim to floor is the bore's depth (15 mm over a 5 mm plate)
                floor = next(cpt for cpt in obj.components if cpt.kind == "throat")
                assert abs(float(bore.center[2] - floor.center[2]) - 0.015) <= 0.001


# slow (about 17 s): 100 rendered frames; in the default run, test_spatial_pipeline.py keeps ids stable
# while the camera moves
@pytest.mark.slow
def test_ids_stable_over_100_frames_with_the_arm_moving() -> None:
    robot, camera = make_sim("truss-assembly", 2)
    with robot, camera:
        pipe = SpatialPipeline(instruction=robot.world.scene.instruction)
        kin = Fr3Kinematics()
        move_to(robot, kin, SURVEY[2])
        q0 = robot.state().q
        ids: dict[str, int] = {}
        changes = 0
        for k in range(100):
            q = q0 + np.array([0.12 * np.sin(k / 12), 0.05 * np.sin(k / 9), 0, 0.04 * np.sin(k / 15), 0, 0, 0])
            robot.servo_joints(q)
            robot.idle(1 / 30)
            graph = pipe.update(camera.capture(), robot.state())
            now = match_objects(robot.world, graph)  # scoring only: which track is which body
            changes += sum(1 for name, i in now.items() if name in ids and ids[name] != i)
            ids.update(now)
        assert changes == 0
        assert pipe.counters["frames"] == 100
        assert len({o.id for o in graph.objects}) == len(graph.objects)
        assert max(o.id for o in graph.objects) < 12  # no track churn: at most the scene's 8 objects + slack


@pytest.mark.slow
@pytest.mark.parametrize("task", ["connector-docking", "truss-assembly"])
def test_slpc_over_20_seeds(task: str) -> None:
    scores: list[float] = []
    seed = 0
    while len(scores) < 20 and seed < 40:
        try:
            scores.append(_slpc(task, seed))
        except ConfigError:  # the sim could not place this seed's clutter; take the next seed
            pass
        seed += 1
    print(f"SLPC {task}: mean {np.mean(scores):.3f} over {len(scores)} seeds: {scores}")
    assert len(scores) == 20 and np.mean(scores) >= 0.95, scores


@pytest.mark.parametrize("seed", [0, 2])
def test_slot_survey_measures_rim_floor_and_axis(seed: int) -> None:
    """Looked at from 22 cm with an empty gripper (the offline reasoner's ``look_at``), the slot's
    opening gives its centre, its length direction and, with the throat on the pocket floor, the
    insertion depth (5 mm plate, 6 mm throat, 8 mm flares: 14 mm from rim to floor)."""
    robot, camera = make_sim("truss-assembly", seed)
    with robot, camera:
        pipe = SpatialPipeline(instruction=robot.world.scene.instruction)
        graph = survey(robot, camera, pipe)
        slot = next(o for o in graph.objects if "left slot" in o.label)
        pipe.set_focus_object(slot.id)
        T_gt = robot.world.body_pose("slot_left")
        w, v = np.linalg.eigh(np.asarray(slot.cov)[:2, :2])
        across = float(np.arctan2(v[1, 0], v[0, 0]))  # the camera's wide axis along the slot
        move_to(robot, Fr3Kinematics(), tool_down(slot.mean[0], slot.mean[1], 0.245, across))
        for frame, state in frames_along(robot, camera, 4):
            graph = pipe.update(frame, state)  # type: ignore[arg-type]
    seen = next(o for o in graph.objects if o.id == slot.id)
    comps = {c.kind: c for c in seen.components}
    assert {"slot", "throat"} <= set(comps)
    assert np.linalg.norm(np.asarray(comps["slot"].center)[:2] - T_gt[:2, 3]) < 0.001
    axis_err = np.degrees(np.arctan2(comps["slot"].axis[1], comps["slot"].axis[0]) - np.arctan2(T_gt[1, 0], T_gt[0, 0]))
    assert abs((axis_err + 90.0) % 180.0 - 90.0) < 1.0
    assert abs(comps["slot"].center[2] - comps["throat"].center[2] - 0.014) < 0.001
    assert abs(comps["throat"].width_m - 0.017) < 0.002
