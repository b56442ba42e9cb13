"""The pydantic floor for ``progvlm bench transport``: the least a decode into pydantic models can cost.

    model = decode_floor.decode_unchecked(payload, SceneGraph)   # bench only: a valid-looking model, built blind

msgspec checks the payload into a compiled view (the fastest validation here),
then every model is built the cheapest way pydantic allows: ``object.__new__``
and its ``__dict__`` set directly, with numpy arrays as the models hold them. No
pydantic validator runs, nothing is copied twice: no decoder that hands the
receiver pydantic instances (with numpy arrays) can do less work, so if this
misses the 1.3x goal, every such decoder does. Not for production: it skips
pydantic's own checks (the view's are the same, but nothing here proves it).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cache
from typing import Any

import numpy as np
from msgspec.structs import astuple
from progvlm.common import codec, compiled
from progvlm.common.arrays import _sym_from_value
from progvlm.common.messages import Message
from pydantic import BaseModel

Convert = Callable[[Any], Any]
_new = object.__new__
_set = object.__setattr__


def _converter(schema: dict[str, Any], defs: dict[str, Any]) -> Convert | None:
    """How a view's value of ``schema`` becomes the model's (None: it already is)."""
    kind = schema["type"]
    if kind == "default":
        return _converter(schema["schema"], defs)
    if kind == "definitions":
        return _converter(schema["schema"], defs | {d["ref"]: d for d in schema["definitions"]})
    if kind == "definition-ref":
        return _converter(defs[schema["schema_ref"]], defs)
    if kind == "model":
        cls = schema["cls"]
        return lambda view: _build(cls, view)
    if kind == "nullable":
        inner = _converter(schema["schema"], defs)
        return None if inner is None else (lambda value: None if value is None else inner(value))
    if kind == "list":
        item = _converter(schema["items_schema"], defs)
        return list if item is None else (lambda value: [item(v) for v in value])
    if kind == "function-after":
        fn = schema["function"]["function"]
        return (lambda value: _sym_from_value(list(value))) if fn is _sym_from_value else np.array
    return None


@cache
def _plan(cls: type[BaseModel]) -> tuple[tuple[str, ...], tuple[tuple[str, Convert], ...]]:
    """(every field name, in view order; the fields whose view value needs converting, with their converter)."""
    fields = compiled.model_fields(cls)
    convs = ((name, _converter(schema, defs)) for name, (schema, defs) in fields.items())
    return tuple(fields), tuple((name, conv) for name, conv in convs if conv is not None)


def _build(cls: type[BaseModel], view: Any) -> Any:
    names, convs = _plan(cls)
    values = dict(zip(names, astuple(view), strict=True))  # in C; Python runs only for the converted fields
    for name, conv in convs:
        values[name] = conv(values[name])
    model = _new(cls)
    _set(model, "__dict__", values)
    _set(model, "__pydantic_fields_set__", set(values))
    _set(model, "__pydantic_extra__", None)
    _set(model, "__pydantic_private__", None)
    return model


def decode_unchecked(payload: bytes, cls: type[Message]) -> Any:
    """``cls`` decoded through its compiled view, the models built without pydantic validation (bench only)."""
    return _build(cls, codec.decode_view(payload, cls))
