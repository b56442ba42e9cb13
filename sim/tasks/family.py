"""Task: a procedural family of insertion tasks, every scene drawn from its seed.

    progvlm scene --task family --seed 3 --out runs/scene_family3
    progvlm sim --task family --seed 3 --knob max_insertions=2

Each scene has 1-4 insertions, chosen among

* **pegs** (round, square, rectangular, hexagonal, D-shaped, keyed) into a hole in a block, or
  in a raised fixture (a block on a pedestal); **bars** lying flat into a slot frame;
* **multi-pin connectors** (2 x 2 or 2 x 3 pins under a housing) into a socket;
* **rings and nuts** (round or hexagonal outside) over a standing peg;

with clearances (bore minus part, total) in ``[clearance_min_mm, clearance_max_mm]``
(0.1-1.0 mm), a tip and lip chamfer with probability ``chamfer_prob``, heights from 8 mm
(rings) to 15 cm (standing pegs), every fixture at any yaw (``receptacle_yaw_deg``), and 0-8
distractors: the first a part of a target's shape in another colour, the second a part of a
target's colour in another shape (``confusers=1``), the rest random parts and decoy
receptacles. The instruction names every part and receptacle by its attributes
(:mod:`progvlm.sim.tasks.family_instruction`), in the order the goals must be met.

**Seed split.** Seeds below :data:`HELD_OUT_SEED_MIN` are for development; seeds from it up
are held out: no test, threshold or tuning may look at them, and ``progvlm sim``,
``progvlm scene`` and a ``SimRobot`` built by task name refuse them without ``--held-out``
(which only ``progvlm bench tasks`` passes); see :func:`progvlm.sim.tasks.check_seeds`.

Seated (``sim/scoring.py``): along the fixture's z within ``min(1.5 mm, depth / 3)`` of full
depth, laterally within ``clearance / 2 + 1 mm``, tilted less than the bore allows a seated
part plus 1.5 deg, and, for parts that are not round, turned within 5 deg of a fitting
heading. A part resting tilted on the rim fails on depth and tilt.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import mujoco
import numpy as np
from progvlm.common.errors import ConfigError
from progvlm.sim.tasks.base import Goal, Placer, Role, TaskObject, TaskScene
from progvlm.sim.tasks.family_geometry import MeshAdder
from progvlm.sim.tasks.family_instruction import PALETTE, Attributes, Phrase, part_phrase, receptacle_phrase
from progvlm.sim.tasks.family_instruction import instruction as make_instruction
from progvlm.sim.tasks.family_parts import KINDS, SHAPES, Insert, Kind, Section, build_part, build_receptacle
from progvlm.sim.transforms import make_T

NAME = "family"
INSTRUCTION = "Insert each named part into its named receptacle, in the order given."
"""Placeholder for listings; every scene carries its own instruction."""
HELD_OUT_SEED_MIN = 10_000
"""Family seeds from here up are held out (evaluation only)."""
KNOBS: dict[str, float] = {
    "min_insertions": 1.0, "max_insertions": 4.0, "min_distractors": 0.0, "max_distractors": 8.0,
    "clearance_min_mm": 0.1, "clearance_max_mm": 1.0, "chamfer_prob": 0.5, "raised_prob": 0.3,
    "receptacle_yaw_deg": 180.0, "part_yaw_deg": 180.0, "confusers": 1.0,
    "weight_peg": 2.0, "weight_bar": 1.0, "weight_connector": 1.0, "weight_ring": 1.0,
}
X_RANGE, Y_RANGE = (0.34, 0.68), (-0.30, 0.30)
"""Family workspace (base frame, m): wider than the paper tasks' to fit up to 16 footprints."""
FIXTURE_NOUN: dict[str, str] = {"peg": "block", "bar": "slot", "connector": "socket", "ring": "post"}


def is_held_out(seed: int) -> bool:
    return seed >= HELD_OUT_SEED_MIN


@dataclass(frozen=True)
class FamilyStep:
    """One insertion, in instruction order."""

    part: str
    receptacle: str
    part_phrase: Phrase
    receptacle_phrase: Phrase


