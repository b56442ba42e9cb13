"""The task family's language: a colour palette, words with synonyms, and referring phrases.

A phrase names an object by the attributes a person would use -- colour, shape, noun, and,
only where those leave two objects alike, size ("small", "long") and relative position
("on the left": the robot's left, larger base-frame y). Synonyms are drawn from the seed's
generator, so "hex" and "hexagonal", "ring" and "nut", "socket" and "hole" all occur.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from progvlm.sim.tasks.base import LayoutError

PALETTE: dict[str, tuple[float, float, float]] = {
    "red": (0.80, 0.10, 0.10), "orange": (0.95, 0.50, 0.08), "yellow": (0.95, 0.85, 0.15),
    "lime": (0.60, 0.85, 0.15), "green": (0.12, 0.58, 0.20), "teal": (0.05, 0.50, 0.50),
    "cyan": (0.20, 0.80, 0.90), "blue": (0.12, 0.28, 0.82), "navy": (0.08, 0.10, 0.40),
    "purple": (0.45, 0.15, 0.60), "magenta": (0.85, 0.15, 0.65), "pink": (0.97, 0.60, 0.75),
    "brown": (0.45, 0.26, 0.12), "black": (0.08, 0.08, 0.09), "white": (0.93, 0.93, 0.92),
    "grey": (0.50, 0.51, 0.53),
}
"""Named colours (linear RGB in MuJoCo's rgba), spread over hue and lightness; none near the table's tan."""

SHAPE_WORDS: dict[str, tuple[str, ...]] = {
    "round": ("round", "cylindrical"), "square": ("square",), "rectangular": ("rectangular",),
    "hexagonal": ("hex", "hexagonal"), "d-shaped": ("D-shaped", "D-profile"), "keyed": ("keyed",),
    "4-pin": ("four-pin", "4-pin"), "6-pin": ("six-pin", "6-pin"),
}
NOUN_WORDS: dict[str, tuple[str, ...]] = {
    "peg": ("peg", "plug"), "bar": ("bar", "beam"), "connector": ("connector",),
    "ring": ("ring", "nut"), "block": ("block",), "fixture": ("fixture", "stand"), "slot": ("slot",),
    "socket": ("socket", "header"), "post": ("standing peg", "post"),
}
HOLE_WORDS: tuple[str, ...] = ("hole", "socket", "bore")
INTO_VERBS: tuple[str, ...] = ("put", "insert", "place", "fit")
ONTO_VERBS: tuple[str, ...] = ("put", "slide", "place", "drop")
SIZE_WORDS: dict[str, tuple[str, str]] = {"bar": ("short", "long"), "post": ("short", "tall")}
"""(smaller, larger) words by noun; other nouns use ("small", "large")."""
SIZE_RATIO_MIN = 1.25
"""Sizes are told apart in words only when they differ by at least this factor."""
POSITION_GAP_M = 0.04


@dataclass(frozen=True)
class Attributes:
    """What a phrase may say about an object (all of it true in the scene it was made from)."""

    colour: str
    shape: str
    """A key of :data:`SHAPE_WORDS` (a ring's outer shape; a receptacle's bore shape)."""
    noun: str
    """A key of :data:`NOUN_WORDS`."""
    size_m: float
    xy_m: tuple[float, float]


@dataclass(frozen=True)
class Phrase:
    text: str
    """E.g. ``"small blue hex nut"`` (no article)."""
    size_word: str | None
    position_word: str | None


def _size_word(t: Attributes, alike: Sequence[Attributes]) -> str | None:
    small, large = SIZE_WORDS.get(t.noun, ("small", "large"))
    if all(o.size_m >= SIZE_RATIO_MIN * t.size_m for o in alike):
        return small
    if all(t.size_m >= SIZE_RATIO_MIN * o.size_m for o in alike):
        return large
    return None


def _position_word(t: Attributes, alike: Sequence[Attributes]) -> str | None:
    ys = [o.xy_m[1] for o in alike]
    xs = [o.xy_m[0] for o in alike]
    if all(t.xy_m[1] >= y + POSITION_GAP_M for y in ys):
        return "on the left"
    if all(t.xy_m[1] <= y - POSITION_GAP_M for y in ys):
        return "on the right"
    if all(t.xy_m[0] <= x - POSITION_GAP_M for x in xs):
        return "nearest the robot"
    if all(t.xy_m[0] >= x + POSITION_GAP_M for x in xs):
        return "farthest from the robot"
    return None


def disambiguate(t: Attributes, alike: Sequence[Attributes]) -> tuple[str | None, str | None]:
    """Size and position words that single ``t`` out among ``alike`` (objects its other words also fit)."""
    if not alike:
        return None, None
    size = _size_word(t, alike)
    if size is not None:
        return size, None
    pos = _position_word(t, alike)
    if pos is None:
        raise LayoutError("two objects alike in colour, shape and size with no telling position; redrawing")
    return None, pos


def part_phrase(t: Attributes, pool: Sequence[Attributes], rng: np.random.Generator) -> Phrase:
    """``[size] colour shape noun [position]`` for a movable part; ``pool`` is every other part."""
    alike = [o for o in pool if (o.noun, o.colour, o.shape) == (t.noun, t.colour, t.shape)]
    size, pos = disambiguate(t, alike)
    words = [size, t.colour, str(rng.choice(SHAPE_WORDS[t.shape])), str(rng.choice(NOUN_WORDS[t.noun])), pos]
    return Phrase(" ".join(w for w in words if w), size, pos)


def receptacle_phrase(t: Attributes, pool: Sequence[Attributes], rng: np.random.Generator) -> Phrase:
    """``the hole in the grey block``, ``the tall yellow post on the left``, ``the hex socket in the white
    fixture``; the bore's shape is named when another receptacle of that colour and noun exists (and at
    random otherwise); ``pool`` is every other receptacle."""
    same_look = [o for o in pool if (o.noun, o.colour) == (t.noun, t.colour)]
    with_shape = bool(same_look) or bool(rng.random() < 0.5)
    alike = [o for o in same_look if o.shape == t.shape] if with_shape else same_look
    size, pos = disambiguate(t, alike)
    shape = str(rng.choice(SHAPE_WORDS[t.shape])) if with_shape else None
    noun = str(rng.choice(NOUN_WORDS[t.noun]))
    if t.noun == "post":
        words = [size, t.colour, shape, noun, pos]
    elif t.noun == "socket":  # a connector's socket: its pin holes are all round
        words = [size, t.colour, noun, pos]
    elif t.noun == "slot":
        words = [shape, noun, "in the", size, t.colour, "frame", pos]
    else:
        words = [shape, str(rng.choice(HOLE_WORDS)), "in the", size, t.colour, noun, pos]
    return Phrase(" ".join(w for w in words if w), size, pos)


def instruction(steps: Sequence[tuple[Phrase, Phrase, bool]], rng: np.random.Generator) -> str:
    """One sentence from (part phrase, receptacle phrase, onto?) steps, in order."""
    clauses = []
    for k, (part, rec, onto) in enumerate(steps):
        verb = str(rng.choice(ONTO_VERBS if onto else INTO_VERBS))
        prep = "onto" if onto else "into"
        clause = f"the {part.text} {prep} the {rec.text}"
        clauses.append(f"{verb} {clause}" if k == 0 or rng.random() < 0.5 else clause)
    if len(clauses) == 1:
        text = clauses[0]
    elif len(clauses) == 2:
        text = f"{clauses[0]}, then {clauses[1]}"
    else:
        text = "first " + ", then ".join(clauses[:-1]) + f", and finally {clauses[-1]}"
    return text[0].upper() + text[1:] + "."
