"""Multi-resolution space partition: three zones around the focus, cubic elements per zone.

    E(p) = centre of the l1 cube containing p   if ‖p − focus‖ <  r1   (near)
           centre of the l2 cube               if r1 ≤ ‖p − focus‖ < r2 (mid)
           centre of the l3 cube               otherwise             (far)

The cube grids are anchored at the base-frame origin, not at the focus, so an
element keeps its centre while the arm (and with it the focus) moves; the
zones move, the grids do not. Every point is within ``l/2`` of its element
centre along each axis. Elements are named by one int64 key that packs the
zone and the three cube indices (16 bits each at the zone's edge: ±32 m at
1 mm, far beyond an arm's reach) into the low 50 bits, so de-duplication is one
sort, and the 13 bits above stay free for a segment index
(:func:`~progvlm.edge.spatial.registration.register_segments` de-duplicates all
segments' elements in one sort).

A tracked object sitting on a zone boundary would flip strategy every frame with depth noise;
:func:`zone_with_hysteresis` keeps the finer of its two zones until it is ``ZONE_HYSTERESIS_M``
clear of both boundaries.
"""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from progvlm.edge.spatial.config import ZoneConfig
from progvlm.edge.spatial.jit import njit

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

_BITS = 16
KEY_BITS = _BITS
"""Bits per cube index in a packed key: x << 32 | y << 16 | z, plus the zone above."""
ELEMENT_KEY_BITS = 3 * _BITS + 2
"""A packed key (zone and cube indices) is below ``2**ELEMENT_KEY_BITS``."""
ZONE_HYSTERESIS_M = 0.03
"""Distance from a zone boundary within which a tracked object keeps the finer of its two zones."""
_OFFSET = 1 << (_BITS - 1)
_MASK = (1 << _BITS) - 1


class Zone(IntEnum):
    NEAR = 0
    MID = 1
    FAR = 2

    @property
    def wire(self) -> str:
        """The zone's name in :class:`~progvlm.common.messages.SceneObject` ("near", "mid", "far")."""
        return self.name.lower()


def edges(config: ZoneConfig) -> FloatArray:
    """Element edge per zone, indexed by :class:`Zone`."""
    return np.array([config.l1_m, config.l2_m, config.l3_m])


def zone_of(distance_m: npt.ArrayLike, config: ZoneConfig) -> npt.NDArray[np.int8]:
    """Zone index for each distance from the focus (the paper's Z(d))."""
    d = np.asarray(distance_m, dtype=np.float64)
    zone = np.full(d.shape, Zone.FAR, dtype=np.int8)
    zone[d < config.r2_m] = Zone.MID
    zone[d < config.r1_m] = Zone.NEAR
    return zone


def zone_with_hysteresis(zone: Zone, previous: Zone, distance_m: float, config: ZoneConfig,
                         margin_m: float = ZONE_HYSTERESIS_M) -> Zone:
    """The zone an object ``distance_m`` from the focus is processed in, given ``zone`` (the
    object's zone now) and ``previous`` (its envelope's): the finer of the two while within
    ``margin_m`` of either boundary, else ``zone``."""
    if previous != zone and min(abs(distance_m - b) for b in (config.r1_m, config.r2_m)) < margin_m:
        return Zone(min(int(previous), int(zone)))
    return zone


class Elements(NamedTuple):
    """The occupied space elements of a point set."""

    centers: FloatArray
    """(M, 3) element centres, base frame."""
    zone: npt.NDArray[np.int8]
    """(M,) zone of each element."""
    edge_m: FloatArray
    """(M,) edge length of each element."""
    keys: IntArray
    """(M,) packed element keys, sorted."""
    counts: npt.NDArray[np.intp]
    """(M,) number of points in each element."""
    inverse: npt.NDArray[np.intp]
    """(N,) element index of each input point."""


def element_keys(p_base: FloatArray, zone: npt.NDArray[np.int8], config: ZoneConfig) -> tuple[IntArray, FloatArray]:
    """Packed keys and element centres for points whose zone is already known."""
    edge = edges(config)[zone]
    keys, idx = element_indices(np.ascontiguousarray(p_base.T), zone, config)
    return keys, element_centers_of(idx, edge)


