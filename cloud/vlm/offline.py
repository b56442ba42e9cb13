"""``offline``: the default VLM, a deterministic policy that reads only the prompt.

It parses the JSON sections of the last user message (the perceived scene,
task memory and feedback, exactly what a real VLM is shown) and answers in a
VLM's output format, so parsing, validation and execution are the same path.

Policy (the paper's interaction algorithm, Sec. III-E):

* coarse pick: ``move_to`` above the object at a safe height, ``approach`` it.
* coarse insert: ``move_to`` above the target's entry, ``approach`` it; slower after failed
  coarse moves; a target out of view is looked for from above where it was last seen.
* coarse pick of a part whose footprint is round (its outline gives no heading, so only a key rib
  could) and nothing of which is measured close up, for a target not measured to be keyless: the
  first two looks around it (``LOOKS_PER_ANSWER``) follow the approach in the same answer; a pick of
  a long part (it hides the opening it is carried over) for a target not yet measured starts with
  the close look at the target, from a height at which its envelope fits the wrist camera's view.
* fine pick: such a part whose key the scene does not show yet is looked at from around
  (``look_at`` at six wrist headings, two looks per answer); then
  ``grasp`` with a width from the envelope (or a past success in
  MSH_similar); after a failed or slipping grasp (``slip_mm``, ``grasped``,
  ``grasp_width_m`` in D_t) re-grasp: open, more force, measured width; after a
  collision retreat first and grasp turned a quarter turn (the fingers' footprint hit something).
* fine insert: ``align`` + ``insert`` to a depth from the scene's geometry (rim to floor when both are
  measured, else as deep as the target's envelope allows: the part stops on the floor, and the
  depth it stops at, the same after every back-off, is the depth of the next try), starting from
  the offsets/yaw of the
  newest similar success; after a failure add the measured search offset
  (``search_offset_x_m``/``_y_m``), widen the search when no entry was found,
  correct yaw from ``yaw_error_deg`` on a jam, raise the force limit a little; when the
  part rests on the rim (``contact_below_entry_m`` < -2 mm) with no lateral or yaw hint,
  sweep the yaw in steps across half the finest symmetry turn either way (``yaw_sweep``: 0, +-12,
  +-24, +-30 deg; 0, +-1.5 ... +-6 deg when the target's keyway is perceived, since the edge then
  aligns the key itself) and keep the spiral small. A cross-section the labels name (a square turns
  onto itself every 90 deg, a hex 60, a D or keyed part 360; ``SYMMETRY_DEG``), not round and not
  keyed in the scene, is twisted on the rim instead (``search: twist``, out to half that turn) after
  a try without entry or hint, a wider spiral and a twist in turn; the turn it entered at
  (``twist_yaw_deg``) is kept.
  With a perceived keyway a try without entry turns the key and keeps the spiral's radius (it widens
  once the yaw sweep has come round). ``release`` and ``retreat`` follow ``insert`` in the same answer
  (the edge runs them only if the insert succeeded); once D_t reports ``seated`` without a release: those.

Missing ``measured`` keys are tolerated everywhere. ``style`` chooses the form:
``json`` (default), ``tools`` (tool calls) or ``text`` (function-call text).
"""

from __future__ import annotations

import json
import math
import re
from typing import Any

from progvlm.cloud.decompose import RuleDecomposer
from progvlm.cloud.prompts import payload_of
from progvlm.cloud.sections import flat_measured
from progvlm.cloud.vlm.base import VLM, Messages, ToolCall, VLMResponse
from progvlm.common.errors import DecompositionError
from progvlm.common.geometry import EXTENT_SIGMA, OPENINGS
from progvlm.common.vocabulary import SHAPE_WORDS

SAFE_CLEARANCE_M = 0.15


def _num(d: dict[str, Any], key: str, default: float | None = None) -> float | None:
    v = d.get(key)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        return default
    return float(v)


def _clamp(v: float, lo: float, hi: float) -> float:
    return max(lo, min(hi, v))


LOOK_OFFSETS_M = ((0.0, 0.0), (-0.08, 0.0), (0.0, 0.08), (0.0, -0.08))
"""Where to look from, relative to a lost object's last position, on successive looks."""
INFEASIBLE = frozenset({"trajectory", "trajectoryerror", "ik", "ikerror", "unreachable", "unreachableerror",
                        "joint_limits", "workspace"})
