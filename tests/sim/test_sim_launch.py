"""Whole seeded episodes, edge and cloud as separate processes over Zenoh.

One loopback run of connector docking seed 3 (module-scoped) is the reference: it must succeed
by the simulator's ground-truth check, its summary.json must agree with that check, and its
recording must decode with the documented contract. In lockstep an episode is a function of
its seed, so two more runs must reproduce its outcome exactly:

* with every ground-truth accessor of ``progvlm.sim.scoring`` returning garbage for the whole
  episode (no ground truth reaches the edge or cloud), and
* with the edge and the cloud in two network namespaces, linked through ``progvlm router``.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import gt_corrupting_edge
import pytest
from netns_util import CLOUD_ADDR
from progvlm.common.messages import SceneGraph
from progvlm.common.recording import read_log
from progvlm.common.replay import main as replay_main
from progvlm.common.replay import replay_into_cloud
from progvlm.sim.episode import EpisodeSpec
from progvlm.sim.launch import lockstep_cloud_timeouts, main, run_episode

HERE = Path(__file__).resolve().parent
SEED = 3
FAULTS = {"slip_mm": 2.0, "depth_noise_scale": 1.0, "drop_frame_prob": 0.0, "nudge_mm": 0.0}
SAME = ("TSR", "MSR", "TPSR", "SLPC", "lateral_err_mm", "yaw_err_deg", "vlm_calls", "prompt_tokens", "sim_time_s")


@pytest.fixture(scope="module")
def loopback(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], dict[str, Any], Path]:
    out = tmp_path_factory.mktemp("loopback")
    rc = main(["--task", "connector-docking", "--episodes", "1", "--seed", str(SEED), "--out", str(out), "--quiet",
               "--timeout", "400"])
    assert rc == 0
    ep_dir = next(out.glob("ep000-*"))
    return json.loads((out / "summary.json").read_text()), json.loads((ep_dir / "episode.json").read_text()), ep_dir


def test_connector_episode_succeeds_and_logs_decode(loopback) -> None:  # type: ignore[no-untyped-def]
    summary, episode, ep_dir = loopback
    assert episode["success"], f"episode failed: {episode.get('end_reason')} seated={episode.get('seated')}"
    assert summary["TSR"] == 1.0 and summary["successes"] == [episode["success"]]
    assert summary["SLPC"] >= 0.5 and episode["slpc_scenes"]
    assert set(summary["wall_share"]) >= {"rendering", "perception", "planning", "transport", "control_physics"}
    assert all(v > 0 for k, v in episode["stage_wall_s"].items() if k != "startup"), episode["stage_wall_s"]
    schemas = set()
    for entry, msg in read_log(ep_dir / "episode.mcap"):
        if msg is not None:
            schemas.add(msg.SCHEMA)
            if isinstance(msg, SceneGraph):
                assert all(o.category for o in msg.objects)
        else:
            assert entry.kind == "liveliness" or not entry.error, entry
    assert {"scene_graph", "robot_state", "action_result", "task_memory", "stats"} <= schemas
    assert (ep_dir / "keyframes").is_dir() and any((ep_dir / "keyframes").glob("*_scene.png"))


def test_the_offline_cloud_replayed_against_its_own_recording_sends_the_same_goals(loopback, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """``progvlm replay episode.mcap --into cloud --compare``: a fresh offline cloud, fed the recorded edge side,
    sends every recorded goal again, to the bit, and finishes the task; the replay's own recording replays
    the same way."""
    _summary, episode, ep_dir = loopback
    report = tmp_path / "replay.json"
    rc = replay_main([str(ep_dir / "episode.mcap"), "--into", "cloud", "--speed", "fast", "--compare",
                      "--report", str(report), "--record", str(tmp_path / "replay.mcap")])
    out = json.loads(report.read_text())
    assert rc == 0, out
    assert out["goals"]["recorded"] == episode["cloud"]["counters"]["goals_sent"] > 0
    assert out["goals"]["same"] and out["goals"]["identical"] == out["goals"]["recorded"], out["goals"]
    assert out["cloud_exit"] == 0 and out["played"] > 0
    again = replay_into_cloud(tmp_path / "replay.mcap")
    assert again.comparison.same and again.comparison.recorded == out["goals"]["recorded"], again.as_json()


def test_a_changed_cloud_replayed_shows_where_its_goals_differ(loopback) -> None:  # type: ignore[no-untyped-def]
    """The same recording into a cloud with another coarse/fine switch distance: --compare names the goals
    and fields that differ (here the switch to fine motions comes later)."""
    _summary, _episode, ep_dir = loopback
    result = replay_into_cloud(ep_dir / "episode.mcap", cloud_args=["--tau", "0.02"], linger_s=10.0)
    cmp = result.comparison
    assert not cmp.same and cmp.identical < cmp.recorded
    changed = [row for row in cmp.differences if row["fields"]]
    assert changed and any("mode" in row["fields"] or any(k.startswith("calls") for k in row["fields"])
                           for row in changed), cmp.differences


def test_truss_episode_succeeds(tmp_path: Path) -> None:
    rc = main(["--task", "truss-assembly", "--episodes", "1", "--seed", "3", "--out", str(tmp_path), "--quiet",
               "--timeout", "400"])
    assert rc == 0 and json.loads((tmp_path / "summary.json").read_text())["TSR"] == 1.0


def test_corrupted_ground_truth_changes_nothing_the_edge_or_cloud_do(loopback, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    _summary, reference, _ = loopback
    spec = EpisodeSpec("connector-docking", SEED, faults=FAULTS, timeout_s=400.0, gif=False)
    ep = run_episode(spec, tmp_path, "offline", [], quiet=True, edge_target=gt_corrupting_edge.run,
                     cloud_cmd=(sys.executable, str(HERE / "cloud_probe.py")))
    assert ep["success"], ep.get("seated")  # judged on MuJoCo's state after the accessors were restored
    assert ep["lateral_err_mm"] == reference["lateral_err_mm"] and ep["yaw_err_deg"] == reference["yaw_err_deg"]
    assert ep["sim_time_s"] == reference["sim_time_s"]
    # The corruption was live during the episode: the harness's SLPC read the garbage ...
    assert ep["slpc"] == 0.0 < reference["slpc"]
    # ... and only the harness ever asked for ground truth (scoring calls itself too); the cloud process
    # never loaded any of the sim.
    assert set(json.loads((tmp_path / "callers.json").read_text())) - {"progvlm.sim.scoring"} == {"progvlm.sim.episode"}
    assert json.loads((tmp_path / "cloud_modules.json").read_text()) == []


def test_a_sim_edge_process_never_loads_the_scoring_module(port: int) -> None:
    """``progvlm edge --robot sim`` runs perception and the action server on the simulator for a while;
    the simulator's devices load, its ground truth never does."""
    code = ("import sys; from progvlm.edge.launch import main; "
            "main(['--robot', 'sim', '--task', 'connector-docking', '--seed', '1', '--duration', '3', "
            f"'--listen', 'tcp/127.0.0.1:{port}']); "
            "print(sorted(m for m in sys.modules if m.startswith('progvlm.sim')))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    loaded = ast.literal_eval(proc.stdout.strip().splitlines()[-1])
    assert "progvlm.sim.robot" in loaded and "progvlm.sim.camera" in loaded
    assert "progvlm.sim.scoring" not in loaded and "progvlm.sim.episode" not in loaded


@pytest.mark.slow  # about 21 s: a second whole episode, across network namespaces
@pytest.mark.netns
def test_two_namespace_episode_matches_the_loopback_run(loopback, namespaces, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """The sim+edge process in one namespace, the cloud and ``progvlm router`` in the other."""
    summary_lo, _, _ = loopback
    edge_ns, cloud_ns, _veth = namespaces
    endpoint = f"tcp/{CLOUD_ADDR}:7447"
    procs: list[subprocess.Popen[str]] = []

    def run(ns: str, *args: str) -> subprocess.Popen[str]:
        p = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, "-m", "progvlm.common.cli", *args],
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        procs.append(p)
        return p

    try:
        router = run(cloud_ns, "router", "--listen", endpoint, "--lease-ms", "10000", "--duration", "400")
        assert router.stdout is not None and "listening" in router.stdout.readline()
        edge = run(edge_ns, "sim", "--task", "connector-docking", "--seed", str(SEED), "--edge-only", "--connect",
                   endpoint, "--out", str(tmp_path / "edge"), "--quiet", "--no-keyframes", "--timeout", "300")
        cloud = run(cloud_ns, "cloud", "--vlm", "offline", "--state-dir", str(tmp_path / "cloud-state"), "--connect",
                    endpoint, "--lease-ms", "10000", "--report", str(tmp_path / "cloud.json"),
                    *lockstep_cloud_timeouts(300.0))
        out, _ = edge.communicate(timeout=360)
        assert edge.returncode == 0, out[-3000:]
        cloud.wait(30)
        assert cloud.returncode == 0
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
            p.wait(5)
    summary_ns = json.loads((tmp_path / "edge" / "summary.json").read_text())
    assert summary_ns["TSR"] == 1.0 and summary_ns["vlm"] == "offline"  # as the cloud reported it
    assert {k: summary_ns[k] for k in SAME} == {k: summary_lo[k] for k in SAME}
    assert json.loads((tmp_path / "cloud.json").read_text())["counters"] == \
        json.loads(next((tmp_path / "edge").glob("ep000-*/episode.json")).read_text())["cloud_stats"]["counters"]



@pytest.mark.slow  # a whole sim+edge start-up (~1-2 min on a loaded host) for one end reason
def test_a_cloud_that_dies_before_it_is_seen_ends_the_episode(tmp_path: Path) -> None:
    """A cloud process that exits at start-up never declares its presence, so the edge's own cloud_gone rule
    cannot fire; the launcher stops the edge, and the episode still scores and writes its results."""
    spec = EpisodeSpec("connector-docking", SEED, timeout_s=300.0, gif=False, keyframes=False, cloud_grace_s=1.0)
    ep = run_episode(spec, tmp_path, "offline", [], quiet=True,
                     cloud_cmd=(sys.executable, "-c", "import sys; sys.exit(3)"))
    assert ep["cloud_exit"] == 3
    assert ep["end_reason"] == "cloud_exited", ep.get("end_reason")
    assert ep["edge_exit"] == 0 and ep["success"] is False
    assert "exited with code 3" in ep["failure"]