@dataclass(frozen=True)
class FamilyScene(TaskScene):
    """A family scene: the common :class:`TaskScene` plus what generated it (for tests and reports)."""

    steps: tuple[FamilyStep, ...] = ()
    geometry: dict[str, Insert] = field(default_factory=dict)
    """Body name -> the :class:`Insert` its geometry was made from (parts, receptacles, distractors)."""
    attributes: dict[str, Attributes] = field(default_factory=dict)


def _validate(knobs: dict[str, float]) -> None:
    ranges = {"min_insertions": (1, 4), "max_insertions": (1, 4), "min_distractors": (0, 8),
              "max_distractors": (0, 8), "clearance_min_mm": (0.05, 3.0), "clearance_max_mm": (0.05, 3.0),
              "chamfer_prob": (0, 1), "raised_prob": (0, 1), "receptacle_yaw_deg": (0, 180),
              "part_yaw_deg": (0, 180), "confusers": (0, 1)}
    for k, (lo, hi) in ranges.items():
        if not lo <= knobs[k] <= hi:
            raise ConfigError(f"family knob {k} must be in [{lo}, {hi}], got {knobs[k]}")
    for a, b in (("min_insertions", "max_insertions"), ("min_distractors", "max_distractors"),
                 ("clearance_min_mm", "clearance_max_mm")):
        if knobs[a] > knobs[b]:
            raise ConfigError(f"family knob {a} ({knobs[a]}) must not exceed {b} ({knobs[b]})")
    if sum(knobs[f"weight_{k}"] for k in KINDS) <= 0 or any(knobs[f"weight_{k}"] < 0 for k in KINDS):
        raise ConfigError(f"family kind weights must be >= 0 with a positive sum, got "
                          f"{ {k: knobs[f'weight_{k}'] for k in KINDS} }")


def sample_insert(rng: np.random.Generator, kind: Kind, knobs: dict[str, float], shape: str | None = None) -> Insert:
    """One part and its receptacle's geometry (sizes in metres; see :mod:`family_parts`)."""
    u = rng.uniform
    clearance = u(knobs["clearance_min_mm"], knobs["clearance_max_mm"]) * 1e-3
    chamfer = u(0.0008, 0.002) if rng.random() < knobs["chamfer_prob"] else 0.0
    raised = u(0.02, 0.06) if rng.random() < knobs["raised_prob"] else 0.0
    wall = u(0.006, 0.012)
    if kind == "peg":
        shp = shape or str(rng.choice(SHAPES))
        w = u(0.012, 0.030)
        length = w * u(1.3, 2.0) if shp == "rectangular" else w
        sec = Section(shp, w, length, flat_m=w * u(0.15, 0.3) if shp == "d-shaped" else 0.0,  # type: ignore[arg-type]
                      key_proud_m=u(0.0015, 0.003) if shp == "keyed" else 0.0,
                      key_width_m=u(0.002, 0.004) if shp == "keyed" else 0.0)
        depth = u(0.008, 0.020)
        return Insert("peg", sec, u(max(depth + 0.015, 0.025), 0.12), clearance, chamfer, depth, wall, raised)
    if kind == "bar":
        height = u(0.014, 0.030)
        sec = Section("rectangular", u(0.05, 0.11), u(0.012, 0.020))
        return Insert("bar", sec, height, clearance, chamfer, u(0.006, min(0.012, height - 0.006)), wall, raised)
    if kind == "connector":
        r = u(0.0015, 0.0025)
        cols = int(rng.integers(2, 4)) if shape is None else int(shape.split("-")[0]) // 2
        px, py = 2 * r + u(0.003, 0.006), 2 * r + u(0.007, 0.010)
        pins = tuple(((c - (cols - 1) / 2) * px, s * py / 2) for c in range(cols) for s in (-1.0, 1.0))
        half = ((cols - 1) * px / 2 + r + u(0.004, 0.007), py / 2 + r + u(0.004, 0.007))
        return Insert("connector", Section("round", 2 * r, 2 * r), u(0.015, 0.030), clearance, min(chamfer, r / 2),
                      u(0.006, 0.012), wall, raised, pins=pins, housing_half_m=half)
    r = u(0.005, 0.012)
    outer = ("hexagonal" if rng.random() < 0.5 else "round") if shape is None else shape
    ring_w = min(2 * r + u(0.012, 0.030), 0.055)
    height = u(0.008, 0.020)
    return Insert("ring", Section("round", 2 * r, 2 * r), height, clearance, chamfer, u(max(0.04, 2 * height), 0.15),
                  wall, raised, ring_outer=outer, ring_outer_m=ring_w)  # type: ignore[arg-type]


