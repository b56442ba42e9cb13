"""Sensing faults against real MuJoCo renders: the hand-eye error moves the rendered camera by exactly the set
translation and rotation while frames keep the nominal extrinsic; the wrench bias shifts the mean of what the
robot reports by the set offset and the noise spreads it by its sigma; flying pixels appear only at depth edges,
between fore- and background."""

from __future__ import annotations

import numpy as np
import pytest
from progvlm.common.errors import ConfigError
from progvlm.sim.camera import SimCamera
from progvlm.sim.camera_model import R_OPT_MJCAM, T_EE_CAM
from progvlm.sim.depth_noise import DepthNoiseConfig, depth_edges
from progvlm.sim.faults import FaultConfig
from progvlm.sim.robot import SimRobot
from progvlm.sim.sensor_faults import wrench_bias_ee
from progvlm.sim.transforms import inv_T, make_T, rotation_angle
from progvlm.sim.world import CameraConfig, WorldConfig
from scipy.ndimage import maximum_filter, minimum_filter

SMALL = WorldConfig(camera=CameraConfig(width=160, height=120))
CLEAN = DepthNoiseConfig(enabled=False)


def _z_base(depth_m: np.ndarray, K: np.ndarray, T_base_cam: np.ndarray) -> np.ndarray:
    """Base-frame height of every pixel's back-projected point (pinhole, pixel-index convention)."""
    v, u = np.indices(depth_m.shape)
    p_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(depth_m)], -1) * depth_m[..., None]
    z: np.ndarray = (p_cam.reshape(-1, 3) @ T_base_cam[:3, :3].T + T_base_cam[:3, 3])[:, 2]
    return z


def _rendered_T_ee_cam(robot: SimRobot) -> np.ndarray:
    """The optical frame MuJoCo renders from, in the EE frame (from the camera's world pose, not the fault)."""
    w = robot.world
    cam = w.model.camera("wrist_cam").id
    T_base_mjcam = make_T(w.data.cam_xmat[cam].reshape(3, 3), w.data.cam_xpos[cam])
    return inv_T(w.T_base_ee()) @ T_base_mjcam @ make_T(R_OPT_MJCAM.T, np.zeros(3))


def test_the_hand_eye_error_moves_the_rendered_camera_by_the_set_amount_and_the_frame_does_not_say_so() -> None:
    robot = SimRobot("connector-docking", 3, config=SMALL, faults=FaultConfig(hand_eye_mm=2.0, hand_eye_deg=1.0))
    with robot, SimCamera(world=robot.world, noise=CLEAN) as cam:
        frame = cam.capture()
        T_true = _rendered_T_ee_cam(robot)
    np.testing.assert_allclose(frame.T_ee_cam, T_EE_CAM, atol=1e-12)  # the edge is told the nominal mount
    T_err = inv_T(T_EE_CAM) @ T_true
    assert np.linalg.norm(T_err[:3, 3]) == pytest.approx(0.002, abs=1e-6)
    assert np.rad2deg(rotation_angle(T_err[:3, :3])) == pytest.approx(1.0, abs=1e-4)
    np.testing.assert_allclose(T_true, robot.world.T_ee_cam_true, atol=1e-6)
    # The render really comes from the true mount: the table (z = 0) lands on z = 0 through it, and off it
    # through the extrinsic the frame reports.
    assert frame.T_base_ee is not None
    z_told = _z_base(frame.depth_m, frame.K, frame.T_base_ee @ frame.T_ee_cam)
    z_true = _z_base(frame.depth_m, frame.K, frame.T_base_ee @ T_true)
    table = np.abs(z_true) < 2e-4
    assert table.mean() > 0.2
    assert np.abs(z_told[table]).mean() > 1e-3


def test_no_hand_eye_error_renders_from_the_nominal_mount_and_seeds_pick_the_direction() -> None:
    robot = SimRobot("connector-docking", 3, config=SMALL)
    with robot:
        np.testing.assert_allclose(_rendered_T_ee_cam(robot), T_EE_CAM, atol=1e-6)
    a = SimRobot("connector-docking", 3, config=SMALL, faults=FaultConfig(hand_eye_mm=2.0)).world.T_ee_cam_true
    b = SimRobot("connector-docking", 4, config=SMALL, faults=FaultConfig(hand_eye_mm=2.0)).world.T_ee_cam_true
    assert np.linalg.norm(a[:3, 3] - b[:3, 3]) > 1e-4


