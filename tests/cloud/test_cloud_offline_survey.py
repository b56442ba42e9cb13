"""Offline policy for long parts: look at the target up close before picking the part, once (carried
over it, a long part hides the opening)."""

from __future__ import annotations

from typing import Any

from progvlm.cloud.vlm.offline import SURVEY_MARGIN, SURVEY_STANDOFF_RANGE_M, WRIST_VIEW_RATIO, OfflineVLM
from progvlm.common.geometry import EXTENT_SIGMA

SUB = {"id": "g1.pick", "kind": "pick", "object_id": 0}
BAR = {"id": 0, "category": "truss_bar", "p_base": [0.45, 0.0, 0.018], "extent_m": [0.034, 0.01, 0.005], "yaw_deg": 10.0,
       "sigma_xy_m": [0.034, 0.01]}
SLOT = {"id": 3, "category": "slot", "p_base": [0.6, 0.17, 0.011], "extent_m": [0.036, 0.011, 0.006], "yaw_deg": 12.0,
        "sigma_xy_m": [0.036, 0.011]}


def _coarse(slot: dict[str, Any], history: list[dict[str, Any]] | None = None,
            part: dict[str, Any] = BAR) -> list[dict[str, Any]]:
    p = {"S_global": {"objects": [part, slot], "robot": {"p_base_ee": [0.3, 0.0, 0.49]}},
         "TTP_motion": {"subtask": SUB, "then": [{"id": "g1.insert", "kind": "insert", "target_id": 3}]},
         "MSH_similar": history or [], "SS_motion": {"current": {"failures": 0}}}
    return OfflineVLM()._coarse(p, SUB)  # noqa: SLF001


def test_an_unmeasured_slot_is_looked_at_before_its_bar_is_picked() -> None:
    calls = _coarse(SLOT)
    # the close look at the slot, then the pick's approach in the same answer (one model call, not two)
    assert [c["name"] for c in calls] == ["look_at", "observe", "move_to", "approach", "observe"]
    # from where the view is SURVEY_MARGIN times the slot's length (its faces at EXTENT_SIGMA sigma)
    standoff = SURVEY_MARGIN * 2 * EXTENT_SIGMA * 0.036 / WRIST_VIEW_RATIO[0]
    assert SURVEY_STANDOFF_RANGE_M[0] < standoff < SURVEY_STANDOFF_RANGE_M[1]
    assert calls[0]["args"]["target_id"] == 3 and abs(calls[0]["args"]["standoff"] - standoff) < 1e-3
    assert calls[3]["args"]["object_id"] == 0


def test_a_slot_seen_only_from_afar_gets_a_mid_zone_look_first() -> None:
    calls = _coarse({**SLOT, "extent_m": None, "yaw_deg": None, "sigma_xy_m": None})
    assert [c["name"] for c in calls] == ["move_to", "observe"]
    assert calls[0]["args"]["x"] == 0.6 and calls[0]["args"]["z"] > 0.3


def test_a_measured_slot_or_one_looked_at_already_goes_straight_to_the_pick() -> None:
    for calls in (_coarse({**SLOT, "components_seen": ["slot", "throat"]}),
                  _coarse(SLOT, [{"subtask": "g1.pick", "status": "succeeded",
                                  "calls": [{"name": "look_at", "args": {"target_id": 3}}]}])):
        assert [c["name"] for c in calls] == ["move_to", "approach", "observe"]
        assert calls[1]["args"]["object_id"] == 0


def test_the_2d_only_view_has_nothing_to_survey_for() -> None:
    flat = {"id": 3, "category": "slot", "pixel_uv": [320.0, 200.0], "depth_m": 0.4}
    assert _coarse(flat)[0]["name"] != "look_at"


def test_the_survey_follows_the_part_s_shape_not_its_category() -> None:
    """A long part of any category gets the look at its target; a compact one goes straight to the pick."""
    long_peg = {**BAR, "category": "unknown"}
    assert _coarse({**SLOT, "category": "receptacle"}, part=long_peg)[0]["name"] == "look_at"
    compact = {**BAR, "sigma_xy_m": [0.01, 0.009]}
    assert _coarse(SLOT, part=compact)[0]["name"] == "move_to"
