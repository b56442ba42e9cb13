"""Simulator ground truth and success checks, FOR SCORING ONLY.

Nothing in ``edge/`` or ``cloud/`` may import this module: it reads object poses and
semantic labels straight from the simulator, which a real robot cannot.

* :func:`object_poses` -- ``T_base_obj`` of every task object, with its label and role.
* :func:`instance_labels` -- wrist-camera mask id -> semantic label.
* :func:`seated_states` / :func:`check_success` -- the task's success criteria:
  connector: plug within 1 mm of full depth (and 1 mm laterally) with the key in the
  keyway (yaw within 5 deg), gripper released, plug at rest; truss: both target bars in
  their slots within 2 mm and 3 deg, released, at rest.
* :func:`slpc_ground_truth` / :func:`score_slpc` -- semantic-location pairs of the
  task-relevant objects, and the paper's SLPC: correct pairs / ground-truth pairs. A pair
  is correct when a predicted object of the same canonical category
  (:mod:`progvlm.common.vocabulary`) lies within ``tol_m`` (1 cm) of the object's centre
  *at the time of the view*; where two task objects share a category (the two truss bars,
  the two slots), the predicted phrase must also carry the object's distinguishing words.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt
from progvlm.common.vocabulary import canonical_category
from progvlm.sim.camera import instance_id_lut
from progvlm.sim.grasp import finger_contacts
from progvlm.sim.tasks.base import Goal, Role
from progvlm.sim.transforms import FloatArray, inv_T, wrap_angle
from progvlm.sim.world import World

AT_REST_SPEED_MPS = 0.002


@dataclass(frozen=True)
class ObjectPose:
    name: str
    label: str
    role: Role
    T_base_obj: FloatArray
    center_base: FloatArray
    """Centre of the object's bounding box, base frame."""


@dataclass(frozen=True)
class SeatedState:
    obj: str
    fixture: str
    seated: bool
    lateral_err_m: float
    depth_err_m: float
    yaw_err_deg: float
    tilt_deg: float


@dataclass(frozen=True)
class SuccessReport:
    success: bool
    seated: tuple[SeatedState, ...]
    released: bool
    at_rest: bool

    def __str__(self) -> str:
        parts = [
            f"{s.obj}->{s.fixture}: seated={s.seated} lateral={s.lateral_err_m * 1e3:.2f}mm "
            f"depth={s.depth_err_m * 1e3:.2f}mm yaw={s.yaw_err_deg:.2f}deg tilt={s.tilt_deg:.2f}deg"
            for s in self.seated
        ]
        return f"success={self.success} released={self.released} at_rest={self.at_rest}; " + "; ".join(parts)


@dataclass(frozen=True)
class SemanticLocationPair:
    label: str
    keywords: tuple[str, ...]
    p_base: FloatArray

    @property
    def category(self) -> str:
        """The canonical category of the label (the vocabulary edge and cloud share)."""
        return canonical_category(self.label)


def object_poses(world: World) -> dict[str, ObjectPose]:
    out: dict[str, ObjectPose] = {}
    for o in world.scene.objects:
        T = world.body_pose(o.name)
        center = T[:3, :3] @ np.array([0.0, 0.0, o.size_m[2] / 2]) + T[:3, 3]
        out[o.name] = ObjectPose(o.name, o.label, o.role, T, center)
    return out


def instance_labels(world: World) -> dict[int, str]:
    """The wrist camera's mask ids -> semantic labels (what a perfect labeler would say)."""
    lut = instance_id_lut(world)
    labels: dict[int, str] = {}
    for o in world.scene.objects:
        body = int(world.model.body(o.name).id)
        geom = int(world.model.body_geomadr[body])
        labels[int(lut[geom])] = o.label
    return labels


