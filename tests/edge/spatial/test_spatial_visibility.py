"""Visibility: the compiled occlusion passes against plain numpy and ndimage, on random boxes.

(The whole ring test against a plain reference on rendered segments is in test_spatial_pipeline.)
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from progvlm.edge.spatial.segments import Segment
from progvlm.edge.spatial.visibility import _own_depths, _ring_share, occluded
from scipy import ndimage


def _scene(seed: int, shape: tuple[int, int], dtype: type) -> tuple[np.ndarray, np.ndarray]:  # type: ignore[type-arg]
    rng = np.random.default_rng(seed)
    mask = rng.integers(0, 3, size=shape).astype(np.int32)  # ids 0-2 scattered: ragged outlines
    depth = rng.uniform(0.3, 0.6, size=shape).astype(dtype)
    depth[rng.random(shape) < 0.1] = np.nan
    depth[rng.random(shape) < 0.05] = 0.0
    depth[rng.random(shape) < 0.05] = np.inf
    return mask, depth


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 10_000), st.integers(0, 12), st.integers(0, 12), st.integers(0, 14), st.integers(0, 14),
       st.sampled_from([np.float32, np.float64]))
def test_own_depths_are_the_valid_depths_of_the_label(seed: int, r0: int, c0: int, dh: int, dw: int, dtype: type) -> None:
    mask, depth = _scene(seed, (20, 24), dtype)
    r1, c1 = r0 + dh, c0 + dw  # may run past the image: slices clip, so must the kernel's caller
    r1, c1 = min(r1, 20), min(c1, 24)
    got, nearest = _own_depths(mask, depth, 1, r0, r1, c0, c1)
    sub, dsub = mask[r0:r1, c0:c1], depth[r0:r1, c0:c1]
    d_own = dsub[sub == 1]
    assert got.dtype == depth.dtype
    assert np.array_equal(got, d_own[(d_own > 0) & np.isfinite(d_own)])
    positive = dsub[dsub > 0]  # NaN fails the test; inf counts
    assert nearest == (positive.min() if len(positive) else np.inf)


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 4), st.floats(0.3, 0.6), st.floats(0.0, 0.2),
       st.sampled_from([np.float32, np.float64]))
def test_ring_share_is_the_dilated_ring_nearer_than_the_limit(seed: int, pad: int, near: float, density: float,
                                                              dtype: type) -> None:
    rng = np.random.default_rng(seed)
    mask = np.where(rng.random((23, 17)) < density, 5, 0).astype(np.int32)
    depth = rng.uniform(0.3, 0.6, size=mask.shape).astype(dtype)
    depth[rng.random(mask.shape) < 0.1] = np.nan
    depth[rng.random(mask.shape) < 0.05] = 0.0
    own = mask == 5
    ring = ndimage.binary_dilation(own, iterations=pad) & ~own
    closer = (depth < near) & (depth > 0)  # numpy's float32 < float comparison: in float32
    expect = np.count_nonzero(ring & closer) / np.count_nonzero(ring) if ring.any() else 0.0
    got = _ring_share(mask, depth, 5, 0, mask.shape[0], 0, mask.shape[1], pad, float(np.asarray(near, dtype)))
    assert got == expect


def test_ring_share_of_a_box_all_segment_or_empty_is_zero() -> None:
    mask = np.full((6, 6), 2, dtype=np.int32)
    depth = np.full((6, 6), 0.1, dtype=np.float32)
    assert _ring_share(mask, depth, 2, 0, 6, 0, 6, 3, 1.0) == 0.0  # no pixel outside the segment
    assert _ring_share(mask, depth, 2, 3, 3, 0, 6, 3, 1.0) == 0.0  # empty box
    assert _ring_share(mask, depth, 7, 0, 6, 0, 6, 3, 1.0) == 0.0  # no segment pixel: no ring
    got, nearest = _own_depths(mask, depth, 2, 4, 2, 0, 6)  # an inverted box is empty
    assert len(got) == 0 and nearest == np.inf


def _segment(mask_id: int, r0: int, r1: int, c0: int, c1: int) -> Segment:
    return Segment(mask_id, (r1 - r0) * (c1 - c0), slice(r0, r1), slice(c0, c1), ((c0 + c1) / 2, (r0 + r1) / 2),
                   0)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_a_bar_across_the_outline_occludes_and_a_lower_one_does_not(dtype: type) -> None:
    mask = np.zeros((40, 40), dtype=np.int32)
    depth = np.full(mask.shape, 0.50, dtype=dtype)
    mask[10:30, 10:30] = 4
    depth[10:30, 10:30] = 0.45
    seg = _segment(4, 10, 30, 10, 30)
    assert not occluded(mask, depth, seg)
    depth[7:10, 5:35] = 0.30  # a nearer bar along the top edge: 66 of the 252 ring pixels
    assert occluded(mask, depth, seg)
    depth[7:10, 5:35] = 0.445  # under 1 cm nearer than the part's 5th percentile is not nearer enough
    assert not occluded(mask, depth, seg)
    few = np.zeros_like(mask)
    few[20, 20:29] = 4  # nine pixels: too few depths to judge
    assert not occluded(few, depth, _segment(4, 20, 21, 20, 29))


def test_at_the_image_corner_the_box_is_clipped() -> None:
    mask = np.zeros((20, 20), dtype=np.int32)
    mask[0:6, 0:6] = 3
    depth = np.full(mask.shape, 0.5, dtype=np.float32)
    depth[0:6, 0:6] = 0.45
    depth[6:9, :] = 0.2
    assert occluded(mask, depth, _segment(3, 0, 6, 0, 6))
