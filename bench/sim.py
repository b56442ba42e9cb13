"""``progvlm bench sim``: simulator speed, physics+control and rendering, in one run.

    progvlm bench sim --task truss-assembly --seconds 5 --json

Measures, on this machine:

* the real-time factor of physics + joint control without rendering: ``SimRobot.servo_joints``
  at 1 kHz tracking a slow sinusoid for ``--seconds`` of sim time (goal >= 10x), against
  wall time and against this process's CPU time (robust when other jobs share the CPUs);
* one bare ``mj_step`` (microseconds), for reference;
* one wrist frame at 640x480 (RGB + depth with noise + instance mask), in milliseconds.

Prints human-readable lines; with ``--json`` the last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import mujoco
import numpy as np
from progvlm.sim.camera import SimCamera
from progvlm.sim.robot import SimRobot
from progvlm.sim.tasks import task_names
from progvlm.sim.world import Q_HOME, CameraConfig, World, WorldConfig


def bench(task: str, seconds: float, width: int, height: int, frames: int,
          timestep_s: float = 0.001) -> dict[str, float | int | str]:
    config = WorldConfig(timestep_s=timestep_s, camera=CameraConfig(width=width, height=height))
    world = World(task, 0, config=config)
    robot = SimRobot(world=world)
    with robot:
        n = int(round(seconds / robot.control_period_s()))
        amp = np.array([0.2, 0.15, 0.2, 0.2, 0.3, 0.2, 0.4])
        t0, c0 = time.perf_counter(), time.process_time()
        for k in range(n):
            t = k * robot.control_period_s()
            robot.servo_joints(Q_HOME + amp * np.sin(2 * np.pi * 0.25 * t))
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        rtf = seconds / wall
        t0 = time.perf_counter()
        for _ in range(1000):
            mujoco.mj_step(world.model, world.data)
        step_us = (time.perf_counter() - t0) / 1000 * 1e6
    camera = SimCamera(world=world)
    with camera:
        camera.capture()  # warm-up: context and shader compilation
        t0 = time.perf_counter()
        for _ in range(frames):
            camera.capture()
        frame_ms = (time.perf_counter() - t0) / frames * 1e3
    return {
        "task": task, "sim_seconds": seconds, "wall_seconds": round(wall, 3), "realtime_factor": round(rtf, 2),
        "realtime_factor_cpu": round(seconds / max(cpu, 1e-9), 2), "load_avg_1min": round(os.getloadavg()[0], 2),
        "physics_step_us": round(step_us, 1), "control_period_ms": robot.control_period_s() * 1e3,
        "frame_width": width, "frame_height": height, "frame_ms": round(frame_ms, 1),
        "gl_backend": _gl_backend(),
    }


def _gl_backend() -> str:
    return os.environ.get("MUJOCO_GL", "egl")


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="progvlm bench sim", description=__doc__.split("\n")[0].replace("``", ""))
    parser.add_argument("--task", default="truss-assembly", choices=task_names())
    parser.add_argument("--seconds", type=float, default=5.0, help="sim time for the physics+control run")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--timestep-ms", type=float, default=1.0, help="physics step = control period (1 or 2)")
    parser.add_argument("--json", action="store_true", help="end with one JSON line")
    args = parser.parse_args(argv)
    r = bench(args.task, args.seconds, args.width, args.height, args.frames, args.timestep_ms * 1e-3)
    print(f"task {r['task']}: physics+control {r['sim_seconds']} s sim in {r['wall_seconds']} s wall "
          f"-> real-time factor {r['realtime_factor']}x (goal >= 10x); "
          f"{r['realtime_factor_cpu']}x per CPU second (load average {r['load_avg_1min']} on {os.cpu_count()} CPUs)")
    print(f"physics step {r['physics_step_us']} us (control period {r['control_period_ms']} ms)")
    print(f"wrist frame {r['frame_width']}x{r['frame_height']} RGB+depth+mask: {r['frame_ms']} ms "
          f"({r['gl_backend']})")
    if args.json:
        print(json.dumps(r))
    return 0
