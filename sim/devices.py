"""The simulator's device backends, as registered in ``progvlm.robots`` / ``progvlm.cameras``.

Two ways to build a robot and a camera that share one world::

    from progvlm.sim.devices import make_sim
    robot, camera = make_sim("truss-assembly", seed=3)      # explicit
    with robot, camera:
        frame = camera.read_latest(max_age_ms=50)

    from progvlm.edge.interfaces import CAMERAS, ROBOTS     # through the registries
    robot = ROBOTS.resolve("sim")()        # SimRobot(): connector-docking, seed 0
    camera = CAMERAS.resolve("sim")()      # SimCamera(): attaches to that robot's world
    scene = CAMERAS.resolve("sim-fixed")() # SimFixedCamera(): the scene camera fixed in the base frame

``SimCamera()`` without ``world=`` attaches to :func:`shared_world`: the world of the
most recently constructed ``SimRobot`` (or a default connector-docking world, seed 0,
if none exists yet), so build the robot first.

Time and threads: sim time advances only inside robot commands (each holds
``world.command_lock`` for its whole duration) and when a camera caller wants a fresher
frame than exists while no command runs. ``SimRobot.time_in_commands_only`` says so, and
the edge then runs in lockstep with the sim (``progvlm.edge.loops``): it reads the camera
only at observation points and runs goals on the same loop, so no sim time passes while
the edge or the cloud is busy and a seed's episode is the same at any machine load. Robot commands and camera reads may come from
different threads; physics steps and renders serialise on ``world.lock``. Ground truth
for scoring is :mod:`progvlm.sim.scoring`, never for the edge.
"""

from __future__ import annotations

from progvlm.sim.camera import SimCamera, SimFixedCamera
from progvlm.sim.depth_noise import DepthNoiseConfig
from progvlm.sim.faults import FaultConfig
from progvlm.sim.robot import SimRobot
from progvlm.sim.shared import shared_world
from progvlm.sim.world import CameraConfig, World, WorldConfig


def make_sim(
    task: str = "connector-docking",
    seed: int = 0,
    *,
    faults: FaultConfig | None = None,
    camera: CameraConfig | None = None,
    noise: DepthNoiseConfig | None = None,
    grasp_assist: bool = True,
    **knobs: float,
) -> tuple[SimRobot, SimCamera]:
    """A robot and a wrist camera sharing a new world for ``task`` / ``seed``."""
    config = WorldConfig(camera=camera) if camera is not None else WorldConfig()
    world = World(task, seed, config=config, faults=faults, **knobs)
    return SimRobot(world=world, grasp_assist=grasp_assist), SimCamera(world=world, noise=noise)


__all__ = ["CameraConfig", "DepthNoiseConfig", "FaultConfig", "SimCamera", "SimFixedCamera", "SimRobot", "World",
           "make_sim", "shared_world"]
