"""The viewing protocol: drive the simulated FR3 through survey poses and fold its wrist frames into a pipeline.

    robot, camera = make_sim("truss-assembly", 0)
    with robot, camera:
        graph = survey(robot, camera, SpatialPipeline(instruction=robot.world.scene.instruction))

Shared by the perception tests and the measurement verbs (``progvlm bench spatial``,
``near-zone``, ``mid-zone``), so a figure and the test that guards it see the same views.
Nothing here reads ground truth; placing the arm over a part by its true pose is the caller's
choice, and scoring is :mod:`progvlm.sim.perception_scoring`'s.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
from progvlm.common.messages import SceneGraph
from progvlm.edge.control.kinematics import Fr3Kinematics
from progvlm.edge.interfaces import RGBDFrame, RobotState
from progvlm.edge.spatial.pipeline import SpatialPipeline
from progvlm.sim.devices import SimCamera, SimRobot

FRAME_S = 1.0 / 30.0


def tool_down(x: float, y: float, z: float, yaw: float = 0.0) -> np.ndarray:
    """T_base_ee with the tool pointing down (base -z), rotated ``yaw`` about base z."""
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = [x, y, z]
    return T


SURVEY = (
    tool_down(0.36, 0.17, 0.50), tool_down(0.36, -0.17, 0.50), tool_down(0.50, 0.0, 0.55),
    tool_down(0.52, 0.20, 0.45), tool_down(0.52, -0.20, 0.45),
)
"""Look over the workspace (x 0.32-0.70, y ±0.32 m) so that every part is whole in some view, in the mid zone."""
NEAR_VIEW_YAWS = (0.0, np.pi)
"""Wrist yaws of the near-zone looks at a part: the camera sits 65 mm behind the tool, so a half turn
views the part from the opposite side (a plug's key rib faces one way)."""


def move_to(robot: SimRobot, kin: Fr3Kinematics, T_base_ee: np.ndarray, duration_s: float = 1.0,
            wrist_turn_rad: float = 0.0) -> None:
    """Joint move to the pose; ``wrist_turn_rad`` turns joint 7 by that much in the IK's start, so a
    half turn of the wrist keeps the arm's configuration instead of flipping it (from the current q
    the solver may find an elbow-up twin whose path sweeps the scene)."""
    q0 = robot.state().q.copy()
    if wrist_turn_rad:
        # Any turn plus a whole turn gives the same pose: take one that keeps joint 7 within its limits.
        turns = [wrist_turn_rad + k * 2 * np.pi for k in (0, -1, 1)]
        q0[6] += next((t for t in turns if kin.q_lower[6] + 0.05 < q0[6] + t < kin.q_upper[6] - 0.05), turns[0])
    q = kin.solve_ik(T_base_ee, q0).q
    robot.move_joints(q, duration_s=duration_s)


def frames_along(robot: SimRobot, camera: SimCamera, n: int) -> Iterator[tuple[RGBDFrame, RobotState]]:
    """``n`` consecutive camera ticks with the robot holding still."""
    for _ in range(n):
        robot.idle(FRAME_S)
        yield camera.capture(), robot.state()


def look_near(robot: SimRobot, camera: SimCamera, pipe: SpatialPipeline, kin: Fr3Kinematics, c_base: np.ndarray,
              yaws: tuple[float, ...] = NEAR_VIEW_YAWS[:1], frames: int = 3, standoff_m: float = 0.05) -> SceneGraph:
    """Fold ``frames`` frames with the tool ``standoff_m`` over ``c_base`` at each wrist yaw in turn.

    Each look starts and ends 10 cm higher with the wrist at yaw 0 (those moves are not folded); the
    wrist turns up there, joint 7 turning rather than the arm flipping. A joint-space move from a
    turned wrist straight to the next part swept the fingers through a plug on the way."""
    graph = None
    for yaw in yaws:
        hover = c_base[2] + standoff_m + 0.10
        move_to(robot, kin, tool_down(c_base[0], c_base[1], hover, 0.0))
        if yaw:  # joint 7 turns against the base yaw (the tool points down)
            move_to(robot, kin, tool_down(c_base[0], c_base[1], hover, yaw), wrist_turn_rad=-yaw)
        move_to(robot, kin, tool_down(c_base[0], c_base[1], c_base[2] + standoff_m, yaw))
        for frame, state in frames_along(robot, camera, frames):
            graph = pipe.update(frame, state)
        move_to(robot, kin, tool_down(c_base[0], c_base[1], hover, yaw))
        if yaw:
            move_to(robot, kin, tool_down(c_base[0], c_base[1], hover, 0.0), wrist_turn_rad=yaw)
    assert graph is not None
    return graph


def survey(robot: SimRobot, camera: SimCamera, pipe: SpatialPipeline, poses: tuple[np.ndarray, ...] = SURVEY,
           frames_per_pose: int = 2) -> SceneGraph:
    kin = Fr3Kinematics()
    graph = None
    for T in poses:
        move_to(robot, kin, T)
        for frame, state in frames_along(robot, camera, frames_per_pose):
            graph = pipe.update(frame, state)
    assert graph is not None
    return graph
