"""The episode summary's wall-time shares: stages of two processes may run at once, so their shares can sum
past 1; the rest is then reported as overlap, never as a negative ``other``."""

from __future__ import annotations

import pytest
from progvlm.sim.metrics import rest_and_overlap, wall_shares


def _episode(wall_s: float, **stage_s: float) -> dict[str, object]:
    return {"wall_time_s": wall_s, "stage_wall_s": {"physics": 0.0, **stage_s}}


def test_stages_that_leave_time_over_give_it_to_other() -> None:
    shares = wall_shares([_episode(10.0, rendering=2.0, planning=3.0)])
    assert shares["other"] == pytest.approx(0.5) and shares["overlap"] == 0.0


def test_overlapping_stages_report_their_excess_as_overlap() -> None:
    shares = wall_shares([_episode(10.0, rendering=4.0, planning=5.0, perception=2.0),
                          _episode(10.0, control_physics=10.0)])
    assert shares["other"] == 0.0 and shares["overlap"] == pytest.approx(0.05)
    assert all(v >= 0.0 for v in shares.values())


def test_rest_and_overlap_never_both() -> None:
    for total in (0.0, 0.4, 1.0, 1.7):
        split = rest_and_overlap({"a": total})
        assert min(split.values()) == 0.0 and max(split.values()) == pytest.approx(abs(1.0 - total))