def _wrench_ee(faults: FaultConfig, n: int) -> np.ndarray:
    """``n`` consecutive wrench readings of a robot holding still in free space, turned into the EE frame."""
    robot = SimRobot("connector-docking", 3, config=SMALL, faults=faults)
    out = []
    with robot:
        for _ in range(n):
            robot.idle(0.001)
            st = robot.state()
            R = st.T_base_ee[:3, :3]
            out.append(np.concatenate([R.T @ st.wrench_ee[:3], R.T @ st.wrench_ee[3:]]))
    return np.array(out)


def test_the_wrench_bias_shifts_the_mean_by_the_set_offset_and_the_noise_spreads_it_by_its_sigma() -> None:
    clean = _wrench_ee(FaultConfig(), 50)
    np.testing.assert_allclose(clean, 0.0, atol=1e-9)  # free space: no contact, no reading
    faults = FaultConfig(wrench_bias_n=3.0, wrench_bias_nm=0.2, wrench_noise_n=0.5, wrench_noise_nm=0.02)
    w = _wrench_ee(faults, 400)
    bias = wrench_bias_ee(faults, 3)
    assert np.linalg.norm(bias[:3]) == pytest.approx(3.0) and np.linalg.norm(bias[3:]) == pytest.approx(0.2)
    sigma = np.array([0.5] * 3 + [0.02] * 3)
    assert np.all(np.abs(w.mean(axis=0) - bias) < 4 * sigma / np.sqrt(400))
    np.testing.assert_allclose(w.std(axis=0), sigma, rtol=0.2)
    biased = _wrench_ee(FaultConfig(wrench_bias_n=3.0), 5)
    np.testing.assert_allclose(biased, np.tile(wrench_bias_ee(FaultConfig(wrench_bias_n=3.0), 3), (5, 1)),
                               atol=1e-9)  # no noise: the same offset every tick, fixed in the EE frame


def _depth(faults: FaultConfig) -> np.ndarray:
    robot = SimRobot("connector-docking", 3, config=SMALL, faults=faults)
    with robot, SimCamera(world=robot.world, noise=CLEAN) as cam:
        return cam.capture().depth_m


def test_flying_pixels_appear_only_at_depth_edges_between_fore_and_background() -> None:
    clean = _depth(FaultConfig())
    edges = depth_edges(clean, CLEAN.edge_jump_m, CLEAN.edge_jump_rel)
    assert edges.sum() > 50
    n_changed = {}
    for frac in (1.0, 0.3):
        flying = _depth(FaultConfig(flying_pixel_frac=frac))
        changed = flying != clean
        assert not (changed & ~edges).any()  # nothing moves away from an edge
        n_changed[frac] = int(changed.sum())
        z_near = minimum_filter(clean, size=3, mode="nearest")[changed]
        z_far = maximum_filter(clean, size=3, mode="nearest")[changed]
        z = flying[changed]
        inside = z > 0
        assert inside.mean() > 0.9
        assert np.all((z[inside] >= z_near[inside]) & (z[inside] <= z_far[inside]))
        # mixed, not snapped to either side
        mid = (z[inside] - z_near[inside]) / np.maximum(z_far[inside] - z_near[inside], 1e-9)
        assert 0.3 < float(np.median(mid)) < 0.7
    # every edge pixel flies at 1.0 (but those mixed past the sensor's range, which read 0 like the far
    # background they border); the knob scales the count
    assert n_changed[1.0] > 0.5 * edges.sum()
    assert n_changed[0.3] == pytest.approx(0.3 * n_changed[1.0], rel=0.3)


def test_sensing_knobs_are_validated_with_their_range() -> None:
    with pytest.raises(ConfigError, match=r"hand_eye_deg must be in \[0, 20\], got 30"):
        FaultConfig(hand_eye_deg=30.0)
    with pytest.raises(ConfigError, match=r"flying_pixel_frac must be in \[0, 1\], got 1.5"):
        FaultConfig(flying_pixel_frac=1.5)
    with pytest.raises(ConfigError, match="wrench_bias_n"):
        FaultConfig(wrench_bias_n=-1.0)
