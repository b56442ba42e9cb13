"""The config base: every way of building a config raises ConfigError naming field, range and value."""

from __future__ import annotations

import math
from typing import Literal

import pytest
from progvlm.common.config import Config, valid_range
from progvlm.common.errors import ConfigError
from pydantic import Field, ValidationError, model_validator


class Inner(Config):
    gain: float = Field(0.5, gt=0.0, le=1.0)
    count: int = Field(3, ge=1)
    mode: Literal["a", "b"] = "a"


class Outer(Config):
    inner: Inner = Inner()
    limit_m: float | None = Field(0.1, ge=-1.0, lt=1.0)
    lo: float = 0.0
    hi: float = 1.0

    @model_validator(mode="after")
    def _ordered(self) -> Outer:
        if not self.lo < self.hi:
            raise ValueError(f"lo must be below hi, got lo={self.lo} and hi={self.hi}")
        return self


class BadDefault(Config):
    gain: float = Field(2.0, le=1.0)


def test_range_message_names_field_range_and_value() -> None:
    with pytest.raises(ConfigError) as info:
        Outer(inner={"gain": 1.5})
    assert str(info.value) == "Outer.inner.gain must be in (0, 1], got 1.5"
    with pytest.raises(ConfigError, match=r"^Inner.count must be >= 1, got 0$"):
        Inner(count=0)
    with pytest.raises(ConfigError, match=r"^Outer.limit_m must be in \[-1, 1\), got 1.0$"):
        Outer(limit_m=1.0)
    assert Outer(limit_m=None).limit_m is None


def test_not_a_validation_error_but_a_value_error() -> None:
    with pytest.raises(ConfigError) as info:
        Inner(gain=0.0)
    assert not isinstance(info.value, ValidationError)
    assert isinstance(info.value, ValueError)  # callers catching ValueError keep working


def test_non_finite_unknown_key_literal_and_validator_messages() -> None:
    with pytest.raises(ConfigError, match=r"^Inner.gain must be a finite number, got nan$"):
        Inner(gain=math.nan)
    with pytest.raises(ConfigError, match=r"Outer.inner.gian is not a setting of Inner; its settings: gain, count, mode"):
        Outer(inner={"gian": 0.3})
    with pytest.raises(ConfigError, match=r"Inner.mode must be 'a' or 'b', got 'c'"):
        Inner(mode="c")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"^Outer: lo must be below hi, got lo=2.0 and hi=1.0$"):
        Outer(lo=2.0)


def test_every_error_is_reported() -> None:
    with pytest.raises(ConfigError) as info:
        Outer(inner={"gain": 0.0, "count": 0})
    assert "inner.gain must be in (0, 1], got 0.0" in str(info.value)
    assert "inner.count must be >= 1, got 0" in str(info.value)


def test_validate_copy_and_json_raise_config_error_too() -> None:
    with pytest.raises(ConfigError, match=r"Outer.inner.gain must be in \(0, 1\], got 7"):
        Outer.model_validate({"inner": {"gain": 7}})
    with pytest.raises(ConfigError, match=r"Inner.gain must be in \(0, 1\], got -1"):
        Inner.model_validate_json('{"gain": -1}')
    ok = Inner(gain=0.2)
    assert ok.model_copy(update={"count": 4}) == Inner(gain=0.2, count=4)
    with pytest.raises(ConfigError, match=r"Inner.count must be >= 1, got -4"):
        ok.model_copy(update={"count": -4})


def test_frozen_and_defaults_checked() -> None:
    cfg = Inner()
    with pytest.raises(ValidationError):  # assignment is refused (pydantic's frozen error, not a config value)
        cfg.gain = 0.9  # type: ignore[misc]
    with pytest.raises(ConfigError, match=r"BadDefault.gain must be <= 1, got 2.0"):
        BadDefault()
    assert hash(Inner()) == hash(Inner())


def test_valid_range_notation() -> None:
    assert valid_range(Inner.model_fields["gain"]) == "(0, 1]"
    assert valid_range(Inner.model_fields["count"]) == ">= 1"
    assert valid_range(Inner.model_fields["mode"]) == ""


def test_session_settings() -> None:
    from config_cases import check_ranges
    from progvlm.common.settings import SessionSettings

    assert check_ranges(SessionSettings) == 1
    with pytest.raises(ConfigError, match=r"^SessionSettings.connect: endpoint 'localhost:7447' must look like tcp/"):
        SessionSettings(connect=["localhost:7447"])
    s = SessionSettings(listen=["tcp/127.0.0.1:7447"])
    assert s.model_copy(update={"mode": "router"}).listen == ("tcp/127.0.0.1:7447",)


def test_every_config_uses_the_base() -> None:
    """No module of edge, cloud or sim defines its own config class beside the base."""
    import importlib
    import inspect
    from pathlib import Path

    repo = Path(__file__).resolve().parents[2]
    # The source folders, not progvlm.__path__: under the editable install that path is an import hook
    # that pkgutil cannot walk, and the walk found nothing.
    names = [f"progvlm.{'.'.join(p.relative_to(repo).with_suffix('').parts)}"
             for folder in ("common", "edge", "cloud", "sim") for p in sorted((repo / folder).rglob("*.py"))
             if p.name != "__init__.py"]
    names = [n for n in names if not n.startswith(("progvlm.edge.devices", "progvlm.cloud.vlm.litellm"))]
    assert {"progvlm.cloud.config", "progvlm.edge.spatial.config", "progvlm.sim.faults"} <= set(names)
    stray = []
    for name in names:
        module = importlib.import_module(name)
        for cls_name, cls in inspect.getmembers(module, inspect.isclass):
            if cls.__module__ == name and cls_name.endswith(("Config", "Settings")) and not issubclass(cls, Config):
                stray.append(f"{name}.{cls_name}")
    assert stray == []