"""Error codes meaning the commanded pose cannot be reached (not a contact outcome)."""
ROUND_ELONGATION = 1.5
"""Below this major/minor sigma ratio a footprint is round: its outline gives no heading, so a key rib
is the only thing that could (and it must be seen before the grasp fixes the part's heading in the hand)."""
LONG_ELONGATION = 2.5
"""Above this major/minor sigma ratio a part is long: carried over its target, it hides the opening."""
LOOK_AROUND_YAW_DEG = (0.0, 60.0, 120.0, 180.0, -120.0, -60.0)
"""Wrist headings (``look_at`` on a round part: from base +x, not folded by a half turn) to look at a
keyed part from before grasping it: the wrist camera sits off the tool axis, so six headings walk it
round six sides. (Looks through ``approach`` were folded onto the nearer grasp yaw, which kept the
camera on one half: seed 17's rib was never seen and its plug went in 180 deg off.)"""
LOOK_STANDOFF_M = 0.08
"""Height above a keyed part's top while looking around it (the pick stays in fine mode)."""
WRIST_VIEW_RATIO = (1.1, 1.47)
"""Width of the wrist camera's view per metre of distance, across its short and its long image side
(2 tan(fov / 2) of its 58 x 77 deg field of view): a sensor property."""
SURVEY_MARGIN = 2.3
"""The view's width over the target's length at the survey height: room for the camera's offset from
the tool axis and the near zone's border cut (a viewing margin; at 2.0 the truss's second slot, seen
from 19.5 cm, had its long axis read a quarter turn off, dev seed 0)."""
PICK_VIEW_MAX_M = 0.07
"""Highest pick approach over a part's top: the fine grasp follows only with the tool within the
planner's tau_m (6 cm) of the grasp point, a centimetre or so below the top (a motion margin)."""
SURVEY_STANDOFF_RANGE_M = (0.12, 0.3)
"""Survey heights the near zone covers (closer, the rim is inside the camera's minimum range; higher,
the target leaves the near zone): a sensor range."""
PICK_STANDOFF_M = 0.05
"""Pick approach height over a part's top (the fine grasp descends from there): a motion margin."""
INSERT_APPROACH_M = 0.06
"""Height of the held tip over the entry the coarse insert ends at: a motion margin."""
SYMMETRY_DEG: dict[str, float] = {"round": 0.0, "square": 90.0, "rectangular": 180.0, "hexagonal": 60.0,
                                  "d-shaped": 360.0, "keyed": 360.0, "multi-pin": 360.0}
"""The turn that maps a cross-section of each shape class (common/vocabulary.SHAPE_WORDS) onto itself
(0: any turn, a circle). A part a turn off by more than its clearance allows rests on the rim; the turn
it can be off by is at most half of this."""
UNKNOWN_SYMMETRY_DEG = min(v for v in SYMMETRY_DEG.values() if v > 0.0)
"""A cross-section no word names is searched as the most symmetric polygon: the finest sweep."""
YAW_STEPS_PER_PERIOD = 5
"""Yaw steps across one symmetry period when the part rests on the rim: a search resolution."""


QUARTER_TURN_DEG = 90.0
HALF_TURN_DEG = 180.0
MAX_DEPTH_M = 0.15
"""The catalogue's deepest insertion (``insert.depth``)."""
FLOOR_MARGIN_M = 0.002
"""An unmeasured floor is at least this far above the target's envelope bottom (a bore has a floor
or the fixture a plate; the bound is only pushed to, never counted as reached)."""


RELEASE_CALLS: tuple[dict[str, Any], ...] = ({"name": "release", "args": {"width": 0.08}},
                                              {"name": "retreat", "args": {"dz": 0.1, "speed": 0.4}})
"""Letting go of a seated part and moving clear of it."""
LOOKS_PER_ANSWER = 2
"""Look-around headings asked for in one answer: most keyed parts show their key within two looks, and
each answer is a model call (seconds with a real VLM), so the looks are not asked for one at a time."""


def _error_code(last: dict[str, Any]) -> str:
    """The stable code in front of a recorded error ("no_entry: ...", "trajectory: ..."), lower case."""
    return str(last.get("error", "")).split(":", 1)[0].strip().lower()


KEYED_SWEEP_DEG = (0.0, 1.5, -1.5, 3.0, -3.0, 4.5, -4.5, 6.0, -6.0)
"""The sweep when the target's keyway is perceived: the edge turns the held key (seen before the
grasp, see ``LOOK_AROUND_YAW_DEG``) onto it, so only the perception error (a few degrees) is left."""


def _symmetry_deg(*objs: dict[str, Any]) -> float | None:
    """The cross-section's symmetry turn from the first shape word in the objects' labels (the
    instruction's words the edge named them by), or None when no label names a shape."""
    for o in objs:
        for word in re.findall(r"[a-z0-9-]+", str(o.get("label") or "").lower()):
            shape = SHAPE_WORDS.get(word)
            if shape in SYMMETRY_DEG:
                return SYMMETRY_DEG[shape]
    return None


