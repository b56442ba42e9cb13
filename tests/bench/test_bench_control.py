"""``progvlm bench control`` runs and ends with one JSON object."""

from __future__ import annotations

import json

import pytest
from progvlm.common.cli import main


def test_bench_control_prints_a_json_object_last(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "control", "--n", "5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ("ik_cold_ms_p50", "ik_cold_iters_mean", "ruckig_joint_us_p50", "cycle_compute_us_p50",
                "cycle_fraction_of_1ms_p50"):
        assert out[key] > 0
    assert out["insert_ok"] is True