def _kind(rng: np.random.Generator, knobs: dict[str, float], exclude: str | None = None) -> Kind:
    w = np.array([0.0 if k == exclude else knobs[f"weight_{k}"] for k in KINDS])
    if w.sum() <= 0:
        w = np.array([knobs[f"weight_{k}"] for k in KINDS])
    return KINDS[int(rng.choice(len(KINDS), p=w / w.sum()))]


def _shape(ins: Insert) -> str:
    """The shape a person names: a ring's outside, a connector's pin count, else the section."""
    if ins.kind == "ring":
        return ins.ring_outer
    if ins.kind == "connector":
        return f"{len(ins.pins)}-pin"
    return ins.section.shape


def _colour(rng: np.random.Generator, avoid: str | None = None) -> str:
    names = [n for n in PALETTE if n != avoid]
    return str(rng.choice(names))


def _size(ins: Insert) -> float:
    return float(max(ins.part_extent_m()))


def _goal(part: str, rec: str, ins: Insert) -> Goal:
    seat = make_T(np.eye(3), [0.0, 0.0, ins.seat_z_m])
    depth_tol = min(0.0015, ins.depth_m / 3)
    tilt_tol = float(np.degrees(np.arctan2(ins.clearance_m, max(ins.depth_m, 0.005)))) + 1.5
    period = {"square": 90.0, "rectangular": 180.0, "hexagonal": 60.0}.get(ins.section.shape, 360.0)
    yaw_free = ins.kind == "ring" or ins.section.shape == "round" and ins.kind == "peg"
    if ins.kind == "connector":
        period = 180.0
    return Goal(part, rec, seat, pos_tol_m=ins.clearance_m / 2 + 0.001, yaw_tol_deg=180.0 if yaw_free else 5.0,
                yaw_period_deg=period, depth_axis_tol_m=depth_tol, tilt_tol_deg=tilt_tol)


