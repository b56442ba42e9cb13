"""Registration: pixels chosen from the mask before projection, all segments registered at once.

On a real MuJoCo wrist frame (truss scene, depth noise on), the batched path must give
what the per-segment path and the full-frame projection give.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from progvlm.edge.control.kinematics import Fr3Kinematics
from progvlm.edge.interfaces import RGBDFrame
from progvlm.edge.spatial.config import EnvelopeConfig, RegistrationConfig, SegmentConfig, ZoneConfig
from progvlm.edge.spatial.depth_bands import depth_bands, depth_inliers_by_segment
from progvlm.edge.spatial.envelopes import fit
from progvlm.edge.spatial.partition import Elements, Zone, element_keys, unique_keys, zone_of
from progvlm.edge.spatial.projection import RayCache, backproject_frame, compose_T_base_cam
from progvlm.edge.spatial.registration import (
    Registration,
    element_spreads,
    isolated_keys,
    register,
    register_segments,
    select_pixels,
)
from progvlm.edge.spatial.segments import find_segments, sample_pixels
from progvlm.sim.devices import make_sim
from progvlm.sim.survey import SURVEY, frames_along, move_to

ZONES = ZoneConfig()
REG = RegistrationConfig()


@pytest.fixture(scope="module")
def wrist_frame() -> Iterator[RGBDFrame]:
    robot, camera = make_sim("truss-assembly", 0)
    with robot, camera:
        move_to(robot, Fr3Kinematics(), SURVEY[2])
        frame, _ = next(frames_along(robot, camera, 1))
        yield frame  # type: ignore[misc]


def _setup(frame: RGBDFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list]:  # type: ignore[type-arg]
    assert frame.mask is not None and frame.T_base_ee is not None
    T_base_cam = compose_T_base_cam(frame.T_base_ee, frame.T_ee_cam)
    rays = RayCache().rays(frame.K, frame.height, frame.width)
    segs = find_segments(frame.mask, frame.depth_m, SegmentConfig()).objects
    assert len(segs) >= 2
    return T_base_cam, rays, frame.depth_m.reshape(-1), frame.T_base_ee[:3, 3], segs


def test_batched_registration_equals_one_segment_at_a_time(wrist_frame: RGBDFrame) -> None:
    T_base_cam, rays, depth, focus, segs = _setup(wrist_frame)
    mask = wrist_frame.mask
    assert mask is not None
    strides = [2 + k % 3 for k in range(len(segs))]
    pixels, owner = select_pixels(mask, segs, strides)
    batch = register_segments(pixels, owner, len(segs), depth, rays, T_base_cam, focus, ZONES, REG)
    for k, seg in enumerate(segs):
        mine = np.sort(pixels[owner == k])
        if strides.count(strides[k]) == 1:
            assert np.array_equal(mine, np.sort(sample_pixels(mask, seg, strides[k])))  # alone: sample_pixels' grid
        one = register(mine, depth, rays, T_base_cam, focus, ZONES, REG)
        assert np.array_equal(np.sort(batch[k].pixels), np.sort(one.pixels))
        assert np.array_equal(batch[k].elements.keys, one.elements.keys)
        assert np.allclose(batch[k].elements.centers, one.elements.centers)
        assert batch[k].n_isolated == one.n_isolated and batch[k].n_depth_outliers == one.n_depth_outliers
        el = batch[k].elements
        assert np.all(np.abs(el.centers[el.inverse] - batch[k].points) <= el.edge_m[el.inverse, None] / 2 + 1e-9)


def test_pixels_selected_before_projection_match_the_full_frame(wrist_frame: RGBDFrame) -> None:
    """Projecting only the mask's pixels through the cached rays gives the full frame's points,
    and subsampling them to the zone's element size gives nearly the same envelope."""
    T_base_cam, rays, depth, _, segs = _setup(wrist_frame)
    mask = wrist_frame.mask
    assert mask is not None
    full = backproject_frame(wrist_frame.depth_m, wrist_frame.K, T_base_cam)
    # Focus on the scene (as the edge does on its target), so the objects are in the mid zone.
    focus = np.median(full[mask.reshape(-1) > 0], axis=0)
    dense_px, dense_owner = select_pixels(mask, segs, [1] * len(segs))
    dense = register_segments(dense_px, dense_owner, len(segs), depth, rays, T_base_cam, focus, ZONES, REG)
    dense_all = register_segments(dense_px, dense_owner, len(segs), depth, rays, T_base_cam, focus, ZONES,
                                  RegistrationConfig(min_neighbours=0))
    sparse_px, sparse_owner = select_pixels(mask, segs, [3] * len(segs))
    # Without the isolated-element filter, which drops more of a sparse sample's steep sides.
    keep_all = RegistrationConfig(min_neighbours=0)
    sparse = register_segments(sparse_px, sparse_owner, len(segs), depth, rays, T_base_cam, focus, ZONES, keep_all)
    checked = 0
    for k, seg in enumerate(segs):
        assert np.allclose(dense[k].points, full[dense[k].pixels], atol=1e-9)
        assert set(dense[k].pixels.tolist()) <= set(np.flatnonzero(mask.reshape(-1) == seg.mask_id).tolist())
        assert len(sparse[k].points) < 0.2 * len(dense[k].points) + 10
        if len(sparse[k].elements.centers) < 20:
            continue
        c = dense_all[k].points.mean(axis=0)
        a, _ = fit(None, dense_all[k].elements.centers, c, Zone.MID, EnvelopeConfig(), ZONES.l2_m)
        b, _ = fit(None, sparse[k].elements.centers, c, Zone.MID, EnvelopeConfig(), ZONES.l2_m)
        # An enclosing envelope follows the extreme (noisiest) points, so every pixel and every
        # third differ by up to a couple of elements; the points' means (a uniform pixel sample) by under 1 mm.
        assert np.linalg.norm(a.mean - b.mean) <= 2 * ZONES.l2_m
        assert np.linalg.norm(dense_all[k].points.mean(axis=0) - sparse[k].points.mean(axis=0)) <= 0.001
        checked += 1
    assert checked >= 2