def element_indices(
    p_axes: FloatArray, zone: npt.NDArray[np.int8], config: ZoneConfig, segment: npt.NDArray[np.intp] | None = None
) -> tuple[IntArray, FloatArray]:
    """Packed keys and cube indices ``floor(p / l)`` ``(3, N)`` (as floats) for points given axis by
    axis, ``p_axes`` ``(3, N)``; ``segment`` (N,) goes above each key (from bit ``ELEMENT_KEY_BITS``),
    so one sort de-duplicates many segments' elements and keeps them apart (see :func:`_pack_keys`).
    """
    if len(zone) and (zone.min() < 0 or zone.max() > Zone.FAR):  # the kernel indexes without bounds checks
        raise ValueError(f"zones must be {int(Zone.NEAR)}-{int(Zone.FAR)}, got {zone.min()}-{zone.max()}")
    seg = np.zeros(len(zone), dtype=np.int64) if segment is None else np.ascontiguousarray(segment, dtype=np.int64)
    return _pack_keys(np.ascontiguousarray(p_axes, dtype=np.float64), np.ascontiguousarray(zone, dtype=np.int8),
                      edges(config), seg)


@njit
def _pack_keys(p_axes: FloatArray, zone: npt.NDArray[np.int8], edge_by_zone: FloatArray,
               segment: IntArray) -> tuple[IntArray, FloatArray]:
    """Per point: ``q = floor(p / l)`` on each axis, ``l`` its zone's edge, and the packed key
    ``segment << 50 | zone << 48 | x << 32 | y << 16 | z``, each cube index offset by 2**15 and
    kept to its low 16 bits."""
    n = p_axes.shape[1]
    keys = np.empty(n, dtype=np.int64)
    q = np.empty((3, n))
    b = np.empty(3, dtype=np.int64)
    for i in range(n):
        edge = edge_by_zone[zone[i]]
        for a in range(3):
            f = np.floor(p_axes[a, i] / edge)
            q[a, i] = f
            b[a] = (np.int64(f) + _OFFSET) & _MASK
        above = ((segment[i] << 2) + zone[i]) << _BITS
        keys[i] = ((above + b[0]) << (2 * _BITS)) | (b[1] << _BITS) | b[2]
    return keys, q


def element_centers_of(idx: FloatArray, edge: FloatArray) -> FloatArray:
    """Element centres ``(N, 3)`` of cube indices ``idx`` ``(3, N)`` with edges ``edge`` ``(N,)``."""
    out: FloatArray = ((idx + 0.5) * edge).T
    return np.ascontiguousarray(out)


def element_centers(p_base: FloatArray, focus: FloatArray, config: ZoneConfig) -> tuple[FloatArray, npt.NDArray[np.int8]]:
    """Each point's element centre and zone (no de-duplication)."""
    zone = zone_of(np.linalg.norm(p_base - focus, axis=1), config)
    _, centers = element_keys(p_base, zone, config)
    return centers, zone


def sorted_runs(keys: IntArray) -> tuple[IntArray, npt.NDArray[np.intp], npt.NDArray[np.intp], npt.NDArray[np.intp]]:
    """``keys`` sorted into runs of equal keys: the unique keys, the sorting ``order`` (an unstable
    argsort, see :func:`unique_keys`), each run's start in sorted order, and its length."""
    order = np.argsort(keys)
    sk = keys[order]
    new = np.empty(len(sk), dtype=bool)
    new[:1] = True
    np.not_equal(sk[1:], sk[:-1], out=new[1:])
    starts = np.flatnonzero(new)
    counts = np.empty(len(starts), dtype=np.intp)
    counts[:-1] = starts[1:] - starts[:-1]
    counts[-1:] = len(sk) - starts[-1:]
    return sk[starts], order, starts, counts


def unique_keys(keys: IntArray) -> tuple[IntArray, IntArray, npt.NDArray[np.intp], npt.NDArray[np.intp]]:
    """``np.unique(keys, return_index, return_inverse, return_counts)`` with one argsort and no
    extra passes: sorted unique keys, an index of each, inverse and counts.

    The index is of *some* member, not necessarily the first: every point with a key has that
    key's element centre and zone, so any member will do, and an unstable sort of int64 is
    4x faster than a stable one (which is a timsort; radix sorts stop at 16 bits).
    """
    uniq, order, starts, counts = sorted_runs(keys)
    inverse = np.empty(len(keys), dtype=np.intp)
    inverse[order] = np.repeat(np.arange(len(counts)), counts)
    return uniq, order[starts], inverse, counts


def partition(p_base: FloatArray, focus: FloatArray, config: ZoneConfig) -> Elements:
    """Map points to their zone's elements and de-duplicate."""
    zone = zone_of(np.linalg.norm(p_base - focus, axis=1), config)
    keys, centers = element_keys(p_base, zone, config)
    uniq, first, inverse, counts = unique_keys(keys)
    return Elements(
        centers=centers[first],
        zone=zone[first],
        edge_m=edges(config)[zone[first]],
        keys=uniq,
        counts=counts,
        inverse=inverse,
    )
