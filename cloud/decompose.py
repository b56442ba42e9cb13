"""Instruction -> task topology path (TTP).

Every supported task is a sequence of *placements*: pick object A, then insert
it into target B. A placement becomes two subtasks in one group::

    g1.pick    kind "pick",   objects [A]      depends on the previous group's insert
    g1.insert  kind "insert", objects [A, B]   depends on g1.pick

:class:`RuleDecomposer` handles the benchmark families offline
("dock X into Y", "insert A into slot B and C into slot D"); :class:`VLMDecomposer`
asks a VLM for the placements as JSON. Both resolve references against the
current scene graph, so every id in the TTP is one the edge published.

Object references: the referring phrase itself, when the edge labelled an object with it (the
edge's labeler matched the instruction's phrases to what it measured, so "the brown cylindrical
plug" resolves to the object labelled "brown cylindrical plug"; :mod:`progvlm.common.phrases`
reads both sides the same way); else an explicit id ("object 3", "#3", "slot 2"), a category
word (plug, connector, receptacle, socket, bar, truss, slot), a colour (red,
green, blue, yellow, ...), a side (left = +y, right = -y, near = -x, far = +x),
or a letter label (A, B, ...) naming the n-th candidate by id (bar A: the first truss bar;
a bare A: the first graspable object, a bare target B: the second target).
"""

from __future__ import annotations

import json
import math
import re
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

from progvlm.cloud.state import SubtaskRow
from progvlm.cloud.vlm.base import VLM
from progvlm.common.errors import DecompositionError, VLMError
from progvlm.common.messages import SceneGraph, SceneObject
from progvlm.common.phrases import VERBS, normalise
from progvlm.common.vocabulary import COLOUR_LAB, srgb_to_lab

SYNONYMS: dict[str, str] = {
    "plug": "plug", "connector": "plug", "receptacle": "receptacle", "socket": "receptacle", "jack": "receptacle",
    "bar": "truss_bar", "truss": "truss_bar", "truss_bar": "truss_bar", "beam": "truss_bar", "rod": "truss_bar",
    "slot": "slot", "funnel": "slot", "groove": "slot",
}
_CLAUSE = re.compile(rf"^(?:please\s+)?(?:{'|'.join(VERBS)})\s+(?P<a>.+?)\s+(?:into|onto|over|in)\s+(?P<b>.+)$", re.I)
_FILLER = re.compile(r"^(?:(?:first|finally|then|next|now|and)\s+)+", re.I)
_MANNER = re.compile(r"^(?:\w+ing|with|so that|making sure|while)\b", re.I)
_SPLIT = re.compile(r"\s*(?:,\s*and then|,\s*then|,\s*and|;|,|\band then\b|\bthen\b|\band\b)\s*", re.I)


@dataclass(frozen=True)
class Placement:
    held: int
    target: int


class Decomposer(ABC):
    """``decompose(instruction, scene) -> TTP`` (subtask rows in execution order)."""

    @abstractmethod
    def placements(self, instruction: str, scene: SceneGraph) -> list[Placement]: ...

    def decompose(self, instruction: str, scene: SceneGraph) -> list[SubtaskRow]:
        return ttp_from_placements(self.placements(instruction, scene), scene, instruction)


def ttp_from_placements(placements: list[Placement], scene: SceneGraph, instruction: str = "") -> list[SubtaskRow]:
    if not placements:
        raise DecompositionError(f"no placement found in {instruction!r}")
    objs = {o.id: o for o in scene.objects}
    used: set[int] = set()
    rows: list[SubtaskRow] = []
    prev = ""
    for k, p in enumerate(placements, start=1):
        for oid in (p.held, p.target):
            if oid not in objs:
                raise DecompositionError(f"object {oid} is not in scene {scene.seq}; ids: {sorted(objs)}")
        if p.held == p.target or p.held in used or p.target in used:
            raise DecompositionError(f"placement {k} reuses an object: {p}")
        used |= {p.held, p.target}
        cats = [objs[p.held].category, objs[p.target].category]
        g = f"g{k}"
        goal = f"insert {cats[0]} {p.held} into {cats[1]} {p.target}"
        rows.append(SubtaskRow(f"{g}.pick", "pick", (p.held,), g, (prev,) if prev else (),
                               categories=tuple(cats[:1]), goal=f"pick up {cats[0]} {p.held}"))
        rows.append(SubtaskRow(f"{g}.insert", "insert", (p.held, p.target), g, (f"{g}.pick",),
                               categories=tuple(cats), goal=goal))
        prev = f"{g}.insert"
    return rows


