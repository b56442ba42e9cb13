"""The paper's metrics over episodes (Section "Evaluation Matrix").

* **SLPC** = correct semantic-location pairs / ground-truth pairs, summed over the scene
  graphs the planner used (those a goal was planned on), each against where the task
  objects were when that view was taken: same canonical category, centre within 1 cm
  (:func:`progvlm.sim.scoring.count_slpc`; perception's survey scores the same way).
* **TPSR** = successful task plans / planning attempts: a plan is successful when the VLM's
  answer parsed, validated and the edge accepted it (the cloud counts ``plan_attempts``
  and the valid ones; an edge refusal counts against it).
* **MSR** = successful subtask executions / execution attempts (action results).
* **TSR** = successful tasks / task attempts, by the simulator's ground-truth check.

**Cycle time** (``cycle``): robot time per episode (the robot's clock: sim time, deterministic in
lockstep) as median / p90 / max, the median over episodes of each primitive's robot seconds
(:mod:`progvlm.edge.control.cycle_time`; ``other`` is robot time outside goals: the final settle), and
per subtask the model calls (re-asks included), prompts and prompt tokens, as median / max over every
subtask of every episode.

``wall_share`` is each stage's wall seconds summed over episodes over the summed episode wall
time (stages and their owners: :func:`progvlm.sim.episode._stage_times`); ``other`` is the rest, and
``overlap`` how far stages that run at once sum past the wall time (:func:`rest_and_overlap`).
The cloud's counters come from its report file, or else from its ``stats/cloud`` message.
"""

from __future__ import annotations

import statistics
from typing import Any


def _ratio(num: float, den: float) -> float:
    return num / den if den else 0.0


def _cloud(e: dict[str, Any]) -> dict[str, Any]:
    c = e.get("cloud") or {}
    return c if c.get("counters") else e.get("cloud_stats") or {}


def rest_and_overlap(shares: dict[str, float]) -> dict[str, float]:
    """``other``, the wall time no stage accounts for, and ``overlap``, how far stages of different processes
    (which can run at once) sum past the wall time: one of the two is 0, neither is negative."""
    rest = 1.0 - sum(shares.values())
    return {"other": max(rest, 0.0), "overlap": max(-rest, 0.0)}


def wall_shares(episodes: list[dict[str, Any]]) -> dict[str, float]:
    wall = sum(e.get("wall_time_s", 0.0) for e in episodes)
    if wall <= 0:
        return {}
    stages = ("rendering", "perception", "planning", "transport", "control_physics", "startup")
    out = {k: sum(e.get("stage_wall_s", {}).get(k, 0.0) for e in episodes) / wall for k in stages}
    out.update(rest_and_overlap(out))
    out["physics"] = sum(e.get("stage_wall_s", {}).get("physics", 0.0) for e in episodes) / wall
    return out


def _dist(xs: list[float]) -> dict[str, float]:
    if not xs:
        return {}
    s = sorted(xs)
    return {"median": statistics.median(s), "max": s[-1], "p90": s[min(len(s) - 1, int(0.9 * len(s)))]}


def cycle(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """Where robot time and model calls go, over ``episodes`` (see the module docstring)."""
    robot = [e.get("robot_time") or {} for e in episodes]
    prims = list(dict.fromkeys(k for r in robot for k in (r.get("by_primitive") or {})))
    by_prim = {k: statistics.median([float((r.get("by_primitive") or {}).get(k, 0.0)) for r in robot])
               for k in prims} if robot else {}
    other = [float(e.get("sim_time_s", 0.0)) - float(r.get("total", 0.0)) for e, r in zip(episodes, robot, strict=True)
             if r]
    if other:
        by_prim["other"] = statistics.median(other)
    rows = [row for e in episodes for row in ((_cloud_report(e).get("by_subtask")) or {}).values()]
    per_sub = {k: _dist([float(r.get(k, 0)) for r in rows]) for k in ("calls", "plans", "prompt_tokens")} if rows else {}
    return {"robot_time_s": _dist([float(e.get("sim_time_s", 0.0)) for e in episodes]),
            "robot_time_by_primitive_s": {k: round(v, 3) for k, v in by_prim.items()},
            "per_subtask": per_sub, "subtasks": len(rows)}


def _cloud_report(e: dict[str, Any]) -> dict[str, Any]:
    c = e.get("cloud")
    return c if isinstance(c, dict) else {}


def summarize(episodes: list[dict[str, Any]], **extra: Any) -> dict[str, Any]:
    n = len(episodes)
    counters = [_cloud(e).get("counters", {}) for e in episodes]
    plans = sum(c.get("plan_attempts", 0) for c in counters)
    valid = sum(c.get("plan_valid", 0) - c.get("goals_refused", 0) for c in counters)
    ok = sum(c.get("motions_ok", 0) for c in counters)
    bad = sum(c.get("motions_failed", 0) for c in counters)
    pairs = sum(e.get("pairs", 0) for e in episodes)
    correct = sum(e.get("correct", 0) for e in episodes)
    lateral = [x for e in episodes for x in e.get("lateral_err_mm", [])]
    yaw = [x for e in episodes for x in e.get("yaw_err_deg", [])]
    tokens = [_cloud(e).get("tokens", []) for e in episodes]
    wall = [e.get("wall_time_s", 0.0) for e in episodes]
    sim = [e.get("sim_time_s", 0.0) for e in episodes]

    dist = _dist
    return {
        **extra,
        "episodes": n,
        "TSR": _ratio(sum(bool(e.get("success")) for e in episodes), n),
        "MSR": _ratio(ok, ok + bad),
        "TPSR": _ratio(valid, plans),
        "SLPC": _ratio(correct, pairs),
        "lateral_err_mm": dist(lateral),
        "yaw_err_deg": dist(yaw),
        "vlm_calls": plans,
        "prompt_tokens": sum(int(n) for t in tokens for _mode, n in t),
        "prompt_tokens_by_mode": {m: sum(int(n) for t in tokens for mode, n in t if mode == m) for m in ("coarse", "fine")},
        "wall_time_s": dist(wall),
        "sim_time_s": dist(sim),
        "wall_share": wall_shares(episodes),
        "cycle": cycle(episodes),
        "successes": [bool(e.get("success")) for e in episodes],
        "seeds": [e.get("seed") for e in episodes],
    }
