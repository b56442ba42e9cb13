"""Task: truss assembly (paper, Experiments: "Truss Assembly").

Two target truss members and two funnel-like slots, among distractors that share a
colour or a shape with the targets, so only the instruction plus geometry (colour
and length) tell them apart:

* targets: the *long red* bar (120 mm) and the *short blue* bar (80 mm); every bar has a
  16 mm x 36 mm cross-section and its body origin at the centre of its bottom face;
* distractors (``n_distractors``, default 4, up to 6, in this order): a short red bar,
  a long blue bar, a long green bar, a red cylinder, a blue cube, a green cylinder (the evaluation's 6-distractor variation);
* slots (mocap fixtures ``slot_left``, ``slot_right``): pockets on a 5 mm plate. The long
  side walls are V-guides: 45-degree flares 8 mm tall narrowing to a 6 mm-deep throat
  with 1 mm total clearance (0.5 mm a side). The end walls are straight and also leave
  0.5 mm a side, so the bar must arrive within about 0.5 mm along the slot axis.
  "Left" is the robot's left: the slot with larger y in the base frame. The left slot
  fits the long bar, the right slot the short bar.

Seated: bar bottom on the pocket floor, within 2 mm and 3 deg (the bar is 180-degree
symmetric). Seeded variation: slot positions (left in y > 0.06, right in y < -0.06)
and yaws (+-``slot_yaw_deg``, 20) about the x axis, bar and distractor spots and yaws
(+-``bar_yaw_deg``, 90).
"""

from __future__ import annotations

import mujoco
import numpy as np
from progvlm.common.errors import ConfigError
from progvlm.sim.tasks.base import (
    Goal,
    Placer,
    TaskObject,
    TaskScene,
    add_box,
    add_cylinder,
    add_fixture_body,
    add_free_body,
)
from progvlm.sim.transforms import make_T, rot_x

NAME = "truss-assembly"
INSTRUCTION = (
    "Insert the long red truss bar into the left slot and the short blue truss bar into the right slot."
)
KNOBS: dict[str, float] = {"n_distractors": 4.0, "slot_yaw_deg": 20.0, "bar_yaw_deg": 90.0, "clearance_mm": 1.0}

BAR_WIDTH_M = 0.016
BAR_HEIGHT_M = 0.036
LONG_M, SHORT_M = 0.120, 0.080
PLATE_M = 0.005
THROAT_M = 0.006
FLARE_M = 0.008
WALL_M = 0.004
RED = (0.80, 0.12, 0.10, 1.0)
BLUE = (0.12, 0.28, 0.80, 1.0)
GREEN = (0.15, 0.62, 0.22, 1.0)
SLOT_RGBA = (0.52, 0.53, 0.55, 1.0)
X_RANGE, Y_RANGE = (0.32, 0.70), (-0.32, 0.32)

# (name, label, keywords, kind, rgba, length) -- distractors in the order they are added.
_DISTRACTORS = (
    ("bar_short_red", "short red truss bar", ("short", "red", "bar"), "bar", RED, SHORT_M),
    ("bar_long_blue", "long blue truss bar", ("long", "blue", "bar"), "bar", BLUE, LONG_M),
    ("bar_long_green", "long green truss bar", ("long", "green", "bar"), "bar", GREEN, LONG_M),
    ("cylinder_red", "red cylinder", ("red", "cylinder"), "cylinder", RED, 0.030),
    ("cube_blue", "blue cube", ("blue", "cube"), "block", BLUE, 0.030),
    ("cylinder_green", "green cylinder", ("green", "cylinder"), "cylinder", GREEN, 0.030),
)


def _add_bar(spec: mujoco.MjSpec, placer: Placer, rng: np.random.Generator, name: str, rgba: tuple[float, ...],
             length: float, yaw_deg: float) -> None:
    x, y = placer.place(length / 2 + 0.005, X_RANGE, Y_RANGE)
    body = add_free_body(spec, name, x, y, 0.0, float(np.deg2rad(rng.uniform(-yaw_deg, yaw_deg))))
    add_box(body, f"{name}_box", [length / 2, BAR_WIDTH_M / 2, BAR_HEIGHT_M / 2], [0, 0, BAR_HEIGHT_M / 2], rgba,
            mass=0.5 * length)