def yaw_sweep(period_deg: float) -> tuple[float, ...]:
    """Yaw corrections tried in turn for a part resting on the rim: out to half the symmetry turn either
    way in ``YAW_STEPS_PER_PERIOD`` steps per turn (60 deg: 0, +-12, +-24, +-30); none for a circle."""
    if period_deg <= 0.0:
        return (0.0,)
    step, half = period_deg / YAW_STEPS_PER_PERIOD, period_deg / 2.0
    out = [0.0]
    k = 1
    while k * step < half - 1e-6:
        out += [round(k * step, 2), -round(k * step, 2)]
        k += 1
    out += [half] if half >= HALF_TURN_DEG else [half, -half]
    return tuple(out)


def _next_in_sweep(current: float, sweep: tuple[float, ...]) -> float:
    k = min(range(len(sweep)), key=lambda i: abs(sweep[i] - current))
    return sweep[(k + 1) % len(sweep)]


def _keyed(obj: dict[str, Any]) -> bool:
    return any(isinstance(c, dict) and c.get("key_dir") is not None for c in obj.get("components") or [])


def _sigma_xy(obj: dict[str, Any]) -> list[float] | None:
    """The envelope's horizontal sigmas (major, minor), or None when the scene gives none."""
    sig = obj.get("sigma_xy_m")
    if isinstance(sig, list) and len(sig) >= 2 and all(isinstance(v, int | float) for v in sig[:2]):
        return sorted((float(v) for v in sig[:2]), reverse=True)
    return None


def _elongation(obj: dict[str, Any]) -> float | None:
    sig = _sigma_xy(obj)
    return None if sig is None else sig[0] / max(sig[1], 1e-6)


def _length_m(obj: dict[str, Any]) -> float:
    """The part's longest horizontal size from its envelope (a solid's faces at EXTENT_SIGMA sigma)."""
    sig = _sigma_xy(obj)
    return 2.0 * EXTENT_SIGMA * sig[0] if sig is not None else 0.0


def _target_of_pick(p: dict[str, Any], objs: dict[Any, dict[str, Any]]) -> dict[str, Any] | None:
    """The object the picked part is to be inserted into next (the plan's following insert), if known."""
    then = (p.get("TTP_motion") or {}).get("then") or []
    nxt = next((t for t in then if isinstance(t, dict) and t.get("kind") == "insert"), None)
    return objs.get(nxt.get("target_id")) if nxt else None


def _needs_key_look(part: dict[str, Any], target: dict[str, Any] | None) -> bool:
    """Whether to look round ``part`` for a key before grasping it: its footprint is round (its outline
    gives no heading, so only a key rib would), and its target is not measured to be keyless (an
    opening measured close up with no keyway)."""
    el = _elongation(part)
    if el is None or el >= ROUND_ELONGATION:
        return False
    if target is not None:
        kinds = set(target.get("components_seen") or [c.get("kind") for c in target.get("components") or []
                                                      if isinstance(c, dict)])
        if kinds & set(OPENINGS) and "keyway" not in kinds:
            return False
    return True


def _insert_depth(p: dict[str, Any], target: dict[str, Any]) -> tuple[float, bool]:
    """The depth to insert to, and whether it was measured. Measured: rim to floor, an opening's
    component at the rim and the floor's (``throat``) below it. Otherwise a bound: from the entry
    down to just above the target envelope's bottom (no opening goes through its own fixture), which
    the part is pushed towards until it stops on the floor (the edge reports that depth)."""
    comps = [c for c in target.get("components") or [] if isinstance(c, dict) and isinstance(c.get("center"), list)]
    rim = next((c for kind in OPENINGS[:2] for c in comps if c.get("kind") == kind), None)
    floor = next((c for c in comps if c.get("kind") == "throat"), None)
    if rim is not None and floor is not None:
        d = float(rim["center"][2]) - float(floor["center"][2])
        if d > 0.0:
            return d, True
    local = p.get("S_local") or {}
    ee = ((local.get("robot") or {}).get("p_base_ee")) or None
    rel = local.get("entry_minus_ee_m")
    sz = _num(target, "sigma_z_m")
    if isinstance(ee, list) and isinstance(rel, list) and "p_base" in target and sz is not None:
        entry_z = float(ee[2]) + float(rel[2])
        bottom_z = float(target["p_base"][2]) - EXTENT_SIGMA * sz
        return _clamp(entry_z - bottom_z - FLOOR_MARGIN_M, 0.001, MAX_DEPTH_M), False
    return MAX_DEPTH_M, False  # nothing to bound it by: push until the part stops


FLOOR_AGREEMENT_M = 0.001
"""Two jams inside the entry this close in depth, the second pushed harder, are the opening's floor."""


