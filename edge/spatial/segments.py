"""Instance segments: from the camera's mask, or by depth clustering when it has none.

Segments are found on a 4×-subsampled mask (1/16 of the pixels: every
segment above ``min_pixels`` = 40 still has a few samples, and a full-image pass
costs ~0.3 ms a 76k-pixel plane on the edge CPU), then each segment's pixels are
read back at full resolution inside its bounding box, at the stride its zone
needs (:func:`sample_pixels`). The box is widened by the rows and columns the
subsampling skipped before its first sample, so it holds every member pixel. The segment that covers most of the image is
the support surface; it is kept apart for the support-plane estimate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from progvlm.edge.spatial.config import SegmentConfig
from progvlm.edge.spatial.jit import njit
from progvlm.edge.spatial.projection import DepthArray, RayCache
from progvlm.edge.spatial.support import ransac_plane_model
from scipy import ndimage

IntArray = npt.NDArray[np.intp]
FloatArray = npt.NDArray[np.float64]
_DISCOVERY_STRIDE = 4


@dataclass(frozen=True)
class Segment:
    mask_id: int
    n_pixels: int
    """Full-resolution pixel count (estimated from the subsampled mask)."""
    rows: slice
    cols: slice
    """Full-resolution bounding box."""
    centroid_uv: tuple[float, float]
    centroid_index: int
    """Flat index (v·W + u) of the member pixel nearest the 2-D centroid with valid depth."""


@dataclass(frozen=True)
class Segmentation:
    objects: list[Segment]
    background: list[Segment]
    """Segments larger than ``background_fraction`` of the image (table, floor)."""


def find_segments(mask: npt.NDArray[np.int32], depth_m: DepthArray, config: SegmentConfig) -> Segmentation:
    """Segments of an instance mask (0 = no instance)."""
    s = _DISCOVERY_STRIDE
    sub = np.ascontiguousarray(mask[::s, ::s])
    if sub.size == 0 or int(sub.max(initial=0)) <= 0:
        return Segmentation([], [])
    min_sub = -(-int(config.min_pixels) // (s * s))  # n_sub * s² ≥ min_pixels
    stats = _segment_stats(sub, np.ascontiguousarray(mask), np.ascontiguousarray(depth_m), s, min_sub)
    total = sub.size
    objects: list[Segment] = []
    background: list[Segment] = []
    for label, n_sub, r0, r1, c0, c1, centroid, cu, cv in zip(*(col.tolist() for col in stats), strict=True):
        if centroid < 0:
            continue
        seg = Segment(label, n_sub * s * s, slice(r0, r1), slice(c0, c1), (cu, cv), centroid)
        (background if n_sub > config.background_fraction * total else objects).append(seg)
    return Segmentation(objects, background)


@njit
def _segment_stats(sub: npt.NDArray[np.int32], mask: npt.NDArray[np.int32], depth: DepthArray, s: int, min_sub: int
                   ) -> tuple[IntArray, IntArray, IntArray, IntArray, IntArray, IntArray, IntArray, FloatArray, FloatArray]:
    """Per instance id in ``sub`` (the mask at stride ``s``) with at least ``min_sub`` samples, in id order:
    id, sample count, full-resolution box rows [r0, r1) and columns [c0, c1), the member pixel with valid
    depth nearest the centroid (:func:`_member_near`, −1 if none) and the centroid (u, v).

    Compiled: two passes over the subsampled mask replace a bincount, ``ndimage.find_objects`` and a
    dozen numpy calls per segment. Ids are sparse (the sim's are geom ids, in the thousands), so the
    second pass works on ids renumbered 1..n.
    """
    hs, ws = sub.shape
    h, w = mask.shape
    counts = np.zeros(sub.max() + 1, dtype=np.intp)
    for i in range(hs):
        for j in range(ws):
            counts[sub[i, j]] += 1
    rank = np.zeros(len(counts), dtype=np.intp)
    ids = np.empty(len(counts), dtype=np.intp)
    n = 0
    for label in range(1, len(counts)):
        if counts[label] >= min_sub and counts[label] > 0:
            n += 1
            rank[label] = n
            ids[n - 1] = label
    lo_r = np.full(n, hs)
    hi_r = np.zeros(n, dtype=np.intp)
    lo_c = np.full(n, ws)
    hi_c = np.zeros(n, dtype=np.intp)
    sum_r = np.zeros(n, dtype=np.intp)
    sum_c = np.zeros(n, dtype=np.intp)
    for i in range(hs):
        for j in range(ws):
            k = rank[sub[i, j]] - 1
            if k < 0:
                continue
            lo_r[k] = min(lo_r[k], i)
            hi_r[k] = max(hi_r[k], i + 1)
            lo_c[k] = min(lo_c[k], j)
            hi_c[k] = max(hi_c[k], j + 1)
            sum_r[k] += i
            sum_c[k] += j
    n_sub = np.empty(n, dtype=np.intp)
    r0, r1 = np.empty(n, dtype=np.intp), np.empty(n, dtype=np.intp)
    c0, c1 = np.empty(n, dtype=np.intp), np.empty(n, dtype=np.intp)
    near = np.empty(n, dtype=np.intp)
    cu, cv = np.empty(n), np.empty(n)
    for k in range(n):
        n_sub[k] = counts[ids[k]]
        # Members may sit in the s - 1 skipped rows (columns) before the first sampled one.
        r0[k], r1[k] = max(lo_r[k] * s - (s - 1), 0), min(hi_r[k] * s, h)
        c0[k], c1[k] = max(lo_c[k] * s - (s - 1), 0), min(hi_c[k] * s, w)
        # the mean over the box's members plus the box's corner, as a mean of offsets in the box
        cv[k] = ((sum_r[k] - lo_r[k] * n_sub[k]) / n_sub[k] + lo_r[k]) * s
        cu[k] = ((sum_c[k] - lo_c[k] * n_sub[k]) / n_sub[k] + lo_c[k]) * s
        near[k] = _member_near(mask, depth, ids[k], cu[k], cv[k], r0[k], r1[k], c0[k], c1[k])
    return ids[:n].copy(), n_sub, r0, r1, c0, c1, near, cu, cv


@njit
def _member_near(mask: npt.NDArray[np.int32], depth: DepthArray, label: int, cu: float, cv: float,
                 r0: int, r1: int, c0: int, c1: int) -> int:
    """Flat index of the member pixel with valid depth nearest (cu, cv), searched in windows of
    half-width 2, 6 and 20 around it and then the whole box (first minimum in row-major order); −1 if none."""
    w = mask.shape[1]
    for half in (2, 6, 20, -1):
        if half < 0:
            v0, v1, u0, u1 = r0, r1, c0, c1
        else:
            v0, v1 = max(int(cv) - half, r0), min(int(cv) + half + 1, r1)
            u0, u1 = max(int(cu) - half, c0), min(int(cu) + half + 1, c1)
        best, at = np.inf, -1
        for v in range(v0, v1):
            for u in range(u0, u1):
                d = depth[v, u]
                if mask[v, u] == label and d > 0 and d < np.inf:
                    d2 = (v - cv) ** 2 + (u - cu) ** 2
                    if d2 < best:
                        best, at = d2, v * w + u
        if at >= 0:
            return at
    return -1


def sample_pixels(mask: npt.NDArray[np.int32], segment: Segment, stride: int) -> IntArray:
    """Flat indices of the segment's pixels on a ``stride`` grid inside its bounding box."""
    rows = slice(segment.rows.start, segment.rows.stop, stride)
    cols = slice(segment.cols.start, segment.cols.stop, stride)
    vv, uu = np.nonzero(mask[rows, cols] == segment.mask_id)
    w = mask.shape[1]
    out: IntArray = (vv * stride + segment.rows.start) * w + uu * stride + segment.cols.start
    return out


def mask_from_depth(
    depth_m: DepthArray, K: FloatArray, config: SegmentConfig, cache: RayCache | None = None
) -> npt.NDArray[np.int32]:
    """Depth-clustering fallback for cameras without instance masks.

    The dominant plane (the support) is fit by seeded RANSAC (:func:`~progvlm.edge.spatial.support.ransac_plane_model`) on a
    sparse sample; pixels more than ``fallback_plane_m`` in front of it are split
    into connected components wherever neighbouring depths jump by more than
    ``fallback_edge_rel`` of the depth. The plane itself becomes one background segment.
    """
    h, w = depth_m.shape
    depth = np.where(np.isfinite(depth_m), depth_m, 0.0).astype(np.float64)
    valid = depth > 0
    rays = (cache or RayCache(1)).rays(K, h, w)
    p_cam = rays * depth.reshape(-1, 1)
    sparse = np.flatnonzero(valid[::4, ::4].ravel())
    sub_idx = (sparse // ((w + 3) // 4)) * 4 * w + (sparse % ((w + 3) // 4)) * 4
    mask = np.zeros((h, w), dtype=np.int32)
    if len(sub_idx) < 50:
        return mask
    model = ransac_plane_model(p_cam[sub_idx], config.fallback_plane_m, iterations=200)
    if model is None:
        return mask
    normal, d, _ = model
    dist = p_cam @ normal + d
    # The camera is on the positive side of a plane it looks at: flip so that +dist is towards it.
    if d < 0:
        dist = -dist
    plane = valid.reshape(-1) & (np.abs(dist) <= config.fallback_plane_m)
    above = valid.reshape(-1) & (dist > config.fallback_plane_m)
    above_img = above.reshape(h, w)
    rel = config.fallback_edge_rel * np.maximum(depth, 1e-6)
    edge = np.zeros((h, w), dtype=bool)
    edge[:, 1:] |= np.abs(np.diff(depth, axis=1)) > rel[:, 1:]
    edge[1:, :] |= np.abs(np.diff(depth, axis=0)) > rel[1:, :]
    labels, n = ndimage.label(above_img & ~edge)
    mask[:] = labels
    mask[plane.reshape(h, w)] = n + 1
    return mask


def unclaimed_pixels(mask: npt.NDArray[np.int32], segmentation: Segmentation, stride: int = 16) -> IntArray:
    """Flat indices, on a ``stride`` grid, of the pixels no object segment claims: the largest
    background segment's when the segmenter labels one, else the mask's zeros (a sim or a real
    segmenter leaves the table, the robot and the background at 0)."""
    if segmentation.background:
        return sample_pixels(mask, max(segmentation.background, key=lambda s: s.n_pixels), stride)
    vv, uu = np.nonzero(mask[::stride, ::stride] == 0)
    out: IntArray = vv * stride * mask.shape[1] + uu * stride
    return out
