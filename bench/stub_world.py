"""A stand-in for a robot's world, for the cloud's tests and the fleet bench: the edge boundary, not the
thing measured.

:class:`StubWorld` starts from a recorded scene graph (``bench/scenes/<name>.json``, made by
``tests/cloud/fixtures/make_cloud_fixtures.py``) and applies the catalogue calls of each goal with simple
kinematics and a hidden truth from the scene file (an insertion bias the edge's perception does not see, a
key yaw bias, objects that slip on the first grasp). It reports ``measured`` feedback the way the edge's
controller does. :class:`~progvlm.bench.stub_edge.ZenohStubEdge` serves it over Zenoh on the real keys.

    world = StubWorld(load_scene("docking_scene"))
"""

from __future__ import annotations

import json
import math
import threading
from pathlib import Path
from typing import Any

import numpy as np
from progvlm.common.actions import validate_call
from progvlm.common.messages import ActionGoal, ActionResult, Relation, SceneGraph

SCENES = Path(__file__).parent / "scenes"
"""The recorded scene graphs with their hidden truth: ``docking_scene``, ``truss_scene``."""


def load_scene(name: str) -> dict[str, Any]:
    """The scene file ``name`` (without ``.json``): ``{"scene": <SceneGraph>, "world": <hidden truth>}``."""
    data: dict[str, Any] = json.loads((SCENES / f"{name}.json").read_text())
    return data


def _relations(objs: list[Any]) -> list[Relation]:
    out = []
    for a in range(len(objs)):
        for b in range(a + 1, len(objs)):
            oa, ob = objs[a], objs[b]
            lam = float(np.linalg.eigvalsh(oa.cov + ob.cov).max())
            d = float(np.linalg.norm(oa.mean - ob.mean) / math.sqrt(lam))
            t = "containing" if d <= 2 else "contact" if d <= 3 else "nearby" if d <= 6 else "separate"
            out.append(Relation(i=oa.id, j=ob.id, type=t, d_ij=d))
    return out


