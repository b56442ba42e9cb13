"""Compiled kernels for the spatial stages: numba's ``njit``, cached on disk.

Why compile at all: at ~4.5 k rays and ~10 objects a frame, the stages' arithmetic is small and
their cost is numpy's per-call overhead (~1-5 µs a call, thousands of calls a frame: an iterative
solver's steps, per-segment and per-element loops). A loop written once in numba runs those at
C speed. numba rather than a C/Cython extension: no build step or compiler on the robot, the
kernel stays readable Python, and ``NUMBA_DISABLE_JIT=1`` runs it as plain Python (to debug it).

``cache=True`` writes the machine code next to the module (``__pycache__``), so only the first
process on a machine compiles (seconds); later ones load it (~tens of ms). Kernels take
contiguous float64 / int64 arrays: each new argument type is another compile.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba

F = TypeVar("F", bound=Callable[..., Any])


def njit(fn: F) -> F:
    """``numba.njit(cache=True, nogil=True)``, typed as the function it wraps.

    ``nogil``: a kernel releases the GIL, so the edge's control loop thread is not held up by it.
    No ``fastmath``: kernels must give the same numbers as the numpy code they replace, to round-off.
    """
    return cast(F, numba.njit(cache=True, nogil=True)(fn))
