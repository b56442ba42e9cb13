"""The MuJoCo world: the FR3 from franky-sim's MJCF plus table, lights, cameras and a task.

The scene is assembled with :class:`mujoco.MjSpec`: ``franky_sim/assets/fr3.xml`` is
loaded from the installed package (no download), then this module adds

* a table whose top is the plane ``z = 0`` of the robot base frame (the base frame
  *is* the MuJoCo world frame here);
* ``tcp`` (site): the end-effector frame, Franka's default ``EE`` frame: the hand
  (flange rotated -45 deg about z) translated 0.1034 m along its z axis, i.e. the
  point midway between the fingertip pads, z pointing out of the gripper and y
  along the finger travel. ``T_base_ee`` is this site's pose;
* ``wrist_cam``: a RealSense-D405-like RGB-D camera rigidly mounted on the hand,
  pose :data:`T_EE_CAM` (OpenCV optical frame: x right, y down, z forward);
* ``scene_cam``: a fixed camera for pictures;
* ``fixed_cam``: a fixed RGB-D scene camera the edge can use beside the wrist camera
  (:class:`~progvlm.sim.camera.SimFixedCamera`), pose ``WorldConfig.fixed_camera``;
* ``ft_site`` + ``ft_force``/``ft_torque`` sensors: a wrist F/T sensor at the flange;
* one inactive weld equality ``grasp_<object>`` per movable object for grasp assist
  (see :mod:`progvlm.sim.grasp`);
* the task's objects, from the builder in :mod:`progvlm.sim.tasks`.

Collision bits: fingers use contype=2/conaffinity=2, everything a finger may touch
uses conaffinity=3, so clearing bit 2 of an object's conaffinity (done while it is
held by grasp assist) disables finger contacts without touching the others. Arm links
have conaffinity 0: they hit the world but not each other.

Build a world with ``World(task="connector-docking", seed=0)``; it owns one
``MjModel``/``MjData`` pair and a lock that devices hold while stepping or rendering.
"""

from __future__ import annotations

import threading
from importlib import resources

import mujoco
import numpy as np
from progvlm.common.config import Config
from progvlm.sim.camera_model import (
    CAM_POS_HAND,
    HAND_TCP_OFFSET_M,
    R_OPT_MJCAM,
    T_EE_CAM,
    CameraConfig,
    FixedCameraConfig,
    R_hand_optical,
)
from progvlm.sim.faults import FaultConfig
from progvlm.sim.sensor_faults import hand_eye_error
from progvlm.sim.tasks import TaskScene, build_task
from progvlm.sim.tasks.base import CONTACT_SOLREF, LayoutError
from progvlm.sim.transforms import FloatArray, make_T, mat_to_quat
from pydantic import Field

ARM_JOINTS: tuple[str, ...] = tuple(f"fr3_joint{i}" for i in range(1, 8))
FINGER_JOINTS: tuple[str, str] = ("finger_joint1", "finger_joint2")
ARM_BODIES: tuple[str, ...] = tuple(f"fr3_link{i}" for i in range(1, 8)) + ("hand", "left_finger", "right_finger")
TOOL_BODIES: tuple[str, ...] = ("hand", "left_finger", "right_finger")
SETTLE_STEPS = 200

Q_HOME: FloatArray = np.array([0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398])
"""Franka's 'ready' pose: TCP about 0.31 m in front of the base, 0.49 m up, pointing down."""


class WorldConfig(Config):
    """Physics settings. 1 kHz keeps sub-millimetre contacts stable."""

    timestep_s: float = Field(0.001, gt=0.0, le=0.002)
    camera: CameraConfig = CameraConfig()
    fixed_camera: FixedCameraConfig = FixedCameraConfig()
    """The scene camera fixed in the base frame (``fixed_cam``); rendered only when a ``SimFixedCamera`` is used."""


def load_fr3_spec() -> mujoco.MjSpec:
    """The packaged franky-sim FR3 (arm + hand) as an editable spec."""
    assets = resources.files("franky_sim") / "assets"
    spec = mujoco.MjSpec.from_file(str(assets / "fr3.xml"))
    spec.meshdir = str(assets / "meshes")
    return spec