def test_ids_above_every_segment_are_no_segment() -> None:
    """A mask id larger than every listed segment's (the synthetic table is len(objects) + 1) inside
    the segments' box belongs to none of them: it once clipped onto the largest listed id."""
    mask = np.zeros((40, 40), dtype=np.int32)
    mask[5:35, 5:35] = 9  # unlisted, larger id: a table around the parts
    mask[10:20, 10:20] = 3
    mask[22:30, 22:30] = 4
    segs = find_segments(mask, np.full(mask.shape, 0.5), SegmentConfig(background_fraction=0.9)).objects
    segs = [s for s in segs if s.mask_id in (3, 4)]
    pixels, owner = select_pixels(mask, segs, [1] * len(segs))
    for k, s in enumerate(segs):
        assert np.all(mask.reshape(-1)[pixels[owner == k]] == s.mask_id)
    assert len(pixels) == 100 + 64


def test_a_near_segment_is_registered_at_l1_throughout(wrist_frame: RGBDFrame) -> None:
    T_base_cam, rays, depth, _, segs = _setup(wrist_frame)
    mask = wrist_frame.mask
    assert mask is not None
    pixels, owner = select_pixels(mask, segs, [2] * len(segs))
    big = int(np.argmax([s.n_pixels for s in segs]))
    first = register_segments(pixels, owner, len(segs), depth, rays, T_base_cam, np.zeros(3), ZONES, REG)[big]
    # r1 at the biggest segment's median distance from the focus, so that segment straddles r1.
    cfg = ZoneConfig(r1_m=float(np.median(np.linalg.norm(first.points, axis=1))), r2_m=1.5)
    keep_all = RegistrationConfig(min_neighbours=0)  # 1 mm elements at 0.5 m are sparser than the pixels
    mixed = register_segments(pixels, owner, len(segs), depth, rays, T_base_cam, np.zeros(3), cfg, keep_all)[big]
    assert {int(Zone.NEAR), int(Zone.MID)} <= set(mixed.elements.zone.tolist())
    near = np.zeros(len(segs), dtype=bool)
    near[big] = True
    both = register_segments(pixels, owner, len(segs), depth, rays, T_base_cam, np.zeros(3), cfg, keep_all, near)
    one = both[big]
    assert np.all(one.elements.zone == Zone.NEAR) and np.allclose(one.elements.edge_m, cfg.l1_m)
    assert len(one.elements.keys) > len(mixed.elements.keys)
    others = register_segments(pixels, owner, len(segs), depth, rays, T_base_cam, np.zeros(3), cfg, keep_all)
    for k in range(len(segs)):  # the other segments keep the per-point zones
        if k != big:
            assert np.array_equal(both[k].elements.keys, others[k].elements.keys)


