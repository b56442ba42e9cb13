"""Task registry: name -> builder, with seeded variations and knobs.

``build_task(name, spec, seed, **knobs)`` adds the task's objects to ``spec`` and returns
the :class:`TaskScene`. Variation is drawn from ``numpy.random.default_rng(seed)``, so a
seed fixes every placement; knobs widen or narrow the ranges (for example
``receptacle_yaw_deg=45`` for unseen, wider variations)::

    >>> from progvlm.sim.tasks import task_names, default_knobs
    >>> task_names()
    ['connector-docking', 'family', 'truss-assembly']
    >>> default_knobs("truss-assembly")["n_distractors"]
    4.0
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from types import ModuleType

import mujoco
import numpy as np
from progvlm.common.errors import ConfigError
from progvlm.sim.tasks import connector_docking, family, truss_assembly
from progvlm.sim.tasks.base import Goal, TaskObject, TaskScene

TaskBuilder = Callable[[mujoco.MjSpec, np.random.Generator, int, dict[str, float]], TaskScene]


@dataclass(frozen=True)
class TaskEntry:
    name: str
    instruction: str
    knobs: dict[str, float]
    builder: TaskBuilder


def _entry(module: ModuleType) -> TaskEntry:
    return TaskEntry(module.NAME, module.INSTRUCTION, dict(module.KNOBS), module.build)


TASKS: dict[str, TaskEntry] = {
    e.name: e for e in (_entry(connector_docking), _entry(truss_assembly), _entry(family))
}


def task_names() -> list[str]:
    return sorted(TASKS)


def _entry_for(name: str) -> TaskEntry:
    if name not in TASKS:
        raise ConfigError(f"unknown task {name!r}. Available tasks: {', '.join(task_names())}")
    return TASKS[name]


def default_knobs(name: str) -> dict[str, float]:
    return dict(_entry_for(name).knobs)


HELD_OUT_SEED_MIN = family.HELD_OUT_SEED_MIN


def check_seeds(name: str, seeds: range | list[int], held_out: bool = False) -> None:
    """Refuse held-out seeds of a task that has a held-out split (the family) unless ``held_out``:
    only ``progvlm bench tasks`` asks for them."""
    if name == family.NAME and not held_out:
        bad = [s for s in seeds if family.is_held_out(s)]
        if bad:
            raise ConfigError(
                f"seed {bad[0]} of task {name!r} is held out (seeds >= {HELD_OUT_SEED_MIN} are for evaluation "
                f"only); use a seed below {HELD_OUT_SEED_MIN}, or --held-out (progvlm bench tasks passes it)")


def build_task(name: str, spec: mujoco.MjSpec, seed: int, layout_attempt: int = 0, **knobs: float) -> TaskScene:
    """Add task ``name`` with seeded variation ``seed`` to ``spec``; unknown knobs are refused.
    ``layout_attempt`` > 0 redraws a layout that did not fit (see :class:`LayoutError`), still seeded."""
    entry = _entry_for(name)
    unknown = sorted(set(knobs) - set(entry.knobs))
    if unknown:
        raise ConfigError(f"unknown knob(s) {unknown} for task {name!r}. Available knobs: {sorted(entry.knobs)}")
    if seed < 0:
        raise ConfigError(f"seed must be >= 0, got {seed}")
    merged = {**entry.knobs, **{k: float(v) for k, v in knobs.items()}}
    rng = np.random.default_rng(seed if layout_attempt == 0 else [seed, layout_attempt])
    return entry.builder(spec, rng, seed, merged)


__all__ = [
    "HELD_OUT_SEED_MIN", "TASKS", "Goal", "TaskEntry", "TaskObject", "TaskScene", "build_task", "check_seeds",
    "default_knobs", "task_names",
]
