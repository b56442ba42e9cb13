"""The partition campaign's verdicts and its reading of the processes' logs (the campaign itself needs root and
network namespaces: ``progvlm bench faults --only partition``)."""

from __future__ import annotations

import datetime
from pathlib import Path

from progvlm.bench import faults_partition as fp


def test_a_run_without_progress_past_the_stall_deadline_is_a_hang_and_one_still_progressing_is_slow() -> None:
    # now, last progress event, deadline, stall
    assert fp.verdict(100.0, 90.0, 600.0, 30.0) is None
    assert fp.verdict(100.0, 60.0, 600.0, 30.0) == "hang"
    assert fp.verdict(600.0, 595.0, 600.0, 30.0) == "slow"
    # No progress and past the deadline: the hang is what it is.
    assert fp.verdict(700.0, 100.0, 600.0, 30.0) == "hang"


def _stamp(t: float) -> str:
    return datetime.datetime.fromtimestamp(t).strftime("%Y-%m-%d %H:%M:%S,%f")[:23]


def test_presence_delays_are_read_from_each_side_s_first_line_after_the_cut_or_restore(tmp_path: Path) -> None:
    cut, restored = 1_800_000_000.0, 1_800_000_030.0
    log = tmp_path / "processes.log"
    log.write_text("\n".join([
        f"{_stamp(cut - 5)} progvlm.cloud WARNING the edge is gone; holding",  # before the cut: not this one
        f"{_stamp(cut + 0.9)} sim+edge WARNING cloud progvlm/cloud/alive/c went away; holding",
        f"{_stamp(cut + 1.1)} progvlm.cloud WARNING the edge is gone; holding (at most 20 s, --edge-timeout)",
        f"{_stamp(cut + 11)} progvlm.cloud WARNING the edge is gone; holding",  # a second one: the first counts
        f"{_stamp(restored + 0.4)} progvlm.cloud WARNING the edge is back after 29.3 s",
        "a line without a stamp",
    ]) + "\n")
    got = fp.presence_delays(log, cut, restored)
    assert got["edge_saw_cloud_gone"] == 0.9
    assert got["cloud_saw_edge_gone"] == 1.1
    assert got["cloud_saw_edge_back"] == 0.4
    assert got["edge_saw_cloud_back"] is None


def test_the_outcome_goal_per_partition_length() -> None:
    done = {"seconds": 5.0, "success": True, "cloud_exit": 0, "stale": []}
    assert fp.ok(done)
    assert not fp.ok({**done, "slow": True})
    assert not fp.ok({**done, "hang": True})
    assert not fp.ok({**done, "stale": ["g3"]})
    assert not fp.ok({**done, "success": False, "cloud_exit": 4})  # a 5 s partition must not end the run
    assert fp.ok({"seconds": 30.0, "success": False, "cloud_exit": 4, "stale": []})
    assert fp._span([None, 3.0, 1.5]) == [1.5, 3.0]
    assert fp._span([None]) is None
