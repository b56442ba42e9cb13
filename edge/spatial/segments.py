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
    counts = np.bincount(sub.ravel())
    # Instance ids are sparse (the sim's are geom ids, in the thousands): visit only the ids present,
    # and find their boxes on ids renumbered 1..n, since find_objects lists every id up to the largest
    # (190 µs for ids near 10k, against 20 µs for the renumbering and the search).
    present = np.flatnonzero(counts[1:]) + 1
    rank = np.zeros(len(counts), dtype=np.int32)
    rank[present] = np.arange(1, len(present) + 1, dtype=np.int32)
    boxes = ndimage.find_objects(rank[sub])
    h, w = mask.shape
    total = sub.size
    found: list[tuple[int, int, int, int, int, int, float, float]] = []  # label, n_sub, box, centroid
    for k, label in enumerate(present.tolist()):
        box = boxes[k]
        if box is None:
            continue
        n_sub = int(counts[label])
        if n_sub * s * s < config.min_pixels:
            continue
        # Members may sit in the s - 1 skipped rows (columns) before the first sampled one.
        r0, r1 = max(box[0].start * s - (s - 1), 0), min(box[0].stop * s, h)
        c0, c1 = max(box[1].start * s - (s - 1), 0), min(box[1].stop * s, w)
        member = sub[box] == label
        vv, uu = np.nonzero(member)
        cv = (vv.mean() + box[0].start) * s
        cu = (uu.mean() + box[1].start) * s
        found.append((label, n_sub, r0, r1, c0, c1, float(cu), float(cv)))
    centroids = _members_near(mask, depth_m, found)
    objects: list[Segment] = []
    background: list[Segment] = []
    for (label, n_sub, r0, r1, c0, c1, cu, cv), centroid in zip(found, centroids, strict=True):
        if centroid < 0:
            continue
        seg = Segment(label, n_sub * s * s, slice(r0, r1), slice(c0, c1), (cu, cv), centroid)
        (background if n_sub > config.background_fraction * total else objects).append(seg)
    return Segmentation(objects, background)


_NEAR_HALF = 2
_NEAR_STEPS = np.arange(2 * _NEAR_HALF + 1)


def _members_near(mask: npt.NDArray[np.int32], depth_m: DepthArray,
                  found: list[tuple[int, int, int, int, int, int, float, float]]) -> list[int]:
    """:func:`_member_near` for every segment at once: the first, 5 x 5 window around each
    centroid is searched for all segments in a dozen numpy calls (per segment they were a dozen
    each, on 25 pixels); the few segments with no valid member there search the wider windows.
    Same pixel as the per-segment search: squared distances are computed alike and the first
    minimum in row-major window order wins."""
    if not found:
        return []
    h, w = mask.shape
    label, _, r0, r1, c0, c1, cu, cv = (np.array(col) for col in zip(*found, strict=True))
    v0 = np.maximum(cv.astype(np.intp) - _NEAR_HALF, r0)
    v1 = np.minimum(cv.astype(np.intp) + _NEAR_HALF + 1, r1)
    u0 = np.maximum(cu.astype(np.intp) - _NEAR_HALF, c0)
    u1 = np.minimum(cu.astype(np.intp) + _NEAR_HALF + 1, c1)
    rows = v0[:, None] + _NEAR_STEPS  # (K, 5); cells past v1 (u1) are masked off
    cols = u0[:, None] + _NEAR_STEPS
    inside = (rows < v1[:, None])[:, :, None] & (cols < u1[:, None])[:, None, :]
    flat = np.minimum(rows, h - 1)[:, :, None] * w + np.minimum(cols, w - 1)[:, None, :]
    d = depth_m.reshape(-1)[flat]
    ok = inside & (mask.reshape(-1)[flat] == label[:, None, None]) & (d > 0) & (d < np.inf)
    d2 = ((rows - cv[:, None]) ** 2)[:, :, None] + ((cols - cu[:, None]) ** 2)[:, None, :]
    d2 = np.where(ok, d2, np.inf).reshape(len(found), -1)
    best = np.argmin(d2, axis=1)
    hit = ok.reshape(len(found), -1).any(axis=1)
    picked = flat.reshape(len(found), -1)[np.arange(len(found)), best].tolist()
    return [picked[k] if hit[k] else _member_near(mask, depth_m, f[0], f[6], f[7], f[2], f[3], f[4], f[5], (6, 20))
            for k, f in enumerate(found)]


def _member_near(
    mask: npt.NDArray[np.int32], depth_m: DepthArray, label: int, cu: float, cv: float, r0: int, r1: int, c0: int, c1: int,
    halves: tuple[int, ...] = (2, 6, 20),
) -> int:
    """Flat index of the member pixel with valid depth nearest (cu, cv); -1 if none."""
    w = mask.shape[1]

    def valid_at(rows: slice, cols: slice) -> npt.NDArray[np.bool_]:
        d = depth_m[rows, cols]
        out: npt.NDArray[np.bool_] = np.isfinite(d) & (d > 0)
        return out

    for half in halves:
        v0, v1 = max(int(cv) - half, r0), min(int(cv) + half + 1, r1)
        u0, u1 = max(int(cu) - half, c0), min(int(cu) + half + 1, c1)
        ok = (mask[v0:v1, u0:u1] == label) & valid_at(slice(v0, v1), slice(u0, u1))
        if ok.any():
            vv, uu = np.nonzero(ok)
            k = int(np.argmin((vv + v0 - cv) ** 2 + (uu + u0 - cu) ** 2))
            return int((vv[k] + v0) * w + uu[k] + u0)
    ok = (mask[r0:r1, c0:c1] == label) & valid_at(slice(r0, r1), slice(c0, c1))
    if not ok.any():
        return -1
    vv, uu = np.nonzero(ok)
    k = int(np.argmin((vv + r0 - cv) ** 2 + (uu + c0 - cu) ** 2))
    return int((vv[k] + r0) * w + uu[k] + c0)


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
