"""Ray-based registration of task pixels to space elements, with denoising.

Each selected pixel's ray ``r(t) = t K⁻¹ [u v 1]ᵀ`` meets the scene at the
measured depth ``t = d``; the pixel is registered to the space element that
contains that hit (:mod:`progvlm.edge.spatial.partition`). Two denoisers run
before the envelope sees the points:

* depth outliers along the rays: a segment's depths cluster around its
  median; returns farther than ``max(mad_k · 1.4826 · MAD, depth_band_m)`` from it
  are mixed pixels at silhouette edges or returns from behind the object;
* isolated elements: an occupied element with fewer than ``min_neighbours``
  occupied elements among its neighbours is speckle, not surface.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from progvlm.edge.spatial.config import RegistrationConfig, ZoneConfig
from progvlm.edge.spatial.partition import (
    ELEMENT_KEY_BITS,
    KEY_BITS,
    Elements,
    Zone,
    edges,
    element_centers_of,
    element_indices,
    unique_keys,
    zone_of,
)
from progvlm.edge.spatial.segments import Segment

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]


class Registration(NamedTuple):
    points: FloatArray
    """(N, 3) base-frame hits of the kept rays."""
    pixels: IntArray
    """(N,) flat pixel index of each kept ray."""
    elements: Elements
    """The occupied elements of the kept points (isolated ones removed)."""
    n_invalid: int
    """Rays with no return (zero or non-finite depth)."""
    n_depth_outliers: int
    n_isolated: int
    """Points dropped because their element was isolated."""


def pixel_stride(depth_m: float, fx: float, edge_m: float, config: RegistrationConfig) -> int:
    """Sampling stride so that about ``samples_per_element`` pixels fall along an element edge."""
    footprint = max(depth_m, 1e-3) / fx
    # Python min/max, not np.clip: this runs per segment per frame on scalars (5 µs a call).
    return int(min(max(edge_m / (config.samples_per_element * footprint), 1), config.max_stride))


def depth_inliers(depth: FloatArray, config: RegistrationConfig) -> npt.NDArray[np.bool_]:
    """Rays whose depth is within the segment's robust depth band."""
    return depth_inliers_by_segment(depth, np.zeros(len(depth), dtype=np.intp), 1, config)


def _grouped_median(values: FloatArray, owner: IntArray, counts: IntArray, starts: IntArray) -> FloatArray:
    """Median of the non-negative ``values`` per owner (owners with none get 0).

    One ``np.sort`` of ``owner · span + value`` (span above every value) orders each owner's
    values in its own block; a sort of floats is several times cheaper than a lexsort.
    """
    if len(values) == 0:
        return np.zeros(len(counts))
    span = 2.0 * float(values.max()) + 1.0
    sv = np.sort(owner * span + values) - np.repeat(np.arange(len(counts)) * span, counts)
    lo = starts + np.maximum(counts - 1, 0) // 2
    hi = starts + counts // 2
    top = len(sv) - 1
    out: FloatArray = np.where(counts > 0, 0.5 * (sv[np.minimum(lo, top)] + sv[np.minimum(hi, top)]), 0.0)
    return out


def element_spreads(regs: Sequence[Registration]) -> tuple[FloatArray, FloatArray]:
    """Each registration's robust centre (per-axis median of its element centres) and spread
    (their covariance + 1e-6 I; 1e-6 I below two elements), all in grouped reductions."""
    counts = np.array([len(r.elements.centers) for r in regs], dtype=np.intp)
    if len(regs) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3, 3))
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    c = np.concatenate([r.elements.centers for r in regs])
    owner = np.repeat(np.arange(len(regs)), counts)
    shift = c.min(axis=0) if len(c) else np.zeros(3)  # the grouped median wants non-negative values
    med = np.column_stack([_grouped_median(c[:, a] - shift[a], owner, counts, starts) for a in range(3)]) + shift
    safe = np.maximum(counts, 1)
    d = c - (np.add.reduceat(c, starts, axis=0) / safe[:, None])[owner] if len(c) else c
    i, j = np.triu_indices(3)
    upper = np.add.reduceat(d[:, i] * d[:, j], starts, axis=0) if len(c) else np.zeros((len(regs), 6))
    spread = np.empty((len(regs), 3, 3))
    spread[:, i, j] = upper
    spread[:, j, i] = upper
    spread /= np.maximum(counts - 1, 1)[:, None, None]
    spread[counts < 2] = 0.0
    return med, spread + np.eye(3) * 1e-6


