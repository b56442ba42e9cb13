"""The one base of every configuration in progvlm: validated when built, frozen, no unknown keys.

A setting's valid range is declared once, as pydantic ``Field`` constraints (``gt``, ``ge``,
``lt``, ``le``); a bad value raises :class:`~progvlm.common.errors.ConfigError` (never pydantic's
``ValidationError``) whose message names the field, its range and the value given::

    >>> from progvlm.edge.spatial.config import SpatialConfig
    >>> SpatialConfig(zones={"r1_m": 0.9, "r2_m": 0.6})
    ConfigError: SpatialConfig.zones: r1_m must be less than r2_m, got r1_m=0.9 and r2_m=0.6
    >>> SpatialConfig(zones={"r1_m": -0.3})
    ConfigError: SpatialConfig.zones.r1_m must be in (0, 1], got -0.3

Every way of building one raises the same error: the constructor, ``model_validate`` (a dict,
e.g. from a file), ``model_validate_json``, and ``model_copy(update=...)``, which, unlike
pydantic's, validates the updated values. Floats must be finite, and defaults are validated too,
so a default outside its own declared range fails the first time the config is built.

Units are in the field names (``r1_m``, ``max_scene_age_s``), so messages do not repeat them.
"""

from __future__ import annotations

import types
from collections.abc import Mapping
from typing import Any, Self, Union, get_args, get_origin

from annotated_types import Ge, Gt, Le, Lt
from progvlm.common.errors import ConfigError
from pydantic import BaseModel, ConfigDict, ValidationError
from pydantic.fields import FieldInfo


class Config(BaseModel):
    """Base of every configuration model (see the module docstring)."""

    model_config = ConfigDict(
        extra="forbid", frozen=True, allow_inf_nan=False, validate_default=True, use_attribute_docstrings=True,
    )

    def __init__(self, /, **data: Any) -> None:
        try:
            super().__init__(**data)
        except ValidationError as exc:
            raise config_error(type(self), exc) from None

    # Marks the constructor as pydantic's own, so a nested config (``SpatialConfig(zones={...})``) is
    # validated inside its parent rather than through this constructor: the parent's error then
    # holds the whole path (``zones.r1_m``) instead of a ConfigError wrapped in a ValidationError.
    __init__.__pydantic_base_init__ = True  # type: ignore[attr-defined]

    @classmethod
    def model_validate(cls, *args: Any, **kwargs: Any) -> Self:
        try:
            return super().model_validate(*args, **kwargs)
        except ValidationError as exc:
            raise config_error(cls, exc) from None

    @classmethod
    def model_validate_json(cls, *args: Any, **kwargs: Any) -> Self:
        try:
            return super().model_validate_json(*args, **kwargs)
        except ValidationError as exc:
            raise config_error(cls, exc) from None

    @classmethod
    def model_validate_strings(cls, *args: Any, **kwargs: Any) -> Self:
        try:
            return super().model_validate_strings(*args, **kwargs)
        except ValidationError as exc:
            raise config_error(cls, exc) from None

    def model_copy(self, *, update: Mapping[str, Any] | None = None, deep: bool = False) -> Self:
        """A copy with ``update`` applied and validated (pydantic's own copy does not validate)."""
        if not update:
            return super().model_copy(deep=deep)
        return type(self).model_validate({**dict(self), **update})


# --- messages -----------------------------------------------------------------


def _model_of(annotation: Any) -> type[BaseModel] | None:
    """The config class an annotation holds (``Caps``, ``Caps | None``), or None."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    if get_origin(annotation) in (Union, types.UnionType):
        for arg in get_args(annotation):
            if (found := _model_of(arg)) is not None:
                return found
    return None


def _field_at(model: type[BaseModel], loc: tuple[int | str, ...]) -> tuple[type[BaseModel], FieldInfo | None]:
    """The model owning the last part of ``loc`` and that field's info (None if it is not a field)."""
    owner, info = model, None
    for k, part in enumerate(loc):
        info = owner.model_fields.get(str(part))
        if info is None:
            return owner, None
        nested = _model_of(info.annotation)
        if k < len(loc) - 1:
            if nested is None:
                return owner, info
            owner = nested
    return owner, info


def _num(x: Any) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def valid_range(info: FieldInfo) -> str:
    """A field's declared range: ``(0, 1]``, ``>= 1``, or ``""`` if it declares none."""
    lo: Any = None
    hi: Any = None
    lo_open = hi_open = False
    for meta in info.metadata:
        if isinstance(meta, Gt):
            lo, lo_open = meta.gt, True
        elif isinstance(meta, Ge):
            lo, lo_open = meta.ge, False
        elif isinstance(meta, Lt):
            hi, hi_open = meta.lt, True
        elif isinstance(meta, Le):
            hi, hi_open = meta.le, False
    if lo is not None and hi is not None:
        return f"{'(' if lo_open else '['}{_num(lo)}, {_num(hi)}{')' if hi_open else ']'}"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {_num(lo)}"
    if hi is not None:
        return f"{'<' if hi_open else '<='} {_num(hi)}"
    return ""


_RANGE_ERRORS = {"greater_than", "greater_than_equal", "less_than", "less_than_equal"}


def _describe(model: type[BaseModel], err: Any) -> str:
    loc = tuple(err["loc"])
    where = ".".join([model.__name__, *(f"[{p}]" if isinstance(p, int) else str(p) for p in loc)]).replace(".[", "[")
    owner, info = _field_at(model, loc)
    value = err.get("input")
    got = "" if isinstance(value, dict) else f", got {value!r}"
    kind = err["type"]
    if kind in _RANGE_ERRORS and info is not None and (rng := valid_range(info)):
        return f"{where} must be {'in ' + rng if rng[0] in '[(' else rng}{got}"
    if kind == "extra_forbidden":
        return f"{where} is not a setting of {owner.__name__}; its settings: {', '.join(owner.model_fields)}"
    msg = str(err["msg"])
    if kind == "value_error":  # a validator's own message, which names its fields and values
        return f"{where}: {msg.removeprefix('Value error, ')}"
    return f"{where} {msg.replace('Input should be', 'must be', 1)}{got}"


def config_error(model: type[BaseModel], exc: ValidationError) -> ConfigError:
    """One :class:`ConfigError` for all of ``exc``'s errors, each naming field, range and value."""
    return ConfigError("; ".join(_describe(model, err) for err in exc.errors(include_url=False)))