def _floor_depth(p: dict[str, Any], sub: dict[str, Any], measured: dict[str, Any]) -> float | None:
    """The opening's floor measured by feedback (the scene did not measure it): the depth the last insert
    stopped at after every back-off (``floor_depth_m``, the edge's), else the depth at which this
    subtask's last two inserts both jammed after entering, or None when they disagree."""
    floor = _num(measured, "floor_depth_m")
    if floor is not None and floor > 0.0 and measured.get("entry_found") is True:
        return floor
    own = [m for m in p.get("MSH_similar") or [] if m.get("subtask") == sub.get("id")
           and _args_of(m.get("calls") or [], "insert") is not None]
    depths = []
    for m in own[-2:]:
        meas = flat_measured(m.get("measured") or {})
        d = _num(meas, "achieved_depth_m")
        if _error_code(m) != "jammed" or meas.get("entry_found") is not True or d is None or d <= 0.0:
            return None
        depths.append(d)
    if len(depths) < 2 or abs(depths[0] - depths[1]) > FLOOR_AGREEMENT_M:
        return None
    return max(depths)


def _args_of(calls: list[dict[str, Any]], name: str) -> dict[str, Any] | None:
    for c in reversed(calls):
        if isinstance(c, dict) and c.get("name") == name and isinstance(c.get("args"), dict):
            args: dict[str, Any] = c["args"]
            return args
    return None


def _looks(object_id: Any, headings: tuple[float, ...]) -> list[dict[str, Any]]:
    """Look at a part from each wrist heading in turn, holding still at each so perception folds the view."""
    out: list[dict[str, Any]] = []
    for yaw in headings:
        out += [{"name": "look_at", "args": {"target_id": object_id, "standoff": LOOK_STANDOFF_M, "yaw_deg": yaw,
                                             "speed": 0.3}},
                {"name": "observe", "args": {"hold_s": 0.2}}]
    return out


