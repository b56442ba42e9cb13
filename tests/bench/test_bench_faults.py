"""``progvlm bench faults``: runs campaigns by name, prints each figure, ends with one JSON line, and reports
a campaign that is not there as missing (never as a pass)."""

from __future__ import annotations

import json

import pytest
from progvlm.bench import faults
from progvlm.common.cli import main


def test_the_sensors_frames_campaign_runs_end_to_end_and_prints_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "faults", "--only", "sensors", "--sensors-cases", "frames", "--sensors-frames", "4",
                 "--json"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    summary = json.loads(lines[-1])
    assert summary["statuses"] == {"sensors": "pass"}, summary
    frames = summary["campaigns"]["sensors"]["frames"]
    assert frames["non_finite_scenes"] == 0 and frames["exceptions"] == 0
    assert all(frames[k]["folded"] > 0 for k in ("holes", "nan", "pose"))
    assert frames["freeze"]["reads_in_freeze_past_age"] > 0
    assert frames["freeze"]["stale"] == frames["freeze"]["reads_in_freeze_past_age"]
    assert any(line.startswith("sensors/frames: ") for line in lines[:-1])


def test_a_campaign_that_is_not_installed_is_missing_not_passed(capsys: pytest.CaptureFixture[str]) -> None:
    import argparse

    result = faults.run_campaign("elsewhere", faults.load("elsewhere"), argparse.Namespace())
    assert result == {"status": "missing"}
    assert "elsewhere: MISSING" in capsys.readouterr().out
    absent = [name for name in faults.CAMPAIGNS if faults.load(name) is None]
    if not absent:
        return  # every campaign of the table is installed: the verb's exit code is checked where one is not
    assert main(["bench", "faults", "--only", absent[0], "--json"]) == 1
    lines = capsys.readouterr().out.strip().splitlines()
    summary = json.loads(lines[-1])
    assert summary["statuses"] == {absent[0]: "missing"} and summary["missing"] == [absent[0]]
    assert summary["pass"] is False
    assert any(f"{absent[0]}: MISSING" in line for line in lines[:-1])


def test_loading_a_campaign_tells_absent_from_broken() -> None:
    assert faults.load("no_such_campaign") is None
    assert faults.load("soak") is not None
