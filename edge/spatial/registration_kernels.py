"""Compiled kernels of ray registration (:mod:`progvlm.edge.spatial.registration`).

Apart from the stage module to keep it readable (that a kernel calling one in another file stays
fresh in numba's disk cache is :mod:`~progvlm.edge.spatial.jit`'s package stamp's job). Each
kernel loops over rays, points or elements once where numpy would make a call per step; sorts
stay numpy's (its AVX-512 sorts are several times faster than numba's), done by the caller.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from progvlm.edge.spatial.jit import njit
from progvlm.edge.spatial.partition import ELEMENT_KEY_BITS, KEY_BITS
from progvlm.edge.spatial.projection import DepthArray

FloatArray = npt.NDArray[np.float64]
Int64Array = npt.NDArray[np.int64]


@njit
def isolated_among(keys: Int64Array, offsets: Int64Array, min_neighbours: int) -> npt.NDArray[np.bool_]:
    """For each of the sorted, distinct packed ``keys``: fewer than ``min_neighbours`` of its neighbours
    (keys ± 1, the ±z neighbours, and ``key + offsets``) are among ``keys``.

    The packed key of the element one step along x, y or z differs by a fixed offset (see
    :func:`~progvlm.edge.spatial.partition.element_keys`), so neighbours are found by searching
    the sorted keys; segment bits above the element key keep each segment's neighbourhoods apart.
    The ±z neighbours of a sorted key set are its neighbours in the array, and the search for the
    others gallops out from the element itself (a ±y neighbour is a few places away, a ±x one a
    slab of the object away); it stops once an element has enough neighbours.
    """
    n = len(keys)
    out = np.zeros(n, dtype=np.bool_)
    if min_neighbours <= 0:
        return out
    for i in range(n):
        key = keys[i]
        found = 0
        if i > 0 and keys[i - 1] == key - 1:
            found += 1
        if i + 1 < n and keys[i + 1] == key + 1:
            found += 1
        for o in offsets:
            if found >= min_neighbours:
                break
            found += present_near(keys, i, key + o)
        out[i] = found < min_neighbours
    return out


@njit
def present_near(keys: Int64Array, i: int, want: int) -> int:
    """1 if ``want`` is among the sorted ``keys``, 0 if not: an exponential search outwards from
    ``keys[i]`` (``!= want``), then a binary search of the bracket it found."""
    n = len(keys)
    step = 1
    if want > keys[i]:
        lo, hi = i, i + 1  # keys[lo] < want; hi = n or keys[hi] >= want at the end
        while hi < n and keys[hi] < want:
            lo = hi
            step *= 2
            hi = i + step
        hi = min(hi, n)
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if keys[mid] < want:
                lo = mid
            else:
                hi = mid
        return 1 if hi < n and keys[hi] == want else 0
    lo, hi = i - 1, i  # keys[hi] > want; lo = -1 or keys[lo] <= want at the end
    while lo >= 0 and keys[lo] > want:
        hi = lo
        step *= 2
        lo = i - step
    lo = max(lo, -1)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if keys[mid] > want:
            hi = mid
        else:
            lo = mid
    return 1 if lo >= 0 and keys[lo] == want else 0


@njit
def valid_rays(pixels: Int64Array, owner: Int64Array,
                depth_flat: DepthArray) -> tuple[Int64Array, Int64Array, DepthArray]:
    """The pixels whose depth is positive and finite (NaN is neither), their owners and depths, in order."""
    n = len(pixels)
    px, own = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
    d = np.empty(n, dtype=depth_flat.dtype)
    m = 0
    for i in range(n):
        v = depth_flat[pixels[i]]
        if v > 0 and v < np.inf:
            px[m], own[m], d[m] = pixels[i], owner[i], v
            m += 1
    return px[:m], own[:m], d[:m]


@njit
def inlier_rays(pixels: Int64Array, owner: Int64Array, d: DepthArray, med: FloatArray, band: FloatArray,
                rays: FloatArray) -> tuple[Int64Array, Int64Array, FloatArray]:
    """The rays within their segment's depth band, ``|d − med[owner]| ≤ band[owner]`` (in float64),
    their owners, and their camera-frame hits ``rays[p] · d`` axis by axis, ``(3, N)`` (the depth
    widened to float64 first)."""
    n = len(pixels)
    px, own = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
    cam = np.empty((3, n))
    m = 0
    for i in range(n):
        o = owner[i]
        t = np.float64(d[i])
        if abs(t - med[o]) <= band[o]:
            p = pixels[i]
            px[m], own[m] = p, o
            for a in range(3):
                cam[a, m] = rays[p, a] * t
            m += 1
    return px[:m], own[:m], np.ascontiguousarray(cam[:, :m])


@njit
def translate_and_zone(p_axes: FloatArray, t: FloatArray, focus: FloatArray, r1: float, r2: float, owner: Int64Array,
           near: npt.NDArray[np.bool_]) -> npt.NDArray[np.int8]:
    """Adds the translation ``t`` to the ``(3, N)`` points in place and returns each point's zone:
    :func:`~progvlm.edge.spatial.partition.zone_of` of ``‖p − focus‖`` (summed x² + y² + z², as
    ``np.linalg.norm`` does), or NEAR for the points of the segments flagged in ``near``."""
    n = p_axes.shape[1]
    zone = np.empty(n, dtype=np.int8)
    for i in range(n):
        s = 0.0
        for a in range(3):
            v = p_axes[a, i] + t[a]
            p_axes[a, i] = v
            o = v - focus[a]
            s = s + o * o if a else o * o
        dist = np.sqrt(s)
        zone[i] = 0 if near[owner[i]] else (1 if dist >= r1 else 0) + (1 if dist >= r2 else 0)
    return zone


@njit
def kept_elements(keys: Int64Array, order: Int64Array, q: FloatArray, p_axes: FloatArray,
              pixels: Int64Array, owner: Int64Array, edge_by_zone: FloatArray, n_segments: int,
              offsets: Int64Array, min_neighbours: int) -> tuple[
        FloatArray, Int64Array, Int64Array, FloatArray, npt.NDArray[np.int8], FloatArray,
        Int64Array, Int64Array, Int64Array, Int64Array]:
    """The elements of the points with packed (segment-carrying) ``keys``, ``order`` sorting them,
    cube indices ``q`` ``(3, N)``; isolated elements (:func:`isolated_among`) and their points dropped.

    Returns the kept points ``(N', 3)``, their pixels, each one's element index within its
    segment's elements, then per kept element (sorted by key, so by segment) its centre
    ``(q + 0.5) · l``, zone, edge ``l``, key without the segment bits and point count, and the
    segments' bounds in the elements and in the kept points (``n_segments + 1`` each).
    """
    n = len(keys)
    # Runs of equal keys in sorted order: the distinct keys, a member of each and its size. Branch-free
    # counting (runs average under two points, so a branch on "new run" is mispredicted half the time).
    starts = np.empty(n + 1, dtype=np.int64)
    run = np.empty(n, dtype=np.int64)  # run of sorted position j
    m = 0
    for j in range(n):
        starts[m] = j
        m += int(j == 0 or keys[order[j]] != keys[order[j - 1]])
        run[j] = m - 1
    starts[m] = n
    uniq = np.empty(m, dtype=np.int64)
    for e in range(m):
        uniq[e] = keys[order[starts[e]]]
    lonely = isolated_among(uniq, offsets, min_neighbours)
    n_kept_el = m - np.count_nonzero(lonely)
    centers = np.empty((n_kept_el, 3))
    el_zone = np.empty(n_kept_el, dtype=np.int8)
    el_edge = np.empty(n_kept_el)
    el_keys = np.empty(n_kept_el, dtype=np.int64)
    counts = np.empty(n_kept_el, dtype=np.int64)
    eb = np.zeros(n_segments + 1, dtype=np.int64)
    renumber = np.full(m, -1, dtype=np.int64)  # kept element of each run, -1 if isolated
    k = 0
    for e in range(m):
        if lonely[e]:
            continue
        key = uniq[e]
        z = (key >> (3 * KEY_BITS)) & 3
        edge = edge_by_zone[z]
        first = order[starts[e]]
        for a in range(3):
            centers[k, a] = (q[a, first] + 0.5) * edge
        el_zone[k], el_edge[k] = z, edge
        el_keys[k] = key & ((1 << ELEMENT_KEY_BITS) - 1)
        counts[k] = starts[e + 1] - starts[e]
        eb[(key >> ELEMENT_KEY_BITS) + 1] += 1
        renumber[e] = k
        k += 1
    for s in range(n_segments):
        eb[s + 1] += eb[s]
    element = np.empty(n, dtype=np.int64)  # kept element of each point, -1 if dropped
    for j in range(n):
        element[order[j]] = renumber[run[j]]
    n_kept = n - np.count_nonzero(element < 0)
    p_base = np.empty((n_kept, 3))
    px = np.empty(n_kept, dtype=np.int64)
    inverse = np.empty(n_kept, dtype=np.int64)
    pb = np.zeros(n_segments + 1, dtype=np.int64)
    i = 0
    for j in range(n):
        el = element[j]
        if el < 0:
            continue
        for a in range(3):
            p_base[i, a] = p_axes[a, j]
        px[i] = pixels[j]
        inverse[i] = el - eb[owner[j]]
        pb[owner[j] + 1] += 1
        i += 1
    for s in range(n_segments):
        pb[s + 1] += pb[s]
    return p_base, px, inverse, centers, el_zone, el_edge, el_keys, counts, eb, pb


@njit
def grid_pixels(mask: npt.NDArray[np.int32], boxes: Int64Array, strides: Int64Array) -> tuple[Int64Array, Int64Array]:
    """Every segment's mask pixels on its stride's grid: flat pixel indices and the owning segment's
    index, grouped by segment (ascending), each segment's in row-major order.

    ``boxes[k]`` is segment ``k``'s ``(mask_id, row0, row1, col0, col1)``, ``strides[k]`` its stride.
    Segments sharing a stride are read together from the grid of that stride over their joint
    bounding box (clipped to the image), anchored at its corner, through a mask id → segment table;
    so a pixel counts wherever it is in the joint box, and ids beyond the table (or below 0) read its
    last (first) entry, which is no segment's unless one has id 0. The grouping by segment is a
    stable counting sort.
    """
    h, w = mask.shape
    n = len(strides)
    size = (boxes[:, 0].max() if n else 0) + 2
    lut = np.full(size, -1, dtype=np.int64)
    groups = np.unique(strides)
    joint = np.empty((len(groups), 4), dtype=np.int64)
    total = 0
    for g in range(len(groups)):
        r0, r1, c0, c1 = h, 0, w, 0
        for k in range(n):
            if strides[k] == groups[g]:
                r0, r1 = min(r0, boxes[k, 1]), max(r1, boxes[k, 2])
                c0, c1 = min(c0, boxes[k, 3]), max(c1, boxes[k, 4])
        r0, c0 = max(r0, 0), max(c0, 0)
        r1, c1 = min(r1, h), min(c1, w)
        joint[g] = (r0, r1, c0, c1)
        s = groups[g]
        total += max((r1 - r0 + s - 1) // s, 0) * max((c1 - c0 + s - 1) // s, 0)
    px = np.empty(total, dtype=np.int64)
    own = np.empty(total, dtype=np.int64)
    m = 0
    for g in range(len(groups)):
        s = groups[g]
        for k in range(n):
            if strides[k] == s:
                lut[boxes[k, 0]] = k
        r0, r1, c0, c1 = joint[g]
        for r in range(r0, r1, s):
            for c in range(c0, c1, s):
                v = mask[r, c]
                o = lut[0 if v < 0 else (size - 1 if v >= size else v)]
                if o >= 0:
                    px[m], own[m] = r * w + c, o
                    m += 1
        for k in range(n):
            if strides[k] == s:
                lut[boxes[k, 0]] = -1
    starts = np.zeros(n + 1, dtype=np.int64)
    for i in range(m):
        starts[own[i] + 1] += 1
    for k in range(n):
        starts[k + 1] += starts[k]
    pixels = np.empty(m, dtype=np.int64)
    owner = np.empty(m, dtype=np.int64)
    for i in range(m):
        j = starts[own[i]]
        pixels[j], owner[j] = px[i], own[i]
        starts[own[i]] = j + 1
    return pixels, owner


@njit
def medians_and_spreads(c: FloatArray, srt: FloatArray, bounds: Int64Array) -> tuple[FloatArray, FloatArray]:
    """Per group ``k`` of the ``(N, 3)`` points ``c[bounds[k]:bounds[k + 1]]``, whose columns sorted
    group by group are ``srt``: the per-axis median (the mean of the two middle values; 0 for an
    empty group) and the covariance (``np.cov``'s, n − 1 in the denominator; 0 below two points)
    plus 1e-6 I."""
    n = len(bounds) - 1
    med = np.zeros((n, 3))
    spread = np.zeros((n, 3, 3))
    for k in range(n):
        a, b = bounds[k], bounds[k + 1]
        m = b - a
        if m > 0:
            for ax in range(3):
                med[k, ax] = 0.5 * (srt[a + (m - 1) // 2, ax] + srt[a + m // 2, ax])
        if m >= 2:
            mean = np.zeros(3)
            for i in range(a, b):
                for ax in range(3):
                    mean[ax] += c[i, ax]
            mean /= m
            for i in range(a, b):
                d0, d1, d2 = c[i, 0] - mean[0], c[i, 1] - mean[1], c[i, 2] - mean[2]
                spread[k, 0, 0] += d0 * d0
                spread[k, 0, 1] += d0 * d1
                spread[k, 0, 2] += d0 * d2
                spread[k, 1, 1] += d1 * d1
                spread[k, 1, 2] += d1 * d2
                spread[k, 2, 2] += d2 * d2
            for i in range(3):
                for j in range(i, 3):
                    spread[k, i, j] /= m - 1
                    spread[k, j, i] = spread[k, i, j]
        for i in range(3):
            spread[k, i, i] += 1e-6
    return med, spread