class OfflineVLM(VLM):
    name = "offline"
    accepts_images = False

    def __init__(self, style: str = "json") -> None:
        if style not in ("json", "tools", "text"):
            raise ValueError(f"style must be json, tools or text, got {style!r}")
        self.style = style
        self.calls = 0

    def complete(self, messages: Messages, tools: list[dict[str, Any]] | None = None,
                 answer_schema: dict[str, Any] | None = None) -> VLMResponse:
        self.calls += 1
        p = payload_of(messages)
        if p is None:
            return VLMResponse(text="I need the scene JSON to plan.", model="offline")
        if p.get("request") == "decompose":
            return VLMResponse(text=self._decompose(p), model="offline")
        mode = p.get("mode")
        sub = (p.get("TTP_motion") or {}).get("subtask") or {}
        kind = sub.get("kind")
        if mode == "coarse":
            calls = self._coarse(p, sub)
        elif mode == "fine" and kind == "pick":
            calls = self._fine_pick(p, sub)
        elif mode == "fine":
            calls = self._fine_insert(p, sub)
        else:
            return VLMResponse(text=f"Unknown mode {mode!r}.", model="offline")
        return self._render(calls, self._relations(p, sub), self._features(sub) if mode == "coarse" else {}, tools)

    # --- output --------------------------------------------------------------------------
    def _render(self, calls: list[dict[str, Any]], relations: list[dict[str, Any]], features: dict[str, Any],
                tools: Any) -> VLMResponse:
        if self.style == "tools" and tools:
            return VLMResponse(tool_calls=tuple(ToolCall(c["name"], json.dumps(c["args"])) for c in calls),
                               model="offline")
        if self.style == "text":
            lines = [f"{c['name']}({', '.join(f'{k}={v!r}' for k, v in c['args'].items())})" for c in calls]
            return VLMResponse(text="\n".join(lines), model="offline")
        body: dict[str, Any] = {"calls": calls, "relations": relations}
        if features:
            body["features"] = features
        return VLMResponse(text=json.dumps(body), model="offline")

    @staticmethod
    def _features(sub: dict[str, Any]) -> dict[str, Any]:
        """F: what the subtask makes of its objects (the role each plays, whether to grasp it)."""
        out: dict[str, Any] = {}
        if isinstance(sub.get("object_id"), int):
            out[str(sub["object_id"])] = {"role": "held", "graspable": True}
        if isinstance(sub.get("target_id"), int):
            out[str(sub["target_id"])] = {"role": "target", "graspable": False, "accepts": sub.get("object_id")}
        return out

    # --- perception: SR(i, j) ---------------------------------------------------------------
    def _relations(self, p: dict[str, Any], sub: dict[str, Any]) -> list[dict[str, Any]]:
        """Guess the relation of the subtask's objects from positions and extents in S_global or S_local."""
        local = p.get("S_local") or {}
        seen = [*(p.get("S_global") or {}).get("objects", []), local.get("held"), local.get("target")]
        objs = {o.get("id"): o for o in seen if isinstance(o, dict)}
        ids = [sub.get("object_id"), sub.get("target_id")]
        a, b = objs.get(ids[0]), objs.get(ids[1])
        if not a or not b or not a.get("extent_m") or not b.get("extent_m") or "p_base" not in a:
            return []
        gap = math.dist(a["p_base"], b["p_base"])
        spread = math.hypot(max(a["extent_m"]), max(b["extent_m"])) or 1e-6
        d = gap / spread
        rel = "containing" if d <= 2 else "contact" if d <= 3 else "nearby" if d <= 6 else "separate"
        return [{"i": ids[0], "j": ids[1], "type": rel, "constraints": {"task": "insert_into"}}]

    # --- coarse -------------------------------------------------------------------------------
    @staticmethod
    def _survey(p: dict[str, Any], sub: dict[str, Any], objs: dict[Any, dict[str, Any]]) -> list[dict[str, Any]]:
        """Before picking a long part for a target the edge has not measured yet, look at that target up
        close: carried over it, the part hides the opening, which must be measured while the gripper is
        still empty."""
        if sub.get("kind") != "pick":
            return []
        target = _target_of_pick(p, objs)
        part = objs.get(sub.get("object_id")) or {}
        if (not target or target.get("components_seen") or "pixel_uv" in target  # the 2D-only view: no near zone
                or (_elongation(part) or 0.0) < LONG_ELONGATION):
            return []
        for m in p.get("MSH_similar") or []:  # this subtask's own motions are in the history
            done = _args_of(m.get("calls") or [], "look_at") if m.get("subtask") == sub.get("id") else None
            if done is not None and done.get("target_id") == target.get("id"):
                return []  # looked once and measured nothing: go on with the pick
        if _sigma_xy(target) is None and "p_base" in target:
            # Seen only from afar (no envelope, so no long axis to turn the camera across): get a
            # mid-zone view from above it first.
            x, y, z = target["p_base"]
            return [{"name": "move_to", "args": {"x": round(_clamp(x, -0.9, 0.9), 4), "y": round(_clamp(y, -0.9, 0.9), 4),
                                                 "z": round(_clamp(z + 0.3, -0.1, 1.2), 4), "speed": 0.6}},
                    {"name": "observe", "args": {"hold_s": 0.3}}]
        # Its long axis across the image's long side, from where the view is SURVEY_MARGIN times its length.
        lo, hi = SURVEY_STANDOFF_RANGE_M
        standoff = _clamp(SURVEY_MARGIN * _length_m(target) / WRIST_VIEW_RATIO[0], lo, hi)
        return [{"name": "look_at", "args": {"target_id": target["id"], "standoff": round(standoff, 3),
                                             "yaw_deg": 90.0, "speed": 0.5}},
                {"name": "observe", "args": {"hold_s": 0.5}}]

    def _coarse(self, p: dict[str, Any], sub: dict[str, Any]) -> list[dict[str, Any]]:
        sg = p.get("S_global") or {}
        objs = {o.get("id"): o for o in sg.get("objects", []) if isinstance(o, dict)}
        survey = self._survey(p, sub, objs)
        if survey and survey[0]["name"] != "look_at":
            return survey  # the target seen only from afar: a mid-zone view first, the close look is asked for next
        goal_id = sub.get("target_id") if sub.get("kind") == "insert" else sub.get("object_id")
        o = objs.get(goal_id) or {}
        robot = sg.get("robot") or {}
        ee = robot.get("p_base_ee") or [0.3, 0.0, 0.4]
        failures = int(((p.get("SS_motion") or {}).get("current") or {}).get("failures", 0) or 0)
        speed = round(max(0.15, 0.6 / (1 + failures)), 2)  # slower after failed coarse moves
        calls: list[dict[str, Any]] = list(survey)  # the close look at the target, then on to the pick in one answer
        if not o:  # not in view: look again from above where it was last seen, or from higher up
            last = next((u for u in sg.get("unseen", []) if isinstance(u, dict) and u.get("id") == goal_id), None)
            if last and last.get("last_p_base"):
                x, y, z = last["last_p_base"]
                n = int(last.get("looks", 0) or 0)  # look from another side each time (the held part occludes)
                dx, dy = LOOK_OFFSETS_M[n % len(LOOK_OFFSETS_M)]
                x, y = x + dx, y + dy
                calls.append({"name": "move_to", "args": {"x": round(_clamp(x, -0.9, 0.9), 4),
                                                          "y": round(_clamp(y, -0.9, 0.9), 4),
                                                          "z": round(_clamp(max(z + 0.25, float(ee[2])), -0.1, 1.2), 4),
                                                          "speed": speed}})
            else:
                calls.append({"name": "retreat", "args": {"dz": 0.1, "speed": speed}})
            return [*calls, {"name": "observe", "args": {"hold_s": 0.5}}]
        if "p_base" in o:
            x, y, z = o["p_base"]
            zs = _clamp(max(z + SAFE_CLEARANCE_M, float(ee[2])), -0.1, 1.2)
            yaw = o.get("yaw_deg") or 0.0
            calls.append({"name": "move_to", "args": {"x": round(_clamp(x, -0.9, 0.9), 4),
                                                      "y": round(_clamp(y, -0.9, 0.9), 4), "z": round(zs, 4),
                                                      "yaw_deg": round(_clamp(yaw, -180, 180), 1), "speed": speed}})
        standoff = INSERT_APPROACH_M if sub.get("kind") == "insert" else PICK_STANDOFF_M
        if sub.get("kind") == "pick":
            # From close, a long part is cut by the image border and the fingers: approach from where its
            # length fits the view whichever way it lies across the image (no higher than the fine grasp
            # can follow from).
            standoff = _clamp(_length_m(o) / WRIST_VIEW_RATIO[0], PICK_STANDOFF_M, PICK_VIEW_MAX_M)
        calls.append({"name": "approach", "args": {"object_id": goal_id, "standoff": round(standoff, 3),
                                                   "speed": min(0.4, speed)}})
        if sub.get("kind") == "pick":  # let the near-zone envelope settle on still frames before the grasp
            calls.append({"name": "observe", "args": {"hold_s": 0.3}})
            if not o.get("components_seen") and _needs_key_look(o, _target_of_pick(p, objs)):
                # Nothing of the part measured close up: where a key would face is unknown, so the first looks
                # around it belong to this answer (the fine answer grasps once the scene shows the key).
                calls += _looks(goal_id, LOOK_AROUND_YAW_DEG[:LOOKS_PER_ANSWER])
        return calls

    # --- fine pick -----------------------------------------------------------------------------
    def _fine_pick(self, p: dict[str, Any], sub: dict[str, Any]) -> list[dict[str, Any]]:
        held = (p.get("S_local") or {}).get("held") or {}
        sig = _sigma_xy(held)
        # Across the narrow side: a solid's faces are EXTENT_SIGMA sigma from its centre (common/geometry);
        # with no envelope the width is unknown (0: open fully, no width check).
        width = _clamp(2.0 * EXTENT_SIGMA * sig[1], 0.005, 0.075) if sig is not None else 0.0
        force, yaw = 20.0, 0.0
        for m in p.get("MSH_similar") or []:
            g = _args_of(m.get("calls") or [], "grasp")
            if g and m.get("status") == "succeeded" and m.get("subtask") != sub.get("id"):
                force = float(g.get("force", force))  # the force carries over; the width is this part's own
        last = (p.get("D_t") or {}).get("last") or {}
        measured = flat_measured(last.get("measured") or {})
        prev = _args_of(last.get("calls") or [], "grasp")
        calls: list[dict[str, Any]] = []
        keyed = _keyed(held)
        sg = p.get("S_global") or {}
        objs = {o.get("id"): o for o in sg.get("objects", []) if isinstance(o, dict)}
        # Without feedback (the w/o-interaction ablation sends no D_t at all) there is no telling
        # which side the last look saw, so the part is grasped at once: a single shot.
        if prev is None and not keyed and _needs_key_look(held, _target_of_pick(p, objs)) and p.get("D_t"):
            # A round part's key rib would face one way and no single view shows every side: turn the wrist
            # (its camera sits off the TCP axis) over the part, one look per step, until the
            # scene shows the rib or every side was seen; then grasp.
            looked = _args_of(last.get("calls") or [], "observe") is not None
            seen = _num(_args_of(last.get("calls") or [], "look_at") or {}, "yaw_deg") if looked else None
            k = LOOK_AROUND_YAW_DEG.index(seen) + 1 if seen in LOOK_AROUND_YAW_DEG else 0
            if k < len(LOOK_AROUND_YAW_DEG):
                return _looks(sub.get("object_id"), LOOK_AROUND_YAW_DEG[k:k + LOOKS_PER_ANSWER])
        if prev is not None:  # re-grasp: the last grasp failed or slipped
            calls.append({"name": "release", "args": {"width": 0.08}})
            yaw = _clamp(float(prev.get("yaw_deg", 0.0)) - (_num(measured, "grasp_yaw_error_deg", 0.0) or 0.0), -180, 180)
            force = float(prev.get("force", force))
            if _error_code(last) in {"collision", "over_force", "contact"}:
                # The fingers hit something on the way down: get clear first. A round or square footprint
                # is grasped turned a quarter turn (the fingers' footprint moves off what they hit); a
                # long one only across its narrow side, so there fully open (width 0: no width check).
                calls.append({"name": "retreat", "args": {"dz": 0.05, "speed": 0.3}})
                if (_elongation(held) or 0.0) < ROUND_ELONGATION and width > 0.0:
                    yaw = _clamp(yaw + QUARTER_TURN_DEG if yaw <= 0.0 else yaw - QUARTER_TURN_DEG, -180, 180)
                else:
                    width = 0.0
            else:
                force = _clamp(force + 10.0, 5.0, 70.0)
                seen = _num(measured, "grasp_width_m")  # fingers closed on nothing (~0) or wide open say nothing
                width = seen if seen is not None and 0.003 < seen < 0.078 else _num(prev, "width", width) or width
            width = _clamp(width, 0.0, 0.08)
        calls.append({"name": "grasp", "args": {"object_id": sub.get("object_id"), "width": round(width, 4),
                                                "force": round(force, 1), "yaw_deg": round(yaw, 1), "lift": 0.06}})
        return calls

    # --- fine insert -----------------------------------------------------------------------------
    def _fine_insert(self, p: dict[str, Any], sub: dict[str, Any]) -> list[dict[str, Any]]:
        tid = sub.get("target_id")
        last = (p.get("D_t") or {}).get("last") or {}
        measured = flat_measured(last.get("measured") or {})
        seated = measured.get("seated") is True or ((p.get("SS_motion") or {}).get("current") or {}).get("seated")
        if seated:
            return list(RELEASE_CALLS)
        target = (p.get("S_local") or {}).get("target") or {}
        held = (p.get("S_local") or {}).get("held") or {}
        # With the keyway perceived, the edge turns the held key onto it (the key's heading in the
        # hand was fixed when the part was grasped), so only a fine sweep is left to do. A cross-section the
        # labels name as other than round (a square or hex peg, a D or keyed one whose keyway nobody saw:
        # the edge has no heading for it) may be off by up to half its symmetry turn: after a try without
        # entry or hint the next one twists it through that turn on the rim, then a wider spiral, in turn.
        # An unnamed one is swept in steps (``yaw_sweep``) only when it is seen resting on the rim.
        # (a long part's axis the edge turns onto the opening's itself: only its end faces are left)
        period = _symmetry_deg(held, target) if (_elongation(held) or 0.0) < ROUND_ELONGATION else None
        keyed = _keyed(target)
        sweep = KEYED_SWEEP_DEG if keyed else yaw_sweep(UNKNOWN_SYMMETRY_DEG)
        twist_deg = min(period / 2.0, HALF_TURN_DEG) if not keyed and period is not None and period > 0.0 else 0.0
        depth, measured_depth = _insert_depth(p, target)
        st: dict[str, Any] = {"depth": depth, "max_force": 15.0, "search": "spiral", "search_radius": 0.002,
                              "twist_deg": 0.0, "offset_x": 0.0, "offset_y": 0.0, "yaw_offset_deg": 0.0}
        comps = {c.get("kind") for c in target.get("components") or [] if isinstance(c, dict)}
        if next((k for k in OPENINGS if k in comps), None) == "slot":  # the measured opening's kind
            # A slot's V-guides centre a bar across it; along it only the end walls' clearance is
            # left, so the search sweeps the slot's length (at most the catalogue's search radius).
            st["search"], st["search_radius"] = "slot", 0.006
        for m in p.get("MSH_similar") or []:  # start from the newest similar success
            a = _args_of(m.get("calls") or [], "insert")
            if a and m.get("status") == "succeeded" and m.get("subtask") != sub.get("id"):
                # the depth is this target's own, a twist this part's (its shape); a slot search carries over
                st.update({k: a[k] for k in st if k in a and k not in ("depth", "twist_deg")
                           and not (k == "search" and a[k] == "twist")})
        base_yaw = float(st["yaw_offset_deg"])
        prev = _args_of(last.get("calls") or [], "insert")
        if prev is not None:
            st.update({k: prev[k] for k in st if k in prev and (k != "depth" or not measured_depth)})
            dx, dy = _num(measured, "search_offset_x_m"), _num(measured, "search_offset_y_m")
            yaw_err = _num(measured, "yaw_error_deg")
            # resting on the rim above the entry, with no lateral or yaw hint: the key is likely off
            blocked = (_num(measured, "contact_below_entry_m", 0.0) or 0.0) < -0.002 and measured.get("entry_found") is not True
            infeasible = _error_code(last) in INFEASIBLE
            no_hint = (dx is None and yaw_err is None and measured.get("entry_found") is not True and not infeasible)
            twisted = _num(measured, "twist_yaw_deg")
            if twisted is not None:  # the twist found the turn it enters at: keep it
                st["yaw_offset_deg"] = float(st["yaw_offset_deg"]) + twisted
            if twist_deg > 0.0 and no_hint and prev.get("search") != "twist":
                st["search"], st["twist_deg"] = "twist", twist_deg
            elif twist_deg > 0.0 and (no_hint or twisted is not None):
                st["search"], st["twist_deg"] = "spiral", 0.0
            if infeasible:  # the arm could not reach that pose: try the next yaw, change nothing else
                st["yaw_offset_deg"] = base_yaw + _next_in_sweep(float(prev.get("yaw_offset_deg", base_yaw)) - base_yaw, sweep)
            elif dx is not None and dy is not None:
                st["offset_x"] = float(st["offset_x"]) + dx
                st["offset_y"] = float(st["offset_y"]) + dy
            elif st["search"] == "twist":
                pass  # a twist turns the part where it touched; the spiral's radius waits for the next try
            elif not (keyed and yaw_err is None and measured.get("entry_found") is not True
                      and _next_in_sweep(float(prev.get("yaw_offset_deg", base_yaw)) - base_yaw, sweep) != 0.0):
                cap = 0.004 if blocked else 0.006  # a wide spiral on the rim only runs out of time
                st["search_radius"] = min(cap, float(st["search_radius"]) * 1.5 + 0.0005)
            # (with the keyway perceived the next try turns the key instead, and the spiral widens only once
            # the sweep has come round: its time grows with the square of its radius, and a key off by a
            # degree or two finds no entry at any radius)
            if infeasible:
                pass
            elif yaw_err is not None:
                st["yaw_offset_deg"] = float(st["yaw_offset_deg"]) - yaw_err
            elif ((blocked and period is None) or keyed) and dx is None and measured.get("entry_found") is not True:
                # (a named cross-section is twisted instead, and a round one any turn fits)
                # (with a perceived keyway the sweep is small, so it goes on whatever the contact height:
                # a 2 mm slip makes a key resting on the rim look barely above the entry)
                st["yaw_offset_deg"] = base_yaw + _next_in_sweep(float(prev.get("yaw_offset_deg", base_yaw)) - base_yaw, sweep)
            jam = (measured.get("jammed") is True or _error_code(last) in {"jam", "jammed"}
                   or (_num(measured, "jams", 0.0) or 0.0) > 0)
            if jam:
                st["max_force"] = float(st["max_force"]) + 5.0
                floor = _floor_depth(p, sub, measured)
                if floor is not None and not measured_depth:  # it stops at one depth however hard it is pushed
                    st["depth"] = floor
        st["offset_x"] = round(_clamp(float(st["offset_x"]), -0.01, 0.01), 5)
        st["offset_y"] = round(_clamp(float(st["offset_y"]), -0.01, 0.01), 5)
        st["yaw_offset_deg"] = round(_clamp(float(st["yaw_offset_deg"]), -HALF_TURN_DEG, HALF_TURN_DEG), 2)
        st["search_radius"] = round(_clamp(float(st["search_radius"]), 0.0, 0.006), 5)
        if twist_deg == 0.0 and st["search"] == "twist":  # (a keyway seen since: the edge turns the key)
            st["search"] = "spiral"
        st["twist_deg"] = round(_clamp(float(st["twist_deg"]), 0.0, HALF_TURN_DEG), 1) if st["search"] == "twist" else 0.0
        st["max_force"] = round(_clamp(float(st["max_force"]), 1.0, 40.0), 1)
        st["depth"] = round(_clamp(float(st["depth"]), 0.001, MAX_DEPTH_M), 4)
        align = {"target_id": tid, "standoff": 0.01, "offset_x": st["offset_x"], "offset_y": st["offset_y"],
                 "yaw_offset_deg": st["yaw_offset_deg"]}
        # Release and retreat ride on the same goal: the edge runs them only if the insert succeeded (a goal
        # stops at its first failed call), which is when the part is seated; a re-ask would only repeat it.
        return [{"name": "align", "args": align}, {"name": "insert", "args": {"target_id": tid, **st}}, *RELEASE_CALLS]

    # --- decomposition -------------------------------------------------------------------------
    def _decompose(self, p: dict[str, Any]) -> str:
        from progvlm.common.messages import SceneGraph, SceneObject

        objs = []
        for o in p.get("objects", []):
            try:
                objs.append(SceneObject(id=o["id"], category=o["category"], label=str(o.get("label") or ""),
                                        mean=o["p_base"],
                                        cov=[[1e-4, 0, 0], [0, 1e-4, 0], [0, 0, 1e-4]], zone="mid",
                                        color_rgb=o.get("color_rgb")))
            except (KeyError, ValueError, TypeError):
                continue
        scene = SceneGraph(focus=[0, 0, 0], T_base_ee=[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
                           objects=objs)
        try:
            rows = RuleDecomposer().placements(str(p.get("instruction", "")), scene)
        except DecompositionError as exc:
            return f"I cannot decompose this: {exc}"
        return json.dumps({"placements": [{"held": r.held, "target": r.target} for r in rows]})
