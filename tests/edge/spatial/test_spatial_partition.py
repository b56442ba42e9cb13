"""Partition: element centres, zones, and config validation messages."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from progvlm.edge.spatial.config import ZoneConfig
from progvlm.edge.spatial.partition import (
    ELEMENT_KEY_BITS,
    KEY_BITS,
    Zone,
    edges,
    element_centers,
    element_indices,
    partition,
    zone_of,
)

coord = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
point = st.tuples(coord, coord, coord)


@settings(max_examples=200, deadline=None)
@given(p=point, focus=point)
def test_element_centre_within_half_edge_and_zone_follows_distance(
    p: tuple[float, float, float], focus: tuple[float, float, float]
) -> None:
    cfg = ZoneConfig()
    pts = np.array([p])
    f = np.array(focus)
    centers, zone = element_centers(pts, f, cfg)
    dist = float(np.linalg.norm(pts[0] - f))
    expected = Zone.NEAR if dist < cfg.r1_m else Zone.MID if dist < cfg.r2_m else Zone.FAR
    assert zone[0] == expected
    half = edges(cfg)[zone[0]] / 2
    assert np.all(np.abs(centers[0] - pts[0]) <= half * (1 + 1e-9))


@settings(max_examples=100, deadline=None)
@given(d=st.lists(st.floats(0.0, 3.0), min_size=2, max_size=30))
def test_zone_is_monotone_in_distance(d: list[float]) -> None:
    ds = np.sort(np.array(d))
    assert np.all(np.diff(zone_of(ds, ZoneConfig()).astype(int)) >= 0)


def test_partition_deduplicates_and_inverts() -> None:
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.2, 0.2, size=(2000, 3))
    el = partition(pts, np.zeros(3), ZoneConfig())
    assert len(np.unique(el.keys)) == len(el.keys) and el.counts.sum() == len(pts)
    assert np.all(np.abs(el.centers[el.inverse] - pts) <= el.edge_m[el.inverse, None] / 2 + 1e-12)


def _keys_plainly(p_axes: np.ndarray, zone: np.ndarray, segment: np.ndarray, config: ZoneConfig) -> np.ndarray:  # type: ignore[type-arg]
    """The packed key written out field by field, in Python integers."""
    out = []
    for i in range(p_axes.shape[1]):
        edge = float(edges(config)[zone[i]])
        x, y, z = (int(np.floor(p_axes[a, i] / edge)) + (1 << (KEY_BITS - 1)) & ((1 << KEY_BITS) - 1) for a in range(3))
        out.append((int(segment[i]) << ELEMENT_KEY_BITS) | (int(zone[i]) << (3 * KEY_BITS)) | (x << 32) | (y << 16) | z)
    return np.array(out, dtype=np.int64)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10_000), st.integers(0, 50), st.booleans())
def test_element_indices_pack_zone_segment_and_floored_indices(seed: int, n: int, with_segment: bool) -> None:
    rng = np.random.default_rng(seed)
    config = ZoneConfig()
    p_axes = rng.normal(0.0, 2.0, size=(3, n))  # metres either side of the origin: negative indices too
    p_axes[:, : n // 4] = np.round(p_axes[:, : n // 4] / config.l1_m) * config.l1_m  # exactly on cube faces
    zone = rng.integers(0, 3, size=n).astype(np.int8)
    segment = rng.integers(0, 8191, size=n).astype(np.intp)
    keys, q = element_indices(p_axes, zone, config, segment=segment if with_segment else None)
    assert keys.dtype == np.int64 and q.shape == (3, n)
    assert np.array_equal(q, np.floor(p_axes / edges(config)[zone]))
    expect = _keys_plainly(p_axes, zone, segment if with_segment else np.zeros(n, dtype=np.intp), config)
    assert np.array_equal(keys, expect)


def test_element_indices_refuse_an_unknown_zone() -> None:
    with pytest.raises(ValueError):
        element_indices(np.zeros((3, 2)), np.array([0, 3], dtype=np.int8), ZoneConfig())
