"""What the VLM sees: the JSON sections of the coarse and fine prompts, built from
the scene graph, the topology graph and the task memory.

Views (the paper's ablation switches):

* ``dual_layer=False``: every object is what a 2D detector plus depth gives, a
  pixel centroid and the depth there, computed with a nominal wrist camera
  (:data:`NOMINAL_K`, looking along the gripper's z axis). No envelopes, no
  components, no relations. An object the edge publishes without components is
  rendered with ``"components": []``; one with a far-zone placeholder envelope
  (Sigma = I) with ``"extent_m": null``.
* ``memory=False``: SS holds only the current subtask, MSH_similar is empty.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from progvlm.cloud.memory import TaskMemory
from progvlm.cloud.state import MotionRow, SubtaskRow
from progvlm.cloud.topology import TopologyGraph
from progvlm.common import geometry
from progvlm.common.geometry import is_refined, principal_yaw_deg
from progvlm.common.messages import Component, SceneGraph, SceneObject

NOMINAL_K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])
"""Pinhole intrinsics assumed for the 2D-only view (640 x 480)."""


@dataclass(frozen=True)
class View:
    dual_layer: bool = True
    memory: bool = True
    msh_limit: int = 4


def r(v: Any, nd: int = 4) -> Any:
    """Round floats (and vectors) for compact prompts."""
    if isinstance(v, np.ndarray | list | tuple):
        return [r(x, nd) for x in v]
    return round(float(v), nd)


def component_json(c: Component) -> dict[str, Any]:
    out: dict[str, Any] = {"name": c.name, "kind": c.kind, "center": r(c.center), "axis": r(c.axis, 3)}
    if c.radius_m:
        out["radius_m"] = r(c.radius_m)
    if c.width_m:
        out["width_m"] = r(c.width_m)
    if c.key_dir is not None:
        out["key_dir"] = r(c.key_dir, 3)
        out["key_yaw_deg"] = round(math.degrees(math.atan2(c.key_dir[1], c.key_dir[0])), 1)
    return out


def object_json(o: SceneObject, components: bool = False) -> dict[str, Any]:
    refined = is_refined(o)
    out: dict[str, Any] = {
        "id": o.id, "category": o.category, "state": o.state, "zone": o.zone, "p_base": r(o.mean),
        "extent_m": r(geometry.principal_sigmas_m(o)) if refined else None,
        "yaw_deg": round(principal_yaw_deg(o), 1) if refined else None,
    }
    if o.label:  # the instruction's words the edge named it by ("green square peg"): its shape word
        out["label"] = o.label
    if refined:  # the horizontal spread (major, minor), as sigma: a footprint's size and roundness
        w = np.sqrt(np.clip(np.linalg.eigvalsh(np.asarray(o.cov)[:2, :2]), 0.0, None))[::-1]
        out["sigma_xy_m"] = r(w)
    if components and refined:  # S_local: the vertical spread too
        out["sigma_z_m"] = r(math.sqrt(max(float(o.cov[2, 2]), 0.0)))
    if components:
        out["components"] = [component_json(c) for c in o.components]
    elif o.components:  # S_global: which near-zone parts the edge has measured (details are in S_local)
        out["components_seen"] = [c.kind for c in o.components]
    return out


def flat_object_json(o: SceneObject, T_base_ee: np.ndarray) -> dict[str, Any]:
    """The 2D-only view: pixel centroid and centroid depth through :data:`NOMINAL_K`."""
    p = np.linalg.inv(T_base_ee) @ np.append(np.asarray(o.mean), 1.0)
    if p[2] <= 1e-3:
        return {"id": o.id, "category": o.category, "pixel_uv": None, "depth_m": None}
    uv = NOMINAL_K @ (p[:3] / p[2])
    return {"id": o.id, "category": o.category, "pixel_uv": [round(float(uv[0]), 1), round(float(uv[1]), 1)],
            "depth_m": round(float(p[2]), 3)}


def robot_json(scene: SceneGraph) -> dict[str, Any]:
    T = np.asarray(scene.T_base_ee)
    holding = [o.id for o in scene.objects if o.state == "grasped"]
    return {"p_base_ee": r(T[:3, 3]), "yaw_deg": round(math.degrees(math.atan2(T[1, 0], T[0, 0])), 1),
            "gripper_width_m": r(scene.gripper_width_m), "holding": holding}


def entry_point(target: SceneObject) -> np.ndarray:
    """Where an insertion into ``target`` starts, as the edge computes it (:func:`geometry.entry_point`)."""
    return geometry.entry_point(target).p_base


MEASURED_SYNONYMS = {"finger_width_m": "grasp_width_m", "force_n": "contact_force_n"}


def flat_measured(measured: dict[str, Any]) -> dict[str, Any]:
    """The edge prefixes keys with the call index when a goal has several calls (``"1.achieved_depth_m"``);
    drop the prefix (the later call wins) and add the canonical names of known synonyms."""
    def order(k: str) -> int:
        head, dot, _ = k.partition(".")
        return int(head) if dot and head.isdigit() else -1

    out: dict[str, Any] = {}
    for key in sorted(measured, key=order):
        head, dot, tail = key.partition(".")
        name = tail if dot and head.isdigit() else key
        out[name] = measured[key]
    for alias, canonical in MEASURED_SYNONYMS.items():
        if alias in out and canonical not in out:
            out[canonical] = out[alias]
    return out


def subtask_ids(sub: SubtaskRow) -> tuple[int, int | None]:
    held = int(sub.objects[0])
    target = int(sub.objects[1]) if len(sub.objects) > 1 else None
    return held, target


# --- sections ---------------------------------------------------------------------------


def ttp_motion(sub: SubtaskRow, rows: list[SubtaskRow], instruction: str) -> dict[str, Any]:
    held, target = subtask_ids(sub)
    later = [s for s in rows if s.status in ("pending", "active") and s.id != sub.id]
    out: dict[str, Any] = {"task": instruction, "subtask": {"id": sub.id, "kind": sub.kind,
                                                             "goal": sub.goal, "object_id": held}}
    if target is not None:
        out["subtask"]["target_id"] = target
    out["then"] = [{"id": s.id, "kind": s.kind, "goal": s.goal,
                    **({"target_id": t} if (t := subtask_ids(s)[1]) is not None else {})} for s in later[:3]]
    return out


def ss_motion(sub: SubtaskRow, rows: list[SubtaskRow], view: View) -> dict[str, Any]:
    current = {"id": sub.id, "status": sub.status, "attempts": sub.attempts, "failures": sub.failures,
               "seated": sub.progress.seated}
    if not view.memory:  # the ablation keeps the subtask's state, not its history
        return {"current": {"id": sub.id, "status": sub.status, "seated": current["seated"]}}
    return {"current": current, "all": [{"id": s.id, "status": s.status, "attempts": s.attempts} for s in rows]}


def calls_json(m: MotionRow) -> list[dict[str, Any]]:
    return [c.model_dump() for c in m.calls]


def measured_json(measured: Mapping[str, Any]) -> dict[str, Any]:
    """A result's measurements with floats rounded to 1e-6 (1 um): the edge sends every float64 digit,
    and each digit far below what it can measure is a token the model reads on every later prompt."""
    return {k: round(v, 6) if isinstance(v, float) else v for k, v in measured.items()}


def motion_json(m: MotionRow) -> dict[str, Any]:
    return {"subtask": m.subtask_id, "mode": m.mode, "status": m.status, "calls": calls_json(m),
            "measured": measured_json(m.measured),
            **({"error": m.error[:200]} if m.error else {})}


def msh_similar(memory: TaskMemory, sub: SubtaskRow, view: View) -> list[dict[str, Any]]:
    """Successful past motions of the same kind on the same category (other subtasks), then this
    subtask's own latest attempts, newest last."""
    if not view.memory:
        return []
    others = [m for m in memory.similar(sub.kind, sub.category, limit=50, exclude_subtask=sub.id)
              if m.status == "succeeded"]
    own = memory.history(subtask_id=sub.id, limit=2)
    return [motion_json(m) for m in [*others[-view.msh_limit:], *own]]