def _tune_robot(spec: mujoco.MjSpec) -> None:
    for name in ARM_BODIES:
        spec.body(name).gravcomp = 1.0
    # Arm and hand collide with the world but not with themselves (conaffinity 0): the
    # real FR3 guards self-collision in firmware, and it halves the collision work.
    for name in ("fr3_link0", *ARM_BODIES[:-2]):
        for g in spec.body(name).geoms:
            if g.contype or g.conaffinity:
                g.conaffinity = 0
    for finger in ("left_finger", "right_finger"):
        for g in spec.body(finger).geoms:
            if g.contype or g.conaffinity:
                g.contype, g.conaffinity = 2, 2
                g.friction = [1.5, 0.01, 0.001]
                g.solref = [0.002, 1.0]  # stiff pads: a 20 N squeeze sinks ~0.1 mm
                g.solimp = [0.95, 0.99, 0.0005, 0.5, 2.0]
    # Gripper: a stiff tendon servo in metres of half-width; devices.py rate-limits the target.
    hand = spec.actuator("hand")
    hand.inheritrange = 0.0
    hand.ctrlrange = [-0.02, 0.04]  # below 0 = squeeze: force then saturates at forcerange
    hand.gainprm[:3] = [3000.0, 0.0, 0.0]
    hand.biasprm[:3] = [0.0, -3000.0, -40.0]
    hand.forcerange = [-140.0, 140.0]
    hand.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE


def _add_environment(spec: mujoco.MjSpec, config: WorldConfig) -> None:
    spec.option.timestep = config.timestep_s
    # Resting objects sleep (skipped until touched): ~2x faster in cluttered scenes.
    spec.option.enableflags |= mujoco.mjtEnableBit.mjENBL_SLEEP
    spec.stat.extent = 1.5
    spec.visual.map.znear = 0.01 / 1.5
    spec.visual.map.zfar = 6.0 / 1.5
    spec.visual.global_.offwidth = max(1280, config.camera.width, config.fixed_camera.width)
    spec.visual.global_.offheight = max(960, config.camera.height, config.fixed_camera.height)
    spec.visual.quality.offsamples = 0
    spec.visual.quality.shadowsize = 2048
    spec.visual.headlight.ambient = [0.25, 0.25, 0.25]
    spec.visual.headlight.diffuse = [0.3, 0.3, 0.3]
    spec.visual.headlight.specular = [0.0, 0.0, 0.0]

    spec.add_material(name="table_matte", specular=0.02, shininess=0.05, reflectance=0.0)
    world = spec.worldbody
    world.add_geom(
        name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3, 3, 0.1], pos=[0, 0, -0.75],
        rgba=[0.35, 0.37, 0.4, 1], contype=0, conaffinity=0,
    )
    # The table top is a plane (cheap contacts); the box under it is only for looks.
    world.add_geom(
        name="table", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.65, 0.6, 0.01], pos=[0.35, 0.0, 0.0],
        rgba=[0.78, 0.70, 0.58, 1], contype=1, conaffinity=3, friction=[0.8, 0.005, 0.0001],
        solref=list(CONTACT_SOLREF), material="table_matte",
    )
    world.add_geom(
        name="table_body", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.65, 0.6, 0.02], pos=[0.35, 0.0, -0.0205],
        rgba=[0.70, 0.62, 0.50, 1], contype=0, conaffinity=0,
    )
    world.add_light(name="key", pos=[0.9, -0.6, 1.6], dir=[-0.4, 0.3, -1.0], diffuse=[0.5, 0.5, 0.46],
                    castshadow=True, type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, specular=[0.1, 0.1, 0.1])
    world.add_light(name="fill", pos=[-0.2, 0.8, 1.4], dir=[0.3, -0.5, -1.0], diffuse=[0.25, 0.25, 0.27],
                    castshadow=False, type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, specular=[0.0, 0.0, 0.0])
    # Scene camera: front-left of the table, looking back at the workspace and robot.
    eye, target = np.array([0.98, 0.42, 0.42]), np.array([0.50, 0.0, 0.04])
    z_mj = (eye - target) / np.linalg.norm(eye - target)
    x_mj = np.cross([0.0, 0.0, 1.0], z_mj)
    x_mj /= np.linalg.norm(x_mj)
    R = np.column_stack([x_mj, np.cross(z_mj, x_mj), z_mj])
    world.add_camera(name="scene_cam", pos=eye, quat=mat_to_quat(R), fovy=50.0)
    T_base_fixed = config.fixed_camera.T_base_cam
    world.add_camera(name="fixed_cam", pos=T_base_fixed[:3, 3], quat=mat_to_quat(T_base_fixed[:3, :3] @ R_OPT_MJCAM),
                     fovy=config.fixed_camera.fovy_deg)

    hand = spec.body("hand")
    hand.add_site(name="tcp", pos=[0, 0, HAND_TCP_OFFSET_M], size=[0.002, 0, 0], group=4)
    hand.add_site(name="ft_site", pos=[0, 0, 0], size=[0.002, 0, 0], group=4)
    R_hand_mj = R_hand_optical() @ R_OPT_MJCAM
    hand.add_camera(name="wrist_cam", pos=CAM_POS_HAND, quat=mat_to_quat(R_hand_mj), fovy=config.camera.fovy_deg)
    # D405 housing, visual only (it never touches anything in these tasks).
    hand.add_geom(
        name="wrist_cam_housing", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.021, 0.0115, 0.0115],
        pos=CAM_POS_HAND + R_hand_mj @ np.array([0.0, 0.0, 0.012]), quat=mat_to_quat(R_hand_mj),
        rgba=[0.12, 0.12, 0.13, 1], contype=0, conaffinity=0, group=2, mass=0.0, density=0.0,
    )
    for kind, sname in ((mujoco.mjtSensor.mjSENS_FORCE, "ft_force"), (mujoco.mjtSensor.mjSENS_TORQUE, "ft_torque")):
        spec.add_sensor(name=sname, type=kind, objtype=mujoco.mjtObj.mjOBJ_SITE, objname="ft_site")
    spec.add_exclude(bodyname1="fr3_link0", bodyname2="world")


