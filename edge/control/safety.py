"""Every goal is checked here before anything moves; a refusal is a typed reason, never a motion.

Checks, in order (the first that fails names the refusal's ``code``):

1. ``duplicate_goal``: the ``goal_id`` was seen before (a goal never runs twice);
2. ``unknown_function``: not in the catalogue, or not offered in the goal's mode;
3. ``non_finite``: NaN or infinity in any argument;
4. ``workspace`` / ``speed`` / ``force`` / ``bad_argument``: an argument outside its catalogue
   bounds, classified by unit (m: workspace, N: force, speed: speed);
5. ``force``: a force above the configured caps (insert ``max_force``, grasp ``force``);
6. ``no_scene`` / ``stale_scene``: the scene the goal was planned on is unknown, or older
   than ``max_scene_age_s`` on the robot's clock;
7. ``unknown_object``: an object id that is not in the latest scene graph;
8. ``workspace`` / ``unreachable`` / ``joint_limits``: every key pose the goal's calls will
   visit (resolved exactly as the executor will) must be finite, inside the workspace box,
   and have an IK solution inside the joint limits.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from typing import Any

import numpy as np
from progvlm.common.actions import CATALOG, ValidatedCall, validate_call
from progvlm.common.errors import ActionError, SafetyRefusal, UnknownFunctionError, UnreachableError
from progvlm.common.limits import Limits
from progvlm.common.messages import ActionCall, ActionGoal, SceneGraph
from progvlm.edge.control.calls import resolve
from progvlm.edge.control.config import ControlConfig
from progvlm.edge.control.kinematics import FloatArray, Fr3Kinematics
from progvlm.edge.control.targets import Held, Predicted, find_object

_OBJECT_ARGS = ("object_id", "target_id")


def limits_of(config: ControlConfig) -> Limits:
    """The limits this edge enforces, as the cloud is shown them (sent in every scene graph)."""
    box, caps = config.workspace, config.caps
    return Limits.of_box(box.lo, box.hi, max_insert_force_n=caps.max_insert_force_n,
                         max_grasp_force_n=caps.max_grasp_force_n, max_speed_mps=caps.max_speed_mps)


class SceneStore:
    """The latest scene graph plus the stamps of recent ones, so a goal's ``scene_seq`` can be aged."""

    def __init__(self, keep: int = 256) -> None:
        self._lock = threading.Lock()
        self._stamps: OrderedDict[int, int] = OrderedDict()
        self._keep = keep
        self.latest: SceneGraph | None = None

    def update(self, scene: SceneGraph) -> None:
        with self._lock:
            if self.latest is None or scene.seq >= self.latest.seq or scene.seq <= 1:
                self.latest = scene
            self._stamps[scene.seq] = scene.stamp_ns
            while len(self._stamps) > self._keep:
                self._stamps.popitem(last=False)

    def stamp_of(self, seq: int) -> int | None:
        with self._lock:
            return self._stamps.get(seq)


def _classify(fn: str, name: str, value: Any) -> str:
    spec = CATALOG[fn].arg(name)
    if spec.unit == "N":
        return "force"
    if name == "speed":
        return "speed"
    if spec.unit == "m":
        return "workspace"
    return "bad_argument"


def check_call(call: ActionCall | dict[str, Any], mode: str | None) -> ValidatedCall:
    """Steps 2-4 for one call."""
    name = call.name if isinstance(call, ActionCall) else call.get("name")
    args = call.args if isinstance(call, ActionCall) else call.get("args", {})
    if not isinstance(name, str) or name not in CATALOG:
        raise SafetyRefusal("unknown_function", f"unknown function {name!r}. Available: {', '.join(CATALOG)}")
    if isinstance(args, dict):
        for k, v in args.items():
            vals = v if isinstance(v, list) else [v]
            if any(isinstance(x, float) and not math.isfinite(x) for x in vals):
                raise SafetyRefusal("non_finite", f"{name}({k}={v!r}): arguments must be finite")
    try:
        return validate_call({"name": name, "args": args}, mode)
    except UnknownFunctionError as exc:
        raise SafetyRefusal("unknown_function", str(exc)) from exc
    except ActionError as exc:
        code = "bad_argument"
        if isinstance(args, dict):
            spec = CATALOG[name]
            for a in spec.args:
                v = args.get(a.name)
                if isinstance(v, int | float) and not isinstance(v, bool) and (
                    (a.lo is not None and v < a.lo) or (a.hi is not None and v > a.hi)
                ):
                    code = _classify(name, a.name, v)
                    break
        raise SafetyRefusal(code, str(exc)) from exc


