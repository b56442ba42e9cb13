"""Compiled twins of the wire messages: read-only msgspec Structs generated from the pydantic models.

    view = codec.decode_view(payload, SceneGraph)     # a SceneGraphView: same field names, checked in C
    view.objects[0].mean                              # (x, y, z): a tuple of floats, not an ndarray

The pydantic models in :mod:`progvlm.common.messages` stay the schema. This module
walks each model's pydantic-core schema (the one pydantic itself validates with) and
builds a frozen ``msgspec.Struct`` per model with the same field names, types,
``Literal`` choices, bounds (``ge``/``gt``/``le``/``lt``, lengths, patterns) and
defaults; it holds no schema of its own. msgspec then decodes the msgpack envelope
straight into these Structs and checks every constraint in C.

A view differs from its model in what it holds, never in what it accepts:

* a fixed array (``Vec3``, ``Mat4``...) is a tuple of floats, a matrix a tuple of row
  tuples (``np.array(view.T_base_ee)`` is the 4x4 matrix), and a covariance (``Cov3f``)
  is its wire form, the upper triangle ``(xx, xy, xz, yy, yz, zz)``: see :func:`sym3`;
* a list field is a tuple; a dict field is a plain dict (do not change it);
* views are frozen (attribute assignment raises) and compare equal field by field;
* a decoded view's ``seq``/``stamp_ns`` are the envelope's; a view built by hand
  (``view_type(GoalReply)(goal_id="g", accepted=True)``) holds ``msgspec.UNSET`` there
  until a publisher stamps it;
* ``omit_defaults`` tests identity: a field a foreign producer sent equal to its
  default (``"confidence": 1.0``) stays in the view's re-encoding, which is still
  valid v2; bytes written by progvlm re-encode unchanged.

Finiteness: pydantic's ``allow_inf_nan=False`` becomes ``Meta(ge=-max, le=max)`` of the
float range in force (float32's for the ``...f`` types): NaN fails every comparison and
infinity fails one, so both are rejected in C.
Any-shape ``Array`` fields (the codec's ndarray extension) have no compiled twin: a
model with one gets no view and :func:`view_type` says so.
"""

from __future__ import annotations

import re
import sys
import weakref
from functools import cache
from typing import Annotated, Any, Literal, Union, cast

import msgspec
from msgspec import UNSET, Meta, UnsetType
from msgspec.structs import force_setattr
from progvlm.common.arrays import _sym_from_value
from progvlm.common.messages import SCHEMAS, Message
from pydantic import BaseModel

F64_MAX = sys.float_info.max
HEADER_FIELDS = ("seq", "stamp_ns")
"""Fields of every message that travel in the envelope, not in the body."""


class UncompilableSchemaError(TypeError):
    """A pydantic schema uses a construct this module has no msgspec twin for."""


def _meta(schema: dict[str, Any], *keys: str) -> dict[str, Any]:
    return {k: schema[k] for k in keys if schema.get(k) is not None}


def _annotate(tp: Any, constraints: dict[str, Any]) -> Any:
    return Annotated[tp, Meta(**constraints)] if constraints else tp


def _pattern(pattern: str) -> str:
    # pydantic matches with Rust's regex, where "$" is the end of the text; in Python's re a final
    # "$" also matches before a trailing newline, so "abc\n" would pass. "\Z" is Rust's "$".
    if pattern.endswith("$") and not pattern.endswith("\\$"):
        pattern = pattern[:-1] + r"\Z"
    re.compile(pattern)
    return pattern


def _int_bounds(schema: dict[str, Any]) -> dict[str, Any]:
    # msgspec takes int bounds within int64 only: lt=2**63 is le=2**63 - 1, the same integers.
    out = _meta(schema, "ge", "le", "multiple_of")
    if schema.get("gt") is not None:
        out["ge"] = schema["gt"] + 1
    if schema.get("lt") is not None:
        out["le"] = schema["lt"] - 1
    return out


def _float(schema: dict[str, Any]) -> Any:
    bounds = _meta(schema, "ge", "gt", "le", "lt")
    if schema.get("allow_inf_nan", True) is False:  # NaN and inf fail a comparison: rejected in C
        if "ge" not in bounds and "gt" not in bounds:
            bounds["ge"] = -F64_MAX
        if "le" not in bounds and "lt" not in bounds:
            bounds["le"] = F64_MAX
    return _annotate(float, bounds)


def _fixed(schema: dict[str, Any], defs: dict[str, Any]) -> Any:
    """A nested fixed-length list schema as nested fixed-length tuples."""
    if schema["type"] != "list":
        return _type(schema, defs)
    n = schema.get("min_length")
    if n is None or n != schema.get("max_length"):
        raise UncompilableSchemaError(f"a fixed array needs min_length == max_length, got {schema}")
    item = _fixed(schema["items_schema"], defs)
    return tuple.__class_getitem__((item,) * n)


