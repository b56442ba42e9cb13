"""``progvlm bench sim --json`` ends with one JSON line."""

from __future__ import annotations

import json

import pytest
from progvlm.common.cli import main


def test_bench_sim_prints_json_last(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "sim", "--seconds", "0.2", "--frames", "1", "--width", "160", "--height", "120",
                 "--json"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    result = json.loads(lines[-1])
    assert result["realtime_factor"] > 0 and result["frame_ms"] > 0
    assert any("real-time factor" in line for line in lines[:-1])
