"""A sim+edge process whose scoring ground truth is garbage for the whole episode (test helper).

Every ground-truth accessor of :mod:`progvlm.sim.scoring` is replaced by one that records who
called it and answers nonsense: poses shifted 7 cm and turned, labels swapped, every goal
"seated". Only after the episode loop, when the harness scores, are the real accessors put
back, so the success check reads MuJoCo's state uncorrupted. ``callers.json`` lists the modules
that called a corrupted accessor.
"""

from __future__ import annotations

import inspect
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from progvlm.sim import scoring
from progvlm.sim.episode import run_sim_edge

ACCESSORS = ("object_poses", "instance_labels", "seated_state", "seated_states", "slpc_ground_truth")


def _garbage(name: str, real: Any, callers: set[str]) -> Any:
    def corrupted(*args: Any, **kwargs: Any) -> Any:
        caller = inspect.getmodule(inspect.stack()[1].frame)
        callers.add(caller.__name__ if caller is not None else "?")
        out = real(*args, **kwargs)
        if name == "object_poses":
            names = list(out)
            return {n: replace(out[n], label=out[names[(i + 1) % len(names)]].label,
                               T_base_obj=out[n].T_base_obj @ np.diag([-1.0, -1.0, 1.0, 1.0]) + 0.07,
                               center_base=out[n].center_base + 0.07) for i, n in enumerate(names)}
        if name == "instance_labels":
            return {k: "nothing" for k in out}
        if name == "seated_state":
            return replace(out, seated=True, lateral_err_m=0.0, yaw_err_deg=0.0)
        if name == "seated_states":
            return tuple(replace(s, seated=True, lateral_err_m=0.0, yaw_err_deg=0.0) for s in out)
        return tuple(replace(p, label="garbage " + p.label[::-1], p_base=p.p_base + 0.07) for p in out)

    return corrupted


def run(spec_dict: dict[str, Any], endpoint: str, out_dir: str) -> None:
    callers: set[str] = set()
    real = {n: getattr(scoring, n) for n in ACCESSORS}
    real_check = scoring.check_success

    def check_after_episode(world: Any) -> Any:
        for n, f in real.items():  # the episode is over: score it on the real state
            setattr(scoring, n, f)
        return real_check(world)

    for n, f in real.items():
        setattr(scoring, n, _garbage(n, f, callers))
    scoring.check_success = check_after_episode
    try:
        run_sim_edge(spec_dict, endpoint, out_dir)
    finally:
        Path(out_dir, "callers.json").write_text(json.dumps(sorted(callers)))

