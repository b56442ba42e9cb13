"""Offline policy for keyed parts: look around a round part before grasping it (its outline gives no
heading, a key rib would); fine key sweep at a keyway."""

from __future__ import annotations

from typing import Any

from progvlm.cloud.vlm.offline import KEYED_SWEEP_DEG, LOOK_AROUND_YAW_DEG, LOOKS_PER_ANSWER, OfflineVLM

SUB = {"id": "g1.pick", "kind": "pick", "object_id": 0}


def _pick(held: dict[str, Any], last_calls: list[dict[str, Any]] | None) -> list[dict[str, Any]]:
    p: dict[str, Any] = {"S_local": {"held": held}, "D_t": {}}
    if last_calls is not None:
        p["D_t"] = {"last": {"status": "succeeded", "calls": last_calls, "measured": {}}}
    return OfflineVLM()._fine_pick(p, SUB)  # noqa: SLF001


def test_plug_is_looked_at_from_around_then_grasped() -> None:
    plug = {"id": 0, "category": "plug", "extent_m": [0.045, 0.016, 0.016], "sigma_xy_m": [0.016, 0.015],
            "components": []}
    calls = _pick(plug, [{"name": "approach", "args": {"object_id": 0, "standoff": 0.05, "yaw_deg": 0.0}}])
    seen = []
    for _ in range(len(LOOK_AROUND_YAW_DEG) // LOOKS_PER_ANSWER):  # several looks per answer: fewer model calls
        assert [c["name"] for c in calls] == ["look_at", "observe"] * LOOKS_PER_ANSWER
        seen += [c["args"]["yaw_deg"] for c in calls if c["name"] == "look_at"]
        calls = _pick(plug, calls)
    assert tuple(seen) == LOOK_AROUND_YAW_DEG
    assert [c["name"] for c in calls] == ["grasp"]


def test_the_coarse_pick_of_a_plug_not_measured_close_up_looks_around_it_in_the_same_answer() -> None:
    plug = {"id": 0, "category": "plug", "p_base": [0.5, 0.1, 0.03], "extent_m": [0.02, 0.01, 0.01], "yaw_deg": 0.0,
            "sigma_xy_m": [0.01, 0.01]}
    p: dict[str, Any] = {"S_global": {"objects": [plug], "robot": {"p_base_ee": [0.3, 0.0, 0.4]}}}
    names = [c["name"] for c in OfflineVLM()._coarse(p, SUB)]  # noqa: SLF001
    assert names == ["move_to", "approach", "observe", *["look_at", "observe"] * LOOKS_PER_ANSWER]
    seen = {**plug, "components_seen": ["rib"]}  # measured close up already: no looks by default
    p["S_global"]["objects"] = [seen]
    assert [c["name"] for c in OfflineVLM()._coarse(p, SUB)] == ["move_to", "approach", "observe"]  # noqa: SLF001


def test_plug_showing_its_rib_and_other_parts_are_grasped_at_once() -> None:
    keyed = {"id": 0, "category": "plug", "sigma_xy_m": [0.01, 0.01],
             "components": [{"kind": "rib", "key_dir": [1.0, 0.0, 0.0]}]}
    bar = {"id": 0, "category": "truss_bar", "sigma_xy_m": [0.03, 0.005], "components": []}
    assert [c["name"] for c in _pick(keyed, None)] == ["grasp"]
    assert [c["name"] for c in _pick(bar, None)] == ["grasp"]


def test_the_look_around_follows_the_footprint_not_the_category() -> None:
    """Any round part is looked round (a key rib is the only heading it could have), whatever it is called;
    not when its target was measured close up and has an opening with no keyway."""
    peg = {"id": 0, "category": "unknown", "sigma_xy_m": [0.006, 0.006], "components": []}
    approach = [{"name": "approach", "args": {"object_id": 0, "standoff": 0.05, "yaw_deg": 0.0}}]
    assert _pick(peg, approach)[0]["name"] == "look_at"
    keyless = {"id": 1, "category": "receptacle", "components_seen": ["bore"]}
    p: dict[str, Any] = {"S_local": {"held": peg}, "S_global": {"objects": [keyless]},
                         "TTP_motion": {"then": [{"kind": "insert", "target_id": 1}]},
                         "D_t": {"last": {"status": "succeeded", "calls": approach, "measured": {}}}}
    assert [c["name"] for c in OfflineVLM()._fine_pick(p, SUB)] == ["grasp"]  # noqa: SLF001


def test_key_sweep_is_fine_when_the_keyway_is_perceived() -> None:
    target = {"id": 1, "category": "receptacle", "components": [{"kind": "bore", "key_dir": [0.9, 0.4, 0.0]}]}
    last = {"status": "failed", "error": "no_entry: no entry within 2.0 mm (spiral search)",
            "calls": [{"name": "align", "args": {"target_id": 1, "yaw_offset_deg": 0.0}},
                      {"name": "insert", "args": {"target_id": 1, "yaw_offset_deg": 0.0, "search_radius": 0.002}}],
            "measured": {"1.entry_found": False, "1.contact_below_entry_m": -0.004}}
    p = {"S_local": {"target": target}, "D_t": {"last": last}}
    calls = OfflineVLM()._fine_insert(p, {"id": "g1.insert", "kind": "insert", "target_id": 1})  # noqa: SLF001
    assert calls[1]["args"]["yaw_offset_deg"] == KEYED_SWEEP_DEG[1]
    # the key turns, the spiral does not widen (its time grows with its radius squared) ...
    assert calls[1]["args"]["search_radius"] == 0.002
    # ... and the release and retreat ride on the same answer, run by the edge only if the insert succeeds
    assert [c["name"] for c in calls] == ["align", "insert", "release", "retreat"]


def test_key_sweep_goes_on_when_a_slipped_part_touches_just_above_the_entry() -> None:
    target = {"id": 1, "category": "receptacle", "components": [{"kind": "bore", "key_dir": [0.9, 0.4, 0.0]}]}
    last = {"status": "failed", "error": "no_entry: no entry within 2.0 mm (spiral search)",
            "calls": [{"name": "insert", "args": {"target_id": 1, "yaw_offset_deg": 1.5, "search_radius": 0.002}}],
            "measured": {"0.entry_found": False, "0.contact_below_entry_m": -0.0015}}
    p = {"S_local": {"target": target}, "D_t": {"last": last}}
    calls = OfflineVLM()._fine_insert(p, {"id": "g1.insert", "kind": "insert", "target_id": 1})  # noqa: SLF001
    assert calls[1]["args"]["yaw_offset_deg"] == KEYED_SWEEP_DEG[2]


def test_without_feedback_the_plug_is_grasped_at_once_instead_of_looked_at_forever() -> None:
    # The w/o-interaction ablation sends no D_t: the reasoner cannot tell which side its last look
    # saw, and repeating the first look would never end (it did: 320 look_at goals in one episode).
    plug = {"id": 0, "category": "plug", "extent_m": [0.016, 0.016, 0.045], "components": []}
    calls = OfflineVLM()._fine_pick({"S_local": {"held": plug}, "D_t": {}}, SUB)  # noqa: SLF001
    assert [c["name"] for c in calls] == ["grasp"]
