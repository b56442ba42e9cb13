"""Scoring ground truth: poses, labels, SLPC, success checks; and that the edge never sees it."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from progvlm.sim import scoring
from progvlm.sim.camera import SimCamera, instance_id_lut
from progvlm.sim.world import CameraConfig, World, WorldConfig

REPO = Path(__file__).resolve().parents[2]


def test_untouched_scenes_are_not_successes() -> None:
    for task in ("connector-docking", "truss-assembly"):
        report = scoring.check_success(World(task, 0))
        assert not report.success and not any(s.seated for s in report.seated)
        assert report.released and report.at_rest


def test_slpc_ground_truth_names_targets_and_fixtures_only() -> None:
    world = World("truss-assembly", 1)
    truth = scoring.slpc_ground_truth(world)
    labels = {p.label for p in truth}
    assert labels == {"long red truss bar", "short blue truss bar", "left slot", "right slot"}
    poses = scoring.object_poses(world)
    red = next(p for p in truth if p.label == "long red truss bar")
    np.testing.assert_allclose(red.p_base, poses["bar_long_red"].center_base)
    assert red.p_base[2] > 0.0


def test_score_slpc_counts_label_and_location_matches() -> None:
    world = World("truss-assembly", 1)
    truth = scoring.slpc_ground_truth(world)
    perfect = [(f"the {p.label}", p.p_base + 0.005) for p in truth]
    assert scoring.score_slpc(perfect, truth) == 1.0
    swapped = [(truth[1].label, truth[0].p_base), (truth[0].label, truth[1].p_base)]
    assert scoring.score_slpc(swapped, truth) == 0.0
    half = [(p.label, p.p_base) for p in truth[:2]] + [(p.label, p.p_base + 0.1) for p in truth[2:]]
    assert scoring.score_slpc(half, truth) == 0.5
    assert scoring.score_slpc([], truth) == 0.0


def test_slpc_matches_canonical_categories_and_needs_distinguishing_words_only_when_shared() -> None:
    dock = scoring.slpc_ground_truth(World("connector-docking", 2))
    plug, rec = (next(p for p in dock if p.category == c) for c in ("plug", "receptacle"))
    # Any phrase (or the wire's canonical category) naming the right category counts, at the right place.
    assert scoring.count_slpc([("receptacle", rec.p_base), ("connector", plug.p_base)], dock) == 2
    assert scoring.count_slpc([("socket", rec.p_base + 0.009 / np.sqrt(3))], dock) == 1
    assert scoring.count_slpc([("plug", rec.p_base), ("receptacle", plug.p_base)], dock) == 0
    assert scoring.count_slpc([("receptacle", rec.p_base + [0.0, 0.0, 0.011])], dock) == 0
    assert scoring.count_slpc([("receptacle", rec.p_base), ("receptacle", rec.p_base)], dock) == 1  # each once
    truss = scoring.slpc_ground_truth(World("truss-assembly", 1))
    left = next(p for p in truss if p.label == "left slot")
    assert scoring.count_slpc([("slot", left.p_base)], truss) == 0  # which slot? the category is shared
    assert scoring.count_slpc([("left slot", left.p_base)], truss) == 1


def test_instance_labels_cover_the_mask_ids_in_view() -> None:
    world = World("truss-assembly", 0, config=WorldConfig(camera=CameraConfig(width=160, height=120)))
    with SimCamera(world=world) as cam:
        frame = cam.capture()
    labels = scoring.instance_labels(world)
    assert frame.mask is not None
    seen = {int(i) for i in np.unique(frame.mask)} - {0}
    assert seen and seen <= set(labels)
    assert set(labels) == set(instance_id_lut(world)[instance_id_lut(world) > 0].tolist())


def test_edge_and_cloud_never_import_the_simulator() -> None:
    pattern = re.compile(r"^\s*(from|import)\s+progvlm\.sim\b|progvlm\.sim\.scoring", re.MULTILINE)
    offenders = [
        str(path.relative_to(REPO))
        for folder in ("edge", "cloud")
        for path in (REPO / folder).rglob("*.py")
        if pattern.search(path.read_text(encoding="utf-8"))
    ]
    assert offenders == []
