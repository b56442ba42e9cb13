"""What of an object the camera sees: cut by the image border, hidden behind something nearer, in view.

A segment cut by the border or by a nearer occluder shows only part of its object, so the
pipeline lets it vote but not refit a whole-object envelope; a track whose centre projects
into the image, in front of the depth there, was looked for and missed (the network decays it
faster).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
from progvlm.edge.spatial.jit import njit
from progvlm.edge.spatial.projection import project_to_pixels
from progvlm.edge.spatial.segments import Segment

FloatArray = npt.NDArray[np.float64]
DepthArray = npt.NDArray[np.floating[Any]]
"""A depth image in metres, float32 as cameras give it or float64."""

BORDER_PX = 2
"""A segment whose box comes this close to the image edge is cut by it."""
OCCLUDER_NEARER_M = 0.01
"""A pixel next to a segment that is this much nearer than the segment's nearest part occludes it."""
OCCLUDED_RING_FRACTION = 0.15
"""A segment whose surrounding ring is at least this share occluders is seen only in part."""
HIDDEN_BEHIND_M = 0.03
"""A point this far behind the measured depth at its pixel is hidden by what the pixel sees."""


def truncated(s: Segment, height: int, width: int, border_px: int = BORDER_PX) -> bool:
    """The segment touches the image border: only part of the object is in view."""
    return bool(s.rows.start <= border_px or s.cols.start <= border_px
                or s.rows.stop >= height - border_px or s.cols.stop >= width - border_px)


def occluded(mask: npt.NDArray[np.int32], depth: DepthArray, s: Segment, pad: int = 3) -> bool:
    """True when something in front cuts the segment's outline (a held bar over a slot): like a
    segment cut by the image border, it shows only part of its object.

    ``near`` is the 5th percentile of the segment's valid depths in its box (grown by ``pad``)
    less ``OCCLUDER_NEARER_M``; the segment is occluded when at least ``OCCLUDED_RING_FRACTION``
    of the ring around it (the box's pixels within taxicab distance ``pad`` of it, not in it) is
    nearer. Two compiled passes over the box (:func:`_own_depths`, :func:`_ring_share`) around
    numpy's ``np.partition``, which is several times faster than a compiled selection.
    """
    h, w = mask.shape
    r0, r1 = max(s.rows.start - pad, 0), min(s.rows.stop + pad, h)
    c0, c1 = max(s.cols.start - pad, 0), min(s.cols.stop + pad, w)
    d_own, nearest = _own_depths(mask, depth, s.mask_id, r0, r1, c0, c1)
    if len(d_own) < 10:
        return False
    # np.percentile(d_own, 5.0) from two order statistics: one np.partition and the minimum above it
    # (a partition at two ranks costs twice one), interpolated in d_own's dtype as np.percentile does.
    pos = 0.05 * (len(d_own) - 1)
    lo = int(pos)
    part = np.partition(d_own, lo)
    below, above = part[lo], part[lo + 1:].min()
    near = float(below + (pos - lo) * (above - below)) - OCCLUDER_NEARER_M
    # As numpy compares a depth image with a Python float: in the image's dtype.
    near_d = np.asarray(near, dtype=depth.dtype)
    if not nearest < near_d:  # nothing in the box is nearer, so nothing on the ring is
        return False
    return bool(_ring_share(mask, depth, s.mask_id, r0, r1, c0, c1, pad, near_d.item()) >= OCCLUDED_RING_FRACTION)


@njit
def _own_depths(mask: npt.NDArray[np.int32], depth: DepthArray, mask_id: int, r0: int, r1: int, c0: int,
                c1: int) -> tuple[DepthArray, float]:
    """The valid (positive, finite) depths of the pixels labelled ``mask_id`` in the box
    ``[r0:r1, c0:c1]``, in row-major order, and the smallest positive depth of any pixel in the box
    (``inf`` if none)."""
    out = np.empty(max(r1 - r0, 0) * max(c1 - c0, 0), dtype=depth.dtype)
    n = 0
    nearest = np.inf
    for r in range(r0, r1):
        for c in range(c0, c1):
            d = depth[r, c]
            if d > 0:
                nearest = min(nearest, d)
                if mask[r, c] == mask_id and d < np.inf:
                    out[n] = d
                    n += 1
    return out[:n], nearest


@njit
def _ring_share(mask: npt.NDArray[np.int32], depth: DepthArray, mask_id: int, r0: int, r1: int, c0: int, c1: int,
                pad: int, near: float) -> float:
    """Share of the ring around the ``mask_id`` pixels in the box ``[r0:r1, c0:c1]`` (the box's pixels
    at taxicab distance 1 to ``pad`` from them: ``pad`` iterations of a 4-neighbour dilation, less
    the segment) whose depth is positive and below ``near`` (compared in the depth's dtype);
    0 for an empty ring.

    The distances come from a two-pass city-block distance transform (exact for the taxicab
    metric), capped at ``pad + 1``; the ring is counted in the second pass.
    """
    h, w = r1 - r0, c1 - c0
    if h <= 0 or w <= 0:
        return 0.0
    lim = np.empty(1, dtype=depth.dtype)
    lim[0] = near
    near_d = lim[0]
    dist = np.empty((h, w), dtype=np.int32)
    far = pad + 1
    for i in range(h):
        for j in range(w):
            v = 0 if mask[r0 + i, c0 + j] == mask_id else far
            if i > 0:
                v = min(v, dist[i - 1, j] + 1)
            if j > 0:
                v = min(v, dist[i, j - 1] + 1)
            dist[i, j] = v
    n_ring = 0
    n_closer = 0
    for i in range(h - 1, -1, -1):
        for j in range(w - 1, -1, -1):
            v = dist[i, j]
            if i < h - 1:
                v = min(v, dist[i + 1, j] + 1)
            if j < w - 1:
                v = min(v, dist[i, j + 1] + 1)
            dist[i, j] = v
            if 0 < v <= pad:
                n_ring += 1
                d = depth[r0 + i, c0 + j]
                if d < near_d and d > 0:
                    n_closer += 1
    return n_closer / n_ring if n_ring else 0.0


def in_view(K: FloatArray, T_base_cam: FloatArray, depth_m: DepthArray, p_base: FloatArray) -> bool:
    """``p_base`` projects into the image and is not hidden behind something nearer there."""
    h, w = depth_m.shape
    uv, z = project_to_pixels(K, T_base_cam, p_base)
    if z[0] <= 0 or not np.all(np.isfinite(uv)):
        return False
    u, v = int(round(uv[0, 0])), int(round(uv[0, 1]))
    if not (0 <= u < w and 0 <= v < h):
        return False
    d = float(depth_m[v, u])
    return not (np.isfinite(d) and 0 < d < z[0] - HIDDEN_BEHIND_M)
