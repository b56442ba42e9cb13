"""``progvlm bench spatial`` measures on frames it names: recorded from the simulator, a recording, or synthetic."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from progvlm.bench import spatial_frames


@pytest.fixture(scope="module")
def recorded() -> spatial_frames.FrameSet:
    return spatial_frames.record_sim("truss-assembly", seed=0, frames_per_pose=2, poses=2)


def _bench(*argv: str) -> tuple[list[str], dict[str, object]]:
    """Run the bench in its own process (it pins its threads to one CPU) and return its lines and JSON."""
    out = subprocess.run([sys.executable, "-m", "progvlm.common.cli", "bench", "spatial", "--rounds", "1",
                          "--scaling-objects", "5", "--scaling-frames", "2", "--json", *argv],
                         capture_output=True, text=True, timeout=900, check=True)
    lines = out.stdout.strip().splitlines()
    return lines, json.loads(lines[-1])


def test_the_simulator_recording_says_what_it_is(recorded: spatial_frames.FrameSet) -> None:
    assert recorded.source == {"kind": "sim", "task": "truss-assembly", "seed": 0, "poses": 2, "frames_per_pose": 2,
                               "n_frames": 4, "width": 640, "height": 480}
    assert "truss-assembly seed 0" in recorded.describe() and "4 frames 640x480" in recorded.describe()
    assert "truss" in recorded.instruction.lower()
    frame, state = recorded.frames[-1]
    assert frame.mask is not None and frame.mask.max() > 0 and np.isfinite(frame.depth_m).all()
    assert np.array_equal(frame.T_base_ee, state.T_base_ee)


def test_a_saved_recording_loads_the_same_frames(recorded: spatial_frames.FrameSet, tmp_path: Path) -> None:
    path = tmp_path / "rec.npz"
    spatial_frames.save(recorded, path)
    back = spatial_frames.load(path)
    assert back.source == {"kind": "file", "path": str(path), "n_frames": 4, "width": 640, "height": 480}
    assert back.instruction == recorded.instruction
    for (f0, s0), (f1, s1) in zip(recorded.frames, back.frames, strict=True):
        assert np.array_equal(f0.rgb, f1.rgb) and np.array_equal(f0.depth_m, f1.depth_m)
        assert np.array_equal(f0.mask, f1.mask) and np.array_equal(f0.K, f1.K) and f0.seq == f1.seq
        assert np.array_equal(s0.q, s1.q) and s0.gripper.width_m == s1.gripper.width_m


def test_the_bench_prints_and_reports_the_frames_it_measured(recorded: spatial_frames.FrameSet,
                                                             tmp_path: Path) -> None:
    path = tmp_path / "rec.npz"
    spatial_frames.save(recorded, path)
    lines, report = _bench("--frames", str(path))
    assert lines[0] == f"frames: recording {path}; 4 frames 640x480"
    assert report["frames"] == {"kind": "file", "path": str(path), "n_frames": 4, "width": 640, "height": 480}
    assert isinstance(report["update_ms"], float) and report["update_ms"] > 0 and report["objects"] > 0


def test_by_default_the_bench_records_its_frames_from_the_simulator(tmp_path: Path) -> None:
    chosen = spatial_frames.choose(frames_per_pose=1, save_to=tmp_path / "kept.npz")
    assert chosen.source == {"kind": "sim", "task": "truss-assembly", "seed": 0, "poses": 5, "frames_per_pose": 1,
                             "n_frames": 5, "width": 640, "height": 480}
    assert chosen.describe().startswith("recorded now from the simulator: truss-assembly seed 0, 5 survey poses x 1")
    assert len(spatial_frames.load(tmp_path / "kept.npz").frames) == 5


def test_synthetic_frames_say_so_and_why() -> None:
    asked = spatial_frames.synthetic(8, 2)
    assert asked.source == {"kind": "synthetic", "objects": 8, "seed": 0, "n_frames": 2, "width": 640, "height": 480}
    assert asked.describe() == "synthetic: 8 boxes on a table (asked for); 2 frames 640x480"
    fallback = spatial_frames.synthetic(2, 1, reason="the simulator is not installed")
    assert fallback.describe() == "synthetic: 2 boxes on a table (the simulator is not installed); 1 frame 640x480"