def _function_after(schema: dict[str, Any], defs: dict[str, Any]) -> Any:
    fn = schema["function"]["function"]
    inner = schema["schema"]
    if fn is _sym_from_value:  # Symmetric3: the six-value wire form (the 3x3 choice is the reference path's)
        return _fixed(inner["choices"][0], defs)
    if getattr(fn, "__name__", "") == "array" and inner["type"] == "list":  # Fixed(...): np.array of a list
        return _fixed(inner, defs)
    raise UncompilableSchemaError(f"no compiled twin for the validator {fn!r}")


def _type(schema: dict[str, Any], defs: dict[str, Any]) -> Any:
    """The msgspec type (with constraints) that accepts what ``schema`` accepts in strict mode."""
    kind = schema["type"]
    if kind == "definitions":
        defs = defs | {d["ref"]: d for d in schema["definitions"]}
        return _type(schema["schema"], defs)
    if kind == "definition-ref":
        return _type(defs[schema["schema_ref"]], defs)
    if kind == "model":
        return _struct(schema["cls"])
    if kind == "bool":
        return bool
    if kind == "int":
        return _annotate(int, _int_bounds(schema))
    if kind == "float":
        return _float(schema)
    if kind == "str":
        cons = _meta(schema, "min_length", "max_length")
        if schema.get("pattern") is not None:
            cons["pattern"] = _pattern(str(schema["pattern"]))
        return _annotate(str, cons)
    if kind == "bytes":
        return _annotate(bytes, _meta(schema, "min_length", "max_length"))
    if kind == "literal":
        return Literal.__getitem__(tuple(schema["expected"]))
    if kind == "nullable":
        return _type(schema["schema"], defs) | None
    if kind == "list":
        items = tuple.__class_getitem__((_type(schema["items_schema"], defs), ...))
        return _annotate(items, _meta(schema, "min_length", "max_length"))
    if kind == "dict":
        key, value = _type(schema["keys_schema"], defs), _type(schema["values_schema"], defs)
        return _annotate(dict[key, value], _meta(schema, "min_length", "max_length"))  # type: ignore[valid-type]
    if kind == "union":
        choices = [c[0] if isinstance(c, tuple) else c for c in schema["choices"]]
        return Union.__getitem__(tuple(_type(c, defs) for c in choices))
    if kind == "function-after":
        return _function_after(schema, defs)
    raise UncompilableSchemaError(f"no compiled twin for a {kind!r} schema: {schema.get('ref', '')}")


def _default(schema: dict[str, Any]) -> tuple[dict[str, Any], Any]:
    """(inner schema, the msgspec default or NODEFAULT) of a field schema."""
    if schema["type"] != "default":
        return schema, msgspec.NODEFAULT
    if "default_factory" in schema:
        value = schema["default_factory"]()
        if value == [] or value == {}:
            return schema["schema"], () if value == [] else msgspec.field(default_factory=dict)
        raise UncompilableSchemaError(f"default factory {schema['default_factory']!r} is not list or dict")
    value = schema["default"]
    return schema["schema"], tuple(value) if isinstance(value, list) else value


def model_fields(cls: type[BaseModel]) -> dict[str, Any]:
    """Each field's pydantic-core schema (with the definitions it may refer to), in declaration order."""
    schema = cls.__pydantic_core_schema__
    defs: dict[str, Any] = {}
    while schema["type"] == "definitions":
        defs |= {d["ref"]: d for d in schema["definitions"]}
        schema = schema["schema"]
    if schema["type"] != "model" or schema["schema"]["type"] != "model-fields":
        raise UncompilableSchemaError(f"{cls.__name__}: not a plain model schema")
    if schema.get("config", {}).get("extra_fields_behavior") != "forbid":
        raise UncompilableSchemaError(f"{cls.__name__}: the wire models forbid extra fields")
    return {name: (field["schema"], defs) for name, field in schema["schema"]["fields"].items()}


_MODEL_OF: dict[type[msgspec.Struct], type[BaseModel]] = {}


@cache
def _struct(cls: type[BaseModel]) -> type[msgspec.Struct]:
    fields: list[tuple[str, Any, Any]] = []
    header = issubclass(cls, Message)
    for name, (schema, defs) in model_fields(cls).items():
        if header and name in HEADER_FIELDS:  # in the envelope; UNSET in a body that does not repeat it
            # Bounded as in the model: a message nested in another's body (a result inside a result reply)
            # carries its own header there, and must be refused where pydantic refuses it.
            fields.append((name, header_type(cast(type[Message], cls), name) | UnsetType, UNSET))
            continue
        inner, default = _default(schema)
        fields.append((name, _type(inner, defs), default))
    view: type[msgspec.Struct] = msgspec.defstruct(
        f"{cls.__name__}View", fields, kw_only=True, frozen=True, forbid_unknown_fields=True, omit_defaults=True,
        module=__name__, weakref=header,  # a message's view can be tied to the body bytes it came from
    )
    _MODEL_OF[view] = cls
    return view


def view_type(cls: type[BaseModel]) -> type[msgspec.Struct]:
    """The generated read-only Struct of ``cls`` (cached): same field names, same constraints."""
    return _struct(cls)


