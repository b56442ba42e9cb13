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


__all__ = ["TASKS", "Goal", "TaskEntry", "TaskObject", "TaskScene", "build_task", "default_knobs", "task_names"]