def depth_inliers_by_segment(
    depth: FloatArray, owner: IntArray, n_segments: int, config: RegistrationConfig, sample: int = 512
) -> npt.NDArray[np.bool_]:
    """Rays whose depth is within their own segment's robust depth band (median ± band, see the module).

    ``owner`` must be grouped (each segment's rays together). The median and MAD come from
    about ``sample`` evenly spaced rays of each segment: robust statistics need a few hundred
    rays, not all of them, and the sorts are the costly part.
    """
    counts = np.bincount(owner, minlength=n_segments)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    step = np.maximum(counts // sample, 1)
    if int(step.max(initial=1)) == 1:  # no segment has 2 x sample rays: all of them are the sample
        s_owner, s_depth, s_counts, s_starts = owner, depth, counts, starts
    else:
        pick = np.flatnonzero((np.arange(len(owner)) - starts[owner]) % step[owner] == 0)
        s_owner, s_depth = owner[pick], depth[pick]
        s_counts = np.bincount(s_owner, minlength=n_segments)
        s_starts = np.concatenate([[0], np.cumsum(s_counts)[:-1]])
    med = _grouped_median(s_depth, s_owner, s_counts, s_starts)
    mad = _grouped_median(np.abs(s_depth - med[s_owner]), s_owner, s_counts, s_starts)
    band = np.maximum(config.mad_k * 1.4826 * mad, config.depth_band_m)
    out: npt.NDArray[np.bool_] = np.abs(depth - med[owner]) <= band[owner]
    return out


_NEIGHBOURS_26 = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) != (0, 0, 0)])
_NEIGHBOURS_6 = np.array([(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)])


def isolated(elements: Elements, config: RegistrationConfig) -> npt.NDArray[np.bool_]:
    """Elements with fewer than ``min_neighbours`` occupied neighbours (see :func:`isolated_keys`)."""
    return isolated_keys(elements.keys, config)


def isolated_keys(keys: npt.NDArray[np.int64], config: RegistrationConfig) -> npt.NDArray[np.bool_]:
    """Which of the sorted packed ``keys`` have fewer than ``min_neighbours`` occupied neighbours.

    Neighbours are looked up by key: the packed key of the element one step along
    x, y or z differs by a fixed offset (see :func:`~progvlm.edge.spatial.partition.element_keys`),
    so one ``np.searchsorted`` over the sorted keys finds them all; segment bits above the
    element key keep each segment's neighbourhoods apart. ``neighbour_radius``
    ≥ √3 edges means the whole 26-neighbourhood; below that only the 6 face neighbours.
    """
    if config.min_neighbours == 0 or len(keys) == 0:
        return np.zeros(len(keys), dtype=bool)
    steps = _NEIGHBOURS_26 if config.neighbour_radius >= np.sqrt(3.0) else _NEIGHBOURS_6
    offsets = (steps[:, 0] << (2 * KEY_BITS)) + (steps[:, 1] << KEY_BITS) + steps[:, 2]
    found = np.zeros(len(keys), dtype=np.intp)
    todo = np.arange(len(keys))
    top = len(keys) - 1
    for k, off in enumerate(offsets.tolist()):
        if len(todo) * (len(offsets) - k) <= len(keys):
            # The few elements left (speckle has no neighbour at all, so some always are) take
            # all remaining offsets in one lookup rather than one numpy round per offset.
            wanted_all = keys[todo][:, None] + offsets[k:]
            hits = keys[np.minimum(np.searchsorted(keys, wanted_all), top)] == wanted_all
            found[todo] += hits.sum(axis=1)
            break
        # Only elements still short of neighbours are looked up again: with the default of one
        # neighbour, most surface elements are settled by the first one or two offsets.
        wanted = keys[todo] + off
        found[todo] += keys[np.minimum(np.searchsorted(keys, wanted), top)] == wanted
        todo = todo[found[todo] < config.min_neighbours]
        if len(todo) == 0:
            break
    out: npt.NDArray[np.bool_] = found < config.min_neighbours
    return out