def _add_slot(spec: mujoco.MjSpec, name: str, x: float, y: float, yaw: float, bar_len: float, clr: float) -> None:
    body = add_fixture_body(spec, name, x, y, yaw)
    half_in_y = BAR_WIDTH_M / 2 + clr / 2
    half_in_x = bar_len / 2 + clr / 2
    outer_y = half_in_y + FLARE_M + WALL_M
    add_box(body, f"{name}_plate", [half_in_x + WALL_M, outer_y, PLATE_M / 2], [0, 0, PLATE_M / 2], SLOT_RGBA)
    z_throat = PLATE_M + THROAT_M / 2
    # The flare is a 45-degree plate whose inner face runs from the throat lip outwards.
    t = WALL_M / 2
    half_flare = [half_in_x, FLARE_M * np.sqrt(2) / 2, t]
    for sign, tag in ((1.0, "l"), (-1.0, "r")):
        add_box(body, f"{name}_throat_{tag}", [half_in_x, WALL_M / 2, THROAT_M / 2],
                [0, sign * (half_in_y + WALL_M / 2), z_throat], SLOT_RGBA)
        a = sign * np.pi / 4  # tilt about x: inner face normal points up and inwards
        n_out = np.array([0.0, sign * np.sin(np.pi / 4), -np.cos(np.pi / 4)])  # from inner face into the plate
        mid_inner = np.array([0.0, sign * (half_in_y + FLARE_M / 2), PLATE_M + THROAT_M + FLARE_M / 2])
        add_box(body, f"{name}_flare_{tag}", half_flare, list(mid_inner + t * n_out), SLOT_RGBA, R=rot_x(a))
        add_box(body, f"{name}_end_{tag}", [WALL_M / 2, outer_y, (THROAT_M + FLARE_M) / 2],
                [sign * (half_in_x + WALL_M / 2), 0, PLATE_M + (THROAT_M + FLARE_M) / 2], SLOT_RGBA)


def build(spec: mujoco.MjSpec, rng: np.random.Generator, seed: int, knobs: dict[str, float]) -> TaskScene:
    n_d = int(knobs["n_distractors"])
    if not 0 <= n_d <= len(_DISTRACTORS):
        raise ConfigError(f"n_distractors must be in [0, {len(_DISTRACTORS)}], got {n_d}")
    clr = knobs["clearance_mm"] * 1e-3
    placer = Placer(rng, margin_m=0.015)
    slot_yaw = np.deg2rad(knobs["slot_yaw_deg"])
    lx, ly = placer.place(LONG_M / 2 + 0.02, (0.52, 0.70), (0.06, 0.32))
    rx, ry = placer.place(SHORT_M / 2 + 0.02, (0.52, 0.70), (-0.32, -0.06))
    _add_slot(spec, "slot_left", lx, ly, float(rng.uniform(-slot_yaw, slot_yaw)), LONG_M, clr)
    _add_slot(spec, "slot_right", rx, ry, float(rng.uniform(-slot_yaw, slot_yaw)), SHORT_M, clr)
    _add_bar(spec, placer, rng, "bar_long_red", RED, LONG_M, knobs["bar_yaw_deg"])
    _add_bar(spec, placer, rng, "bar_short_blue", BLUE, SHORT_M, knobs["bar_yaw_deg"])
    bar_size = (BAR_WIDTH_M, BAR_HEIGHT_M)
    objects = [
        TaskObject("bar_long_red", "long red truss bar", ("long", "red", "bar"), "target", "bar", RED,
                   (LONG_M, *bar_size), True),
        TaskObject("bar_short_blue", "short blue truss bar", ("short", "blue", "bar"), "target", "bar", BLUE,
                   (SHORT_M, *bar_size), True),
        TaskObject("slot_left", "left slot", ("left", "slot"), "fixture", "slot", SLOT_RGBA,
                   (LONG_M + 2 * WALL_M, 0.04, PLATE_M + THROAT_M + FLARE_M), False),
        TaskObject("slot_right", "right slot", ("right", "slot"), "fixture", "slot", SLOT_RGBA,
                   (SHORT_M + 2 * WALL_M, 0.04, PLATE_M + THROAT_M + FLARE_M), False),
    ]
    for name, label, keywords, kind, rgba, length in _DISTRACTORS[:n_d]:
        if kind == "bar":
            _add_bar(spec, placer, rng, name, rgba, length, knobs["bar_yaw_deg"])
            size = (length, *bar_size)
        else:
            x, y = placer.place(0.025, X_RANGE, Y_RANGE)
            body = add_free_body(spec, name, x, y, 0.0, float(rng.uniform(-np.pi, np.pi)))
            if kind == "cylinder":
                add_cylinder(body, f"{name}_geom", 0.015, 0.018, [0, 0, 0.018], rgba, mass=0.04)
                size = (0.03, 0.03, 0.036)
            else:
                add_box(body, f"{name}_geom", [0.015, 0.015, 0.015], [0, 0, 0.015], rgba, mass=0.04)
                size = (0.03, 0.03, 0.03)
        objects.append(TaskObject(name, label, keywords, "distractor", kind, rgba, size, True))
    seated = make_T(np.eye(3), [0.0, 0.0, PLATE_M])
    goals = (
        Goal("bar_long_red", "slot_left", seated, pos_tol_m=0.002, yaw_tol_deg=3.0, yaw_period_deg=180.0),
        Goal("bar_short_blue", "slot_right", seated, pos_tol_m=0.002, yaw_tol_deg=3.0, yaw_period_deg=180.0),
    )
    return TaskScene(NAME, seed, INSTRUCTION, tuple(objects), goals, dict(knobs))
