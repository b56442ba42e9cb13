"""``progvlm bench masks``: the edge's own instance masks against the renderer's segmentation.

    MUJOCO_GL=egl nice -n 5 progvlm bench masks --json
    progvlm bench masks --tasks family --seeds 0-49 --segmenter rgbd

Per task and seed, frames at two kinds of view: ``home`` (the arm where every episode starts) and
``near`` (the tool 5 cm over the top of each target and fixture, as the fine phase sees them). Each
frame is segmented by ``--segmenter`` (one instance per scene, so ids track across its frames) and
each true instance of at least 40 pixels scored by its IoU to its best-matching segment
(:func:`~progvlm.sim.perception_scoring.mask_ious`). Reported: median and 10th percentile per task
and view kind, and the per-frame CPU cost (``time.process_time``) against ``oracle`` (which only
passes the camera's mask on). Ground truth places the arm and scores; the segmenter never sees it.
Development seeds only: family seeds >= 10,000 are refused.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import numpy as np
from progvlm.bench import parse_seeds
from progvlm.edge.control.kinematics import Fr3Kinematics
from progvlm.edge.interfaces import RGBDFrame
from progvlm.edge.spatial.masks import SEGMENTERS, Segmenter
from progvlm.sim import scoring
from progvlm.sim.devices import make_sim
from progvlm.sim.perception_scoring import mask_ious
from progvlm.sim.survey import frames_along, move_to, tool_down
from progvlm.sim.tasks import check_seeds

DEFAULT_SEEDS = {"connector-docking": "0-19", "truss-assembly": "0-19", "family": "0-49"}
NEAR_STANDOFF_M = 0.05


def views(task: str, seed: int, frames: int) -> list[tuple[str, RGBDFrame]]:
    """The frames of one scene: ``frames`` at home, then ``frames`` over each target and fixture."""
    robot, camera = make_sim(task, seed)
    out: list[tuple[str, RGBDFrame]] = []
    with robot, camera:
        kin = Fr3Kinematics()
        out += [("home", f) for f, _ in frames_along(robot, camera, frames)]
        objects = {o.name: o for o in robot.world.scene.objects}
        for name, pose in scoring.object_poses(robot.world).items():
            if objects[name].role == "distractor":
                continue
            c = pose.center_base
            top = c[2] + objects[name].size_m[2] / 2
            move_to(robot, kin, tool_down(c[0], c[1], top + NEAR_STANDOFF_M + 0.10))
            move_to(robot, kin, tool_down(c[0], c[1], top + NEAR_STANDOFF_M))
            out += [("near", f) for f, _ in frames_along(robot, camera, frames)]
    return out


def score(segmenter: Segmenter, frames: list[tuple[str, RGBDFrame]]) -> tuple[dict[str, list[float]], list[float]]:
    """IoUs per view kind and CPU seconds per frame of ``segmenter`` over one scene's frames, in order."""
    segmenter.reset()
    ious: dict[str, list[float]] = {"home": [], "near": []}
    cost: list[float] = []
    for kind, frame in frames:
        t0 = time.process_time()
        mask = segmenter.segment(frame)
        cost.append(time.process_time() - t0)
        assert frame.mask is not None
        ious[kind] += list(mask_ious(mask, frame.mask).values())
    return ious, cost


def _stats(values: list[float]) -> dict[str, float | int]:
    if not values:
        return {"n": 0, "median": float("nan"), "p10": float("nan")}
    a = np.asarray(values)
    return {"n": len(a), "median": float(np.median(a)), "p10": float(np.percentile(a, 10))}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="progvlm bench masks", description=__doc__.splitlines()[0].replace("``", ""))
    ap.add_argument("--tasks", default=",".join(DEFAULT_SEEDS), help="comma list of tasks")
    ap.add_argument("--seeds", default=None, help="a range a-b or a comma list (default: 0-19, the family 0-49)")
    ap.add_argument("--segmenter", default="rgbd", choices=SEGMENTERS.names())
    ap.add_argument("--frames", type=int, default=1, help="frames per view (consecutive camera ticks)")
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    args = ap.parse_args(argv)
    t_wall = time.time()
    result: dict[str, Any] = {"segmenter": args.segmenter, "frames_per_view": args.frames, "tasks": {}}
    for task in args.tasks.split(","):
        seeds = parse_seeds(args.seeds or DEFAULT_SEEDS.get(task, "0-19"))
        check_seeds(task, seeds)
        seg, oracle = SEGMENTERS.resolve(args.segmenter)(), SEGMENTERS.resolve("oracle")()
        ious: dict[str, list[float]] = {"home": [], "near": []}
        cost: list[float] = []
        cost_oracle: list[float] = []
        for seed in seeds:
            frames = views(task, seed, args.frames)
            r, c = score(seg, frames)
            _, c_o = score(oracle, frames)
            for kind in ious:
                ious[kind] += r[kind]
            cost += c
            cost_oracle += c_o
            print(f"{task} seed {seed}: home {np.median(r['home']) if r['home'] else float('nan'):.3f} "
                  f"near {np.median(r['near']) if r['near'] else float('nan'):.3f} (median IoU), "
                  f"{1e3 * np.mean(c):.1f} ms/frame", flush=True)
        st = {kind: _stats(v) for kind, v in ious.items()} | {"all": _stats(ious["home"] + ious["near"])}
        ms, ms_oracle = 1e3 * float(np.mean(cost)), 1e3 * float(np.mean(cost_oracle))
        seeds_text = args.seeds or DEFAULT_SEEDS.get(task, "0-19")
        result["tasks"][task] = st | {"seeds": seeds_text, "cpu_ms_per_frame": ms, "oracle_cpu_ms_per_frame": ms_oracle,
                                      "frames": len(cost)}
        print(f"{task} seeds {seeds_text}: IoU median / p10  " + "  ".join(
            f"{k} {st[k]['median']:.3f} / {st[k]['p10']:.3f}" for k in ("home", "near", "all"))
              + f"; {ms:.1f} ms/frame ({args.segmenter}) vs {ms_oracle:.3f} (oracle), {len(cost)} frames", flush=True)
    result["wall_s"] = time.time() - t_wall
    if args.json:
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
