"""``progvlm bench near-zone``: near-zone envelope centre error of the receptacle and the plug over seeds.

    MUJOCO_GL=egl nice -n 5 progvlm bench near-zone --seeds 0-19 --yaws 0,180 [--json]

Scored against the simulator's geometry (:mod:`progvlm.sim.perception_scoring`). The viewing
protocol is ``test_spatial_sim.py::test_near_zone_receptacle_bore_and_plug``'s: one survey frame,
then for each part ``frames`` frames with the tool 5 cm over its centre at each wrist
yaw in turn (:func:`progvlm.sim.survey.look_near`; at 180 the camera, 65 mm behind the tool, looks from the
opposite side). The error is reported after each view; ``--no-fuse`` fits each view alone, as the
pipeline did before :mod:`~progvlm.edge.spatial.view_union`. Ground truth is read only to place
the arm over the part (as the test does) and to score.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np
from progvlm.bench import parse_seeds
from progvlm.edge.control.kinematics import Fr3Kinematics
from progvlm.edge.spatial.config import SpatialConfig, ViewUnionConfig
from progvlm.edge.spatial.pipeline import SpatialPipeline
from progvlm.sim import scoring
from progvlm.sim.devices import make_sim
from progvlm.sim.perception_scoring import envelope_centre
from progvlm.sim.survey import SURVEY, look_near, survey


def measure(seed: int, yaws: tuple[float, ...], frames: int, fuse: bool = True) -> dict[str, list[float]]:
    robot, camera = make_sim("connector-docking", seed)
    out: dict[str, list[float]] = {}
    with robot, camera:
        config = SpatialConfig(views=ViewUnionConfig(fuse_envelopes=fuse))
        pipe = SpatialPipeline(config, instruction=robot.world.scene.instruction)
        survey(robot, camera, pipe, poses=SURVEY[:1], frames_per_pose=1)
        kin = Fr3Kinematics()
        poses = scoring.object_poses(robot.world)
        for name in ("receptacle", "plug"):
            c = poses[name].center_base
            errs = []
            for yaw in yaws:
                graph = look_near(robot, camera, pipe, kin, c, (yaw,), frames)
                obj = next((o for o in graph.objects if o.zone == "near" and name in o.category), None)
                if obj is None:  # the test would fail here: say what the pipeline saw instead
                    print(f"seed {seed} {name} yaw {yaw:.2f}: no near {name}; saw",
                          [(o.category, o.zone, np.round(o.mean, 3).tolist()) for o in graph.objects])
                    errs.append(float("nan"))
                    continue
                errs.append(float(np.linalg.norm(obj.mean - envelope_centre(robot.world, name))) * 1e3)
            out[name] = errs
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="progvlm bench near-zone", description=__doc__.splitlines()[0].replace("``", ""))
    ap.add_argument("--seeds", default="0-19", help="a range a-b (inclusive) or a comma list")
    ap.add_argument("--yaws", default="0,180", help="wrist yaws of the near looks at each part, deg, in order")
    ap.add_argument("--frames", type=int, default=3)
    ap.add_argument("--no-fuse", action="store_true", help="fit each near-zone view alone (as before the view union)")
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    args = ap.parse_args(argv)
    seeds = parse_seeds(args.seeds)
    yaws = tuple(float(np.radians(float(y))) for y in args.yaws.split(","))
    rows: dict[str, list[list[float]]] = {"receptacle": [], "plug": []}
    t0 = time.time()
    for seed in seeds:
        r = measure(seed, yaws, args.frames, not args.no_fuse)
        for name, errs in r.items():
            rows[name].append(errs)
        print(f"seed {seed:2d}: " + "  ".join(f"{n} " + " -> ".join(f"{e:.2f}" for e in r[n]) for n in r) + " mm",
              flush=True)
    summary: dict[str, list[dict[str, float | int]]] = {}
    for name, table in rows.items():
        arr = np.array(table)
        summary[name] = []
        for v in range(arr.shape[1]):
            col = arr[:, v]
            unseen = int(np.isnan(col).sum())
            mean, worst = (float(np.nanmean(col)), float(np.nanmax(col))) if unseen < len(col) else (math.nan, math.nan)
            summary[name].append({"view": v + 1, "mean_mm": mean, "max_mm": worst, "not_seen": unseen})
            print(f"{name} after view {v + 1}: mean {mean:.2f} max {worst:.2f} mm "
                  f"(seeds {args.seeds}, {unseen} not seen in the near zone)")
    wall_s = time.time() - t0
    print(f"{wall_s:.0f} s")
    if args.json:
        print(json.dumps({"seeds": seeds, "yaws_deg": args.yaws, "frames": args.frames, "fuse": not args.no_fuse,
                          "centre_error_by_view": summary, "per_seed_mm": rows, "wall_s": wall_s}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
