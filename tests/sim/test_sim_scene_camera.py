"""The scene camera fixed in the base frame: its frames keep one pose in the base frame while the arm moves and
carry it through the wrist camera's formula; the spatial pipeline finds the parts from it alone; an edge node
given one folds its frames in before each wrist frame. Real MuJoCo, real perception, real Zenoh on loopback."""

from __future__ import annotations

import numpy as np
import pytest
from progvlm.common.bus import Bus
from progvlm.common.demo import free_port
from progvlm.common.errors import ConfigError
from progvlm.common.settings import SessionSettings
from progvlm.edge.control.executor import Executor
from progvlm.edge.interfaces import CAMERAS, Camera
from progvlm.edge.loops import LockstepLoop
from progvlm.edge.node import EdgeNode
from progvlm.edge.spatial.pipeline import SpatialPipeline
from progvlm.sim import scoring
from progvlm.sim.camera import SimFixedCamera
from progvlm.sim.camera_model import R_OPT_MJCAM, FixedCameraConfig
from progvlm.sim.depth_noise import DepthNoiseConfig
from progvlm.sim.devices import make_sim
from progvlm.sim.perception_scoring import envelope_centre, match_objects
from progvlm.sim.robot import SimRobot
from progvlm.sim.transforms import make_T
from progvlm.sim.world import CameraConfig, WorldConfig

SMALL = WorldConfig(camera=CameraConfig(width=160, height=120), fixed_camera=FixedCameraConfig(width=160, height=120))


def test_fixed_camera_frames_keep_their_base_pose_while_the_arm_moves() -> None:
    robot = SimRobot("connector-docking", 3, config=SMALL)
    with robot, SimFixedCamera(world=robot.world, noise=DepthNoiseConfig(enabled=False)) as cam:
        w = robot.world
        mj = w.model.camera("fixed_cam").id
        T_mj = make_T(w.data.cam_xmat[mj].reshape(3, 3), w.data.cam_xpos[mj]) @ make_T(R_OPT_MJCAM, np.zeros(3))
        np.testing.assert_allclose(cam.T_base_cam, T_mj, atol=1e-6)  # the pose it reports is the one rendered
        first = cam.capture()
        q = robot.state().q.copy()
        q[0] += 0.3
        robot.move_joints(q)
        second = cam.capture()
    for f in (first, second):
        assert f.fixed and f.T_base_cam is not None and f.T_base_ee is not None
        np.testing.assert_allclose(f.T_base_cam, cam.T_base_cam, atol=1e-12)
        np.testing.assert_allclose(f.T_base_ee @ f.T_ee_cam, f.T_base_cam, atol=1e-9)
    assert second.T_base_ee is not None and first.T_base_ee is not None
    assert np.linalg.norm(second.T_base_ee[:3, 3] - first.T_base_ee[:3, 3]) > 0.05  # the arm moved, the camera not
    # The table (z = 0) back-projects onto z = 0 through the frame's pose.
    v, u = np.indices(second.depth_m.shape)
    Kc = second.K
    p = np.stack([(u - Kc[0, 2]) / Kc[0, 0], (v - Kc[1, 2]) / Kc[1, 1], np.ones_like(u)], -1) * second.depth_m[..., None]
    z = (p.reshape(-1, 3) @ second.T_base_cam[:3, :3].T + second.T_base_cam[:3, 3])[:, 2]
    valid = second.depth_m.reshape(-1) > 0
    assert np.mean(np.abs(z[valid]) < 5e-4) > 0.5


def test_the_fixed_camera_is_a_registered_backend_and_its_config_is_checked() -> None:
    assert "sim-fixed" in CAMERAS.names() or _declared_in_pyproject("sim-fixed")
    assert issubclass(SimFixedCamera, Camera) and SimFixedCamera.name == "sim-fixed"
    with pytest.raises(ConfigError, match="must not look straight up or down"):
        FixedCameraConfig(eye_base_m=(0.5, 0.0, 0.8), target_base_m=(0.5, 0.0, 0.0))
    with pytest.raises(ConfigError, match="fovy_deg must be in"):
        FixedCameraConfig(fovy_deg=5.0)
    robot = SimRobot("connector-docking", 3, config=SMALL)
    with pytest.raises(ConfigError, match="WorldConfig"):
        SimFixedCamera(world=robot.world, config=FixedCameraConfig(eye_base_m=(0.9, 0.1, 0.4)))


