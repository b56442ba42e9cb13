"""The pipeline on synthetic frames: labels, centres, ids over motion, bad frames, no-mask fallback."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from progvlm.common.codec import decode_as, encode
from progvlm.common.errors import EmptyMaskError, InvalidDepthError, OutOfOrderFrameError
from progvlm.common.messages import SceneGraph
from progvlm.edge.spatial.config import FrameConfig, SpatialConfig
from progvlm.edge.spatial.pipeline import SpatialPipeline
from spatial_scenes import T_EE_CAM, Box, Cylinder, ee_looking_down, frame_and_state

TRUSS = "Insert the long red truss bar into the left slot and the short blue truss bar into the right slot."
RED, BLUE = (204, 31, 26), (31, 71, 204)
OBJECTS: list[Box | Cylinder] = [
    Box((0.50, 0.05, 0.018), (0.06, 0.008, 0.018), 0.3, RED),
    Box((0.45, -0.08, 0.018), (0.04, 0.008, 0.018), -0.5, BLUE),
    Box((0.56, -0.11, 0.018), (0.04, 0.008, 0.018), 0.1, RED),
    Cylinder((0.40, 0.10), 0.008, 0.0, 0.045),
]
CENTRES = np.array([[0.50, 0.05, 0.018], [0.45, -0.08, 0.018], [0.56, -0.11, 0.018], [0.40, 0.10, 0.0225]])


def _run(pipe: SpatialPipeline, n: int, T_base_ee: np.ndarray, start: int = 1, **kw: object) -> SceneGraph:
    graph = None
    for k in range(start, start + n):
        f, s = frame_and_state(OBJECTS, T_base_ee, T_EE_CAM, 320, 240, seq=k, stamp_ns=k * 33_000_000, **kw)  # type: ignore[arg-type]
        graph = pipe.update(f, s)
    assert graph is not None
    return graph


def test_truss_labels_centres_and_wire_size() -> None:
    pipe = SpatialPipeline(SpatialConfig(), "attributes", TRUSS)
    graph = _run(pipe, 4, ee_looking_down(0.48, 0.0, 0.40), noise_m=0.0005)
    assert len(graph.objects) == 4
    by_cat = {o.label: o for o in graph.objects}
    assert {"long red truss bar", "short blue truss bar"} <= set(by_cat)
    assert np.linalg.norm(by_cat["long red truss bar"].mean - CENTRES[0]) < 0.005
    assert np.linalg.norm(by_cat["short blue truss bar"].mean - CENTRES[1]) < 0.005
    distractors = [o for o in graph.objects if not o.task_relevant]
    assert len(distractors) == 2 and all(o.state == "obstacle" for o in distractors)
    assert all(o.zone == "mid" for o in graph.objects)
    payload = encode(graph)
    assert decode_as(payload, SceneGraph).objects[0].id == graph.objects[0].id
    assert len(payload) < 2500
    assert set(pipe.timings) >= {"segments", "register", "envelopes", "graph"}


def test_ids_stable_while_the_camera_moves() -> None:
    pipe = SpatialPipeline(SpatialConfig(), "attributes", TRUSS)
    first = _run(pipe, 1, ee_looking_down(0.48, 0.0, 0.40))
    ids = {o.label: o.id for o in first.objects if o.task_relevant}
    for k in range(2, 30):
        x = 0.48 + 0.03 * np.sin(k / 5)
        graph = _run(pipe, 1, ee_looking_down(x, 0.02 * np.cos(k / 7), 0.40 + 0.02 * np.sin(k / 3)), start=k)
        assert {o.label: o.id for o in graph.objects if o.task_relevant} == ids
        assert len(graph.objects) == 4


def test_bad_frames_are_skipped_with_a_count_or_raise() -> None:
    pipe = SpatialPipeline(SpatialConfig(), "attributes", TRUSS)
    T = ee_looking_down(0.48, 0.0, 0.40)
    good = _run(pipe, 2, T)
    f, s = frame_and_state(OBJECTS, T, T_EE_CAM, 160, 120, seq=3, stamp_ns=3 * 33_000_000)
    nan = dataclasses.replace(f, depth_m=np.full_like(f.depth_m, np.nan))
    zero = dataclasses.replace(f, depth_m=np.zeros_like(f.depth_m))
    empty = dataclasses.replace(f, mask=np.zeros_like(f.mask))
    stale = dataclasses.replace(f, seq=1, stamp_ns=33_000_000)
    for bad in (nan, zero, empty, stale):
        assert pipe.update(bad, s) is good  # the last good graph, untouched
    assert pipe.counters["bad_frames"] == 4
    assert pipe.counters["bad_frame.InvalidDepthError"] == 2
    assert pipe.counters["bad_frame.EmptyMaskError"] == 1
    assert pipe.counters["bad_frame.OutOfOrderFrameError"] == 1
    assert pipe.update(f, s).frame_seq == 3
    strict = SpatialPipeline(SpatialConfig(frames=FrameConfig(on_bad_frame="raise")), "attributes", TRUSS)
    _run(strict, 1, T)
    for bad, err in ((nan, InvalidDepthError), (empty, EmptyMaskError), (stale, OutOfOrderFrameError)):
        with pytest.raises(err):
            strict.update(dataclasses.replace(bad, seq=10, stamp_ns=10 * 33_000_000) if bad is not stale else bad, s)


def test_depth_clustering_fallback_without_masks() -> None:
    pipe = SpatialPipeline(SpatialConfig(), "attributes", TRUSS)
    graph = _run(pipe, 3, ee_looking_down(0.48, 0.0, 0.40), with_mask=False)
    cats = {o.label for o in graph.objects}
    assert {"long red truss bar", "short blue truss bar"} <= cats
    red = next(o for o in graph.objects if o.label == "long red truss bar")
    assert np.linalg.norm(red.mean - CENTRES[0]) < 0.006


def test_grasped_object_moves_with_the_end_effector() -> None:
    pipe = SpatialPipeline(SpatialConfig(), "attributes", "Pick up the aviation connector plug.")
    objs: list[Box | Cylinder] = [Cylinder((0.45, 0.0), 0.008, 0.0, 0.045)]
    T = ee_looking_down(0.45, 0.0, 0.03)  # tool at the plug's upper part
    T_ee_cam = np.eye(4)
    T_ee_cam[2, 3] = -0.10  # camera 10 cm behind the tool
    f, s = frame_and_state(objs, T, T_ee_cam, 160, 120, seq=1, stamp_ns=33_000_000)
    g = pipe.update(f, s)
    plug = g.objects[0]
    f, s = frame_and_state(objs, T, T_ee_cam, 160, 120, seq=2, stamp_ns=66_000_000, grasped=True)
    held = next(o for o in pipe.update(f, s).objects if o.id == plug.id)
    assert held.state == "grasped"
    T2 = ee_looking_down(0.45, 0.10, 0.20)
    # The plug is now in the gripper, out of the (synthetic) camera's view: render an empty table.
    f, s = frame_and_state([Box((0.6, 0.3, 0.01), (0.01, 0.01, 0.01))], T2, T_ee_cam, 160, 120, seq=3,
                           stamp_ns=99_000_000, grasped=True)
    g3 = pipe.update(f, s)
    moved = next(o for o in g3.objects if o.id == plug.id)
    assert moved.state == "grasped"
    assert np.allclose(moved.mean - held.mean, [0.0, 0.10, 0.17], atol=1e-9)
    assert 0.9 < moved.confidence < 1.0  # out of view: decaying slowly


def test_a_grasp_perception_did_not_see_moves_the_part_from_the_grasp_pose() -> None:
    """Frames are not folded while a goal runs: the controller names what it grasped and where."""
    pipe = SpatialPipeline(SpatialConfig(), "attributes", "Pick up the aviation connector plug.")
    objs: list[Box | Cylinder] = [Cylinder((0.45, 0.0), 0.008, 0.0, 0.045)]
    T_ee_cam = np.eye(4)
    T_ee_cam[2, 3] = -0.10
    f, s = frame_and_state(objs, ee_looking_down(0.45, 0.0, 0.15), T_ee_cam, 160, 120, seq=1, stamp_ns=33_000_000)
    plug = pipe.update(f, s).objects[0]
    T_grasp = ee_looking_down(0.45, 0.0, 0.03)  # where the fingers closed, unseen by perception
    T_lift = ee_looking_down(0.45, 0.0, 0.09)
    pipe.set_held(plug.id, T_grasp)
    f, s = frame_and_state([Box((0.6, 0.3, 0.01), (0.01, 0.01, 0.01))], T_lift, T_ee_cam, 160, 120, seq=2,
                           stamp_ns=66_000_000, grasped=True)
    held = next(o for o in pipe.update(f, s).objects if o.id == plug.id)
    assert held.state == "grasped"
    assert np.allclose(held.mean - plug.mean, [0.0, 0.0, 0.06], atol=1e-9)  # lifted with the tool since the grasp
    # Without the controller's word, the nearest part to the tool (15 cm away here) is not taken as held.
    other = SpatialPipeline(SpatialConfig(), "attributes", "Pick up the aviation connector plug.")
    f, s = frame_and_state(objs, ee_looking_down(0.45, 0.0, 0.15), T_ee_cam, 160, 120, seq=1, stamp_ns=33_000_000)
    other.update(f, s)
    f, s = frame_and_state([Box((0.6, 0.3, 0.01), (0.01, 0.01, 0.01))], ee_looking_down(0.45, 0.0, 0.3), T_ee_cam,
                           160, 120, seq=2, stamp_ns=66_000_000, grasped=True)
    assert all(o.state != "grasped" for o in other.update(f, s).objects)


def test_out_of_view_parts_are_kept_and_missing_ones_in_view_are_dropped() -> None:
    pipe = SpatialPipeline(SpatialConfig(), "attributes", TRUSS)
    T = ee_looking_down(0.48, 0.0, 0.45)
    g = _run(pipe, 2, T)
    ids = {o.id for o in g.objects}
    assert len(ids) == len(OBJECTS)
    away = ee_looking_down(0.0, 0.45, 0.45)  # looking at an empty corner for a minute
    for k in range(3, 63):
        f, s = frame_and_state([Box((0.0, 0.45, 0.01), (0.01, 0.01, 0.01))], away, T_EE_CAM, 320, 240, seq=k,
                               stamp_ns=k * 1_000_000_000)
        g = pipe.update(f, s)
    stale = {o.id: o for o in g.objects if o.id in ids}
    assert set(stale) == ids and all(o.state in ("unknown", "obstacle") and o.confidence < 0.05 for o in stale.values())
    # Back over the table with the long red bar gone: it is dropped, the others are seen again.
    kept = [o for i, o in enumerate(OBJECTS) if i != 0]
    for k in range(63, 73):
        f, s = frame_and_state(kept, T, T_EE_CAM, 320, 240, seq=k, stamp_ns=63_000_000_000 + (k - 62) * 100_000_000)
        g = pipe.update(f, s)
    now = {o.id for o in g.objects}
    assert len(now & ids) == len(OBJECTS) - 1


def test_without_the_dual_layer_every_object_is_its_centroid_point() -> None:
    """The ablation: no zones, no fitted envelopes, no components; only the centroid pixel's point."""
    T = ee_looking_down(0.48, 0.0, 0.20)
    full = _run(SpatialPipeline(SpatialConfig(), "attributes", TRUSS), 3, T)
    flat = _run(SpatialPipeline(SpatialConfig(dual_layer=False), "attributes", TRUSS), 3, T)
    assert {o.zone for o in full.objects} != {"far"}
    assert {o.zone for o in flat.objects} == {"far"} and all(not o.components for o in flat.objects)
    sizes = [float(np.sqrt(np.linalg.eigvalsh(np.asarray(o.cov))).max()) for o in flat.objects]
    assert len(set(np.round(sizes, 9))) == 1  # one unit envelope for every part, whatever its size