def model_of(view: type[msgspec.Struct]) -> type[BaseModel]:
    """The pydantic model a generated view type twins."""
    try:
        return _MODEL_OF[view]
    except KeyError:
        raise TypeError(f"{view.__name__} is not a generated view") from None


def message_of(view: type[msgspec.Struct]) -> type[Message]:
    """The message class a generated top-level view type twins."""
    cls = model_of(view)
    if not issubclass(cls, Message):
        raise TypeError(f"{view.__name__} is the view of {cls.__name__}, not of a message")
    return cls


def view_of(model: BaseModel) -> Any:
    """The view of a (valid) pydantic model: its wire values, converted and checked by msgspec.

    Fields equal to their default are left to the view's own default, as the wire leaves them out: msgspec's
    ``omit_defaults`` tests a value by identity, so only then does the view encode to the model's bytes."""
    values = model.__pydantic_serializer__.to_python(model, exclude_defaults=True)
    if isinstance(model, Message):
        values["seq"], values["stamp_ns"] = model.seq, model.stamp_ns
    return msgspec.convert(values, view_type(type(model)), builtin_types=(bytes,))


def header_type(cls: type[Message], field: str) -> Any:
    """The compiled type of a header field (``seq``/``stamp_ns``) of message ``cls``."""
    schema, defs = model_fields(cls)[field]
    return _type(_default(schema)[0], defs)


class _Schema(msgspec.Struct):
    schema: str


_PEEK = msgspec.msgpack.Decoder(_Schema)
"""Reads only the envelope's schema name (msgspec skips the rest without building it)."""


def decode(payload: bytes | bytearray | memoryview, cls: type[Message] | None) -> Any:
    """``cls``'s view of ``payload`` (``cls`` None: the message the envelope names), or None where the compiled
    schema rejects it (then ask the reference path)."""
    try:
        if cls is None:
            cls = SCHEMAS.get(_PEEK.decode(payload).schema)
            if cls is None:
                return None
        env = envelope_decoder(cls).decode(payload)
    except (msgspec.DecodeError, msgspec.ValidationError):
        return None
    view = env.body
    if view.seq is not UNSET or view.stamp_ns is not UNSET:  # a body must not repeat the envelope's header
        return None
    force_setattr(view, "seq", env.seq)
    force_setattr(view, "stamp_ns", env.stamp_ns)
    if type(payload) is bytes:  # immutable: still the view's bytes when it is forwarded
        _remember_payload(view, payload)
    return view


class _RawBody(msgspec.Struct):
    body: msgspec.Raw


_RAW_BODY = msgspec.msgpack.Decoder(_RawBody)
"""The envelope's body as the bytes it arrived in (msgspec skips the other keys and points into the payload)."""
_PAYLOADS: dict[int, tuple[weakref.ref[Any], bytes]] = {}


def _remember_payload(view: Any, payload: bytes) -> None:
    # Only the payload is kept here (its body is found again when the view is forwarded): most views are read,
    # not forwarded. An id key with a weakref, as a frozen Struct that compares field by field hashes slowly.
    key = id(view)
    _PAYLOADS[key] = (weakref.ref(view, lambda _r: _PAYLOADS.pop(key, None)), payload)


def source_body(view: Any) -> msgspec.Raw | None:
    """The body bytes a decoded message view came from, or None (a view built otherwise).

    A view is frozen and was decoded from exactly these bytes, so re-sending them re-sends its values: the
    codec forwards a received view without encoding it again. The bytes are the sender's: a body progvlm wrote
    comes out byte for byte as :func:`~progvlm.common.codec.encode` would write it; a foreign one as it came
    (fields equal to their default kept, float64 where progvlm would write float32), which decodes to the same
    view."""
    entry = _PAYLOADS.get(id(view))
    if entry is None or entry[0]() is not view:
        return None
    body: msgspec.Raw = _RAW_BODY.decode(entry[1]).body
    return body


def sym3(upper: tuple[float, ...]) -> Any:
    """The 3x3 float64 matrix of a covariance's upper triangle ``(xx, xy, xz, yy, yz, zz)``."""
    return _sym_from_value(list(upper))


_DECODERS: dict[type[Message], msgspec.msgpack.Decoder[Any]] = {}


def envelope_decoder(cls: type[Message]) -> msgspec.msgpack.Decoder[Any]:
    """A decoder of ``cls``'s whole envelope: ``schema``/``version`` must be this message's, the body its view."""
    dec = _DECODERS.get(cls)
    if dec is None:
        dec = _DECODERS[cls] = _envelope_decoder(cls)
    return dec


def _envelope_decoder(cls: type[Message]) -> msgspec.msgpack.Decoder[Any]:
    env = msgspec.defstruct(
        f"{cls.__name__}Envelope",
        [
            ("schema", Literal.__getitem__((cls.SCHEMA,))),
            ("version", Literal.__getitem__((cls.VERSION,))),
            ("seq", header_type(cls, "seq")),
            ("stamp_ns", header_type(cls, "stamp_ns")),
            ("body", view_type(cls)),
        ],
        forbid_unknown_fields=True,
        module=__name__,
    )
    return msgspec.msgpack.Decoder(env)