def _declared_in_pyproject(name: str) -> bool:
    """The entry point is declared (an environment installed before it was added lists it after a reinstall)."""
    import tomllib
    from pathlib import Path

    pyproject = tomllib.loads((Path(__file__).parents[2] / "pyproject.toml").read_text())
    return bool(pyproject["project"]["entry-points"]["progvlm.cameras"][name] == "progvlm.sim.devices:SimFixedCamera")


def test_the_pipeline_finds_the_connector_parts_from_the_fixed_camera_alone() -> None:
    robot, _ = make_sim("connector-docking", 3)
    with robot, SimFixedCamera(world=robot.world) as cam:
        pipe = SpatialPipeline(instruction=robot.world.scene.instruction)
        for _ in range(3):
            robot.idle(0.034)
            graph = pipe.update(cam.read_latest(100.0), robot.state())
        assert not pipe.last_bad_frame
        pred = [(o.label, o.mean) for o in graph.objects if o.task_relevant]
        assert scoring.score_slpc(pred, scoring.slpc_ground_truth(robot.world), tol_m=0.01) == 1.0
        objs = {o.id: o for o in graph.objects}
        for name, oid in match_objects(robot.world, graph).items():
            assert np.linalg.norm(objs[oid].mean - envelope_centre(robot.world, name)) <= 0.005, name


class _UnsampledFixedCamera(SimFixedCamera):
    """The same camera as a driver that cannot sample the robot gives it (a RealSense with ``T_base_cam``):
    no ``T_base_ee``, and ``T_ee_cam`` left at the identity; the edge derives both from the robot state."""

    def _pose(self, T_base_ee: np.ndarray, fault_rng: np.random.Generator) -> dict[str, np.ndarray]:
        return {"T_ee_cam": np.eye(4), "T_base_cam": self.T_base_cam.copy()}


def _first_scene(port: int, scene_camera_cls: type[SimFixedCamera]) -> tuple[EdgeNode, SpatialPipeline]:
    robot, camera = make_sim("connector-docking", 1)
    instruction = robot.world.scene.instruction
    scene_camera = scene_camera_cls(world=robot.world)
    with robot, camera, scene_camera, Bus(SessionSettings(listen=[f"tcp/127.0.0.1:{port}"]),
                                          clock=camera.now_ns) as bus:
        pipe = SpatialPipeline(instruction=instruction)
        node = EdgeNode(bus, "fr3", robot, camera, pipe, Executor(robot), instruction=instruction,
                        inline_goals=True, scene_camera=scene_camera).start()
        try:
            LockstepLoop(node).step()
        finally:
            node.close()
    return node, pipe


def test_an_edge_node_folds_the_scene_cameras_frames_before_each_wrist_frame(port: int) -> None:
    node, pipe = _first_scene(port, SimFixedCamera)
    assert node.latest_scene is not None and node.latest_frame is not None
    assert node.counters["scene_camera_frames"] == 1
    assert pipe.counters["frames"] == 2  # the fixed frame, then the wrist frame
    assert not node.latest_frame.fixed  # the scene published is the wrist frame's fold
    assert {o.label for o in node.latest_scene.objects if o.task_relevant} >= {"receptacle"}
    # A fixed camera whose frames carry no robot pose folds the same: the node fills it in.
    other, _ = _first_scene(free_port(), _UnsampledFixedCamera)
    assert other.latest_scene is not None and other.counters["scene_camera_frames"] == 1
    a, b = node.latest_scene.objects, other.latest_scene.objects
    assert [o.id for o in a] == [o.id for o in b]
    for oa, ob in zip(a, b, strict=True):
        np.testing.assert_allclose(oa.mean, ob.mean, atol=1e-9)