def _with_centers(centers: np.ndarray) -> Registration:  # type: ignore[type-arg]
    m = len(centers)
    el = Elements(centers, np.zeros(m, np.int8), np.full(m, ZONES.l1_m), np.arange(m, dtype=np.int64),
                  np.ones(m, dtype=np.intp), np.arange(m, dtype=np.intp))
    return Registration(centers, np.arange(m, dtype=np.intp), el, 0, 0, 0)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, 40), max_size=6), st.integers(0, 10_000))
def test_element_spreads_are_the_median_and_covariance_of_each(sizes: list[int], seed: int) -> None:
    rng = np.random.default_rng(seed)
    # On a grid, as element centres are: many ties among the values.
    regs = [_with_centers((rng.integers(-20, 20, size=(n, 3)) + 0.5) * ZONES.l2_m) for n in sizes]
    med, spread = element_spreads(regs)
    assert med.shape == (len(regs), 3) and spread.shape == (len(regs), 3, 3)
    for k, reg in enumerate(regs):
        c = reg.elements.centers
        assert np.array_equal(med[k], np.median(c, axis=0) if len(c) else np.zeros(3))
        want = (np.cov(c.T) if len(c) >= 2 else np.zeros((3, 3))) + np.eye(3) * 1e-6
        assert np.allclose(spread[k], want, rtol=1e-12, atol=1e-18) and np.array_equal(spread[k], spread[k].T)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 4), st.booleans())
def test_isolated_keys_match_a_brute_force_count(seed: int, min_neighbours: int, full: bool) -> None:
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, 6, size=(60, 3))
    pts = (idx + 0.5) * ZONES.l2_m
    keys, _ = element_keys(pts, np.full(len(pts), Zone.MID, dtype=np.int8), ZONES)
    uniq, first, _, _ = unique_keys(keys)
    cfg = RegistrationConfig(min_neighbours=min_neighbours, neighbour_radius=2.0 if full else 1.0)
    cells = {tuple(c) for c in idx[first]}
    expect = []
    for c in idx[first]:
        n = sum(
            1 for d in np.ndindex(3, 3, 3)
            if d != (1, 1, 1) and (full or sum(abs(x - 1) for x in d) == 1) and tuple(c + np.array(d) - 1) in cells
        )
        expect.append(n < min_neighbours)
    assert np.array_equal(isolated_keys(uniq, cfg), np.array(expect))



def test_element_spreads_are_each_segments_median_and_covariance(wrist_frame: RGBDFrame) -> None:
    T_base_cam, rays, depth, focus, segs = _setup(wrist_frame)
    assert wrist_frame.mask is not None
    pixels, owner = select_pixels(wrist_frame.mask, segs, [3] * len(segs))
    regs = register_segments(pixels, owner, len(segs), depth, rays, T_base_cam, focus, ZONES, REG)
    med, spread = element_spreads(regs)
    for k, reg in enumerate(regs):
        c = reg.elements.centers
        assert np.allclose(med[k], np.median(c, axis=0), atol=1e-12)
        want = np.cov(c.T) + np.eye(3) * 1e-6 if len(c) >= 2 else np.eye(3) * 1e-6
        assert np.allclose(spread[k], want, atol=1e-12)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("n_seg", [5, 20])  # the per-segment loop and the padded table