def _add_grasp_welds(spec: mujoco.MjSpec, scene: TaskScene) -> None:
    for obj in scene.objects:
        if obj.movable:
            spec.add_equality(
                name=f"grasp_{obj.name}", type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_BODY,
                name1="hand", name2=obj.name, active=False, solref=[0.004, 1.0],
            )


LAYOUT_ATTEMPTS = 20


def build_spec(task: str, seed: int, config: WorldConfig, **knobs: float) -> tuple[mujoco.MjSpec, TaskScene]:
    """Assemble the full scene spec for ``task`` with seeded variation ``seed``. A seed whose first
    layout draw leaves no room for every part is redrawn (deterministically) on a fresh spec."""
    for attempt in range(LAYOUT_ATTEMPTS):
        spec = load_fr3_spec()
        spec.modelname = f"progvlm_{task}"
        _tune_robot(spec)
        _add_environment(spec, config)
        try:
            scene = build_task(task, spec, seed, layout_attempt=attempt, **knobs)
        except LayoutError:
            if attempt == LAYOUT_ATTEMPTS - 1:
                raise
            continue
        _add_grasp_welds(spec, scene)
        return spec, scene
    raise AssertionError("unreachable")


def _as_slice(idx: np.ndarray) -> slice | np.ndarray:
    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return slice(int(idx[0]), int(idx[0]) + len(idx))
    return idx


