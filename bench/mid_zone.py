"""``progvlm bench mid-zone``: SLPC, mid-zone envelope centre error and relation classes over seeds.

    MUJOCO_GL=egl nice -n 5 progvlm bench mid-zone --seeds 0-9 [--json]

Scored against the simulator's geometry (:mod:`progvlm.sim.perception_scoring`). The protocol is
``test_spatial_sim.py::test_slpc_and_mid_zone_centres``'s, per seed and task: the
survey (:func:`progvlm.sim.survey.survey`), then SLPC (1 cm), the centre error of every matched object whose
track is in the mid zone, and whether each pair's relation class (directional metric) agrees with
the simulator's contact state. Ground truth is read only after the survey, to score.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from progvlm.bench import parse_seeds
from progvlm.common.errors import ConfigError
from progvlm.edge.spatial.pipeline import SpatialPipeline
from progvlm.sim import scoring
from progvlm.sim.devices import make_sim
from progvlm.sim.perception_scoring import envelope_centre, match_objects, relation_agreement
from progvlm.sim.survey import survey


def measure(task: str, seed: int) -> tuple[float, list[float], int, int]:
    """SLPC, mid-zone centre errors (m), relation pairs that agree, pairs."""
    robot, camera = make_sim(task, seed)
    with robot, camera:
        pipe = SpatialPipeline(instruction=robot.world.scene.instruction)
        graph = survey(robot, camera, pipe)
        pred = [(o.category, o.mean) for o in graph.objects if o.task_relevant]
        slpc = scoring.score_slpc(pred, scoring.slpc_ground_truth(robot.world), tol_m=0.01)
        ids = match_objects(robot.world, graph)
        objs = {o.id: o for o in graph.objects}
        errs = [float(np.linalg.norm(objs[oid].mean - envelope_centre(robot.world, name)))
                for name, oid in ids.items() if objs[oid].zone == "mid" and objs[oid].n_points > 0]
        agree, total = relation_agreement(robot.world, graph, ids)
        return slpc, errs, agree, total


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="progvlm bench mid-zone", description=__doc__.splitlines()[0].replace("``", ""))
    ap.add_argument("--seeds", default="0-9", help="a range a-b (inclusive) or a comma list")
    ap.add_argument("--tasks", default="connector-docking,truss-assembly")
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    args = ap.parse_args(argv)
    seeds = parse_seeds(args.seeds)
    t0 = time.perf_counter()
    report: dict[str, dict[str, object]] = {}
    for task in args.tasks.split(","):
        slpcs, errs, agree, total, unplaced = [], [], 0, 0, []
        for seed in seeds:
            try:
                s, e, a, t = measure(task, seed)
            except ConfigError:  # the sim could not place this seed's clutter
                print(f"{task} seed {seed}: not placed")
                unplaced.append(seed)
                continue
            slpcs.append(s)
            errs += e
            agree, total = agree + a, total + t
            print(f"{task} seed {seed}: SLPC {s:.2f}, mid-zone centres {', '.join(f'{1e3 * x:.2f}' for x in e)} mm")
        report[task] = {"seeds": len(slpcs), "not_placed": unplaced, "slpc_mean": float(np.mean(slpcs)),
                        "mid_centre_mean_mm": 1e3 * float(np.mean(errs)), "mid_centre_max_mm": 1e3 * float(np.max(errs)),
                        "mid_objects": len(errs), "relations_agree": agree, "relation_pairs": total}
        print(f"{task}: SLPC mean {np.mean(slpcs):.3f} over {len(slpcs)} seeds; mid-zone centre mean "
              f"{1e3 * np.mean(errs):.2f} mm, max {1e3 * np.max(errs):.2f} mm ({len(errs)} objects); "
              f"relation classes agree {agree}/{total}")
    wall_s = time.perf_counter() - t0
    print(f"{wall_s:.0f} s")
    if args.json:
        print(json.dumps({"seeds": seeds, "tasks": report, "wall_s": wall_s}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
