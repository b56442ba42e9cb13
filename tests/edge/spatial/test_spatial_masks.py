"""Instance masks the edge makes itself (``rgbd``), the oracle, and their registry.

The IoU bound on rendered frames is set from development seeds (``progvlm bench masks`` over the
paper's tasks, seeds 0-19: IoU median 0.93 at home and near views, see docs/architecture.md); the
test's scenes are seed 0 of each paper task, and asks the median over their objects to clear
:data:`MEDIAN_IOU_MIN`, and every target and fixture seen close to clear :data:`NEAR_TARGET_IOU_MIN`.
"""

from __future__ import annotations

import numpy as np
import pytest
from progvlm.common.errors import UnknownBackendError
from progvlm.edge.interfaces import RGBDFrame
from progvlm.edge.spatial.colour import srgb_to_lab
from progvlm.edge.spatial.config import MaskConfig, SpatialConfig
from progvlm.edge.spatial.masks import SEGMENTERS, OracleSegmenter, Segmenter
from progvlm.edge.spatial.pipeline import SpatialPipeline
from progvlm.edge.spatial.rgbd_masks import RGBDSegmenter
from progvlm.edge.spatial.synthetic import T_EE_CAM, Box, Cylinder, ee_looking_down, frame_and_state

MEDIAN_IOU_MIN = 0.85
"""Median object IoU over a scene's home and near frames. Development seeds 0-19 give 0.9-0.95 per
scene (the bench); 0.85 leaves room for a renderer or noise-model change, and is far above the
depth-clustering fallback's 0.61-0.82 it replaced."""
NEAR_TARGET_IOU_MIN = 0.8
"""A target or fixture 5 cm under the tool: the fine phase works on these pixels."""

_SCENE: list[Box | Cylinder] = [
    Box((0.45, -0.08, 0.015), (0.03, 0.02, 0.015), 0.3, (40, 160, 60)),
    Box((0.52, 0.07, 0.01), (0.06, 0.01, 0.01), -0.4, (204, 31, 26)),
    Cylinder((0.40, 0.06), 0.012, 0.0, 0.04, (230, 230, 235)),
    Box((0.56, -0.05, 0.02), (0.02, 0.02, 0.02), 0.0, (31, 71, 204)),
]


def _synthetic(k: int, drift_m: float = 0.0) -> RGBDFrame:
    T = ee_looking_down(0.48 + drift_m, -drift_m / 2, 0.42)
    frame, _ = frame_and_state(_SCENE, T, T_EE_CAM, 320, 240, seq=k + 1, stamp_ns=(k + 1) * 33_333_333,
                               noise_m=0.0005)
    return frame


def _object_ious(pred: np.ndarray, truth: np.ndarray, n_objects: int) -> dict[int, tuple[int, float]]:
    """Per true object id 1..n: the predicted id covering most of it, and that segment's IoU."""
    out = {}
    for k in range(1, n_objects + 1):
        own = truth == k
        ids, counts = np.unique(pred[own], return_counts=True)
        best = int(ids[np.argmax(counts)])
        inter = int(counts.max())
        out[k] = (best, inter / (own.sum() + (pred == best).sum() - inter) if best > 0 else 0.0)
    return out


def test_registry_names_the_segmenters_and_refuses_unknown_ones() -> None:
    assert {"oracle", "rgbd"} <= set(SEGMENTERS.names())
    assert SEGMENTERS.resolve("rgbd") is RGBDSegmenter
    assert SEGMENTERS.resolve("oracle") is OracleSegmenter
    with pytest.raises(UnknownBackendError, match="oracle, rgbd"):
        SEGMENTERS.resolve("sam9")


def test_oracle_passes_the_camera_mask_and_segments_a_frame_without_one() -> None:
    frame = _synthetic(0)
    assert frame.mask is not None
    np.testing.assert_array_equal(OracleSegmenter().segment(frame), frame.mask)
    bare = RGBDFrame(frame.rgb, frame.depth_m, frame.K, frame.T_ee_cam, 1, 1, T_base_ee=frame.T_base_ee)
    np.testing.assert_array_equal(OracleSegmenter().segment(bare), RGBDSegmenter().segment(bare))


def test_an_rgbd_view_with_nothing_in_it_is_a_fresh_scene_not_a_bad_frame() -> None:
    """The hand over bare table (or holding the only part in view) must still publish fresh scenes:
    a stale scene makes the edge refuse every goal planned on it."""
    pipe = SpatialPipeline(SpatialConfig(mask="rgbd"))
    for k in range(2):
        frame, state = frame_and_state([], ee_looking_down(0.48, 0.0, 0.42), T_EE_CAM, 160, 120, seq=k + 1,
                                       stamp_ns=(k + 1) * 33_333_333, noise_m=0.0005)
        assert pipe.update(frame, state).frame_seq == k + 1
    assert pipe.counters["bad_frames"] == 0