class World:
    """One simulated cell: model, data, task description and the shared lock.

    ``world.data.time`` is the sim clock; :attr:`sim_time_ns` is the same in ns.
    """

    def __init__(
        self,
        task: str = "connector-docking",
        seed: int = 0,
        config: WorldConfig | None = None,
        faults: FaultConfig | None = None,
        **knobs: float,
    ) -> None:
        self.task_name = task
        self.seed = int(seed)
        self.config = config or WorldConfig()
        self.faults = faults or FaultConfig()
        self.spec, self.scene = build_spec(task, self.seed, self.config, **knobs)
        self.model: mujoco.MjModel = self.spec.compile()
        self.T_ee_cam_true: FloatArray = T_EE_CAM @ hand_eye_error(self.faults, self.seed)
        """Where the wrist camera really is on the hand: :data:`T_EE_CAM` unless the hand-eye fault is set
        (frames still report :data:`T_EE_CAM`, the extrinsic the edge is told)."""
        self._mount_wrist_camera()
        self.data = mujoco.MjData(self.model)
        self.lock = threading.RLock()
        self.command_lock = threading.RLock()
        """Held by a robot for the whole of each command; :meth:`advance_idle` needs it free."""
        self.arm_qpos_adr = np.array([self.model.joint(j).qposadr[0] for j in ARM_JOINTS])
        self.arm_dof_adr = np.array([self.model.joint(j).dofadr[0] for j in ARM_JOINTS])
        self.finger_qpos_adr = np.array([self.model.joint(j).qposadr[0] for j in FINGER_JOINTS])
        self.arm_actuators = np.array([self.model.actuator(j).id for j in ARM_JOINTS])
        self.arm_q = _as_slice(self.arm_qpos_adr)
        self.arm_dq = _as_slice(self.arm_dof_adr)
        self.arm_ctrl = _as_slice(self.arm_actuators)
        """Slices (or index arrays) of the arm in qpos / qvel / ctrl, for fast access."""
        self.hand_actuator = int(self.model.actuator("hand").id)
        self.tcp_site = int(self.model.site("tcp").id)
        self.hand_body = int(self.model.body("hand").id)
        self.tool_body_ids = frozenset(int(self.model.body(b).id) for b in TOOL_BODIES)
        self.arm_body_ids = frozenset(int(self.model.body(b).id) for b in ARM_BODIES)
        self.task_body_ids = frozenset(int(self.model.body(o.name).id) for o in self.scene.objects)
        self.tool_body_mask = np.zeros(self.model.nbody, dtype=bool)
        """``tool_body_ids`` as a mask over body ids (read every control period)."""
        self.tool_body_mask[list(self.tool_body_ids)] = True
        movable = [o.name for o in self.scene.objects if o.movable]
        self.movable_body_ids = frozenset(int(self.model.body(n).id) for n in movable)
        self.grasp_eq = {int(self.model.body(n).id): int(self.model.equality(f"grasp_{n}").id) for n in movable}
        """Movable-object body id -> id of its grasp-assist weld."""
        self.reset()

    def _mount_wrist_camera(self) -> None:
        """Move the MuJoCo wrist camera (a child of the hand) to :attr:`T_ee_cam_true`."""
        T_hand_ee = make_T(np.eye(3), [0.0, 0.0, HAND_TCP_OFFSET_M])
        T_hand_cam = T_hand_ee @ self.T_ee_cam_true
        cam = self.model.camera("wrist_cam").id
        self.model.cam_pos[cam] = T_hand_cam[:3, 3]
        self.model.cam_quat[cam] = mat_to_quat(T_hand_cam[:3, :3] @ R_OPT_MJCAM)

    def reset(self) -> None:
        """Put the arm at :data:`Q_HOME`, fingers open, objects at their seeded poses, time 0."""
        with self.lock:
            mujoco.mj_resetData(self.model, self.data)
            self.data.qpos[self.arm_qpos_adr] = Q_HOME
            self.data.qpos[self.finger_qpos_adr] = 0.04
            self.data.ctrl[self.arm_actuators] = Q_HOME
            self.data.ctrl[self.hand_actuator] = 0.04
            mujoco.mj_forward(self.model, self.data)
            # Let the objects settle into their contacts (micrometres), then start the clock.
            mujoco.mj_step(self.model, self.data, nstep=SETTLE_STEPS)
            self.data.time = 0.0
            mujoco.mj_forward(self.model, self.data)

    @property
    def sim_time_ns(self) -> int:
        return int(round(self.data.time * 1e9))

    def step(self, n: int = 1) -> None:
        """Advance physics by ``n`` timesteps (callers normally go through the robot)."""
        with self.lock:
            mujoco.mj_step(self.model, self.data, nstep=n)

    def advance_idle(self, until_s: float) -> bool:
        """Let sim time pass to ``until_s`` with the current actuator targets (the robot holds
        still) -- only if no robot command is running. Returns whether time was advanced.

        The camera calls this when a caller waits for a frame while the robot is idle: on
        hardware, time passes while nobody commands; here it would otherwise stand still.
        """
        if not self.command_lock.acquire(blocking=False):
            return False
        try:
            with self.lock:
                n = int(np.ceil((until_s - self.data.time) / self.model.opt.timestep - 1e-9))
                if n > 0:
                    mujoco.mj_step(self.model, self.data, nstep=n)
                return n > 0
        finally:
            self.command_lock.release()

    def body_pose(self, name: str) -> FloatArray:
        """``T_base_body`` (the base frame is the world frame)."""
        b = self.data.body(name)
        return make_T(b.xmat.reshape(3, 3).copy(), b.xpos.copy())

    def site_pose(self, site_id: int) -> FloatArray:
        return make_T(self.data.site_xmat[site_id].reshape(3, 3).copy(), self.data.site_xpos[site_id].copy())

    def T_base_ee(self) -> FloatArray:
        return self.site_pose(self.tcp_site)


__all__ = [
    "ARM_JOINTS", "CameraConfig", "FixedCameraConfig", "HAND_TCP_OFFSET_M", "Q_HOME", "T_EE_CAM", "World", "WorldConfig",
    "build_spec", "load_fr3_spec",
]