# --- offline rules ---------------------------------------------------------------------


TARGET_CATEGORIES = frozenset({"receptacle", "slot"})


def resolve_reference(
    ref: str, objects: list[SceneObject], exclude: set[int] | None = None, role: str = "held",
    letter_rank: dict[str, int] | None = None,
) -> int:
    """The id of the one object ``ref`` names; raise :class:`DecompositionError` listing candidates.

    ``role`` ("held" or "target") narrows a bare reference such as "A" to graspable objects or targets;
    ``letter_rank`` maps a letter label to its rank among the labels of that role (A, C -> 0, 1)."""
    exclude = exclude or set()
    said = normalise(ref)
    named = [o for o in objects if o.label and normalise(o.label) == said and o.id not in exclude]
    if named:  # the edge matched this very phrase to an object
        return max(named, key=lambda o: o.confidence).id
    text = ref.lower().strip().rstrip(".")
    words = [w for w in re.findall(r"[a-z_]+|\d+", text) if w not in {"the", "an"}]
    cands = [o for o in objects if o.category != "distractor"]
    cat = next((SYNONYMS[w] for w in words if w in SYNONYMS), None)
    if cat is not None:
        cands = [o for o in cands if o.category == cat]
    else:
        want_target = role == "target"
        cands = [o for o in cands if (o.category in TARGET_CATEGORIES) == want_target]
    m = re.search(r"(?<![\w-])(\d+)(?![\w-])", text)  # an id, not the 4 of "4-pin"
    if m:
        oid = int(m.group(1))
        if not any(o.id == oid for o in cands):
            raise DecompositionError(f"{ref!r}: no {cat or role} object with id {oid}; ids: {[o.id for o in cands]}")
        return oid
    letters = [w.lower() for w in re.findall(r"\b([A-Z])\b", ref)]  # labels are capitals: "bar A", not "a bar"
    if letters:
        k = (letter_rank or {}).get(letters[-1], ord(letters[-1]) - ord("a"))
        by_id = sorted(cands, key=lambda o: o.id)
        if not 0 <= k < len(by_id):
            raise DecompositionError(f"{ref!r}: label {letters[-1].upper()} but only {len(by_id)} candidates")
        return by_id[k].id
    cands = [o for o in cands if o.id not in exclude] or cands
    colour = next((COLOUR_LAB[w] for w in words if w in COLOUR_LAB), None)
    if colour is not None:  # nearest in CIELAB to the colour name's survey colour
        coloured = [o for o in cands if o.color_rgb is not None]
        if coloured:
            return min(coloured, key=lambda o: math.dist(srgb_to_lab(_rgb(o.color_rgb or [0, 0, 0])), colour)).id
    side = {"left": (1, 1.0), "right": (1, -1.0), "far": (0, 1.0), "near": (0, -1.0)}
    for w in words:
        if w in side and cands:
            axis, sign = side[w]
            return max(cands, key=lambda o: sign * float(o.mean[axis])).id
    if len(cands) == 1:
        return cands[0].id
    if not cands:
        raise DecompositionError(f"{ref!r} names no object; scene has {[(o.id, o.category) for o in objects]}")
    raise DecompositionError(f"{ref!r} is ambiguous: candidates {[(o.id, o.category) for o in cands]}")


def _rgb(c: list[int]) -> tuple[float, float, float]:
    return float(c[0]), float(c[1]), float(c[2])


