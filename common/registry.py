"""String-keyed registries whose entries are imported only when used.

A backend is registered as ``"name": "package.module:ClassName"`` so that the
edge never imports a cloud SDK, the cloud never imports MuJoCo, and a missing
optional dependency only fails for the backend that needs it.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator
from typing import Generic, TypeVar, cast

from progvlm.common.errors import UnknownBackendError

T = TypeVar("T")


class Registry(Generic[T]):
    """Maps backend names to ``module:attribute`` targets, resolved lazily."""

    def __init__(self, kind: str, base: type, entry_point_group: str | None = None) -> None:
        # ``base`` is plain ``type``: the bases are abstract, which mypy refuses for ``type[T]``;
        # T comes from the annotation, e.g. ``ROBOTS: Registry[Robot] = Registry("robot", Robot)``.
        self.kind = kind
        self.base = base
        self.entry_point_group = entry_point_group
        self._targets: dict[str, str] = {}
        self._loaded_entry_points = False

    def _load_entry_points(self) -> None:
        # Other distributions (and progvlm.sim, which edge/ must not import) add
        # backends through entry points, so the registry never names them in code.
        if self._loaded_entry_points or self.entry_point_group is None:
            return
        self._loaded_entry_points = True
        from importlib.metadata import entry_points

        for ep in entry_points(group=self.entry_point_group):
            self._targets.setdefault(ep.name, ep.value)

    def register(self, name: str, target: str) -> None:
        """Register ``target`` (``"pkg.mod:Attr"``) under ``name``; names are unique."""
        if ":" not in target:
            raise ValueError(f"target must be 'module:attribute', got {target!r}")
        if name in self._targets and self._targets[name] != target:
            raise ValueError(f"{self.kind} backend {name!r} is already registered")
        self._targets[name] = target

    def names(self) -> list[str]:
        self._load_entry_points()
        return sorted(self._targets)

    def __contains__(self, name: object) -> bool:
        self._load_entry_points()
        return name in self._targets

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def resolve(self, name: str) -> type[T]:
        """Import and return the class registered under ``name``."""
        self._load_entry_points()
        try:
            target = self._targets[name]
        except KeyError:
            raise UnknownBackendError(
                f"unknown {self.kind} backend {name!r}. Available: {', '.join(self.names()) or 'none'}"
            ) from None
        module_name, _, attr = target.partition(":")
        cls = getattr(importlib.import_module(module_name), attr)
        if not (isinstance(cls, type) and issubclass(cls, self.base)):
            raise TypeError(f"{target} is not a subclass of {self.base.__name__}")
        return cast("type[T]", cls)
