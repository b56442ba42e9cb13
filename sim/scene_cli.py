"""``progvlm scene``: write pictures of a task so a person can see it.

    progvlm scene --task truss-assembly --seed 0 --out runs/scene_truss

Writes into ``--out``:

* ``scene_rgb.png``  -- the fixed scene camera (with shadows);
* ``closeup_rgb.png`` -- a close-up of the first fixture (receptacle / left slot);
* ``wrist_rgb.png``  -- the wrist camera's colour image;
* ``wrist_depth.png`` -- wrist depth as 16-bit PNG in units of 0.1 mm (0 = no return);
* ``wrist_depth_vis.png`` -- the same, colour-mapped for eyes;
* ``wrist_mask.png`` -- the class-agnostic instance ids as 16-bit PNG (0 = none);
* ``wrist_mask_vis.png`` -- the ids in arbitrary colours.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import numpy.typing as npt
from PIL import Image
from progvlm.common.errors import ConfigError
from progvlm.sim.camera import SimCamera
from progvlm.sim.depth_noise import DepthNoiseConfig
from progvlm.sim.render import CameraRenderer
from progvlm.sim.tasks import check_seeds, task_names
from progvlm.sim.world import CameraConfig, World, WorldConfig


def depth_to_vis(depth_m: npt.NDArray[np.float32]) -> npt.NDArray[np.uint8]:
    """Near = yellow, far = dark blue, no return = black."""
    valid = depth_m > 0
    out = np.zeros((*depth_m.shape, 3), dtype=np.uint8)
    if not valid.any():
        return out
    lo, hi = np.percentile(depth_m[valid], [1, 99])
    t = np.clip((depth_m - lo) / max(hi - lo, 1e-6), 0.0, 1.0)
    colour = np.stack([1.0 - 0.8 * t, 0.9 - 0.7 * t, 0.2 + 0.4 * t], axis=-1)
    out[valid] = (255 * colour[valid]).astype(np.uint8)
    return out


def mask_to_vis(mask: npt.NDArray[np.int32]) -> npt.NDArray[np.uint8]:
    ids = np.unique(mask[mask > 0])
    palette = np.random.default_rng(7).integers(60, 255, size=(len(ids), 3)).astype(np.uint8)
    out = np.zeros((*mask.shape, 3), dtype=np.uint8)
    for i, c in zip(ids, palette, strict=True):
        out[mask == i] = c
    return out


def write_scene(task: str, seed: int, out: Path, width: int = 640, height: int = 480, noise: bool = True) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    world = World(task, seed, config=WorldConfig(camera=CameraConfig(width=width, height=height)))
    camera = SimCamera(world=world, noise=None if noise else DepthNoiseConfig(enabled=False))
    with camera:
        frame = camera.capture()
    scene = CameraRenderer(world.model, "scene_cam", 960, 720, pretty=True)
    try:
        scene.update(world.data)
        scene_rgb = scene.render_rgb()
        fixture = next(o for o in world.scene.objects if o.role == "fixture")
        distance = min(2.5 * max(fixture.size_m[:2]), 0.22)
        scene.look_at(world.body_pose(fixture.name)[:3, 3] + [0.0, 0.0, 0.01], distance, 150.0, -50.0)
        scene.update(world.data)
        closeup_rgb = scene.render_rgb()
    finally:
        scene.close()
    depth_units = np.clip(np.round(frame.depth_m * 1e4), 0, 65535).astype(np.uint16)
    assert frame.mask is not None
    images: dict[str, npt.NDArray[np.generic]] = {
        "scene_rgb.png": scene_rgb,
        "closeup_rgb.png": closeup_rgb,
        "wrist_rgb.png": frame.rgb,
        "wrist_depth.png": depth_units,
        "wrist_depth_vis.png": depth_to_vis(frame.depth_m),
        "wrist_mask.png": frame.mask.astype(np.uint16),
        "wrist_mask_vis.png": mask_to_vis(frame.mask),
    }
    paths = []
    for name, img in images.items():
        path = out / name
        Image.fromarray(img).save(path)
        paths.append(path)
    return paths


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="progvlm scene", description=__doc__.split("\n")[0].replace("``", ""))
    parser.add_argument("--task", required=True, choices=task_names())
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--no-noise", action="store_true", help="write the ideal rendered depth")
    parser.add_argument("--held-out", action="store_true", help="allow a held-out family seed (>= 10000)")
    args = parser.parse_args(argv)
    try:
        check_seeds(args.task, [args.seed], held_out=args.held_out)
    except ConfigError as e:
        parser.error(str(e))
    for path in write_scene(args.task, args.seed, args.out, args.width, args.height, noise=not args.no_noise):
        print(path)
    return 0
