"""For the per-package config tests: a value just outside each declared range, and the check that
building the config with it raises ConfigError naming the field, the value and the range."""

from __future__ import annotations

import inspect
from types import ModuleType
from typing import Any

import pytest
from annotated_types import Ge, Gt, Le, Lt
from progvlm.common.config import Config, valid_range
from progvlm.common.errors import ConfigError


def configs_in(module: ModuleType) -> list[type[Config]]:
    """The Config classes a module defines."""
    return [c for _, c in inspect.getmembers(module, inspect.isclass)
            if issubclass(c, Config) and c is not Config and c.__module__ == module.__name__]


def out_of_range(model: type[Config]) -> list[tuple[str, Any]]:
    """``(field, value)`` for each ranged field of ``model``: the open bound itself, else one past the bound."""
    cases = []
    for name, info in model.model_fields.items():
        bounds = {type(m): m for m in info.metadata if isinstance(m, Ge | Gt | Le | Lt)}
        if not bounds:
            continue
        is_int = info.annotation is int
        if Lt in bounds:
            bad: Any = bounds[Lt].lt
        elif Le in bounds:
            hi = bounds[Le].le
            bad = hi + max(abs(hi), 1)
        elif Gt in bounds:
            bad = bounds[Gt].gt
        else:
            lo = bounds[Ge].ge
            bad = lo - max(abs(lo), 1)
        cases.append((name, int(bad) if is_int else float(bad)))
    return cases


def check_ranges(model: type[Config]) -> int:
    """Build ``model`` with each out-of-range value; return how many ranged fields were checked."""
    cases = out_of_range(model)
    for name, bad in cases:
        with pytest.raises(ConfigError) as info:
            model(**{name: bad})
        text = str(info.value)
        rng = valid_range(model.model_fields[name])
        assert f"{model.__name__}.{name}" in text and rng in text and f"got {bad!r}" in text, text
    return len(cases)
