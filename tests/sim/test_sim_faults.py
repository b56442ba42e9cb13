"""Sensor faults (depth holes and NaN, camera freeze, pose noise), the ``--fault`` flag that reaches every
fault, and a joint target past its limit named with its excess."""

from __future__ import annotations

import numpy as np
import pytest
from progvlm.common.errors import ConfigError, JointLimitError, StaleFrameError
from progvlm.sim.camera import SimCamera
from progvlm.sim.faults import FaultConfig
from progvlm.sim.launch import build_parser, episode_specs, fault_settings
from progvlm.sim.robot import SimRobot
from progvlm.sim.world import CameraConfig, WorldConfig

SMALL = WorldConfig(camera=CameraConfig(width=160, height=120))


def _frame(faults: FaultConfig):  # type: ignore[no-untyped-def]
    robot = SimRobot("connector-docking", 3, config=SMALL, faults=faults)
    with robot, SimCamera(world=robot.world) as cam:
        return cam.capture(), robot.world.T_base_ee()


def test_depth_holes_and_nan_cover_their_fractions_in_blobs() -> None:
    clean, _ = _frame(FaultConfig())
    frame, _ = _frame(FaultConfig(depth_hole_frac=0.2, depth_nan_frac=0.1, depth_blob_px=8))
    nan = np.isnan(frame.depth_m)
    holes = (frame.depth_m == 0) & (clean.depth_m > 0)
    assert 0.05 < nan.mean() < 0.2 and 0.1 < holes.mean() < 0.3
    assert not np.isnan(clean.depth_m).any()
    # blobs: an 8x8 cell is all NaN or none of it
    cells = nan[:120 // 8 * 8, :160 // 8 * 8].reshape(15, 8, 20, 8).mean(axis=(1, 3))
    assert set(np.unique(cells)) <= {0.0, 1.0}
    np.testing.assert_array_equal(np.isnan(_frame(FaultConfig(depth_nan_frac=0.1, depth_blob_px=8))[0].depth_m)[:8],
                                  np.isnan(_frame(FaultConfig(depth_nan_frac=0.1, depth_blob_px=8))[0].depth_m)[:8])


def test_pose_noise_moves_the_frames_pose_and_nothing_else() -> None:
    clean, T_true = _frame(FaultConfig())
    noisy, _ = _frame(FaultConfig(pose_noise_mm=1.0, pose_noise_deg=0.5))
    assert clean.T_base_ee is not None and noisy.T_base_ee is not None
    np.testing.assert_allclose(clean.T_base_ee, T_true, atol=1e-12)
    offset_m = float(np.linalg.norm(noisy.T_base_ee[:3, 3] - T_true[:3, 3]))
    assert 0.0 < offset_m < 0.01
    R = noisy.T_base_ee[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    np.testing.assert_array_equal(noisy.depth_m, clean.depth_m)


def test_a_frozen_camera_serves_no_new_frame_until_the_freeze_ends() -> None:
    robot = SimRobot("connector-docking", 3, config=SMALL, faults=FaultConfig(freeze_at_s=0.2, freeze_s=1.0))
    with robot, SimCamera(world=robot.world) as cam:
        robot.idle(0.15)
        last = cam.read_latest(max_age_ms=100).seq
        robot.idle(0.5)  # 0.65 s: frozen since 0.2 s
        assert cam.read_latest(max_age_ms=1000).seq == last  # the old frame, while young enough
        with pytest.raises(StaleFrameError, match="ms old"):
            cam.read_latest(max_age_ms=100)
        robot.idle(0.6)  # 1.25 s: the freeze is over
        assert cam.read_latest(max_age_ms=100).seq > last


def test_every_fault_is_reachable_from_the_sim_command_line() -> None:
    p = build_parser()
    args = p.parse_args(["--task", "connector-docking", "--fault", "slip_tilt_deg=10", "--fault", "nudge_trigger_m=0.05",
                         "--fault", "depth_blob_px=4", "--slip-mm", "1.5"])
    faults = episode_specs(args)[0].faults
    assert faults["slip_tilt_deg"] == 10.0 and faults["nudge_trigger_m"] == 0.05 and faults["depth_blob_px"] == 4
    assert faults["slip_mm"] == 1.5
    assert FaultConfig(**faults) == fault_settings(args)
    with pytest.raises(ConfigError, match="slip_yaw_deg.*freeze_s"):  # an unknown name lists the valid ones
        fault_settings(p.parse_args(["--task", "connector-docking", "--fault", "tilt=3"]))
    with pytest.raises(ConfigError, match=r"slip_tilt_deg must be in \[-30, 30\], got 99"):
        fault_settings(p.parse_args(["--task", "connector-docking", "--fault", "slip_tilt_deg=99"]))


def test_a_target_just_past_a_limit_is_refused_with_its_excess() -> None:
    robot = SimRobot("connector-docking", 0, config=SMALL)
    lo, hi = robot.joint_limits()
    with robot:
        q = robot.state().q.copy()
        q[6] = hi[6] + 2e-5
        with pytest.raises(JointLimitError, match=r"joint 7 target 3\.01592\d* rad is 2e-05 rad above the upper limit "
                                                  r"3\.0159 \(range \[-3\.0159, 3\.0159\]\)"):
            robot.servo_joints(q)
        q[6] = hi[6] - 1e-4  # inside: accepted
        robot.servo_joints(q)


def test_a_failed_episode_says_which_subtask_and_the_edges_last_error() -> None:
    from progvlm.common.messages import ActionResult, SubtaskEntry
    from progvlm.sim.episode import describe_failure

    sub = SubtaskEntry(id="g1.insert", kind="insert", status="failed", attempts=6)
    last = ActionResult(goal_id="g9", status="failed", error_code="jammed", error="no depth progress for 2.0 s")
    assert describe_failure(sub, last) == ("subtask g1.insert (insert) failed after 6 attempt(s); last unsuccessful "
                                           "result: failed (jammed: no depth progress for 2.0 s)")
    assert describe_failure(sub, None) == "subtask g1.insert (insert) failed after 6 attempt(s)"