class Safety:
    """Checks goals against the config, the scene store and the kinematics. Thread-safe."""

    def __init__(self, config: ControlConfig, kin: Fr3Kinematics | None = None,
                 scenes: SceneStore | None = None) -> None:
        self.config = config
        self.limits = limits_of(config)
        """What step 5 enforces and what the cloud is shown: one source for both."""
        self.kin = kin or Fr3Kinematics(config.tcp_offset_m)
        self.scenes = scenes or SceneStore()
        self._seen: OrderedDict[str, None] = OrderedDict()
        self._lock = threading.Lock()

    def remember(self, goal_id: str) -> None:
        """Record ``goal_id``; raise ``duplicate_goal`` if it was seen before."""
        with self._lock:
            if goal_id in self._seen:
                raise SafetyRefusal("duplicate_goal", f"goal {goal_id!r} was already received; it is never run twice")
            self._seen[goal_id] = None
            while len(self._seen) > self.config.seen_goal_ids:
                self._seen.popitem(last=False)

    def check_goal(self, goal: ActionGoal, now_ns: int, q: FloatArray, T_base_tcp: FloatArray,
                   held: Held | None, *, remember: bool = True) -> list[ValidatedCall]:
        """All checks for ``goal`` from the robot's current state; return the validated calls or raise.
        ``remember=False`` when the caller has already recorded the goal id with :meth:`remember`."""
        if remember:
            self.remember(goal.goal_id)
        calls = [check_call(c, goal.mode) for c in goal.calls]
        self._check_caps(calls)
        needs_scene = any(a in c.args for c in calls for a in _OBJECT_ARGS)
        scene = self._check_scene(goal, now_ns, needs_scene)
        for c in calls:
            for a in _OBJECT_ARGS:
                if a in c.args:
                    assert scene is not None
                    find_object(scene, c.integer(a))  # raises unknown_object
        self.check_reach(calls, scene, q, T_base_tcp, held)
        return calls

    def _check_caps(self, calls: list[ValidatedCall]) -> None:
        caps = self.limits
        for c in calls:
            if c.name == "insert" and c.number("max_force") > caps.max_insert_force_n:
                raise SafetyRefusal("force", f"insert max_force {c.args['max_force']} N exceeds the cap "
                                             f"{caps.max_insert_force_n} N")
            if c.name == "grasp" and c.number("force") > caps.max_grasp_force_n:
                raise SafetyRefusal("force", f"grasp force {c.args['force']} N exceeds the cap {caps.max_grasp_force_n} N")

    def _check_scene(self, goal: ActionGoal, now_ns: int, needed: bool) -> SceneGraph | None:
        latest = self.scenes.latest
        if latest is None:
            if needed:
                raise SafetyRefusal("no_scene", "the goal names objects but no scene graph has arrived")
            return None
        stamp = self.scenes.stamp_of(goal.scene_seq)
        if stamp is None:
            raise SafetyRefusal("stale_scene", f"scene {goal.scene_seq} is unknown here (latest is {latest.seq})")
        age_s = (now_ns - stamp) * 1e-9
        if age_s > self.config.max_scene_age_s:
            raise SafetyRefusal("stale_scene", f"the goal was planned on scene {goal.scene_seq}, whose camera frame is "
                                               f"{age_s:.2f} s old (limit {self.config.max_scene_age_s} s; the latest "
                                               f"scene is {latest.seq}, {(now_ns - latest.stamp_ns) * 1e-9:.2f} s old)")
        return latest

    def check_reach(self, calls: list[ValidatedCall], scene: SceneGraph | None, q: FloatArray,
                    T_base_tcp: FloatArray, held: Held | None) -> None:
        """Step 8: resolve each call from the predicted state; every pose finite, in the box, reachable."""
        kin, box = self.kin, self.config.workspace
        if not kin.within_limits(q, margin=-1e-3):
            raise SafetyRefusal("joint_limits", f"the arm is outside its joint limits at q={np.round(q, 4).tolist()}")
        pred = Predicted(T_base_tcp, held)
        q_prev = np.asarray(q, dtype=float)
        for c in calls:
            plan = resolve(c, scene, pred, self.config.support_z_m)
            for T in plan.poses:
                p = T[:3, 3]
                if not np.all(np.isfinite(T)):
                    raise SafetyRefusal("non_finite", f"{c.name} resolves to a non-finite pose")
                if not box.contains(p):
                    raise SafetyRefusal("workspace", f"{c.name} goes to {np.round(p, 4).tolist()} m, outside the "
                                                     f"workspace box {list(box.lo)}..{list(box.hi)}")
                try:
                    q_prev = kin.solve_ik(T, q_prev).q
                except UnreachableError as exc:
                    raise SafetyRefusal("unreachable", f"{c.name}: {exc}") from exc
            if c.name == "insert":
                r = c.number("search_radius")
                for dx, dy in ((r, 0.0), (-r, 0.0), (0.0, r), (0.0, -r)):
                    if not box.contains(plan.poses[-1][:3, 3] + np.array([dx, dy, 0.0])):
                        raise SafetyRefusal("workspace", "insert's search pattern leaves the workspace box")
            assert plan.after is not None
            pred = plan.after
