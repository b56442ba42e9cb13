"""Ray-based registration of task pixels to space elements, with denoising.

Each selected pixel's ray ``r(t) = t K⁻¹ [u v 1]ᵀ`` meets the scene at the
measured depth ``t = d``; the pixel is registered to the space element that
contains that hit (:mod:`progvlm.edge.spatial.partition`). Two denoisers run
before the envelope sees the points:

* depth outliers along the rays: a segment's depths cluster around its
  median; returns farther than ``max(mad_k · 1.4826 · MAD, depth_band_m)`` from it
  are mixed pixels at silhouette edges or returns from behind the object
  (:mod:`progvlm.edge.spatial.depth_bands`);
* isolated elements: an occupied element with fewer than ``min_neighbours``
  occupied elements among its neighbours is speckle, not surface.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from progvlm.edge.spatial.config import RegistrationConfig, ZoneConfig
from progvlm.edge.spatial.depth_bands import depth_bands
from progvlm.edge.spatial.partition import (
    ELEMENT_KEY_BITS,
    KEY_BITS,
    Elements,
    edges,
    element_indices,
)
from progvlm.edge.spatial.projection import DepthArray
from progvlm.edge.spatial.registration_kernels import (
    grid_pixels,
    inlier_rays,
    isolated_among,
    kept_elements,
    medians_and_spreads,
    translate_and_zone,
    valid_rays,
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


def element_spreads(regs: Sequence[Registration]) -> tuple[FloatArray, FloatArray]:
    """Each registration's robust centre (per-axis median of its element centres) and spread
    (their covariance + 1e-6 I; 1e-6 I below two elements); ``(0, 0, 0)`` for one with no elements.

    numpy sorts each registration's centres (its sorts are several times faster than a compiled
    one); one compiled pass (:func:`~progvlm.edge.spatial.registration_kernels.medians_and_spreads`)
    takes the medians and sums the covariances.
    """
    if len(regs) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3, 3))
    centers = [r.elements.centers for r in regs]
    bounds = np.zeros(len(regs) + 1, dtype=np.int64)
    np.cumsum([len(c) for c in centers], out=bounds[1:])
    return medians_and_spreads(np.concatenate(centers), np.concatenate([np.sort(c, axis=0) for c in centers]), bounds)


_NEIGHBOURS_26 = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) != (0, 0, 0)])
_NEIGHBOURS_6 = np.array([(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)])


def _key_offsets(steps: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """Packed-key offsets of the neighbour ``steps`` other than ±z (key ± 1), nearest first."""
    offsets = (steps[:, 0] << (2 * KEY_BITS)) + (steps[:, 1] << KEY_BITS) + steps[:, 2]
    rest = offsets[np.abs(offsets) != 1]
    return np.ascontiguousarray(rest[np.argsort(np.abs(rest), kind="stable")], dtype=np.int64)


_OFFSETS_26 = _key_offsets(_NEIGHBOURS_26)
_OFFSETS_6 = _key_offsets(_NEIGHBOURS_6)


def _neighbour_offsets(config: RegistrationConfig) -> npt.NDArray[np.int64]:
    """``neighbour_radius`` ≥ √3 edges means the whole 26-neighbourhood; below that only the 6 face neighbours."""
    return _OFFSETS_26 if config.neighbour_radius >= np.sqrt(3.0) else _OFFSETS_6


def isolated_keys(keys: npt.NDArray[np.int64], config: RegistrationConfig) -> npt.NDArray[np.bool_]:
    """Which of the sorted packed ``keys`` have fewer than ``min_neighbours`` occupied neighbours
    (see :func:`isolated_among`)."""
    return isolated_among(np.ascontiguousarray(keys, dtype=np.int64), _neighbour_offsets(config), config.min_neighbours)


def select_pixels(mask: npt.NDArray[np.int32], segments: Sequence[Segment], strides: Sequence[int]) -> tuple[IntArray, IntArray]:
    """Every segment's mask pixels on its own stride grid, chosen from the mask before anything
    is projected: flat pixel indices and the index (into ``segments``) of the segment owning each,
    grouped by segment, each segment's in row-major order.

    Segments sharing a stride are read together from one grid over their joint bounding box,
    anchored at its corner (a segment alone gets
    :func:`~progvlm.edge.spatial.segments.sample_pixels`'s grid), in one compiled pass
    (:func:`~progvlm.edge.spatial.registration_kernels.grid_pixels`).
    """
    boxes = np.array([(s.mask_id, s.rows.start, s.rows.stop, s.cols.start, s.cols.stop) for s in segments],
                     dtype=np.int64).reshape(-1, 5)
    return grid_pixels(np.ascontiguousarray(mask, dtype=np.int32), boxes, np.asarray(strides, dtype=np.int64))


def register(
    pixels: IntArray,
    depth_flat: DepthArray,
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
    depth_flat: DepthArray,
    rays: FloatArray,
    T_base_cam: FloatArray,
    focus: FloatArray,
    zones: ZoneConfig,
    config: RegistrationConfig,
    near_segments: npt.NDArray[np.bool_] | None = None,
) -> list[Registration]:
    """Register every segment's pixels at once; one :class:`Registration` per segment.

    ``owner[i]`` is the segment of ``pixels[i]`` (as :func:`select_pixels` returns them, grouped
    by segment; other orders are grouped first). The work is grouped, not looped per segment: a
    few compiled passes over the rays (:mod:`~progvlm.edge.spatial.registration_kernels`: valid
    returns, inliers of the robust depth band, camera-frame hits, zones, then the elements with
    the isolated ones dropped) around numpy's BLAS product and its sort of the element keys, which
    carry the segment above the element key so one sort de-duplicates every segment's elements.

    Each point takes the zone of its own distance from ``focus`` (the paper's partition),
    except in the segments flagged in ``near_segments``: a near-zone object is voxelised at the
    near zone's edge l1 throughout (the paper's 1 mm V_i), including its points beyond r1.

    Keys, centres, points and counts are those of :func:`~progvlm.edge.spatial.partition.partition`
    (tests hold them equal).
    """
    if n_segments >= 1 << (63 - ELEMENT_KEY_BITS):
        raise ValueError(f"at most {(1 << (63 - ELEMENT_KEY_BITS)) - 1} segments per frame, got {n_segments}")
    pixels = np.ascontiguousarray(pixels, dtype=np.int64)
    owner = np.ascontiguousarray(owner, dtype=np.int64)
    if len(owner) > 1 and (owner[1:] < owner[:-1]).any():
        order = np.argsort(owner, kind="stable")
        pixels, owner = pixels[order], owner[order]
    # The kernels index without bounds checks: refuse what numpy's indexing would have refused.
    if len(owner) and (owner[0] < 0 or owner[-1] >= n_segments or pixels.min() < 0 or pixels.max() >= len(depth_flat)):
        raise ValueError(f"owners must be in [0, {n_segments}) and pixels in [0, {len(depth_flat)})")
    seg_ids = np.arange(n_segments + 1)
    b_all = np.searchsorted(owner, seg_ids)
    pixels, owner, d = valid_rays(pixels, owner, depth_flat)
    b_valid = np.searchsorted(owner, seg_ids)
    med, band = depth_bands(d, b_valid, config)
    pixels, owner, cam = inlier_rays(pixels, owner, d, med, band, rays.reshape(-1, 3))
    b_inl = np.searchsorted(owner, seg_ids)
    p_axes = T_base_cam[:3, :3] @ cam  # numpy's (BLAS) product: a compiled loop could round differently
    near = np.zeros(n_segments, dtype=np.bool_) if near_segments is None else np.asarray(near_segments, dtype=np.bool_)
    t = np.ascontiguousarray(T_base_cam[:3, 3])
    zone = translate_and_zone(p_axes, t, np.asarray(focus, dtype=np.float64).reshape(3), zones.r1_m, zones.r2_m,
                              owner, near)
    keys, q = element_indices(p_axes, zone, zones, segment=owner)
    # Unstable: any member of an element has its centre and zone. numpy's sorts are several times
    # faster than a compiled one.
    order = np.argsort(keys)
    p_base, pixels, inverse, centers, el_zone, el_edge, el_keys, counts, eb_arr, pb_arr = kept_elements(
        keys, order, q, p_axes, pixels, owner, edges(zones), n_segments, _neighbour_offsets(config),
        config.min_neighbours)
    eb, pb = eb_arr.tolist(), pb_arr.tolist()
    ba, bv, bi = b_all.tolist(), b_valid.tolist(), b_inl.tolist()
    out: list[Registration] = []
    for k in range(n_segments):
        a, z, ea, ez = pb[k], pb[k + 1], eb[k], eb[k + 1]
        elements = Elements(centers[ea:ez], el_zone[ea:ez], el_edge[ea:ez], el_keys[ea:ez], counts[ea:ez],
                            inverse[a:z])
        n_valid, n_inl = bv[k + 1] - bv[k], bi[k + 1] - bi[k]
        out.append(Registration(p_base[a:z], pixels[a:z], elements, ba[k + 1] - ba[k] - n_valid, n_valid - n_inl,
                                n_inl - (z - a)))
    return out