def _occluded_reference(mask: np.ndarray, depth: np.ndarray, s: object, pad: int = 3) -> bool:
    """The occlusion ring test written plainly (ndimage dilation, np.percentile)."""
    from progvlm.edge.spatial.visibility import OCCLUDED_RING_FRACTION, OCCLUDER_NEARER_M
    from scipy import ndimage

    h, w = mask.shape
    r0, r1 = max(s.rows.start - pad, 0), min(s.rows.stop + pad, h)  # type: ignore[attr-defined]
    c0, c1 = max(s.cols.start - pad, 0), min(s.cols.stop + pad, w)  # type: ignore[attr-defined]
    sub, dsub = mask[r0:r1, c0:c1], depth[r0:r1, c0:c1]
    own = sub == s.mask_id  # type: ignore[attr-defined]
    ring = ndimage.binary_dilation(own, iterations=pad) & ~own
    valid = np.isfinite(dsub) & (dsub > 0)
    d_own = dsub[own & valid]
    if len(d_own) < 10 or not ring.any():
        return False
    near = float(np.percentile(d_own, 5.0)) - OCCLUDER_NEARER_M
    return float(np.mean(valid[ring] & (dsub[ring] < near))) >= OCCLUDED_RING_FRACTION


@pytest.mark.parametrize("seed", range(40))
def test_occlusion_ring_test_matches_the_plain_one(seed: int) -> None:
    from progvlm.edge.spatial.config import SegmentConfig
    from progvlm.edge.spatial.segments import find_segments
    from progvlm.edge.spatial.visibility import occluded

    rng = np.random.default_rng(seed)
    mask = np.zeros((60, 80), dtype=np.int32)
    depth = rng.normal(0.5, 0.002, mask.shape).astype(np.float32)
    r, c = rng.integers(5, 30), rng.integers(5, 45)
    mask[r : r + 20, c : c + 25] = 7
    depth[mask == 7] -= 0.02
    if seed % 2:  # a nearer bar across part of the outline
        a = rng.integers(r - 4, r + 18)
        mask[a : a + rng.integers(2, 8), c - 5 : c + 30] = 9
        depth[mask == 9] = 0.40
    depth[rng.random(mask.shape) < 0.02] = np.nan
    for s in find_segments(mask, depth, SegmentConfig(min_pixels=10, background_fraction=0.9)).objects:
        assert occluded(mask, depth, s) == _occluded_reference(mask, depth, s)
