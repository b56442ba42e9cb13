"""Segments: discovery on the subsampled mask keeps every member pixel."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from progvlm.edge.spatial.config import SegmentConfig
from progvlm.edge.spatial.segments import find_segments
from scipy import ndimage


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 60), st.integers(0, 60), st.integers(7, 30), st.integers(7, 30), st.integers(1, 9999))
def test_segment_box_holds_every_member_pixel(r: int, c: int, dh: int, dw: int, label: int) -> None:
    mask = np.zeros((96, 96), dtype=np.int32)
    mask[r : r + dh, c : c + dw] = label  # sparse ids, as the sim's geom ids
    depth = np.full(mask.shape, 0.5, dtype=np.float32)
    (seg,) = find_segments(mask, depth, SegmentConfig(min_pixels=1, background_fraction=0.9)).objects
    vv, uu = np.nonzero(mask == label)
    assert seg.mask_id == label
    assert seg.rows.start <= vv.min() and vv.max() < seg.rows.stop
    assert seg.cols.start <= uu.min() and uu.max() < seg.cols.stop
    assert abs(seg.n_pixels - dh * dw) <= 16 * (dh + dw + 1)
    assert mask.reshape(-1)[seg.centroid_index] == label


def _reference_segments(mask: np.ndarray, depth: np.ndarray, min_pixels: int) -> list[tuple]:
    """The documented rule in plain numpy: boxes from ``ndimage.find_objects`` on the stride-4 mask,
    widened by the skipped rows and columns; the nearest member with valid depth searched in
    windows of half-width 2, 6, 20 and then the box, first minimum in row-major order."""
    s, (h, w) = 4, mask.shape
    sub = mask[::s, ::s]
    out = []
    for label in np.unique(sub[sub > 0]).tolist():
        member = sub == label
        if member.sum() * s * s < min_pixels:
            continue
        box = ndimage.find_objects(member.astype(np.int32))[0]
        vv, uu = np.nonzero(member[box])
        cv, cu = (vv.mean() + box[0].start) * s, (uu.mean() + box[1].start) * s
        r0, r1 = max(box[0].start * s - 3, 0), min(box[0].stop * s, h)
        c0, c1 = max(box[1].start * s - 3, 0), min(box[1].stop * s, w)
        near = -1
        for half in (2, 6, 20, None):
            if half is None:
                v0, v1, u0, u1 = r0, r1, c0, c1
            else:
                v0, v1 = max(int(cv) - half, r0), min(int(cv) + half + 1, r1)
                u0, u1 = max(int(cu) - half, c0), min(int(cu) + half + 1, c1)
            ok = (mask[v0:v1, u0:u1] == label) & np.isfinite(depth[v0:v1, u0:u1]) & (depth[v0:v1, u0:u1] > 0)
            if ok.any():
                a, b = np.nonzero(ok)
                k = int(np.argmin((a + v0 - cv) ** 2 + (b + u0 - cu) ** 2))
                near = int((a[k] + v0) * w + b[k] + u0)
                break
        if near >= 0:
            out.append((label, int(member.sum()) * 16, (r0, r1), (c0, c1), (cu, cv), near))
    return out


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000))
def test_compiled_segment_stats_follow_the_plain_rule(seed: int) -> None:
    """Overlapping blobs of sparse ids, depth holes (zero, NaN) over most of some blobs."""
    rng = np.random.default_rng(seed)
    mask = np.zeros((120, 160), dtype=np.int32)
    for _ in range(rng.integers(1, 8)):
        r, c = rng.integers(0, 110), rng.integers(0, 150)
        mask[r : r + rng.integers(2, 60), c : c + rng.integers(2, 60)] = rng.integers(1, 5000)
    depth = np.where(rng.random(mask.shape) < 0.7, np.float32(0.4), np.float32(0.0))
    depth[rng.random(mask.shape) < 0.1] = np.nan
    found = find_segments(mask, depth, SegmentConfig(min_pixels=40, background_fraction=0.99))
    got = sorted((g.mask_id, g.n_pixels, (g.rows.start, g.rows.stop), (g.cols.start, g.cols.stop), g.centroid_uv,
                  g.centroid_index) for g in found.objects + found.background)
    assert got == _reference_segments(mask, depth, 40)