def seated_state(world: World, goal: Goal) -> SeatedState:
    T_goal = world.body_pose(goal.fixture) @ goal.T_fixture_obj
    T_err = inv_T(T_goal) @ world.body_pose(goal.obj)
    p = T_err[:3, 3]
    R = T_err[:3, :3]
    tilt = float(np.degrees(np.arccos(np.clip(R[2, 2], -1.0, 1.0))))
    yaw = abs(np.degrees(wrap_angle(float(np.arctan2(R[1, 0], R[0, 0])), np.radians(goal.yaw_period_deg))))
    lateral, depth = float(np.hypot(p[0], p[1])), float(p[2])
    if goal.depth_axis_tol_m is not None:
        pos_ok = lateral <= goal.pos_tol_m and abs(depth) <= goal.depth_axis_tol_m
    else:
        pos_ok = float(np.linalg.norm(p)) <= goal.pos_tol_m
    tilt_tol = goal.tilt_tol_deg if goal.tilt_tol_deg is not None else max(goal.yaw_tol_deg, 3.0)
    ok = pos_ok and yaw <= goal.yaw_tol_deg and tilt <= tilt_tol
    return SeatedState(goal.obj, goal.fixture, ok, lateral, depth, float(yaw), tilt)


def seated_states(world: World) -> tuple[SeatedState, ...]:
    return tuple(seated_state(world, g) for g in world.scene.goals)


def _released(world: World, body: int) -> bool:
    eq = world.grasp_eq.get(body)
    welded = eq is not None and bool(world.data.eq_active[eq])
    return not welded and body not in finger_contacts(world)


def _at_rest(world: World, body: int) -> bool:
    v = np.zeros(6)  # (angular, linear) at the body origin, world frame
    mujoco.mj_objectVelocity(world.model, world.data, mujoco.mjtObj.mjOBJ_BODY, body, v, 0)
    return float(np.linalg.norm(v[3:])) < AT_REST_SPEED_MPS and float(np.linalg.norm(v[:3])) < 0.05


def check_success(world: World) -> SuccessReport:
    """Every goal seated, every goal object released by the gripper and at rest."""
    seated = seated_states(world)
    bodies = [int(world.model.body(g.obj).id) for g in world.scene.goals]
    released = all(_released(world, b) for b in bodies)
    at_rest = all(_at_rest(world, b) for b in bodies)
    return SuccessReport(all(s.seated for s in seated) and released and at_rest, seated, released, at_rest)


def slpc_ground_truth(world: World) -> tuple[SemanticLocationPair, ...]:
    """Semantic-location pairs of the task-relevant objects (targets and fixtures)."""
    poses = object_poses(world)
    return tuple(
        SemanticLocationPair(o.label, o.keywords, poses[o.name].center_base)
        for o in world.scene.objects
        if o.role != "distractor"
    )


def _words(label: str) -> set[str]:
    return set(re.findall(r"[a-z]+", label.lower()))


def count_slpc(
    predicted: Sequence[tuple[str, npt.ArrayLike]], truth: Sequence[SemanticLocationPair], tol_m: float = 0.01
) -> int:
    """Correct semantic-location pairs. ``predicted`` holds (label phrase or canonical category, centre)
    pairs. A ground-truth pair is correct when one unused predicted pair has its canonical category,
    lies within ``tol_m`` and -- only if another ground-truth pair shares that category -- carries
    all the object's keywords (which bar, which slot)."""
    shared = {c for c in (gt.category for gt in truth) if sum(g.category == c for g in truth) > 1}
    used: set[int] = set()
    correct = 0
    for gt in truth:
        for i, (label, p) in enumerate(predicted):
            if i in used or canonical_category(label) != gt.category:
                continue
            if gt.category in shared and not set(gt.keywords) <= _words(label):
                continue
            if float(np.linalg.norm(np.asarray(p, dtype=float) - gt.p_base)) <= tol_m:
                used.add(i)
                correct += 1
                break
    return correct


def score_slpc(
    predicted: Sequence[tuple[str, npt.ArrayLike]], truth: Sequence[SemanticLocationPair], tol_m: float = 0.01
) -> float:
    """SLPC = correct pairs / ground-truth pairs (see :func:`count_slpc`); 1.0 with no ground truth."""
    return count_slpc(predicted, truth, tol_m) / len(truth) if truth else 1.0


__all__ = [
    "ObjectPose", "SeatedState", "SemanticLocationPair", "SuccessReport", "check_success", "count_slpc",
    "instance_labels", "object_poses", "score_slpc", "seated_state", "seated_states", "slpc_ground_truth",
]