def select_pixels(mask: npt.NDArray[np.int32], segments: Sequence[Segment], strides: Sequence[int]) -> tuple[IntArray, IntArray]:
    """Every segment's mask pixels on its own stride grid, chosen from the mask before anything
    is projected: flat pixel indices and the index (into ``segments``) of the segment owning each.

    Segments sharing a stride are read together from one strided slice of the mask
    over their joint bounding box, through a label → segment lookup table, so the cost is a
    few slices per frame however many segments there are. The grid is anchored at the joint
    box's corner (a segment alone gets :func:`~progvlm.edge.spatial.segments.sample_pixels`'s grid).
    """
    h, w = mask.shape
    lut = np.full(max((s.mask_id for s in segments), default=0) + 2, -1, dtype=np.intp)
    px_parts: list[IntArray] = []
    own_parts: list[IntArray] = []
    stride_arr = np.asarray(strides, dtype=np.intp)
    for stride in np.unique(stride_arr).tolist():
        group: list[int] = np.flatnonzero(stride_arr == stride).tolist()
        r0 = min(segments[k].rows.start for k in group)
        r1 = max(segments[k].rows.stop for k in group)
        c0 = min(segments[k].cols.start for k in group)
        c1 = max(segments[k].cols.stop for k in group)
        lut[:] = -1
        for k in group:
            lut[segments[k].mask_id] = k
        sub = mask[r0:r1:stride, c0:c1:stride]
        # mode="clip": ids beyond the table read its last entry, no segment of ours (nor is id 0);
        # one call instead of np.clip and a fancy index, half the cost on a strided view.
        owner = np.take(lut, sub, mode="clip").reshape(-1)
        sel = np.flatnonzero(owner >= 0)
        vv, uu = np.divmod(sel, sub.shape[1])
        px_parts.append((vv * stride + r0) * w + uu * stride + c0)
        own_parts.append(owner[sel])
    if not px_parts:
        return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
    pixels, owner = np.concatenate(px_parts), np.concatenate(own_parts)
    # Each segment's pixels together, in row-major order. Segment indices fit in 16 bits
    # (register_segments allows 8191), and a stable sort of int16 is a radix sort: 5x faster.
    order = np.argsort(owner.astype(np.int16), kind="stable")
    return pixels[order], owner[order]


def register(
    pixels: IntArray,
    depth_flat: FloatArray,
    rays: FloatArray,
    T_base_cam: FloatArray,
    focus: FloatArray,
    zones: ZoneConfig,
    config: RegistrationConfig,
) -> Registration:
    """Register the rays through ``pixels`` (one segment) to space elements and denoise them."""
    owner = np.zeros(len(pixels), dtype=np.intp)
    return register_segments(pixels, owner, 1, depth_flat, rays, T_base_cam, focus, zones, config)[0]