class RuleDecomposer(Decomposer):
    """Offline decomposer for "dock X into Y" and "insert A into slot B and C into slot D"."""

    def placements(self, instruction: str, scene: SceneGraph) -> list[Placement]:
        text = " ".join(instruction.split()).rstrip(".")
        if not text:
            raise DecompositionError("empty instruction")
        clauses: list[tuple[str, str]] = []
        verb = "insert"
        for part in _SPLIT.split(text):
            part = _FILLER.sub("", part) if part else part
            if not part or _MANNER.match(part):
                continue  # "..., aligning its key with the keyway" says how, not what
            if not _CLAUSE.match(part):
                part = f"{verb} {part}"  # "... and C into slot D" inherits the verb
            m = _CLAUSE.match(part)
            if m is None:
                raise DecompositionError(f"cannot read {part!r}; expected '<verb> A into B' (verbs: dock, insert, put)")
            verb = part.split()[1] if part.lower().startswith("please ") else part.split()[0]
            clauses.append((m.group("a"), m.group("b")))
        ranks = [_letter_ranks([c[k] for c in clauses]) for k in (0, 1)]
        labels = {normalise(o.label) for o in scene.objects if o.label}
        said = [normalise(ref) for c in clauses for ref in c]
        if labels & set(said):  # the edge labels objects by this instruction's phrases
            missing = [ref for ref in said if ref not in labels]
            if missing:  # not seen yet: say so (the planner looks again) rather than guess by category
                raise DecompositionError(f"no object is labelled {missing[0]!r} yet; labels: {sorted(labels)}")
        out: list[Placement] = []
        used: set[int] = set()
        for a, b in clauses:
            held = resolve_reference(a, scene.objects, used, "held", ranks[0])
            target = resolve_reference(b, scene.objects, used | {held}, "target", ranks[1])
            used |= {held, target}
            out.append(Placement(held, target))
        return out


def _letter_ranks(refs: list[str]) -> dict[str, int]:
    ranks: dict[str, int] = {}
    for ref in refs:
        for w in re.findall(r"\b([A-Z])\b", ref):
            if w.lower() not in ranks:
                ranks[w.lower()] = len(ranks)
    return ranks


# --- VLM-driven ----------------------------------------------------------------------------


DECOMPOSE_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {"placements": {"type": "array", "items": {
        "type": "object", "properties": {"held": {"type": "integer"}, "target": {"type": "integer"}},
        "required": ["held", "target"], "additionalProperties": False}}},
    "required": ["placements"],
}


def decompose_messages(instruction: str, scene: SceneGraph) -> list[dict[str, Any]]:
    objects = [{"id": o.id, "category": o.category, "label": o.label, "color_rgb": o.color_rgb,
                "p_base": [round(float(v), 3) for v in o.mean]} for o in scene.objects]
    system = ("You decompose robot assembly instructions into placements (pick object `held`, insert it into "
              "object `target`), in execution order, using only object ids from the scene. Answer with one JSON "
              "object matching this schema and nothing else:\n" + json.dumps(DECOMPOSE_SCHEMA))
    user = json.dumps({"request": "decompose", "instruction": instruction, "objects": objects})
    return [{"role": "system", "content": system}, {"role": "user", "content": user}]


class VLMDecomposer(Decomposer):
    """Asks a VLM backend (any :class:`~progvlm.cloud.vlm.base.VLM`) for the placements."""

    def __init__(self, vlm: VLM, max_tries: int = 2) -> None:
        self.vlm, self.max_tries = vlm, max_tries

    def placements(self, instruction: str, scene: SceneGraph) -> list[Placement]:
        messages = decompose_messages(instruction, scene)
        err = ""
        for _ in range(self.max_tries):
            try:
                text = self.vlm.complete(messages).text
            except VLMError as exc:
                err = str(exc)
                continue
            try:
                start, end = text.index("{"), text.rindex("}") + 1
                data = json.loads(text[start:end])
                rows = [Placement(int(p["held"]), int(p["target"])) for p in data["placements"]]
                ttp_from_placements(rows, scene, instruction)  # validates ids
                return rows
            except (ValueError, KeyError, TypeError, DecompositionError) as exc:
                err = f"{type(exc).__name__}: {exc}"
                messages = [*messages, {"role": "assistant", "content": text},
                            {"role": "user", "content": f"That answer was rejected ({err}). Answer again."}]
        raise DecompositionError(f"VLM decomposition failed after {self.max_tries} tries: {err}")