def e_motion(topo: TopologyGraph, sub: SubtaskRow, view: View) -> dict[str, Any]:
    if not view.dual_layer:
        return {"edges": [], "features": {}}
    ids = {int(o) for o in sub.objects}
    edges = [e for e in topo.to_json()["edges"] if e["i"] in ids or e["j"] in ids]
    return {"edges": edges, "features": {k: v for k, v in topo.to_json()["features"].items() if int(k) in ids}}


def s_global(scene: SceneGraph, view: View, unseen: list[tuple[SceneObject, int]] | None = None,
             looks: int = 0) -> dict[str, Any]:
    """``unseen``: the subtask's objects missing from this scene, with where and when (scene seq) they were
    last seen and how many looks for them failed; their ids cannot be used in calls until seen again."""
    T = np.asarray(scene.T_base_ee)
    if not view.dual_layer:
        return {"robot": robot_json(scene), "objects": [flat_object_json(o, T) for o in scene.objects]}
    out: dict[str, Any] = {
        "robot": robot_json(scene),
        "objects": [object_json(o) for o in scene.objects],
        "obstacles": [o.id for o in scene.objects if o.category == "distractor" or o.state == "obstacle"],
        "relations": [{"i": x.i, "j": x.j, "type": x.type, "d_ij": round(x.d_ij, 2)} for x in scene.relations[:64]],
    }
    if unseen:
        out["unseen"] = [{"id": o.id, "category": o.category, "last_p_base": r(o.mean), "last_seen_scene": seq,
                          "looks": looks} for o, seq in unseen]
    return out


def s_local(scene: SceneGraph, sub: SubtaskRow, view: View) -> dict[str, Any]:
    objs = {o.id: o for o in scene.objects}
    held, target = subtask_ids(sub)
    T = np.asarray(scene.T_base_ee)
    out: dict[str, Any] = {"robot": robot_json(scene)}
    for role, oid in (("held", held), ("target", target)):
        if oid is None or oid not in objs:
            continue
        o = objs[oid]
        out[role] = object_json(o, components=True) if view.dual_layer else flat_object_json(o, T) | {"components": []}
    if view.dual_layer and target is not None and target in objs:
        e = entry_point(objs[target])
        out["entry_minus_ee_m"] = r(e - T[:3, 3])
    return out


def d_t(memory: TaskMemory, sub: SubtaskRow, scene: SceneGraph) -> dict[str, Any]:
    """Real-time feedback: the last result for this subtask and the gripper now."""
    last = memory.history(subtask_id=sub.id, limit=1)
    out: dict[str, Any] = {"gripper_width_m": r(scene.gripper_width_m), "scene_seq": scene.seq}
    if last:
        m = last[0]
        out["last"] = {"status": m.status, "calls": calls_json(m), "measured": measured_json(m.measured),
                       "error": m.error[:200]}
    return out
