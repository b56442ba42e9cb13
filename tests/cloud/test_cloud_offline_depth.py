"""Offline policy: an insertion's depth comes from the scene's geometry and from feedback, never from
the target's category (a family bore deeper than the paper receptacle's was 'seated' at its 12 mm)."""

from __future__ import annotations

from typing import Any

from progvlm.cloud.vlm.offline import FLOOR_MARGIN_M, OfflineVLM
from progvlm.common.geometry import EXTENT_SIGMA

SUB = {"id": "g1.insert", "kind": "insert", "target_id": 1}
EE = [0.5, 0.0, 0.2]


def _insert(target: dict[str, Any], last: dict[str, Any] | None = None, entry_z: float = 0.03) -> dict[str, Any]:
    p: dict[str, Any] = {"S_local": {"robot": {"p_base_ee": EE}, "target": target,
                                     "entry_minus_ee_m": [0.0, 0.0, entry_z - EE[2]]},
                         "D_t": {"last": last} if last else {}}
    calls = OfflineVLM()._fine_insert(p, SUB)  # noqa: SLF001
    assert [c["name"] for c in calls][:2] == ["align", "insert"]
    args: dict[str, Any] = calls[1]["args"]
    return args


def _block(category: str, **extra: Any) -> dict[str, Any]:
    return {"id": 1, "category": category, "p_base": [0.5, 0.0, 0.015], "sigma_z_m": 0.015 / EXTENT_SIGMA,
            "sigma_xy_m": [0.012, 0.012], "components": [], **extra}


def test_a_rim_and_floor_measured_give_the_depth_whatever_the_category() -> None:
    comps = [{"kind": "bore", "center": [0.5, 0.0, 0.03], "axis": [0, 0, 1]},
             {"kind": "throat", "center": [0.5, 0.0, 0.007], "axis": [1, 0, 0]}]
    for category in ("receptacle", "slot", "unknown"):
        assert abs(_insert(_block(category, components=comps))["depth"] - 0.023) < 1e-4


def test_an_unmeasured_floor_is_pushed_to_the_envelope_s_bottom_not_to_a_category_depth() -> None:
    # entry 3 cm up, envelope from 0 to 3 cm: the bore can be no deeper than 3 cm less the floor margin
    depths = {_insert(_block(c))["depth"] for c in ("receptacle", "slot", "unknown")}
    assert depths == {round(0.03 - FLOOR_MARGIN_M, 4)}
    deep = _insert(_block("receptacle", p_base=[0.5, 0.0, 0.04], sigma_z_m=0.04 / EXTENT_SIGMA), entry_z=0.08)
    assert deep["depth"] > 0.07  # a tall post a ring goes down: far past the paper receptacle's 12 mm


def test_the_floor_the_part_stopped_on_is_the_next_try_s_depth() -> None:
    first = _insert(_block("receptacle"))
    last = {"status": "failed", "error": "jammed: jammed at 17.0 mm of 28.0 mm after 3 back-offs",
            "calls": [{"name": "insert", "args": {"target_id": 1, **first}}],
            "measured": {"1.entry_found": True, "1.jams": 4, "1.achieved_depth_m": 0.0169,
                         "1.floor_depth_m": 0.0171}}
    assert _insert(_block("receptacle"), last)["depth"] == 0.0171
    # stops that disagreed (no floor_depth_m) say nothing about the floor: the bound stays
    del last["measured"]["1.floor_depth_m"]
    assert _insert(_block("receptacle"), last)["depth"] == first["depth"]


def test_a_measured_depth_is_not_replaced_by_a_jam() -> None:
    comps = [{"kind": "slot", "center": [0.5, 0.0, 0.03], "axis": [1, 0, 0]},
             {"kind": "throat", "center": [0.5, 0.0, 0.016], "axis": [1, 0, 0]}]
    last = {"status": "failed", "error": "jammed: jammed at 5.0 mm",
            "calls": [{"name": "insert", "args": {"target_id": 1, "depth": 0.014}}],
            "measured": {"1.entry_found": True, "1.jams": 4, "1.floor_depth_m": 0.005}}
    args = _insert(_block("slot", components=comps), last)
    assert args["depth"] == 0.014 and args["search"] == "slot"
