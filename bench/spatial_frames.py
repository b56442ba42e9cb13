"""The frames ``progvlm bench spatial`` measures on, and where they came from.

    frames = record_sim("truss-assembly", seed=0)        # the simulator's wrist camera, now (needs progvlm[sim])
    save(frames, Path("rec.npz")); frames = load(Path("rec.npz"))
    frames = synthetic(n_objects=8, n_frames=40)         # analytic boxes, no simulator
    frames = choose(path=None)                           # what `progvlm bench spatial` measures by default

Every :class:`FrameSet` carries ``source``, a small JSON-able dict (``kind`` is ``sim``, ``file``
or ``synthetic``, plus what reproduces it: task and seed, path, object count), which the bench
prints and puts in its JSON. A recording on disk holds the frames, the robot states and the
instruction, so a bench on a machine without the simulator can read one.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from progvlm.edge.interfaces import GripperState, RGBDFrame, RobotState
from progvlm.edge.spatial.synthetic import Box, Cylinder, ee_looking_down, frame_and_state

Frames = list[tuple[RGBDFrame, RobotState]]
SYNTHETIC_INSTRUCTION = "Insert the long red truss bar into the left slot."


@dataclass(frozen=True)
class FrameSet:
    frames: Frames
    instruction: str
    source: dict[str, Any]

    def describe(self) -> str:
        """One line naming the frames: kind, how to get them again, count and size."""
        src = self.source
        how = {"sim": lambda: f"recorded now from the simulator: {src['task']} seed {src['seed']}, "
                              f"{src['poses']} survey poses x {src['frames_per_pose']} frames",
               "file": lambda: f"recording {src['path']}",
               "synthetic": lambda: f"synthetic: {src['objects']} boxes on a table ({src.get('reason', 'asked for')})"}
        n = src["n_frames"]
        return f"{how[src['kind']]()}; {n} frame{'' if n == 1 else 's'} {src['width']}x{src['height']}"


def sim_available() -> bool:
    """Whether the simulator can be imported here (``progvlm[sim]`` installed)."""
    return importlib.util.find_spec("mujoco") is not None and importlib.util.find_spec("franky_sim") is not None


def _sized(frames: Frames, source: dict[str, Any]) -> dict[str, Any]:
    f0 = frames[0][0]
    return source | {"n_frames": len(frames), "width": f0.width, "height": f0.height}


def record_sim(task: str = "truss-assembly", seed: int = 0, frames_per_pose: int = 20,
               poses: int | None = None) -> FrameSet:
    """Drive the simulated arm through the survey poses (:mod:`progvlm.sim.survey`), ``frames_per_pose``
    wrist frames at each, the wrist swaying a few degrees so consecutive frames differ as on a real arm."""
    from progvlm.edge.control.kinematics import Fr3Kinematics
    from progvlm.sim.devices import make_sim
    from progvlm.sim.survey import SURVEY, frames_along, move_to

    survey_poses = SURVEY[:poses] if poses is not None else SURVEY
    robot, camera = make_sim(task, seed)
    out: Frames = []
    with robot, camera:
        kin = Fr3Kinematics()
        for T_base_ee in survey_poses:
            move_to(robot, kin, T_base_ee)
            q0 = robot.state().q
            for k, (frame, state) in enumerate(frames_along(robot, camera, frames_per_pose)):
                robot.servo_joints(q0 + np.array([0.03 * np.sin(k / 4), 0.02 * np.sin(k / 5), 0, 0, 0, 0, 0]))
                out.append((frame, state))
        instruction = robot.world.scene.instruction
    source = {"kind": "sim", "task": task, "seed": seed, "poses": len(survey_poses), "frames_per_pose": frames_per_pose}
    return FrameSet(out, instruction, _sized(out, source))


def save(frames: FrameSet, path: Path) -> None:
    """Write the frames, robot states and instruction as one compressed .npz."""
    rows = frames.frames
    f0 = rows[0][0]
    np.savez_compressed(
        path, K=f0.K, T_ee_cam=f0.T_ee_cam, instruction=np.array(frames.instruction),
        rgb=np.stack([f.rgb for f, _ in rows]), depth_m=np.stack([f.depth_m for f, _ in rows]),
        mask=np.stack([f.mask if f.mask is not None else np.zeros(f.depth_m.shape, np.int32) for f, _ in rows]),
        T_base_ee=np.stack([f.T_base_ee if f.T_base_ee is not None else s.T_base_ee for f, s in rows]),
        q=np.stack([s.q for _, s in rows]), width=np.array([s.gripper.width_m for _, s in rows]),
        stamp_ns=np.array([f.stamp_ns for f, _ in rows], dtype=np.int64),
        seq=np.array([f.seq for f, _ in rows], dtype=np.int64),
    )


def load(path: Path) -> FrameSet:
    """A recording written by :func:`save` (recordings without joint angles load with q = 0)."""
    with np.load(path) as npz:  # NpzFile decompresses on every access: read each array once
        data = {k: npz[k] for k in npz.files}
    out: Frames = []
    for k in range(len(data["seq"])):
        T = data["T_base_ee"][k]
        stamp_ns = int(data["stamp_ns"][k])
        frame = RGBDFrame(rgb=data["rgb"][k], depth_m=data["depth_m"][k], K=data["K"], T_ee_cam=data["T_ee_cam"],
                          stamp_ns=stamp_ns, seq=int(data["seq"][k]), mask=data["mask"][k], T_base_ee=T)
        q = data["q"][k] if "q" in data else np.zeros(7)
        state = RobotState(q=q, dq=np.zeros(7), T_base_ee=T, wrench_ee=np.zeros(6),
                           gripper=GripperState(width_m=float(data["width"][k])), stamp_ns=stamp_ns)
        out.append((frame, state))
    return FrameSet(out, str(data["instruction"]), _sized(out, {"kind": "file", "path": str(path)}))


def synthetic(n_objects: int, n_frames: int, seed: int = 0, reason: str | None = None) -> FrameSet:
    """``n_objects`` boxes scattered on a table, 640x480, the camera drifting a few cm."""
    rng = np.random.default_rng(seed)
    colours = [(204, 31, 26), (31, 71, 204), (40, 160, 60), (220, 200, 30), (140, 140, 145)]
    objs: list[Box | Cylinder] = []
    side = int(np.ceil(np.sqrt(n_objects)))
    pitch = 0.42 / side
    for k in range(n_objects):
        i, j = divmod(k, side)
        half = (rng.uniform(0.2, 0.4) * pitch, rng.uniform(0.1, 0.2) * pitch, rng.uniform(0.008, 0.02))
        objs.append(Box((0.30 + (i + 0.5) * pitch, -0.21 + (j + 0.5) * pitch, half[2]), half,
                        float(rng.uniform(-np.pi, np.pi)), colours[k % len(colours)]))
    T_ee_cam = np.eye(4)
    out: Frames = []
    for f in range(n_frames):
        T = ee_looking_down(0.51 + 0.01 * np.sin(f / 5), 0.01 * np.cos(f / 7), 0.45)
        out.append(frame_and_state(objs, T, T_ee_cam, 640, 480, seq=f + 1, stamp_ns=(f + 1) * 33_333_333,
                                   noise_m=0.0005))
    source: dict[str, Any] = {"kind": "synthetic", "objects": n_objects, "seed": seed}
    if reason is not None:
        source["reason"] = reason
    return FrameSet(out, SYNTHETIC_INSTRUCTION, _sized(out, source))


def choose(path: Path | None = None, synthetic_only: bool = False, save_to: Path | None = None,
           task: str = "truss-assembly", seed: int = 0, frames_per_pose: int = 20) -> FrameSet:
    """The recording at ``path``; else synthetic frames if asked; else the simulator's, recorded now
    (and saved to ``save_to``); else, with no simulator installed, synthetic frames that say why."""
    if path is not None:
        return load(path)
    if synthetic_only:
        return synthetic(8, 40)
    if sim_available():
        recorded = record_sim(task, seed, frames_per_pose)
        if save_to is not None:
            save(recorded, save_to)
        return recorded
    return synthetic(8, 40, reason="the simulator is not installed (progvlm[sim]) and no recording was given")