class StubWorld:
    def __init__(self, fixture: dict[str, Any], stamp0_ns: int = 1_700_000_000_000_000_000) -> None:
        self.scene0 = SceneGraph.model_validate(fixture["scene"])
        self.hidden = fixture["world"]
        self.objects = {o.id: o for o in self.scene0.objects}
        self.ee = np.asarray(self.scene0.T_base_ee)[:3, 3].copy()
        self.gripper = 0.08
        self.held: int | None = None
        self.seq = 0
        self.clock = stamp0_ns
        self.grasp_tries: dict[int, int] = {}
        self.log: list[dict[str, Any]] = []
        """One entry per executed goal: goal_id, subtask_id, calls, status, events."""
        self.events: list[tuple[str, int]] = []
        """('grasped', id), ('seated', id), ('released_seated', id) in order."""
        self.lock = threading.RLock()
        self.hide: set[int] = set()
        """Objects perception has lost (occluded): left out of scenes until an ``observe`` or a ``move_to``."""

    def tick(self) -> int:
        self.clock += 10_000_000
        return self.clock

    # --- scene ------------------------------------------------------------------------------
    def scene(self) -> SceneGraph:
        with self.lock:
            self.seq += 1
            T = np.array(self.scene0.T_base_ee, dtype=float)
            T[:3, 3] = self.ee
            objs = [o for o in self.objects.values() if o.id not in self.hide]
            return self.scene0.model_copy(update={
                "seq": self.seq, "stamp_ns": self.tick(), "T_base_ee": T, "gripper_width_m": self.gripper,
                "objects": objs, "relations": _relations(objs), "focus": self.ee.copy()})

    def _move_held(self) -> None:
        if self.held is not None:
            o = self.objects[self.held]
            self.objects[self.held] = o.model_copy(update={"mean": self.ee - np.array([0, 0, self.hidden["hold_length_m"]])})

    def _top(self, oid: int) -> np.ndarray:
        o = self.objects[oid]
        for c in o.components:
            if c.kind in ("bore", "slot"):
                return np.asarray(c.center, dtype=float)
        top: np.ndarray = o.mean + np.array([0.0, 0.0, 2.0 * math.sqrt(o.cov[2, 2])])
        return top

    # --- goals ------------------------------------------------------------------------------
    def execute(self, goal: ActionGoal) -> ActionResult:
        with self.lock:
            measured: dict[str, Any] = {}
            events: list[str] = []
            status, code, err, done = "succeeded", "", "", 0
            for call in goal.calls:
                vc = validate_call(call, goal.mode)
                ok, c, e = self._apply(vc.name, vc.args, measured, events)
                if not ok:
                    status, code, err = "failed", c, e
                    break
                done += 1
            self.log.append({"goal_id": goal.goal_id, "subtask_id": goal.subtask_id, "calls": [c.name for c in goal.calls],
                             "status": status, "events": events})
            return ActionResult(goal_id=goal.goal_id, status=status, calls_completed=done, measured=measured,
                                error_code=code, error=err, stamp_ns=self.tick())

    def _apply(self, name: str, a: dict[str, Any], m: dict[str, Any], events: list[str]) -> tuple[bool, str, str]:
        h = self.hidden
        if name == "move_to":
            self.ee = np.array([a["x"], a["y"], a["z"]])
            self.hide.clear()
        elif name == "move_linear":
            self.ee = self.ee + np.array([a["dx"], a["dy"], a["dz"]])
        elif name == "retreat":
            self.ee = self.ee + np.array([0, 0, a["dz"]])
        elif name == "approach":
            extra = h["hold_length_m"] if self.held is not None else 0.0
            self.ee = self._top(a["object_id"]) + np.array([0, 0, a["standoff"] + extra])
        elif name == "observe":
            self.hide.clear()
        elif name == "release":
            self.gripper = a["width"]
            if self.held is not None:
                o = self.objects[self.held]
                if o.state == "seated":
                    self.events.append(("released_seated", o.id))
                    events.append("released_seated")
                else:
                    self.objects[o.id] = o.model_copy(update={"state": "free"})
                self.held = None
        elif name == "grasp":
            oid = a["object_id"]
            o = self.objects[oid]
            if self.held is not None:
                return False, "holding", "already holding an object"
            if np.linalg.norm(self._top(oid) - self.ee) > 0.12:
                return False, "not_near", "object is not below the gripper"
            n = self.grasp_tries.get(oid, 0)
            self.grasp_tries[oid] = n + 1
            true_w = float(h["true_width_m"].get(str(oid), 0.02))
            m["grasp_width_m"] = true_w
            if oid in h["slip_first_grasp"] and n == 0:
                m.update({"grasped": False, "slip_mm": 4.5})
                self.gripper = 0.0
                return False, "slip", "object slipped out of the fingers"
            m.update({"grasped": True, "slip_mm": 0.2})
            self.held = oid
            self.gripper = true_w
            self.objects[oid] = o.model_copy(update={"state": "grasped"})
            self.ee = self.ee + np.array([0, 0, a["lift"]])
            self._move_held()
            self.events.append(("grasped", oid))
            events.append("grasped")
        elif name == "align":
            if self.held is None:
                return False, "not_holding", "nothing in the gripper"
            self.ee = self._top(a["target_id"]) + np.array([a["offset_x"], a["offset_y"], a["standoff"] + h["hold_length_m"]])
        elif name == "insert":
            if self.held is None:
                return False, "not_holding", "nothing in the gripper"
            bias = np.array(h["insert_bias_m"])
            res = bias - np.array([a["offset_x"], a["offset_y"]])
            yaw_err = a["yaw_offset_deg"] - h["yaw_bias_deg"]
            m.update({"contact_force_n": 6.0, "achieved_depth_m": 0.0, "seated": False})
            if abs(yaw_err) > 2.5:
                m.update({"jammed": True, "yaw_error_deg": round(yaw_err, 2), "contact_force_n": a["max_force"]})
                return False, "jam", "key jammed at the entry"
            if float(np.linalg.norm(res)) <= a["search_radius"] + 0.0005:
                o = self.objects[self.held]
                self.ee = self._top(a["target_id"]) + np.array([0, 0, h["hold_length_m"] - a["depth"]])
                p_part = self.ee - np.array([0, 0, h["hold_length_m"]])
                self.objects[o.id] = o.model_copy(update={"state": "seated", "mean": p_part})
                m.update({"seated": True, "achieved_depth_m": a["depth"], "search_offset_x_m": round(float(res[0]), 5),
                          "search_offset_y_m": round(float(res[1]), 5)})
                self.events.append(("seated", o.id))
                events.append("seated")
                return True, "", ""
            if float(np.linalg.norm(res)) <= a["search_radius"] + 0.004:
                m.update({"search_offset_x_m": round(float(res[0]), 5), "search_offset_y_m": round(float(res[1]), 5),
                          "entry_found": False})
            else:
                m["entry_found"] = False
            return False, "no_entry", "search ended without finding the entry"
        self._move_held()
        return True, "", ""
