"""``progvlm bench fleet`` run tiny (1 and 2 robots, one round each): every task ends done, every figure is there
and is a measurement (plans timed, CPU used, memory held), and the ratios are computed from them."""

from __future__ import annotations

import json

import pytest
from progvlm.bench.fleet import main, parse_processes, parse_robots


def test_bench_fleet_serves_one_and_two_robots_and_reports_every_figure(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--robots", "1,2", "--samples", "1", "--json"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    res = json.loads(out[-1])
    fleet = {f["robots"]: f for f in res["fleet"]}
    assert sorted(fleet) == [1, 2] and {f["processes"] for f in fleet.values()} == {1}
    for n, f in fleet.items():
        assert f["rounds"] == 1 and f["tasks"] == n and f["tasks_done"] == n, f
        assert f["plans"] >= n  # every robot's task planned at least one goal, and the worker timed it
        assert 0 < f["plan_p50_s"] <= f["plan_p99_s"]
        assert f["worker_cpu_s_per_robot_task"] > 0 and f["worker_cpu_share"] > 0
        assert f["worker_peak_rss_mib"] > 0
        assert f["scenes_per_s"] > 0 and f["scenes_missed"] == 0  # every scene of every edge, on loopback
    assert res["p99_over_single"]["1"]["1"] == 1.0
    assert res["p99_over_single"]["1"]["2"] == round(fleet[2]["plan_p99_s"] / fleet[1]["plan_p99_s"], 2)
    assert set(res["rss_mib_per_robot"]["1"]) == {"2"}
    assert any(line.split()[:2] == ["2", "1"] and " 2/2 " in line for line in out[:-1]), out  # the person's table


def test_bench_fleet_measures_two_processes_with_every_process_s_cost(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--robots", "2", "--processes", "1,2", "--samples", "1", "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    fleet = {f["processes"]: f for f in res["fleet"]}
    assert sorted(fleet) == [1, 2]
    for f in fleet.values():
        assert f["tasks_done"] == 2 and f["plans"] >= 2 and f["worker_cpu_s_per_robot_task"] > 0, f
    assert fleet[1]["most_robots_per_process"] == 2 and fleet[2]["most_robots_per_process"] == 1
    # a supervisor and two workers hold more memory than one worker: their RSS is summed, not one process's
    assert fleet[2]["worker_peak_rss_mib"] > fleet[1]["worker_peak_rss_mib"]


def test_bench_fleet_refuses_a_robot_count_that_is_not_positive() -> None:
    for bad in ("0", "1,-4", "ten"):
        with pytest.raises(Exception, match="--robots must be positive counts"):
            parse_robots(bad)
    for bad in ("0", "1,65", "two"):
        with pytest.raises(Exception, match=r"--processes must be counts within \[1, 64\]"):
            parse_processes(bad)
