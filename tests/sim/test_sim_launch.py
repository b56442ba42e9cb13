"""One short seeded episode per task, edge and cloud as separate processes over Zenoh loopback.

Asserts the episode succeeds by the simulator's ground-truth check, that summary.json
agrees with that check, and that the message log decodes with the documented contract.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from progvlm.common.messages import ActionGoal, SceneGraph
from progvlm.common.recorder import read_log
from progvlm.sim.launch import main

TASKS = [
    ("connector-docking", 3),
    ("truss-assembly", 3),
]


@pytest.mark.parametrize(("task", "seed"), TASKS)
def test_episode_succeeds_and_logs_decode(task: str, seed: int, tmp_path: Path) -> None:
    out = tmp_path / task
    rc = main(["--task", task, "--episodes", "1", "--seed", str(seed), "--out", str(out), "--quiet",
               "--timeout", "400"])
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    ep_dir = next(out.glob("ep000-*"))
    episode = json.loads((ep_dir / "episode.json").read_text())
    assert episode["success"], f"episode failed: {episode.get('end_reason')} seated={episode.get('seated')}"
    assert summary["TSR"] == 1.0 and summary["successes"] == [episode["success"]]
    assert summary["SLPC"] >= 0.5
    schemas = set()
    goals = 0
    for entry, msg in read_log(ep_dir / "messages.jsonl"):
        if msg is not None:
            schemas.add(msg.SCHEMA)
            goals += isinstance(msg, ActionGoal)
            if isinstance(msg, SceneGraph):
                assert all(o.category for o in msg.objects)
        else:
            assert entry["kind"] == "liveliness" or "error" not in entry, entry
    assert {"scene_graph", "robot_state", "action_result", "task_memory"} <= schemas
    assert (ep_dir / "keyframes").is_dir() and any((ep_dir / "keyframes").glob("*_scene.png"))
