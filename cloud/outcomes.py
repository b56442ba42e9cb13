"""What a result, or the scene itself, means for a subtask.

* :func:`evaluate`: an :class:`~progvlm.common.messages.ActionResult` -> the new
  SS status, the progress to remember (``seated``) and whether the motion counts
  as a success for MSR. A pick is done when a ``grasp`` completed without slip
  (``grasped`` not false, ``slip_mm`` under the limit); an insert is done when a
  ``release`` completed after the part was seated (``seated`` measured, or an
  ``insert`` that succeeded without reporting it). A goal the edge aborted because it lost
  the cloud (``holding``) costs no attempt of the subtask's budget.
* :func:`observed_done` / :func:`observed_progress`: the same judgement from a
  scene graph's object states, used when a result was lost (a crash, a timeout).
* :func:`target_point`: the point whose distance to the end effector selects
  coarse or fine mode.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from progvlm.cloud import sections as sec
from progvlm.cloud.memory import Outcome
from progvlm.cloud.state import InflightRow, Progress, SubtaskRow
from progvlm.common import geometry
from progvlm.common.messages import ActionResult, SceneGraph, SubtaskStatus

OPEN_GRIPPER_M = 0.07
HELD_REACH_M = 0.06
"""How far below the tool a held part may reach with ``insert_height_m`` still between where the
coarse approach (6 cm over the entry plus the part) and the fine align (1 cm) leave the tool."""


def evaluate(sub: SubtaskRow, inflight: InflightRow, res: ActionResult, *, slip_mm_max: float,
             fine_limit: int, coarse_limit: int) -> Outcome:
    names = [c.name for c in inflight.calls]
    done_names = names[: res.calls_completed] if res.calls_completed else (names if res.status == "succeeded" else [])
    ok = res.status == "succeeded"
    m = sec.flat_measured(dict(res.measured))
    progress = sub.progress
    status: SubtaskStatus
    if sub.kind == "pick":
        slip = m.get("slip_mm")
        slipped = isinstance(slip, int | float) and not isinstance(slip, bool) and slip > slip_mm_max
        grasped = ok and "grasp" in done_names and m.get("grasped") is not False and not slipped
        success = grasped if "grasp" in names else ok
        status = "done" if grasped else "active"
    else:
        seated = m.get("seated") is True or (ok and "insert" in done_names and m.get("seated") is None)
        if seated:
            progress = replace(progress, seated=True)
        released = ok and "release" in done_names and (seated or sub.progress.seated)
        success = ok and (seated if "insert" in names else True)
        status = "done" if released else "active"
    if not success and res.status == "aborted" and res.error_code == "holding":
        # The edge stopped between primitives because it lost this cloud (a partition, a restart): not the
        # plan's failure. What ran is kept (``seated`` above); the rest (``remaining``) is planned again.
        return Outcome(status, progress, False)
    if not success:
        if inflight.mode == "fine":
            progress = replace(progress, fine_failures=progress.fine_failures + 1)
            exhausted = progress.fine_failures >= fine_limit
        else:
            progress = replace(progress, coarse_failures=progress.coarse_failures + 1)
            exhausted = progress.coarse_failures >= coarse_limit
        if exhausted:
            status = "failed"
    return Outcome(status, progress, success)


def observed_done(sub: SubtaskRow, scene: SceneGraph) -> bool:
    objs = {o.id: o for o in scene.objects}
    held, _ = sec.subtask_ids(sub)
    o = objs.get(held)
    if o is None:
        return False
    if sub.kind == "pick":
        return o.state == "grasped"
    nothing_held = not any(x.state == "grasped" for x in objs.values())
    return o.state == "seated" and scene.gripper_width_m >= OPEN_GRIPPER_M and nothing_held


def observed_progress(sub: SubtaskRow, scene: SceneGraph) -> Progress | None:
    """The subtask's progress updated with what the scene shows (a seated part whose result was lost),
    or None if the scene shows nothing new."""
    held, _ = sec.subtask_ids(sub)
    o = next((x for x in scene.objects if x.id == held), None)
    if sub.kind == "insert" and o is not None and o.state == "seated" and not sub.progress.seated:
        return replace(sub.progress, seated=True)
    return None


def target_point(sub: SubtaskRow, scene: SceneGraph, pick_height_m: float, insert_height_m: float) -> np.ndarray | None:
    """Where the tool is when the coarse phase has brought it to the subtask's object: ``pick_height_m``
    over a part's top (``approach`` stands off from the top, so a tall part's centre is no measure: a
    10 cm plug's centre is 5 cm below where the tool stops), ``insert_height_m`` over a target's entry,
    and higher by as much as a held part reaches below the tool beyond :data:`HELD_REACH_M` (the tool
    carrying a 12 cm peg stops that much higher over the entry, and the insert stayed coarse)."""
    objs = {o.id: o for o in scene.objects}
    held, target = sec.subtask_ids(sub)
    if sub.kind == "pick":
        o = objs.get(held)
        if o is None:
            return None
        if not geometry.is_refined(o):
            over_mean: np.ndarray = np.asarray(o.mean, dtype=np.float64) + np.array([0.0, 0.0, pick_height_m])
            return over_mean
        box = geometry.extent(o)
        return np.array([box.center_base[0], box.center_base[1], box.top_z + pick_height_m])
    t = objs.get(target) if target is not None else None
    if t is None:
        return None
    h = objs.get(held)
    ee_z = float(np.asarray(scene.T_base_ee)[2, 3])
    below = (ee_z - geometry.extent(h).bottom_z
             if h is not None and h.state == "grasped" and geometry.is_refined(h) else 0.0)
    over_entry: np.ndarray = sec.entry_point(t) + np.array([0.0, 0.0, insert_height_m + max(0.0, below - HELD_REACH_M)])
    return over_entry
