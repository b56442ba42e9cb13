"""The words edge and cloud agree on: colour names, shape words, nouns, and canonical categories.

This is a vocabulary of what words mean for parts on a bench, not of any task's parts:

* :data:`COLOUR_HEX` / :data:`COLOUR_LAB` -- basic colour terms with the colour most people give
  that name, from the xkcd colour survey (Randall Munroe, 2010, ~222,500 sessions; CC0; the same
  values as ``matplotlib.colors.XKCD_COLORS``), in sRGB and CIELAB (D65).
* :data:`SHAPE_WORDS` -- cross-section words ("hex", "hexagonal") -> one shape class.
* :data:`NOUNS` -- nouns with their synonyms -> :class:`Noun`: the canonical category and what the
  noun says about the object's measurable form (a ring has a hole, a post stands tall, a bar is
  long). A noun not listed here is still a noun (see :mod:`progvlm.common.phrases`); it just says
  nothing about form.

The edge's labeler names a segment by the instruction phrase it matched ("brown cylindrical plug",
"round hole in the white block"); on the wire ``SceneObject.label`` is that phrase and
``SceneObject.category`` the canonical category of its head noun (:func:`canonical_category`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

CATEGORIES = ("plug", "receptacle", "truss_bar", "slot", "distractor", "unknown")
TARGET_CATEGORIES = frozenset({"receptacle", "slot"})
"""Categories that receive a held object."""

Role = Literal["part", "receptacle"]


@dataclass(frozen=True)
class Noun:
    category: str
    """Canonical category (one of :data:`CATEGORIES`)."""
    role: Role | None
    """Whether the noun names something held (part) or something that receives one; None: either."""
    hole: bool | None = None
    """The object has a hole or pocket open to the top (a ring, a block with a bore); None: no telling."""
    elongated: bool | None = None
    """Its footprint is long and narrow (a bar, a slot frame)."""
    tall: bool | None = None
    """It stands taller than it is wide (a post)."""
    container: bool = False
    """The noun names an opening ("hole", "slot") in the object a following "in the ..." names."""


_PART = Noun("plug", "part", hole=False)
_RECEPTACLE = Noun("receptacle", "receptacle", hole=True)
NOUNS: dict[str, Noun] = {
    **dict.fromkeys(("peg", "plug", "pin", "cylinder", "stud", "dowel"), _PART),
    "connector": Noun("plug", "part"),
    **dict.fromkeys(("ring", "nut", "washer", "collar", "bushing"), Noun("plug", "part", hole=True)),
    **dict.fromkeys(("bar", "beam", "strut", "member", "rod", "truss"), Noun("truss_bar", "part", hole=False,
                                                                          elongated=True)),
    **dict.fromkeys(("block", "fixture", "stand", "receptacle", "housing", "base"), _RECEPTACLE),
    **dict.fromkeys(("hole", "bore"), Noun("receptacle", "receptacle", hole=True, container=True)),
    "socket": Noun("receptacle", "receptacle", container=True),
    **dict.fromkeys(("header", "port", "jack"), Noun("receptacle", "receptacle")),
    "post": Noun("receptacle", "receptacle", hole=False, tall=True),
    **dict.fromkeys(("slot", "groove", "channel"), Noun("slot", "receptacle", hole=True, elongated=True,
                                                        container=True)),
    **dict.fromkeys(("frame", "guide", "funnel", "holder"), Noun("slot", "receptacle", hole=True, elongated=True)),
}
"""Head nouns (singular) -> what they say. "standing peg" reads as a post (see :data:`COMPOUNDS`)."""
COMPOUNDS: dict[tuple[str, str], str] = {("standing", "peg"): "post", ("standing", "pin"): "post"}
"""Two-word nouns -> the noun they mean."""

SHAPE_WORDS: dict[str, str] = {
    "round": "round", "cylindrical": "round", "circular": "round",
    "square": "square", "cubic": "square",
    "rectangular": "rectangular", "oblong": "rectangular", "flat": "rectangular",
    "hex": "hexagonal", "hexagonal": "hexagonal",
    "d": "d-shaped", "d-shaped": "d-shaped", "d-profile": "d-shaped",
    "keyed": "keyed",
    "four-pin": "multi-pin", "4-pin": "multi-pin", "six-pin": "multi-pin", "6-pin": "multi-pin",
    "multi-pin": "multi-pin",
}
"""Cross-section words -> shape class."""
SIZE_WORDS: dict[str, int] = {"small": -1, "short": -1, "thin": -1, "little": -1, "narrow": -1, "large": 1, "big": 1,
                              "long": 1, "wide": 1, "tall": 1}
"""-1 the smaller of its kind, +1 the larger."""

COLOUR_HEX: dict[str, str] = {
    "red": "#e50000", "orange": "#f97306", "yellow": "#ffff14", "lime": "#aaff32", "green": "#15b01a",
    "teal": "#029386", "cyan": "#00ffff", "blue": "#0343df", "navy": "#01153e", "purple": "#7e1e9c",
    "magenta": "#c20078", "pink": "#ff81c0", "brown": "#653700", "black": "#000000", "white": "#ffffff",
    "grey": "#929591", "gray": "#929591", "silver": "#c5c9c7", "maroon": "#650021", "olive": "#6e750e",
    "gold": "#dbb40c", "violet": "#9a0eea", "beige": "#e6daa6", "tan": "#d1b26f", "turquoise": "#06c2ac",
    "indigo": "#380282", "lavender": "#c79fef", "khaki": "#aaa662",
}
"""Basic colour terms -> the xkcd survey's colour for the name (sRGB hex)."""


