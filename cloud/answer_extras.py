"""The parts of a JSON answer besides its calls: ``features`` (F), ``relations`` (SR) and ``reason``.

Each has a closed schema, so nothing the model writes can grow the prompts that
re-send it (E_motion carries F and the validated edges) or overwrite what the edge
perceived: a feature object has only the keys of :class:`ObjectFeatures` (no
``category``, ``state``, ``mean``...), a relation only ``i``, ``j``, ``type`` and a few
scalar ``constraints``, and every object id is a non-negative integer (a key: ASCII digits).
Entries about objects not in the scene (one out of view) are dropped, as the topology would.
Any fault raises :class:`~progvlm.common.errors.ParseError` (``bad_features`` or
``bad_relations``) naming the first one.
"""

from __future__ import annotations

import copy
import functools
import re
from collections.abc import Collection
from typing import Annotated, Any, Literal

from progvlm.cloud.topology import SemanticRelation
from progvlm.common.errors import ParseError
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, StringConstraints, ValidationError

MAX_RELATIONS = 32
MAX_FEATURE_OBJECTS = 32
MAX_CONSTRAINTS = 8
MAX_REASON = 400
ANSWER_KEYS = frozenset({"calls", "relations", "features", "reason"})

_PRINTABLE = re.compile(r"[ -~]*", re.ASCII)


def _printable(text: str) -> str:
    # Checked here, not as a schema pattern, so the prompt's schema stays short.
    if _PRINTABLE.fullmatch(text) is None:
        raise ValueError("only printable ASCII is allowed")
    return text


ObjectId = Annotated[int, Field(ge=0)]
Word = Annotated[str, StringConstraints(max_length=32), AfterValidator(_printable)]
Note = Annotated[str, StringConstraints(max_length=120), AfterValidator(_printable)]
Key = Annotated[str, StringConstraints(max_length=32, pattern=r"^[a-z_][a-z0-9_]*$")]
Scalar = bool | Annotated[float, Field(allow_inf_nan=False)] | Word
_ID_KEY = re.compile(r"[0-9]{1,9}", re.ASCII)


class ObjectFeatures(BaseModel):
    """F[i]: what the model makes of object ``i``; the edge's fields (category, state, pose) are not here."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)

    role: Literal["held", "target", "obstacle", "support", "other"] | None = None
    graspable: bool | None = None
    accepts: ObjectId | None = None
    """The id of the part this target receives."""
    color: Word | None = None
    shape: Word | None = None
    note: Note | None = None


class RelationClaim(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)

    i: ObjectId
    j: ObjectId
    type: Literal["containing", "contact", "nearby", "separate"]
    constraints: Annotated[dict[Key, Scalar], Field(max_length=MAX_CONSTRAINTS)] = Field(default_factory=dict)


def _first_error(exc: ValidationError) -> str:
    err = exc.errors()[0]
    where = ".".join(str(p)[:32] for p in err["loc"]) or "value"
    return f"{where}: {str(err['msg'])[:120]}"


def read_features(raw: Any, object_ids: Collection[int]) -> dict[int, dict[str, Any]]:
    """``{"3": {"role": "target"}}`` -> ``{3: {"role": "target"}}``; None or absent -> ``{}``."""
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise ParseError(f"'features' must be an object of object id -> features, got {type(raw).__name__}",
                         "bad_features")
    if len(raw) > MAX_FEATURE_OBJECTS:
        raise ParseError(f"'features' names {len(raw)} objects; at most {MAX_FEATURE_OBJECTS}", "bad_features")
    out: dict[int, dict[str, Any]] = {}
    for key, value in raw.items():
        # ASCII digits only: str.isdigit() is true for "²" (int() then raises) and "٠" (int() reads 0).
        if not isinstance(key, str) or _ID_KEY.fullmatch(key) is None:
            raise ParseError(f"features: key {str(key)[:20]!r} is not an object id (ASCII digits)", "bad_features")
        oid = int(key)
        try:
            feats = ObjectFeatures.model_validate(value)
        except ValidationError as exc:
            raise ParseError(f"features[{oid}]: {_first_error(exc)}; keys allowed: "
                             f"{', '.join(ObjectFeatures.model_fields)}", "bad_features") from None
        if oid in object_ids:
            out[oid] = feats.model_dump(exclude_none=True)
    return out


def read_relations(raw: Any, object_ids: Collection[int]) -> tuple[SemanticRelation, ...]:
    """The ``relations`` list as semantic relations between objects in the scene; None or absent -> ``()``."""
    if raw is None:
        return ()
    if not isinstance(raw, list):
        raise ParseError(f"'relations' must be a list, got {type(raw).__name__}", "bad_relations")
    if len(raw) > MAX_RELATIONS:
        raise ParseError(f"{len(raw)} relations; at most {MAX_RELATIONS}", "bad_relations")
    out = []
    for k, item in enumerate(raw):
        try:
            rel = RelationClaim.model_validate(item)
        except ValidationError as exc:
            raise ParseError(f"relation {k}: {_first_error(exc)}", "bad_relations") from None
        if rel.i in object_ids and rel.j in object_ids:
            out.append(SemanticRelation(rel.i, rel.j, rel.type, dict(rel.constraints)))
    return tuple(out)


def read_reason(raw: Any) -> str:
    if raw is None:
        return ""
    if not isinstance(raw, str):
        raise ParseError(f"'reason' must be a string, got {type(raw).__name__}", "syntax")
    return raw[:MAX_REASON]


def _compact(schema: Any) -> Any:
    """A pydantic JSON schema without titles, defaults, descriptions and ``null`` alternatives
    (optional fields are simply not required): the same constraints in fewer prompt tokens."""
    if isinstance(schema, list):
        return [_compact(x) for x in schema]
    if not isinstance(schema, dict):
        return schema
    alts = [x for x in schema.get("anyOf", []) if x != {"type": "null"}]
    if "anyOf" in schema and len(alts) == 1:
        return _compact(alts[0])
    return {k: _compact(v) for k, v in schema.items() if k not in ("title", "default", "description")}


@functools.cache
def _output_schema_parts() -> dict[str, Any]:
    # Generating a pydantic JSON schema costs ~3 ms of CPU and every prompt's system message embeds these:
    # generated once per process (the models do not change while it runs).
    return {
        "relations": {"type": "array", "maxItems": MAX_RELATIONS, "items": _compact(RelationClaim.model_json_schema())},
        "features": {"type": "object", "description": "object id (digits) -> what you perceive of it",
                     "additionalProperties": _compact(ObjectFeatures.model_json_schema())},
    }


def output_schema_parts() -> dict[str, Any]:
    """JSON schemas of ``relations`` and ``features`` for the prompt's output schema, from the models (a copy
    the caller may change)."""
    return copy.deepcopy(_output_schema_parts())