@pytest.mark.parametrize("cfg", [REG, RegistrationConfig(mad_k=1.0, depth_band_m=0.0)])
def test_depth_inliers_are_each_segments_median_and_mad_band(seed: int, n_seg: int, cfg: RegistrationConfig) -> None:
    """Every max(n // 512, 1)-th ray of a segment gives its median and MAD (np.median's, exactly).
    Depths near a 1 mm grid put many rays close to a tight band's edges."""
    rng = np.random.default_rng(seed)
    counts = rng.integers(0, 3000, size=n_seg)
    counts[seed % n_seg] = 0  # a segment with no rays
    depth = np.concatenate([0.3 + 0.02 * k + 0.001 * rng.integers(0, 8 * (k % 5 + 1), n) + rng.normal(0, 1e-5, n)
                            for k, n in enumerate(counts)])
    depth[rng.random(len(depth)) < 0.05] += 0.2  # returns from behind the object
    depth = depth.astype(np.float32)
    owner = np.repeat(np.arange(n_seg), counts)
    got = depth_inliers_by_segment(depth, owner, n_seg, cfg)
    meds, bands = depth_bands(depth, np.searchsorted(owner, np.arange(n_seg + 1)), cfg)
    expect = np.zeros(len(depth), dtype=bool)
    for k in range(n_seg):
        d = depth[owner == k].astype(np.float64)
        if len(d) == 0:
            assert meds[k] == 0.0 and bands[k] == cfg.depth_band_m
            continue
        sample = d[:: max(len(d) // 512, 1)]
        med = np.median(sample)
        band = max(cfg.mad_k * 1.4826 * float(np.median(np.abs(sample - med))), cfg.depth_band_m)
        assert meds[k] == med and bands[k] == band
        expect[owner == k] = np.abs(d - med) <= band
    assert np.array_equal(got, expect)
    assert np.count_nonzero(~got) >= 0.05 * len(depth) * 0.8


def test_registered_elements_are_the_partition_of_the_points(wrist_frame: RGBDFrame) -> None:
    """The packed keys, centres, counts and inverse are partition's of the kept points, exactly."""
    T_base_cam, rays, depth, focus, segs = _setup(wrist_frame)
    assert wrist_frame.mask is not None
    pixels, owner = select_pixels(wrist_frame.mask, segs, [2] * len(segs))
    near = np.arange(len(segs)) == 0
    regs = register_segments(pixels, owner, len(segs), depth, rays, T_base_cam, focus, ZONES, REG, near)
    assert sum(r.n_isolated for r in regs) > 0  # the isolated-element branch ran
    for k, reg in enumerate(regs):
        el = reg.elements
        zone = zone_of(np.linalg.norm(reg.points - focus, axis=1), ZONES) if k else np.zeros(len(reg.points), np.int8)
        assert np.array_equal(el.zone[el.inverse], zone)
        keys, centers = element_keys(reg.points, zone, ZONES)
        uniq, first, inverse, counts = unique_keys(keys)
        assert np.array_equal(el.keys, uniq) and np.array_equal(el.counts, counts)
        assert np.array_equal(el.inverse, inverse) and np.array_equal(el.centers, centers[first])
        assert np.array_equal(el.edge_m, ZONES.l1_m * (el.zone == 0) + ZONES.l2_m * (el.zone == 1) + ZONES.l3_m * (el.zone == 2))



def test_registering_no_rays_gives_empty_registrations(wrist_frame: RGBDFrame) -> None:
    T_base_cam, rays, depth, focus, _ = _setup(wrist_frame)
    none = np.zeros(0, dtype=np.intp)
    assert register_segments(none, none, 0, depth, rays, T_base_cam, focus, ZONES, REG) == []
    (reg,) = register_segments(none, none, 1, depth, rays, T_base_cam, focus, ZONES, REG)
    assert reg.points.shape == (0, 3) and len(reg.elements.keys) == 0 and reg.n_invalid == 0
    invalid = np.flatnonzero(~(depth > 0))[:5]  # rays with no return
    if len(invalid):
        (reg,) = register_segments(invalid, np.zeros(len(invalid), dtype=np.intp), 1, depth, rays, T_base_cam, focus,
                                   ZONES, REG)
        assert reg.n_invalid == len(invalid) and len(reg.points) == 0
    lone = np.array([int(np.flatnonzero(depth > 0)[0])])
    (reg,) = register_segments(lone, np.zeros(1, dtype=np.intp), 1, depth, rays, T_base_cam, focus, ZONES, REG)
    assert reg.n_isolated == 1 and len(reg.points) == 0  # one element alone is isolated
    (reg,) = register_segments(lone, np.zeros(1, dtype=np.intp), 1, depth, rays, T_base_cam, focus, ZONES,
                               RegistrationConfig(min_neighbours=0))
    assert len(reg.points) == 1 and reg.elements.inverse.tolist() == [0] and reg.elements.counts.tolist() == [1]


def test_owners_or_pixels_out_of_range_are_refused(wrist_frame: RGBDFrame) -> None:
    T_base_cam, rays, depth, focus, _ = _setup(wrist_frame)
    px = np.array([0, 1, 2], dtype=np.intp)
    with pytest.raises(ValueError):
        register_segments(px, np.array([0, 0, 2]), 2, depth, rays, T_base_cam, focus, ZONES, REG)
    with pytest.raises(ValueError):
        register_segments(px, np.array([-1, 0, 0]), 2, depth, rays, T_base_cam, focus, ZONES, REG)
    with pytest.raises(ValueError):
        register_segments(np.array([0, 1, len(depth)]), np.zeros(3, dtype=np.intp), 1, depth, rays, T_base_cam, focus,
                          ZONES, REG)
