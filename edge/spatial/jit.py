"""Compiled kernels for the spatial stages: numba's ``njit``, cached on disk.

Why compile at all: at ~4.5 k rays and ~10 objects a frame, the stages' arithmetic is small and
their cost is numpy's per-call overhead (~1-5 µs a call, thousands of calls a frame: an iterative
solver's steps, per-segment and per-element loops). A loop written once in numba runs those at
C speed. numba rather than a C/Cython extension: no build step or compiler on the robot, the
kernel stays readable Python, and ``NUMBA_DISABLE_JIT=1`` runs it as plain Python (to debug it).

``cache=True`` writes the machine code next to the module (``__pycache__``), so only the first
process on a machine compiles (~1 min for all kernels; :mod:`~progvlm.edge.spatial.warmup` does
it ahead); later ones load it (~1 s). Kernels take contiguous float64 / int64 arrays: each new
argument type is another compile.

numba checks a cached kernel only against its own file: a kernel that calls a kernel in another
file, or reads a constant from one, would keep running the old code after that file changes.
So the kernels of this package are stamped with the source of every module in it instead
(:class:`_PackageStamp`): an edit anywhere here recompiles them all on next use.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar, cast

import numba
from numba.core import caching

F = TypeVar("F", bound=Callable[..., Any])
PACKAGE_DIR = Path(__file__).resolve().parent


def package_digest(directory: Path = PACKAGE_DIR) -> bytes:
    """sha256 over the names and contents of the package's modules, in name order."""
    h = hashlib.sha256()
    for path in sorted(directory.glob("*.py")):
        h.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.digest()


_DIGEST = package_digest()


class _PackageStamp:
    """A numba cache locator mixin: the stamp a cached kernel is checked against is the package's
    digest, not its own file's; it claims only functions defined in this package."""

    def get_source_stamp(self) -> bytes:
        return _DIGEST

    @classmethod
    def from_function(cls, py_func: Callable[..., Any], py_file: str) -> Any:
        if Path(py_file).resolve().parent != PACKAGE_DIR:
            return None
        return super().from_function(py_func, py_file)  # type: ignore[misc]


class _UserProvided(_PackageStamp, caching.UserProvidedCacheLocator):  # NUMBA_CACHE_DIR, if set
    pass


class _InTree(_PackageStamp, caching.InTreeCacheLocator):  # the package's __pycache__, if writable
    pass


class _UserWide(_PackageStamp, caching.UserWideCacheLocator):  # else the user's cache directory
    pass


# numba tries its locators in order; ours go first, in numba's own order, and pass on any other file.
# (NUMBA_CACHE_LOCATOR_CLASSES, if set, replaces the list and so bypasses this.)
caching.CacheImpl._locator_classes = [_UserProvided, _InTree, _UserWide, *caching.CacheImpl._locator_classes]


def njit(fn: F) -> F:
    """``numba.njit(cache=True, nogil=True)``, typed as the function it wraps.

    ``nogil``: a kernel releases the GIL, so the edge's control loop thread is not held up by it.
    No ``fastmath``: kernels must give the same numbers as the numpy code they replace, to round-off.
    """
    return cast(F, numba.njit(cache=True, nogil=True)(fn))
