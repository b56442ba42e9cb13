"""Segments: discovery on the subsampled mask keeps every member pixel."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from progvlm.edge.spatial.config import SegmentConfig
from progvlm.edge.spatial.segments import find_segments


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
