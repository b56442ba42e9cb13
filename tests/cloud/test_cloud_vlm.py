"""VLM registry, the offline policy's contract (reads only the prompt, tolerates missing keys), faults, replay."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from progvlm.cloud.answer_schema import SceneCheck
from progvlm.cloud.parsing import parse_response
from progvlm.cloud.vlm.base import VLMResponse
from progvlm.cloud.vlm.faults import FAULTS, FaultyVLM
from progvlm.cloud.vlm.offline import OfflineVLM, yaw_sweep
from progvlm.cloud.vlm.registry import VLMS, make_vlm
from progvlm.cloud.vlm.replay import ReplayVLM
from progvlm.common.errors import UnknownBackendError, VLMError


def fine_insert_prompt(last: dict | None = None, msh: list | None = None, seated: bool = False) -> list[dict]:
    payload = {
        "mode": "fine",
        "TTP_motion": {"subtask": {"id": "g1.insert", "kind": "insert", "object_id": 0, "target_id": 1}},
        "S_local": {"target": {"id": 1, "category": "receptacle"}},
        "D_t": {"last": last} if last else {},
        "SS_motion": {"current": {"id": "g1.insert", "seated": seated}},
        "MSH_similar": msh or [],
    }
    return [{"role": "system", "content": "sys"}, {"role": "user", "content": json.dumps(payload)}]


def insert_args(resp: VLMResponse) -> dict:
    calls = json.loads(resp.text)["calls"]
    return next(c["args"] for c in calls if c["name"] == "insert")


def test_registry_names_and_errors() -> None:
    assert {"offline", "litellm", "replay"} <= set(VLMS.names())
    assert isinstance(make_vlm(), OfflineVLM)
    assert isinstance(make_vlm("offline", fault_rate=0.5), FaultyVLM)
    with pytest.raises(UnknownBackendError, match="Available: litellm, local, offline, replay"):
        make_vlm("gpt5")
    with pytest.raises(VLMError, match="does not exist"):
        make_vlm("replay:/nonexistent.jsonl")


def test_offline_path_imports_no_edge_sim_or_litellm() -> None:
    code = ("import sys, progvlm.cloud.node, progvlm.cloud.vlm.offline;"
            "bad = [m for m in sys.modules if m.startswith(('progvlm.edge', 'progvlm.sim', 'litellm', 'mujoco'))];"
            "print(bad)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "[]"


def test_offline_is_deterministic_and_reads_only_the_prompt() -> None:
    a, b = OfflineVLM(), OfflineVLM()
    assert a.complete(fine_insert_prompt()) == b.complete(fine_insert_prompt())
    assert "scene JSON" in a.complete([{"role": "user", "content": "hello"}]).text  # nothing to read: prose


def test_offline_adds_the_measured_search_offset_and_tolerates_prefixed_keys() -> None:
    first = insert_args(OfflineVLM().complete(fine_insert_prompt()))
    last = {"status": "failed", "calls": [{"name": "align", "args": {}}, {"name": "insert", "args": first}],
            "measured": {"1.search_offset_x_m": 0.002, "1.search_offset_y_m": -0.001, "1.jams": 0}, "error": ""}
    second = insert_args(OfflineVLM().complete(fine_insert_prompt(last)))
    assert second["offset_x"] == pytest.approx(0.002) and second["offset_y"] == pytest.approx(-0.001)


def test_offline_widens_the_search_without_an_entry_and_corrects_yaw_on_jam() -> None:
    first = insert_args(OfflineVLM().complete(fine_insert_prompt()))
    no_entry = {"status": "failed", "calls": [{"name": "insert", "args": first}], "measured": {"entry_found": False},
                "error": "no_entry: none"}
    assert insert_args(OfflineVLM().complete(fine_insert_prompt(no_entry)))["search_radius"] > first["search_radius"]
    jam = {"status": "failed", "calls": [{"name": "insert", "args": first}],
           "measured": {"jammed": True, "yaw_error_deg": -4.0}, "error": "jammed: at 2 mm"}
    fixed = insert_args(OfflineVLM().complete(fine_insert_prompt(jam)))
    assert fixed["yaw_offset_deg"] == pytest.approx(4.0) and fixed["max_force"] > first["max_force"]


@pytest.mark.parametrize("measured", [{}, {"weird": "value"}, {"search_offset_x_m": "nan?"}, {"seated": "yes"}])
def test_offline_tolerates_missing_or_odd_measured(measured: dict) -> None:
    last = {"status": "failed", "calls": [{"name": "insert", "args": {"depth": 0.01}}], "measured": measured}
    resp = OfflineVLM().complete(fine_insert_prompt(last))
    plan = parse_response(resp, "fine", SceneCheck(frozenset({0, 1}), {"target_id": 1}))
    assert [c.name for c in plan.calls] == ["align", "insert", "release", "retreat"]


def test_offline_starts_from_a_similar_success_and_releases_once_seated() -> None:
    msh = [{"subtask": "g0.insert", "status": "succeeded",
            "calls": [{"name": "insert", "args": {"offset_x": 0.003, "offset_y": -0.002, "yaw_offset_deg": 2.0}}]}]
    args = insert_args(OfflineVLM().complete(fine_insert_prompt(msh=msh)))
    assert (args["offset_x"], args["offset_y"], args["yaw_offset_deg"]) == (0.003, -0.002, 2.0)
    calls = json.loads(OfflineVLM().complete(fine_insert_prompt(seated=True)).text)["calls"]
    assert [c["name"] for c in calls] == ["release", "retreat"]


@pytest.mark.parametrize("kind", FAULTS)
def test_every_fault_kind_is_caught_by_validation(kind: str) -> None:
    vlm = FaultyVLM(OfflineVLM(), rate=1.0, seed=1, kinds=(kind,))
    resp = vlm.complete(fine_insert_prompt())
    assert vlm.injected == [kind]
    with pytest.raises(Exception) as info:
        parse_response(resp, "fine", SceneCheck(frozenset({0, 1}), {"target_id": 1}))
    assert type(info.value).__name__ == "ParseError"


def test_fault_rate_is_seeded() -> None:
    runs = []
    for _ in range(2):
        vlm = FaultyVLM(OfflineVLM(), rate=0.4, seed=3)
        for _ in range(50):
            vlm.complete(fine_insert_prompt())
        runs.append(list(vlm.injected))
    assert runs[0] == runs[1] and 10 <= len(runs[0]) <= 30


def test_replay_miss_names_the_prompt(tmp_path: Path) -> None:
    f = tmp_path / "r.jsonl"
    f.write_text("")
    with pytest.raises(VLMError, match="no recorded answer for prompt"):
        ReplayVLM(f).complete(fine_insert_prompt())
    assert ReplayVLM(f, fallback=OfflineVLM()).complete(fine_insert_prompt()).text


def test_offline_sweeps_key_yaw_when_resting_on_the_rim() -> None:
    args = insert_args(OfflineVLM().complete(fine_insert_prompt()))
    seen = []
    for _ in range(4):
        last = {"status": "failed", "calls": [{"name": "insert", "args": args}], "error": "no_entry: none",
                "measured": {"1.entry_found": False, "1.contact_below_entry_m": -0.0045}}  # the real edge's keys
        args = insert_args(OfflineVLM().complete(fine_insert_prompt(last)))
        seen.append(args["yaw_offset_deg"])
    assert seen == [12.0, -12.0, 24.0, -24.0]
    assert args["search_radius"] <= 0.004


def _labelled_insert_prompt(last: dict | None, held_label: str, target_label: str) -> list[dict]:
    msgs = fine_insert_prompt(last)
    payload = json.loads(msgs[1]["content"])
    payload["S_local"] = {"held": {"id": 0, "category": "plug", "label": held_label},
                          "target": {"id": 1, "category": "receptacle", "label": target_label}}
    msgs[1]["content"] = json.dumps(payload)
    return msgs


@pytest.mark.parametrize(("held", "target", "twist"), [
    ("green square peg", "square hole in the cyan stand", 45.0),
    ("red hex plug", "hexagonal hole in the yellow block", 30.0),
    ("blue d-shaped peg", "bore in the brown block", 180.0),
])
def test_offline_twists_a_named_polygon_through_half_its_symmetry_after_a_try_without_entry(
        held: str, target: str, twist: float) -> None:
    """A square peg is the same a quarter turn on, so it is at most 45 deg off: a try that found no entry
    and no lateral hint, even one whose contact height (a 2 mm slip makes a part on the rim read -2 mm)
    does not say it rests on the rim, is followed by a twist through that on the rim, then a wider
    spiral, then a twist again; the turn a twist entered at is kept."""
    first = insert_args(OfflineVLM().complete(_labelled_insert_prompt(None, held, target)))
    assert first["search"] == "spiral" and first["twist_deg"] == 0.0
    no_entry = {"1.entry_found": False, "1.contact_below_entry_m": -0.002}

    def after(args: dict, measured: dict, error: str = "no_entry: none") -> dict:
        last = {"status": "failed", "calls": [{"name": "insert", "args": args}], "error": error, "measured": measured}
        return insert_args(OfflineVLM().complete(_labelled_insert_prompt(last, held, target)))

    second = after(first, no_entry)
    assert (second["search"], second["twist_deg"], second["yaw_offset_deg"]) == ("twist", twist, 0.0)
    assert second["search_radius"] == first["search_radius"]
    third = after(second, no_entry)
    assert third["search"] == "spiral" and third["search_radius"] > first["search_radius"]
    assert after(third, no_entry)["search"] == "twist"
    jammed = after(second, {"1.entry_found": True, "1.twist_yaw_deg": -25.0, "1.jams": 1}, "jammed: at 3 mm")
    assert jammed["yaw_offset_deg"] == -25.0 and jammed["search"] == "spiral"
    # a twist that seated one part is not the next part's first search: its shape is its own
    msgs = _labelled_insert_prompt(None, "black cylindrical peg", "round hole")
    payload = json.loads(msgs[1]["content"])
    payload["MSH_similar"] = [{"subtask": "g0.insert", "status": "succeeded",
                               "calls": [{"name": "insert", "args": dict(second, offset_x=0.001)}]}]
    msgs[1]["content"] = json.dumps(payload)
    carried = insert_args(OfflineVLM().complete(msgs))
    assert (carried["search"], carried["twist_deg"], carried["offset_x"]) == ("spiral", 0.0, 0.001)


def test_offline_never_turns_a_round_peg_and_widens_its_spiral_instead() -> None:
    args = insert_args(OfflineVLM().complete(_labelled_insert_prompt(None, "black cylindrical peg", "round hole")))
    last = {"status": "failed", "calls": [{"name": "insert", "args": args}], "error": "no_entry: none",
            "measured": {"1.entry_found": False, "1.contact_below_entry_m": -0.0045}}
    nxt = insert_args(OfflineVLM().complete(_labelled_insert_prompt(last, "black cylindrical peg", "round hole")))
    assert nxt["yaw_offset_deg"] == 0.0 and nxt["search_radius"] > args["search_radius"]


def test_a_long_part_is_not_swept_through_its_symmetry_its_axis_is_aligned_by_the_edge() -> None:
    msgs = _labelled_insert_prompt(None, "navy rectangular bar", "rectangular slot")
    payload = json.loads(msgs[1]["content"])
    payload["S_local"]["held"]["sigma_xy_m"] = [0.03, 0.005]
    last = {"status": "failed", "calls": [{"name": "insert", "args": insert_args(OfflineVLM().complete(msgs))}],
            "error": "no_entry: none", "measured": {"1.entry_found": False, "1.contact_below_entry_m": -0.002}}
    payload["D_t"] = {"last": last}
    msgs[1]["content"] = json.dumps(payload)
    assert insert_args(OfflineVLM().complete(msgs))["yaw_offset_deg"] == 0.0


def test_the_yaw_sweep_spans_half_the_symmetry_turn() -> None:
    assert yaw_sweep(60.0) == (0.0, 12.0, -12.0, 24.0, -24.0, 30.0, -30.0)
    assert yaw_sweep(360.0) == (0.0, 72.0, -72.0, 144.0, -144.0, 180.0)
    assert yaw_sweep(0.0) == (0.0,)


def test_offline_moves_on_when_a_pose_is_unreachable() -> None:
    first = insert_args(OfflineVLM().complete(fine_insert_prompt()))
    tried = dict(first, yaw_offset_deg=12.0)
    last = {"status": "failed", "calls": [{"name": "align", "args": {}}, {"name": "insert", "args": tried}],
            "measured": {}, "error": "trajectory: cannot keep the line within the joint velocity limits"}
    nxt = insert_args(OfflineVLM().complete(fine_insert_prompt(last)))
    assert nxt["yaw_offset_deg"] == -12.0 and nxt["search_radius"] == first["search_radius"]
    last["error"] = "TrajectoryError: the same, as an exception name"
    assert insert_args(OfflineVLM().complete(fine_insert_prompt(last)))["yaw_offset_deg"] == -12.0


def test_two_jams_at_one_depth_inside_the_entry_set_the_insertion_depth_to_that_floor() -> None:
    """A bore's depth is not in the scene: when two inserts in a row went in and stopped at the same
    depth, the second pushed harder, that depth is the floor, and the next insert goes to it."""
    sub = {"id": "g1.insert", "kind": "insert", "object_id": 0, "target_id": 2}

    def attempt(force: float, achieved: float) -> dict[str, Any]:
        calls = [{"name": "align", "args": {"target_id": 2, "standoff": 0.01}},
                 {"name": "insert", "args": {"target_id": 2, "depth": 0.012, "max_force": force}}]
        return {"subtask": "g1.insert", "mode": "fine", "status": "failed", "calls": calls,
                "measured": {"1.entry_found": True, "1.jams": 4, "1.achieved_depth_m": achieved},
                "error": f"jammed: jammed at {achieved * 1e3:.1f} mm of 12.0 mm after 3 back-offs"}

    def depth_after(*history: dict[str, Any]) -> float:
        last = history[-1]
        p = {"S_local": {"target": {"id": 2, "category": "receptacle", "components": []}},
             "MSH_similar": list(history), "D_t": {"last": last}}
        insert = next(c for c in OfflineVLM()._fine_insert(p, sub) if c["name"] == "insert")  # noqa: SLF001
        return float(insert["args"]["depth"])

    assert depth_after(attempt(15.0, 0.0085)) == 0.012  # one jam: could be a snag, push harder
    assert abs(depth_after(attempt(15.0, 0.0085), attempt(20.0, 0.0088)) - 0.0088) < 1e-4
    assert depth_after(attempt(15.0, 0.004), attempt(20.0, 0.0088)) == 0.012  # moved on: not a floor
