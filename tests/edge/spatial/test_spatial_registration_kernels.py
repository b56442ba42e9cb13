"""Registration's compiled kernels against plain numpy on random inputs (edge cases included).

The kernels on a rendered wrist frame, through register_segments, are in test_spatial_registration.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from progvlm.edge.spatial.config import RegistrationConfig, ZoneConfig
from progvlm.edge.spatial.partition import (
    ELEMENT_KEY_BITS,
    KEY_BITS,
    Zone,
    edges,
    element_indices,
    unique_keys,
    zone_of,
)
from progvlm.edge.spatial.registration import _neighbour_offsets, isolated_keys
from progvlm.edge.spatial.registration_kernels import (
    grid_pixels,
    inlier_rays,
    kept_elements,
    present_near,
    translate_and_zone,
    valid_rays,
)

ZONES = ZoneConfig()


@settings(max_examples=80, deadline=None)
@given(st.lists(st.integers(-(1 << 40), 1 << 40), max_size=60, unique=True), st.integers(0, 59),
       st.integers(-(1 << 41), 1 << 41))
def test_present_is_membership_in_the_sorted_keys(values: list[int], i: int, want: int) -> None:
    keys = np.array(sorted(values), dtype=np.int64)
    if len(keys) == 0:
        return
    i %= len(keys)
    for w in (want, int(keys[0]), int(keys[-1]), int(keys[len(keys) // 2]), int(keys[0]) - 1, int(keys[-1]) + 1):
        if w != keys[i]:  # the search starts beside keys[i], never at it
            assert present_near(keys, i, w) == int(w in set(keys.tolist()))


def test_isolated_keys_edge_cases() -> None:
    one, pair = RegistrationConfig(min_neighbours=1), RegistrationConfig(min_neighbours=2, neighbour_radius=2.0)
    assert isolated_keys(np.zeros(0, dtype=np.int64), one).shape == (0,)
    assert isolated_keys(np.array([5], dtype=np.int64), one).tolist() == [True]
    assert isolated_keys(np.array([5], dtype=np.int64), RegistrationConfig(min_neighbours=0)).tolist() == [False]
    far_apart = np.array([0, 10, 1 << 20, 1 << 40], dtype=np.int64)  # no two one step apart on any axis
    assert isolated_keys(far_apart, pair).all()
    # a ±z pair, a ±y pair and a ±x pair, each only with each other: one neighbour each
    y, x = 1 << KEY_BITS, 1 << (2 * KEY_BITS)
    keys = np.array(sorted([7, 8, 100 + 5 * y, 100 + 6 * y, 1000 + 3 * x, 1000 + 4 * x]), dtype=np.int64)
    assert not isolated_keys(keys, one).any() and isolated_keys(keys, pair).all()
    # the segment bits above the element key keep neighbourhoods apart
    seg = np.int64(1) << ELEMENT_KEY_BITS
    assert isolated_keys(np.array([7, seg + 8], dtype=np.int64), one).all()


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10_000), st.integers(0, 200), st.integers(1, 4))
def test_ray_kernels_are_the_numpy_filters_and_products(seed: int, n: int, n_seg: int) -> None:
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.2, 0.8, size=300).astype(np.float32)
    depth[rng.random(300) < 0.2] = np.nan
    depth[rng.random(300) < 0.1] = 0.0
    depth[rng.random(300) < 0.05] = np.inf
    rays = rng.normal(size=(300, 3))
    pixels = rng.integers(0, 300, size=n).astype(np.int64)
    owner = np.sort(rng.integers(0, n_seg, size=n)).astype(np.int64)
    px, own, d = valid_rays(pixels, owner, depth)
    ok = (depth[pixels] > 0) & np.isfinite(depth[pixels])
    assert np.array_equal(px, pixels[ok]) and np.array_equal(own, owner[ok]) and np.array_equal(d, depth[pixels][ok])
    assert d.dtype == np.float32
    med = rng.uniform(0.3, 0.7, size=n_seg)
    band = rng.choice([0.0, 0.05, 0.2], size=n_seg)
    if len(d):  # a ray exactly at its segment's median
        med[own[0]] = float(d[0])
    inl = np.abs(d.astype(np.float64) - med[own]) <= band[own]
    px2, own2, cam = inlier_rays(px, own, d, med, band, rays)
    assert np.array_equal(px2, px[inl]) and np.array_equal(own2, own[inl])
    assert np.array_equal(cam, (rays[px[inl]] * d[inl].astype(np.float64)[:, None]).T)
    p_axes = rng.normal(0.0, 0.3, size=(3, len(px2)))
    t, focus = rng.normal(size=3), rng.normal(0.0, 0.1, size=3)
    near = rng.random(n_seg) < 0.3
    moved = p_axes + t[:, None]
    zone = translate_and_zone(p_axes, t, focus, ZONES.r1_m, ZONES.r2_m, own2, near)
    assert np.array_equal(p_axes, moved)
    expect = zone_of(np.linalg.norm(moved.T - focus, axis=1), ZONES)
    expect[near[own2]] = Zone.NEAR
    assert zone.dtype == np.int8 and np.array_equal(zone, expect)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10_000), st.integers(0, 120), st.integers(1, 4), st.integers(0, 3))
def test_elements_kernel_is_the_unique_keys_less_the_isolated(seed: int, n: int, n_seg: int, min_neighbours: int) -> None:
    rng = np.random.default_rng(seed)
    owner = np.sort(rng.integers(0, n_seg, size=n)).astype(np.int64)
    zone = rng.integers(0, 3, size=n).astype(np.int8)
    p_axes = np.ascontiguousarray(rng.integers(0, 5, size=(3, n)) * 0.004 + rng.uniform(0, 0.004, size=(3, n)))
    pixels = rng.permutation(1000)[:n].astype(np.int64)
    keys, q = element_indices(p_axes, zone, ZONES, segment=owner)
    order = np.argsort(keys)
    cfg = RegistrationConfig(min_neighbours=min_neighbours)
    p_base, px, inverse, centers, el_zone, el_edge, el_keys, counts, eb, pb = kept_elements(
        keys, order, q, p_axes, pixels, owner, edges(ZONES), n_seg, _neighbour_offsets(cfg), min_neighbours)
    uniq, first, inv, cnt = unique_keys(keys)
    keep_el = ~isolated_keys(uniq, cfg)
    keep = keep_el[inv]
    renumber = np.cumsum(keep_el) - 1
    assert np.array_equal(p_base, p_axes.T[keep]) and np.array_equal(px, pixels[keep])
    assert np.array_equal(el_keys, uniq[keep_el] & ((1 << ELEMENT_KEY_BITS) - 1))
    assert np.array_equal(counts, cnt[keep_el]) and np.array_equal(el_zone, zone[first][keep_el])
    assert np.array_equal(el_edge, edges(ZONES)[el_zone])
    assert np.array_equal(centers, ((q[:, first] + 0.5) * edges(ZONES)[zone[first]]).T[keep_el])
    assert np.array_equal(eb, np.searchsorted(uniq[keep_el] >> ELEMENT_KEY_BITS, np.arange(n_seg + 1)))
    assert np.array_equal(pb, np.searchsorted(owner[keep], np.arange(n_seg + 1)))
    assert np.array_equal(inverse, renumber[inv[keep]] - eb[owner[keep]])


def _grid_reference(mask: np.ndarray, boxes: np.ndarray, strides: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # type: ignore[type-arg]
    """Each segment's pixels plainly: its id on the grid over its stride group's joint box."""
    h, w = mask.shape
    px, own = [], []
    for k, (mask_id, *_) in enumerate(boxes.tolist()):
        group = boxes[strides == strides[k]]
        s = int(strides[k])
        r0, r1 = max(int(group[:, 1].min()), 0), min(int(group[:, 2].max()), h)
        c0, c1 = max(int(group[:, 3].min()), 0), min(int(group[:, 4].max()), w)
        vv, uu = np.nonzero(mask[r0:r1:s, c0:c1:s] == mask_id)
        px.append((vv * s + r0) * w + uu * s + c0)
        own.append(np.full(len(vv), k))
    if not px:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    return np.concatenate(px), np.concatenate(own)


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 10_000), st.integers(0, 5), st.lists(st.integers(1, 4), min_size=5, max_size=5))
def test_grid_pixels_are_each_segments_ids_on_its_groups_grid(seed: int, n: int, strides: list[int]) -> None:
    rng = np.random.default_rng(seed)
    mask = rng.integers(-1, 9, size=(30, 26)).astype(np.int32)  # 8 is beyond the table of ids 1-6 below
    ids = rng.permutation(np.arange(1, 7))[:n]
    r0, c0 = rng.integers(0, 25, size=n), rng.integers(0, 20, size=n)
    boxes = np.column_stack([ids, r0, r0 + rng.integers(1, 12, size=n), c0, c0 + rng.integers(1, 12, size=n)])
    boxes = boxes.astype(np.int64).reshape(-1, 5)
    s = np.array(strides[:n], dtype=np.int64)
    pixels, owner = grid_pixels(mask, boxes, s)
    want_px, want_own = _grid_reference(mask, boxes, s)
    assert np.array_equal(pixels, want_px) and np.array_equal(owner, want_own)


def test_grid_pixels_of_no_segment_or_a_whole_image_one() -> None:
    mask = np.full((4, 5), 3, dtype=np.int32)
    pixels, owner = grid_pixels(mask, np.zeros((0, 5), dtype=np.int64), np.zeros(0, dtype=np.int64))
    assert len(pixels) == 0 and len(owner) == 0
    pixels, owner = grid_pixels(mask, np.array([[3, 0, 9, 0, 9]], dtype=np.int64), np.array([2], dtype=np.int64))
    assert pixels.tolist() == [0, 2, 4, 10, 12, 14] and owner.tolist() == [0] * 6  # a box past the image is clipped
