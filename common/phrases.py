"""Referring phrases: an instruction read into placements, and each phrase into its attribute words.

"Fit the small blue hex nut onto the tall yellow post on the left, then the brown cylindrical plug
into the round hole in the white block" gives two :class:`Clause` s, each a held phrase and a
receptacle phrase. A :class:`Phrase` keeps its text (the label the edge gives the segment it
matches, and the reference the cloud's decomposer resolves by) and what its words say: colour,
cross-section shape, head noun (any word: an unknown noun is still the head), size and position.

Both sides parse with the same code, so the phrase the decomposer reads is the label the edge wrote.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass

from progvlm.common.vocabulary import COLOUR_LAB, COMPOUNDS, NOUNS, SHAPE_WORDS, SIZE_WORDS, Noun, Role

VERBS = ("dock", "insert", "put", "place", "plug", "mount", "fit", "slide", "drop", "push", "set", "attach", "seat")
ARTICLES = frozenset({"the", "a", "an", "its", "this", "that"})
POSITIONS: dict[str, tuple[int, int]] = {
    "left": (1, 1), "right": (1, -1), "nearest": (0, -1), "near": (0, -1), "closest": (0, -1), "front": (0, -1),
    "farthest": (0, 1), "furthest": (0, 1), "far": (0, 1), "back": (0, 1), "rear": (0, 1),
}
"""Position words -> (base axis, sign): the robot's left is +y, "nearest the robot" is -x."""
COUNTS = {"two": 2, "both": 2, "three": 3, "pair": 2}
_STOP = ARTICLES | {"in", "on", "of", "to", "from", "robot", "one", "side", "at", "is", "which"}
_LEAD = rf"^(?:(?:please|first|then|finally|next|now)\s+)*(?:(?:{'|'.join(VERBS)})\s+)?"
_CLAUSE = re.compile(_LEAD + r"(?P<a>.+?)\s+(?:into|onto|over)\s+(?P<b>.+)$", re.I)
_CLAUSE_LOOSE = re.compile(_LEAD + r"(?P<a>.+?)\s+(?:in|on|to)\s+(?P<b>.+)$", re.I)
"""Without "into"/"onto"/"over", the first "in"/"on"/"to" ends the held phrase."""
_MANNER = re.compile(r"^(?:\w+ing|with|so that|making sure|while)\b", re.I)
_SPLIT = re.compile(r"\s*(?:,\s*and\s+finally|,\s*and\s+then|,\s*then|,\s*and|;|,|\band\s+finally\b|\band\s+then\b"
                    r"|\bthen\b|\band\b)\s*", re.I)


@dataclass(frozen=True)
class Phrase:
    text: str
    """The phrase without its article, lower case ("round hole in the white block on the left")."""
    noun: str
    """Head noun, singular ("hole"; any word)."""
    role: Role | None
    """From the sentence: the held phrase is a part, the phrase after "into"/"onto" a receptacle."""
    colour: str | None = None
    shape: str | None = None
    """Cross-section class (:data:`~progvlm.common.vocabulary.SHAPE_WORDS`) of the object's footprint."""
    bore_shape: str | None = None
    """Shape of the opening a container noun names ("round hole"): not the footprint's."""
    size: int = 0
    """-1 small/short, +1 large/long/tall, 0 unspecified."""
    position: tuple[int, int] | None = None
    """(base axis, sign) of a position word, or None."""
    count: int = 1

    @property
    def meaning(self) -> Noun | None:
        """What the head noun says about form (None for a noun outside the vocabulary)."""
        return NOUNS.get(self.noun)

    @property
    def category(self) -> str:
        """The label the edge writes for the segment this phrase names."""
        return self.text


@dataclass(frozen=True)
class Clause:
    held: Phrase
    target: Phrase


def _singular(word: str) -> str:
    for cut in ("es", "s"):
        if word.endswith(cut) and word[: -len(cut)] in NOUNS:
            return word[: -len(cut)]
    return word


def _tokens(text: str) -> list[str]:
    return [t for t in re.findall(r"[a-z0-9]+(?:-[a-z0-9]+)*", text.lower())]


