"""``progvlm edge``: start the edge node on a robot and camera backend.

    progvlm edge --robot sim --task connector-docking --seed 3 --connect tcp/127.0.0.1:7447
    progvlm edge --robot franky --robot-arg host=172.16.0.2 --camera realsense --config deploy/edge.json5
    progvlm edge --robot sim --task truss-assembly --scene-camera sim-fixed --connect tcp/127.0.0.1:7447

Backends come from the string-keyed registries in :mod:`progvlm.edge.interfaces` (imported
lazily); the node's I/O contract is in :mod:`progvlm.edge.node`, its two clocks in
:mod:`progvlm.edge.loops`.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from contextlib import nullcontext
from pathlib import Path
from typing import Any

from progvlm.common.bus import Bus
from progvlm.common.cliargs import add_session_args, session_settings
from progvlm.common.errors import ProgvlmError
from progvlm.edge.control.config import at_dynamics
from progvlm.edge.control.executor import Executor
from progvlm.edge.interfaces import CAMERAS, ROBOTS
from progvlm.edge.loops import LockstepLoop, WallClockLoop
from progvlm.edge.node import EdgeNode
from progvlm.edge.spatial.config import SpatialConfig
from progvlm.edge.spatial.masks import SEGMENTERS
from progvlm.edge.spatial.pipeline import SpatialPipeline
from progvlm.edge.spatial.warmup import warm_up

log = logging.getLogger("progvlm.edge")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="progvlm edge", description=__doc__.split("\n\n")[0])
    p.add_argument("--robot", default="sim", help=f"robot backend ({', '.join(ROBOTS.names())})")
    p.add_argument("--camera", default=None, help="camera backend (default: same name as --robot)")
    p.add_argument("--robot-arg", action="append", default=[], metavar="K=V", help="robot backend option (repeatable)")
    p.add_argument("--camera-arg", action="append", default=[], metavar="K=V",
                   help="camera backend option (repeatable), e.g. T_ee_cam='1 0 0 0.05 ...' for realsense")
    p.add_argument("--scene-camera", default=None, metavar="NAME",
                   help="a camera fixed in the base frame whose frames are folded in beside --camera's, e.g. "
                        "sim-fixed (default: none)")
    p.add_argument("--scene-camera-arg", action="append", default=[], metavar="K=V",
                   help="scene camera backend option (repeatable)")
    p.add_argument("--task", default=None, help="sim backend: task name (shorthand for --robot-arg task=...)")
    p.add_argument("--seed", type=int, default=None, help="sim backend: seed (shorthand for --robot-arg seed=...)")
    p.add_argument("--name", default="fr3", help="robot name in the key expressions (default fr3)")
    p.add_argument("--instruction", default="", help="task instruction for the labeler (default: from the cloud's memory)")
    p.add_argument("--clock", choices=("auto", "lockstep", "wall"), default="auto",
                   help="lockstep: goals and observations on one loop, for a simulator whose time advances only "
                        "inside commands; wall: as on hardware; auto (default): lockstep when the robot backend "
                        "says so (the sim backend does)")
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many wall seconds (0: until signalled)")
    p.add_argument("--no-dual-layer", action="store_true",
                   help="ablation: objects as centroid points only (no zones, envelopes or component voxels)")
    p.add_argument("--mask", default=SpatialConfig().mask, choices=SEGMENTERS.names(),
                   help="instance masks: rgbd (made here from colour and depth) or oracle (the camera's own; "
                        "in the simulator the renderer's segmentation, for ablations only); default %(default)s")
    p.add_argument("--memory-dir", type=Path, default=None,
                   help="keep the cloud owner's task memory image here too, so an edge restart keeps it")
    p.add_argument("--dynamics-factor", type=float, default=None,
                   help="fraction of the FR3's velocity, acceleration and jerk limits for coarse motion (default: "
                        "the conservative ControlConfig, 0.3 of the joint limits and 0.25 m/s at the tool)")
    p.add_argument("--log-level", default="INFO")
    add_session_args(p)
    return p


def _options(items: list[str]) -> dict[str, Any]:
    kw: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise ProgvlmError(f"backend options must be KEY=VALUE, got {item!r}")
        kw[key] = int(value) if value.lstrip("-").isdigit() else value
    return kw


def _backend_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    kw = _options(args.robot_arg)
    if args.task is not None:
        kw["task"] = args.task
    if args.seed is not None:
        kw["seed"] = args.seed
    return kw


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(asctime)s edge %(levelname)s %(message)s")
    robot = ROBOTS.resolve(args.robot)(**_backend_kwargs(args))
    camera = CAMERAS.resolve(args.camera or args.robot)(**_options(args.camera_arg))
    scene_camera = (CAMERAS.resolve(args.scene_camera)(**_options(args.scene_camera_arg))
                    if args.scene_camera else None)
    instruction = args.instruction or str(getattr(robot, "instruction", "") or "")
    lockstep = args.clock == "lockstep" or (args.clock == "auto" and robot.time_in_commands_only)
    if lockstep and not robot.time_in_commands_only:
        raise ProgvlmError(f"--clock lockstep needs a robot whose time advances only inside commands; "
                           f"{args.robot!r} runs on the wall clock")
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    deadline = time.monotonic() + args.duration if args.duration > 0 else None
    # Compile or load the perception kernels now, not on the first frame the control loop waits for.
    log.info("spatial kernels ready in %.1f s", warm_up())
    with robot, camera, scene_camera or nullcontext(), Bus(session_settings(args), clock=camera.now_ns) as bus:
        pipeline = SpatialPipeline(SpatialConfig(dual_layer=not args.no_dual_layer, mask=args.mask),
                                   instruction=instruction)
        control = at_dynamics(args.dynamics_factor) if args.dynamics_factor else None
        node = EdgeNode(bus, args.name, robot, camera, pipeline, Executor(robot, control),
                        instruction=instruction, inline_goals=lockstep,
                        memory_dir=args.memory_dir, scene_camera=scene_camera).start()
        loop = LockstepLoop(node) if lockstep else WallClockLoop(node)
        log.info("edge up: robot=%s camera=%s clock=%s keys=%s", args.robot, args.camera or args.robot,
                 "lockstep" if lockstep else "wall", node.keys.all)
        try:
            loop.run(stop, until=(lambda _n: time.monotonic() > deadline) if deadline else None)
        except KeyboardInterrupt:
            pass
        finally:
            node.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
