"""What a task builder returns, and the geometry and placement helpers builders share.

A builder adds bodies to an :class:`mujoco.MjSpec` and returns a :class:`TaskScene`:
the instruction, the objects with their (scoring-only) semantic labels, and the goals
that :mod:`progvlm.sim.scoring` checks. Only ``sim/`` and tests read ``TaskScene``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import mujoco
import numpy as np
from progvlm.common.errors import ConfigError
from progvlm.sim.transforms import FloatArray, mat_to_quat, rot_z

Role = Literal["target", "distractor", "fixture"]

# Contact-parameter defaults for task geometry (see world.py for the collision bits).
OBJECT_CONAFFINITY = 3
OBJECT_FRICTION = (0.9, 0.005, 0.0001)
CONTACT_SOLREF = (0.004, 1.0)
"""Stiff contacts (time constant 4 ms at the 1 ms step): resting objects sink only micrometres."""

WORKSPACE_X = (0.38, 0.66)
WORKSPACE_Y = (-0.28, 0.28)
"""Table region (base frame, m) where task objects are placed: comfortably inside FR3 reach."""


@dataclass(frozen=True)
class TaskObject:
    """One object in the scene. ``label`` and ``role`` are ground truth: scoring only."""

    name: str
    """MuJoCo body name."""
    label: str
    """Semantic description, e.g. ``"long red truss bar"``."""
    keywords: tuple[str, ...]
    """Words a predicted label must all contain to match this object (SLPC)."""
    role: Role
    kind: str
    """Shape class: ``"plug"``, ``"receptacle"``, ``"bar"``, ``"block"``, ``"cylinder"``, ``"slot"``."""
    rgba: tuple[float, float, float, float]
    size_m: tuple[float, float, float]
    """Bounding-box extents (x, y, z) in the body frame, metres."""
    movable: bool


@dataclass(frozen=True)
class Goal:
    """``obj`` is seated when its pose in ``fixture``'s frame is within tolerance of ``T_fixture_obj``."""

    obj: str
    fixture: str
    T_fixture_obj: FloatArray
    pos_tol_m: float
    yaw_tol_deg: float
    yaw_period_deg: float = 360.0
    """Symmetry of the object about the insertion axis (180 for a box bar)."""
    depth_axis_tol_m: float | None = None
    """If set, the tolerance along fixture z (insertion depth); ``pos_tol_m`` then applies laterally."""
    tilt_tol_deg: float | None = None
    """Largest tilt of the insertion axis; unset: ``max(yaw_tol_deg, 3)``."""


@dataclass(frozen=True)
class TaskScene:
    task: str
    seed: int
    instruction: str
    objects: tuple[TaskObject, ...]
    goals: tuple[Goal, ...]
    knobs: dict[str, float]

    def object(self, name: str) -> TaskObject:
        for o in self.objects:
            if o.name == name:
                return o
        raise KeyError(f"no object {name!r}. Available: {', '.join(o.name for o in self.objects)}")


def add_box(
    body: mujoco.MjsBody, name: str, half: Sequence[float], pos: Sequence[float], rgba: Sequence[float],
    yaw: float = 0.0, R: FloatArray | None = None, mass: float | None = None,
) -> mujoco.MjsGeom:
    """Box geom with the task contact defaults; ``R`` overrides ``yaw`` (about body z)."""
    g = body.add_geom(
        name=name, type=mujoco.mjtGeom.mjGEOM_BOX, size=list(half), pos=list(pos), rgba=list(rgba),
        quat=mat_to_quat(R if R is not None else rot_z(yaw)), contype=1, conaffinity=OBJECT_CONAFFINITY,
        friction=list(OBJECT_FRICTION), solref=list(CONTACT_SOLREF),
    )
    if mass is not None:
        g.mass = mass
    return g


def add_cylinder(
    body: mujoco.MjsBody, name: str, radius: float, half_len: float, pos: Sequence[float], rgba: Sequence[float],
    mass: float | None = None,
) -> mujoco.MjsGeom:
    g = body.add_geom(
        name=name, type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[radius, half_len, 0.0], pos=list(pos),
        rgba=list(rgba), contype=1, conaffinity=OBJECT_CONAFFINITY, friction=list(OBJECT_FRICTION),
        solref=list(CONTACT_SOLREF),
    )
    if mass is not None:
        g.mass = mass
    return g


def add_free_body(spec: mujoco.MjSpec, name: str, x: float, y: float, z: float, yaw: float) -> mujoco.MjsBody:
    body = spec.worldbody.add_body(name=name, pos=[x, y, z], quat=mat_to_quat(rot_z(yaw)))
    body.add_freejoint(name=f"{name}_free")
    return body


def add_fixture_body(spec: mujoco.MjSpec, name: str, x: float, y: float, yaw: float) -> mujoco.MjsBody:
    """A fixture clamped to the table: a mocap body, so the nudge fault can move it."""
    return spec.worldbody.add_body(name=name, pos=[x, y, 0.0], quat=mat_to_quat(rot_z(yaw)), mocap=True)


class LayoutError(ConfigError):
    """The seeded draw left no room for a part; the world builder draws the layout again."""


class Placer:
    """Rejection-samples non-overlapping footprints (circles) in the workspace."""

    def __init__(self, rng: np.random.Generator, margin_m: float = 0.02) -> None:
        self.rng = rng
        self.margin_m = margin_m
        self.placed: list[tuple[float, float, float]] = []

    def place(
        self, radius_m: float, x_range: tuple[float, float] = WORKSPACE_X,
        y_range: tuple[float, float] = WORKSPACE_Y, tries: int = 2000,
    ) -> tuple[float, float]:
        for _ in range(tries):
            x = float(self.rng.uniform(x_range[0] + radius_m, x_range[1] - radius_m))
            y = float(self.rng.uniform(y_range[0] + radius_m, y_range[1] - radius_m))
            if all(np.hypot(x - px, y - py) >= radius_m + pr + self.margin_m for px, py, pr in self.placed):
                self.placed.append((x, y, radius_m))
                return x, y
        raise LayoutError(f"could not place a {radius_m:.3f} m footprint after {tries} tries; reduce clutter")