def normalise(text: str) -> str:
    """A phrase's text as a label: lower case, single spaces, no leading article or trailing stop."""
    words = _tokens(text)
    while words and words[0] in ARTICLES:
        words = words[1:]
    return " ".join(words)


def parse_phrase(text: str, role: Role | None = None) -> Phrase:
    """What one referring phrase says. The head noun is the last word before "in the"/"on the"
    or the end that is not an attribute word; a container noun ("hole", "slot") takes its colour and
    size from the object "in the ..." names, and its shape words as the opening's shape."""
    words = _tokens(normalise(text))
    head_part, rest = words, []
    if "in" in words and 0 < words.index("in") < len(words) - 1:
        k = words.index("in")
        head_part, rest = words[:k], words[k + 1:]
    elif "on" in words and 0 < words.index("on"):
        k = words.index("on")
        head_part, rest = words[:k], words[k + 1:]
    attrs = [w for w in head_part if w not in ARTICLES]
    noun = ""
    for j in range(len(attrs) - 1, -1, -1):
        w = _singular(attrs[j])
        if w in NOUNS or not (w in COLOUR_LAB or w in SHAPE_WORDS or w in SIZE_WORDS or w in POSITIONS or w in COUNTS):
            noun = w
            if j > 0 and (attrs[j - 1], w) in COMPOUNDS:
                noun = COMPOUNDS[(attrs[j - 1], w)]
            break
    meaning = NOUNS.get(noun)
    container = meaning is not None and meaning.container and bool(rest)
    described = attrs + rest
    colour = next((w for w in described if w in COLOUR_LAB), None)
    shapes = [SHAPE_WORDS[w] for w in attrs if w in SHAPE_WORDS]
    if container:  # "round hole in the white block": the object named is the block
        sub = [_singular(w) for w in rest if w not in _STOP]
        host = next((w for w in reversed(sub) if w in NOUNS), None)
        rest_shapes = [SHAPE_WORDS[w] for w in rest if w in SHAPE_WORDS]
        shape, bore = (rest_shapes[0] if rest_shapes else None), (shapes[0] if shapes else None)
        noun = host or noun
    else:
        shape, bore = (shapes[0] if shapes else None), None
    size = sum(SIZE_WORDS.get(w, 0) for w in described)
    pos = next((POSITIONS[w] for w in described if w in POSITIONS), None)
    count = max([COUNTS[w] for w in attrs if w in COUNTS] + [1])
    return Phrase(normalise(text), noun, role, colour, shape, bore, (size > 0) - (size < 0), pos, count)


def parse_clauses(instruction: str) -> list[Clause]:
    """The instruction's placements in order: each "<verb> A into/onto B" (a clause without a verb
    inherits the last one's); clauses that say how ("aligning its key ...") are skipped."""
    text = " ".join(instruction.split()).rstrip(".")
    out: list[Clause] = []
    for part in _SPLIT.split(text):
        if not part or _MANNER.match(part):
            continue
        m = _CLAUSE.match(part) or _CLAUSE_LOOSE.match(part)
        if m is None:
            continue
        out.append(Clause(parse_phrase(m.group("a"), "part"), parse_phrase(m.group("b"), "receptacle")))
    return out


@functools.lru_cache(maxsize=16)
def instruction_phrases(instruction: str) -> tuple[Phrase, ...]:
    """Every distinct phrase of the instruction, held parts and receptacles, in order (the labeler
    runs every frame on the same instruction). Without a clause ("the red bar"), the nouns' own
    phrases, read left to right."""
    clauses = parse_clauses(instruction)
    seen: dict[str, Phrase] = {}
    for c in clauses:
        for p in (c.held, c.target):
            seen.setdefault(p.text, p)
    if not clauses:
        words = _tokens(instruction)
        start = 0
        for k, w in enumerate(words):
            if _singular(w) in NOUNS and not (k + 1 < len(words) and _singular(words[k + 1]) in NOUNS):
                p = parse_phrase(" ".join(words[start:k + 1]))
                seen.setdefault(p.text, p)
                start = k + 1
            elif w in _STOP or w in VERBS:
                start = k + 1
    return tuple(seen.values())
