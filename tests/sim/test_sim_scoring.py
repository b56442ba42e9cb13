"""Scoring ground truth: poses, labels, SLPC, success checks; and that the edge never sees it."""

from __future__ import annotations

import ast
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


def _is_sim(name: str) -> bool:
    return name == "progvlm.sim" or name.startswith("progvlm.sim.")


def _sim_references(source: str, module: str) -> list[str]:
    """Every way ``module`` (dotted name) could reach the simulator: absolute and relative imports of it
    (``from progvlm import sim``, ``from ..sim import scoring``) and any string naming it
    (``importlib.import_module("progvlm.sim.scoring")``, ``__import__``, entry-point strings)."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [a.name for a in node.names if _is_sim(a.name)]
        elif isinstance(node, ast.ImportFrom):
            parts = module.split(".")[: len(module.split(".")) - node.level] if node.level else []
            base = ".".join([*parts, *([node.module] if node.module else [])])
            if _is_sim(base) or any(_is_sim(f"{base}.{a.name}") for a in node.names):
                found.append(ast.unparse(node))
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and re.search(
                r"progvlm[./:]sim\b|\bsim\.scoring\b", node.value):
            found.append(repr(node.value))
    return found


def test_reference_finder_sees_every_way_in() -> None:
    bad = ["import progvlm.sim.scoring", "from progvlm.sim import scoring", "from progvlm import sim",
           "from ..sim import scoring", "from ..sim.scoring import object_poses",
           "importlib.import_module('progvlm.sim.scoring')", "__import__('progvlm.sim')"]
    where = "progvlm.edge.node"
    assert [b for b in bad if not _sim_references(b, where)] == []
    assert _sim_references("from .spatial import sim\nimport progvlm.edge.sim_like\nx = 'simulated'", where) == []


def test_edge_and_cloud_never_import_the_simulator() -> None:
    offenders = {
        str(path.relative_to(REPO)): refs
        for folder in ("edge", "cloud")
        for path in (REPO / folder).rglob("*.py")
        if (refs := _sim_references(path.read_text(encoding="utf-8"),
                                    ".".join(["progvlm", *path.relative_to(REPO).with_suffix("").parts])))
    }
    assert offenders == {}