def register_segments(
    pixels: IntArray,
    owner: IntArray,
    n_segments: int,
    depth_flat: FloatArray,
    rays: FloatArray,
    T_base_cam: FloatArray,
    focus: FloatArray,
    zones: ZoneConfig,
    config: RegistrationConfig,
    near_segments: npt.NDArray[np.bool_] | None = None,
) -> list[Registration]:
    """Register every segment's pixels at once; one :class:`Registration` per segment.

    ``owner[i]`` is the segment of ``pixels[i]`` (as :func:`select_pixels` returns them, grouped
    by segment; other orders are grouped first). The work is
    grouped, not looped: the robust depth band is a grouped median, the projection one
    multiply through the cached rays, and elements are de-duplicated and their
    neighbours looked up in one sort over keys that carry the segment above the element key,
    so a frame costs the same few dozen numpy calls for 5 segments or 50.

    Each point takes the zone of its own distance from ``focus`` (the paper's partition),
    except in the segments flagged in ``near_segments``: a near-zone object is voxelised at the
    near zone's edge l1 throughout (the paper's 1 mm V_i), including its points beyond r1.
    """
    if n_segments >= 1 << (63 - ELEMENT_KEY_BITS):
        raise ValueError(f"at most {(1 << (63 - ELEMENT_KEY_BITS)) - 1} segments per frame, got {n_segments}")
    if len(owner) > 1 and np.any(owner[1:] < owner[:-1]):
        order = np.argsort(owner, kind="stable")
        pixels, owner = pixels[order], owner[order]
    d = depth_flat[pixels]
    ok = np.isfinite(d) & (d > 0)
    n_invalid = np.bincount(owner[~ok], minlength=n_segments)
    pixels, owner, d = pixels[ok], owner[ok], d[ok]
    inl = depth_inliers_by_segment(d, owner, n_segments, config)
    n_out = np.bincount(owner[~inl], minlength=n_segments)
    pixels, owner, d = pixels[inl], owner[inl], d[inl]
    # Axis by axis, (3, N): numpy's elementwise loops run along the last axis, so on (N, 3) rows
    # every broadcast op (the depth scale, the translation, the distance) is N loops of three.
    p_axes = T_base_cam[:3, :3] @ (np.ascontiguousarray(np.take(rays, pixels, axis=0).T) * d) + T_base_cam[:3, 3:4]
    off = p_axes - np.asarray(focus, dtype=np.float64).reshape(3, 1)
    off *= off
    zone = zone_of(np.sqrt(off[0] + off[1] + off[2]), zones)  # ‖p − focus‖, summed as np.linalg.norm does
    if near_segments is not None:
        zone[np.asarray(near_segments, dtype=bool)[owner]] = Zone.NEAR
    keys, idx = element_indices(p_axes, zone, zones)
    p_base = np.ascontiguousarray(p_axes.T)
    seg_keys, first, inverse, counts = unique_keys((owner.astype(np.int64) << ELEMENT_KEY_BITS) | keys)
    lonely = isolated_keys(seg_keys, config)
    keep_pt = ~lonely[inverse]
    n_iso = np.bincount(owner[~keep_pt], minlength=n_segments)
    if lonely.any():
        remap = np.cumsum(~lonely) - 1
        p_base, pixels, owner, inverse = p_base[keep_pt], pixels[keep_pt], owner[keep_pt], remap[inverse[keep_pt]]
        seg_keys, first, counts = seg_keys[~lonely], first[~lonely], counts[~lonely]
    el_owner = seg_keys >> ELEMENT_KEY_BITS
    el_zone = zone[first]
    el_edge = edges(zones)[el_zone]
    el = Elements(element_centers_of(idx[:, first], el_edge), el_zone, el_edge, seg_keys & ((1 << ELEMENT_KEY_BITS) - 1),
                  counts, inverse)
    # Points are grouped by segment (select_pixels' order) and elements by their key's segment bits.
    pt_bounds = np.searchsorted(owner, np.arange(n_segments + 1))
    el_bounds = np.searchsorted(el_owner, np.arange(n_segments + 1))
    out: list[Registration] = []
    for k in range(n_segments):
        a, b = pt_bounds[k], pt_bounds[k + 1]
        ea, eb = el_bounds[k], el_bounds[k + 1]
        elements = Elements(el.centers[ea:eb], el.zone[ea:eb], el.edge_m[ea:eb], el.keys[ea:eb], el.counts[ea:eb],
                            el.inverse[a:b] - ea)
        out.append(Registration(p_base[a:b], pixels[a:b], elements, int(n_invalid[k]), int(n_out[k]), int(n_iso[k])))
    return out
