"""Instruction -> TTP, offline rules and VLM-driven, against recorded scenes."""

from __future__ import annotations

import pytest
from cloud_stub_edge import load_fixture
from progvlm.cloud.decompose import Placement, RuleDecomposer, VLMDecomposer
from progvlm.cloud.vlm.offline import OfflineVLM
from progvlm.common.errors import DecompositionError
from progvlm.common.messages import SceneGraph

DOCK = SceneGraph.model_validate(load_fixture("docking_scene")["scene"])
TRUSS = SceneGraph.model_validate(load_fixture("truss_scene")["scene"])


@pytest.mark.parametrize("text", ["dock the plug into the receptacle", "Dock X into Y".replace("X", "connector")
                                  .replace("Y", "socket"), "please dock plug 0 into receptacle 1."])
def test_dock_family(text: str) -> None:
    assert RuleDecomposer().placements(text, DOCK) == [Placement(0, 1)]


@pytest.mark.parametrize("text", [
    "insert bar A into slot B and bar C into slot D",
    "insert A into slot B and C into slot D",
    "insert the red bar into the right slot, then the blue bar into the left slot",
    "insert truss_bar 0 into slot 2 and truss_bar 1 into slot 3",
])
def test_truss_family(text: str) -> None:
    assert RuleDecomposer().placements(text, TRUSS) == [Placement(0, 2), Placement(1, 3)]


def test_ttp_structure() -> None:
    rows = RuleDecomposer().decompose("insert bar A into slot B and bar C into slot D", TRUSS)
    assert [r.id for r in rows] == ["g1.pick", "g1.insert", "g2.pick", "g2.insert"]
    assert [r.depends_on for r in rows] == [(), ("g1.pick",), ("g1.insert",), ("g2.pick",)]
    assert rows[1].objects == (0, 2) and rows[1].categories == ("truss_bar", "slot") and rows[1].category == "truss_bar"
    assert rows[0].goal == "pick up truss_bar 0" and rows[1].goal == "insert truss_bar 0 into slot 2"
    assert {r.parent for r in rows} == {"g1", "g2"}


@pytest.mark.parametrize(("text", "match"), [
    ("", "empty"), ("wave at the camera", "cannot read"), ("insert the bar into the slot", "ambiguous"),
    ("dock plug 7 into receptacle 1", "no plug object with id 7"), ("dock the plug into the plug", "names no object|reuses"),
])
def test_rule_errors_name_the_problem(text: str, match: str) -> None:
    with pytest.raises(DecompositionError, match=match):
        RuleDecomposer().decompose(text, DOCK if "plug" in text or not text else TRUSS)


def test_vlm_decomposer_through_the_same_interface() -> None:
    rows = VLMDecomposer(OfflineVLM()).decompose("insert bar A into slot B and bar C into slot D", TRUSS)
    assert [r.objects for r in rows] == [(0,), (0, 2), (1,), (1, 3)]
    with pytest.raises(DecompositionError, match="VLM decomposition failed"):
        VLMDecomposer(OfflineVLM()).decompose("sing a song", TRUSS)


def _family_scene() -> SceneGraph:
    from progvlm.common.messages import SceneObject
    from progvlm.common.vocabulary import canonical_category

    labels = ["distractor", "brown cylindrical plug", "distractor", "round hole in the white block on the left",
              "small blue hex nut", "tall yellow post", "distractor", "green 4-pin connector", "blue header"]
    eye = [[1e-4, 0, 0], [0, 1e-4, 0], [0, 0, 1e-4]]
    objs = [SceneObject(id=k, category="plug" if lab == "distractor" else canonical_category(lab), label=lab,
                        mean=[0.4 + 0.03 * k, 0.0, 0.02], cov=eye, zone="mid", task_relevant=lab != "distractor")
            for k, lab in enumerate(labels)]
    eye4 = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    return SceneGraph(focus=[0, 0, 0], T_base_ee=eye4, objects=objs)


@pytest.mark.parametrize("vlm", [False, True])
def test_family_instruction_resolves_by_the_phrases_the_edge_labelled(vlm: bool) -> None:
    """Four objects are "plugs" to the category vocabulary; the phrase the edge matched names one."""
    text = ("First fit the brown cylindrical plug into the round hole in the white block on the left, "
            "then slide the small blue hex nut onto the tall yellow post, and finally the green 4-pin connector "
            "into the blue header.")
    scene = _family_scene()
    dec = VLMDecomposer(OfflineVLM()) if vlm else RuleDecomposer()
    assert dec.placements(text, scene) == [Placement(1, 3), Placement(4, 5), Placement(7, 8)]


def test_a_phrase_no_object_carries_yet_is_not_guessed_by_category() -> None:
    """The edge labels by the instruction's phrases; one of them on no object (not seen yet) is an
    error the planner answers by looking again, not a guess among the other "plugs"."""
    text = "Fit the red square plug into the round hole in the white block on the left."
    with pytest.raises(DecompositionError, match="red square plug"):
        RuleDecomposer().placements(text, _family_scene())