def test_cielab_of_known_colours() -> None:
    lab = srgb_to_lab(np.array([[255, 255, 255], [255, 0, 0], [0, 0, 0]], dtype=np.uint8))
    np.testing.assert_allclose(lab[0], [100.0, 0.0, 0.0], atol=0.05)
    np.testing.assert_allclose(lab[1], [53.24, 80.09, 67.20], atol=0.05)  # the CIE reference for sRGB red
    np.testing.assert_allclose(lab[2], [0.0, 0.0, 0.0], atol=1e-9)


def test_one_segment_per_object_on_a_synthetic_scene() -> None:
    frame = _synthetic(0)
    assert frame.mask is not None
    mask = RGBDSegmenter().segment(frame)
    ious = _object_ious(mask, frame.mask, len(_SCENE))
    assert len({best for best, _ in ious.values()}) == len(_SCENE), ious
    # Pixels within half the support band (3 mm at 0.42 m) of the table are support by construction:
    # a 12 mm cylinder's foot loses them, so not every object reaches 0.9.
    assert min(iou for _, iou in ious.values()) > 0.75, ious
    assert np.median([iou for _, iou in ious.values()]) > 0.85, ious
    table = frame.mask == len(_SCENE) + 1
    assert (mask[table] == 0).mean() > 0.99  # the support is no instance
    assert len(np.unique(mask[mask > 0])) == len(_SCENE)


def test_ids_stay_with_their_objects_as_the_camera_moves() -> None:
    seg = RGBDSegmenter()
    first: dict[int, int] = {}
    for k in range(8):
        frame = _synthetic(k, drift_m=0.004 * k)
        assert frame.mask is not None
        ids = {obj: best for obj, (best, _) in _object_ious(seg.segment(frame), frame.mask, len(_SCENE)).items()}
        first = first or ids
        assert ids == first


def test_the_rgbd_pipeline_never_reads_the_camera_mask() -> None:
    """A pipeline on its own masks folds a frame with a wrong camera mask exactly as one without it."""
    frame, state = frame_and_state(_SCENE, ee_looking_down(0.48, 0.0, 0.42), T_EE_CAM, 320, 240, noise_m=0.0005)
    assert frame.mask is not None
    scrambled = RGBDFrame(frame.rgb, frame.depth_m, frame.K, frame.T_ee_cam, frame.stamp_ns, frame.seq,
                          mask=np.roll(frame.mask, 40, axis=1), T_base_ee=frame.T_base_ee)
    bare = RGBDFrame(frame.rgb, frame.depth_m, frame.K, frame.T_ee_cam, frame.stamp_ns, frame.seq,
                     T_base_ee=frame.T_base_ee)
    graphs = [SpatialPipeline(SpatialConfig(mask="rgbd"), instruction="Put the red bar on the green block.").update(f, state)
              for f in (scrambled, bare)]
    assert len(graphs[0].objects) == len(_SCENE)
    assert [o.mean.tolist() for o in graphs[0].objects] == [o.mean.tolist() for o in graphs[1].objects]


def test_a_segmenter_plugs_in_by_subclassing() -> None:
    class Everything(Segmenter):
        def segment(self, frame: RGBDFrame, T_base_ee: np.ndarray | None = None) -> np.ndarray:
            return np.ones(frame.depth_m.shape, dtype=np.int32)

    pipe = SpatialPipeline(SpatialConfig(), segmenter=Everything(MaskConfig()))
    assert isinstance(pipe.segmenter, Everything)


@pytest.mark.parametrize("task", ["connector-docking", "truss-assembly"])
def test_rgbd_masks_match_the_renderer_on_sim_frames(task: str) -> None:
    from progvlm.edge.control.kinematics import Fr3Kinematics
    from progvlm.sim import scoring
    from progvlm.sim.devices import make_sim
    from progvlm.sim.perception_scoring import mask_ious
    from progvlm.sim.survey import frames_along, move_to, tool_down

    robot, camera = make_sim(task, 0)
    seg = RGBDSegmenter()
    all_ious: list[float] = []
    with robot, camera:
        kin = Fr3Kinematics()
        for frame, _ in frames_along(robot, camera, 2):
            assert frame.mask is not None
            all_ious += mask_ious(seg.segment(frame), frame.mask).values()
        objects = {o.name: o for o in robot.world.scene.objects}
        lut_ids = scoring.instance_labels(robot.world)
        for name, pose in scoring.object_poses(robot.world).items():
            if objects[name].role == "distractor":
                continue
            c = pose.center_base
            top = c[2] + objects[name].size_m[2] / 2
            move_to(robot, kin, tool_down(c[0], c[1], top + 0.15))
            move_to(robot, kin, tool_down(c[0], c[1], top + 0.05))
            for frame, _ in frames_along(robot, camera, 2):
                assert frame.mask is not None
                ious = mask_ious(seg.segment(frame), frame.mask)
                all_ious += ious.values()
                own = [i for i, label in lut_ids.items() if label == objects[name].label and i in ious]
                assert own and ious[own[0]] >= NEAR_TARGET_IOU_MIN, (name, ious)
    assert np.median(all_ious) >= MEDIAN_IOU_MIN, sorted(all_ious)