def build(spec: mujoco.MjSpec, rng: np.random.Generator, seed: int, knobs: dict[str, float]) -> TaskScene:
    _validate(knobs)
    n_ins = int(rng.integers(int(knobs["min_insertions"]), int(knobs["max_insertions"]) + 1))
    n_dis = int(rng.integers(int(knobs["min_distractors"]), int(knobs["max_distractors"]) + 1))
    meshes = MeshAdder(spec)
    placer = Placer(rng, margin_m=0.012)
    yaw_r, yaw_p = np.deg2rad(knobs["receptacle_yaw_deg"]), np.deg2rad(knobs["part_yaw_deg"])
    objects: list[TaskObject] = []
    geometry: dict[str, Insert] = {}
    attrs: dict[str, Attributes] = {}
    fixtures: list[str] = []

    def add_receptacle(name: str, ins: Insert, colour: str, role: Role) -> None:
        ex = ins.receptacle_extent_m()
        x, y = placer.place(0.5 * float(np.hypot(ex[0], ex[1])), X_RANGE, Y_RANGE)
        build_receptacle(spec, meshes, name, ins, x, y, float(rng.uniform(-yaw_r, yaw_r)), (*PALETTE[colour], 1.0))
        noun = "fixture" if ins.kind == "peg" and ins.raised_m > 0 else FIXTURE_NOUN[ins.kind]
        attrs[name] = Attributes(colour, ins.section.shape, noun, float(max(ex)), (x, y))
        geometry[name] = ins
        fixtures.append(name)
        objects.append(TaskObject(name, "", (colour, noun), role, noun, (*PALETTE[colour], 1.0), ex, False))

    def add_part(name: str, ins: Insert, colour: str, role: Role) -> None:
        ex = ins.part_extent_m()
        x, y = placer.place(0.5 * float(np.hypot(ex[0], ex[1])), X_RANGE, Y_RANGE)
        build_part(spec, meshes, name, ins, x, y, float(rng.uniform(-yaw_p, yaw_p)), (*PALETTE[colour], 1.0))
        attrs[name] = Attributes(colour, _shape(ins), ins.kind, _size(ins), (x, y))
        geometry[name] = ins
        objects.append(TaskObject(name, "", (colour, _shape(ins), ins.kind), role, ins.kind,
                                  (*PALETTE[colour], 1.0), ex, True))

    targets = [sample_insert(rng, _kind(rng, knobs), knobs) for _ in range(n_ins)]
    part_colours = [_colour(rng) for _ in targets]
    for k, ins in enumerate(targets):
        add_receptacle(f"receptacle{k}", ins, _colour(rng), "fixture")
    for k, ins in enumerate(targets):
        add_part(f"part{k}", ins, part_colours[k], "target")
    for j in range(n_dis):
        t = targets[0]
        name = f"distractor{j}"
        if knobs["confusers"] and j == 0:  # the target's shape, another colour
            add_part(name, sample_insert(rng, t.kind, knobs, shape=_shape(t)), _colour(rng, part_colours[0]),
                     "distractor")
        elif knobs["confusers"] and j == 1:  # the target's colour, another shape (or kind)
            other = [sh for sh in SHAPES if sh != t.section.shape]
            ins = (sample_insert(rng, "peg", knobs, shape=str(rng.choice(other))) if t.kind == "peg"
                   else sample_insert(rng, _kind(rng, knobs, exclude=t.kind), knobs))
            add_part(name, ins, part_colours[0], "distractor")
        elif rng.random() < 0.2:
            add_receptacle(name, sample_insert(rng, _kind(rng, knobs), knobs), _colour(rng), "distractor")
        else:
            add_part(name, sample_insert(rng, _kind(rng, knobs), knobs), _colour(rng), "distractor")

    parts = [o.name for o in objects if o.movable]
    steps = []
    for k in range(n_ins):
        p, r = f"part{k}", f"receptacle{k}"
        pp = part_phrase(attrs[p], [attrs[o] for o in parts if o != p], rng)
        rp = receptacle_phrase(attrs[r], [attrs[o] for o in fixtures if o != r], rng)
        steps.append(FamilyStep(p, r, pp, rp))
    text = make_instruction([(s.part_phrase, s.receptacle_phrase, geometry[s.part].kind == "ring") for s in steps], rng)
    phrases = {s.part: s.part_phrase.text for s in steps} | {s.receptacle: s.receptacle_phrase.text for s in steps}
    labelled = tuple(
        TaskObject(o.name, phrases.get(o.name, _plain_label(attrs[o.name])),
                   _content_words(phrases[o.name]) if o.name in phrases else o.keywords, o.role, o.kind, o.rgba,
                   o.size_m, o.movable) for o in objects
    )
    goals = tuple(_goal(s.part, s.receptacle, geometry[s.part]) for s in steps)
    return FamilyScene(NAME, seed, text, labelled, goals, dict(knobs), steps=tuple(steps), geometry=geometry,
                       attributes=attrs)


def _content_words(phrase: str) -> tuple[str, ...]:
    """The words a predicted label must carry to name this object (as ``scoring.count_slpc`` splits them)."""
    return tuple(w for w in re.findall(r"[a-z]+", phrase.lower()) if w not in _STOP_WORDS)


_STOP_WORDS = frozenset({"the", "in", "on", "of", "from", "to", "robot"})


def _plain_label(a: Attributes) -> str:
    return f"{a.colour} {a.shape} {a.noun}"


def describe_steps(scene: TaskScene) -> list[dict[str, object]]:
    """Per insertion, what a benchmark breaks results down by: part kind and shape, clearance (mm),
    chamfer, raised fixture, insertion depth (mm). Empty for scenes that are not family scenes."""
    if not isinstance(scene, FamilyScene):
        return []
    out: list[dict[str, object]] = []
    for s in scene.steps:
        ins = scene.geometry[s.part]
        out.append({"part": s.part, "receptacle": s.receptacle, "kind": ins.kind, "shape": _shape(ins),
                    "clearance_mm": round(ins.clearance_m * 1e3, 4), "chamfer": ins.chamfer_m > 0,
                    "raised": ins.raised_m > 0, "depth_mm": round(ins.depth_m * 1e3, 2)})
    return out