def srgb_to_lab(rgb_255: tuple[float, float, float]) -> tuple[float, float, float]:
    """CIELAB (D65) of an sRGB colour, 0-255 per channel: the IEC 61966-2-1 and CIE 15 formulas.

    Written out (a dozen lines) because no colour library is among the edge's dependencies."""
    lin = [c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4 for c in (v / 255.0 for v in rgb_255)]
    x = (0.4124564 * lin[0] + 0.3575761 * lin[1] + 0.1804375 * lin[2]) / 0.95047
    y = 0.2126729 * lin[0] + 0.7151522 * lin[1] + 0.0721750 * lin[2]
    z = (0.0193339 * lin[0] + 0.1191920 * lin[1] + 0.9503041 * lin[2]) / 1.08883

    def f(t: float) -> float:
        return t ** (1.0 / 3.0) if t > (6.0 / 29.0) ** 3 else t / (3.0 * (6.0 / 29.0) ** 2) + 4.0 / 29.0

    fx, fy, fz = f(x), f(y), f(z)
    return 116.0 * fy - 16.0, 500.0 * (fx - fy), 200.0 * (fy - fz)


def _hex_rgb(code: str) -> tuple[float, float, float]:
    return float(int(code[1:3], 16)), float(int(code[3:5], 16)), float(int(code[5:7], 16))


COLOUR_LAB: dict[str, tuple[float, float, float]] = {name: srgb_to_lab(_hex_rgb(h)) for name, h in COLOUR_HEX.items()}

_CATEGORY_WORDS: dict[str, str] = {
    **{w: n.category for w, n in NOUNS.items()}, "truss_bar": "truss_bar", "distractor": "distractor",
    "obstacle": "distractor",
}


def canonical_category(phrase: str) -> str:
    """The canonical category of a label phrase: that of its head noun (the noun an "in the ..."
    names for a container noun: "hole in the block" -> the block's), else ``unknown``."""
    words = re.findall(r"[a-z_]+", phrase.lower())
    words = words[: words.index("in")] if "in" in words and words.index("in") > 0 else words
    words = [COMPOUNDS.get((a, b), b) for a, b in zip(["", *words], words, strict=False)]
    for word in reversed(words):
        for w in (word, word[:-1] if word.endswith("s") else word):
            if w in _CATEGORY_WORDS:
                return _CATEGORY_WORDS[w]
    return "unknown"
