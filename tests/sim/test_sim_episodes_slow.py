"""The single-host goals over 20 seeded episodes per task (offline backend, 2 mm in-hand slip,
depth noise on): TSR >= 95 %; connector docking also a final lateral insertion error <= 0.5 mm
(on its successful episodes), truss assembly among 4 distractors.

Two episodes run at a time (lockstep outcomes do not depend on load): about 6 min per task on the
2-core build machine shared with other jobs (12 min for both, on top of the other slow suites).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from progvlm.sim.launch import main

pytestmark = pytest.mark.slow


def _run(task: str, out: Path, *extra: str) -> dict:
    rc = main(["--task", task, "--episodes", "20", "--seed", "0", "--jobs", "2", "--out", str(out), "--quiet",
               "--no-keyframes", "--timeout", "600", *extra])
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    print(f"{task}: " + json.dumps({k: summary[k] for k in ("TSR", "MSR", "TPSR", "SLPC", "lateral_err_mm",
                                                             "yaw_err_deg", "wall_time_s", "sim_time_s",
                                                             "wall_share")}))
    return summary


def _successful_lateral_mm(out: Path) -> list[float]:
    eps = [json.loads(p.read_text()) for p in sorted(out.glob("ep*/episode.json"))]
    return [x for e in eps if e["success"] for x in e["lateral_err_mm"]]


def test_connector_docking_20_episodes(tmp_path: Path) -> None:
    summary = _run("connector-docking", tmp_path)
    assert summary["episodes"] == 20
    assert summary["TSR"] >= 0.95, summary["successes"]
    lateral = _successful_lateral_mm(tmp_path)
    assert lateral and max(lateral) <= 0.5, lateral


def test_truss_assembly_20_episodes(tmp_path: Path) -> None:
    summary = _run("truss-assembly", tmp_path, "--knob", "n_distractors=4")  # the issue asks for at least 3
    assert summary["episodes"] == 20
    assert summary["TSR"] >= 0.95, summary["successes"]
