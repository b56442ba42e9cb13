"""The answer schema of a request: its bounds are the edge's limits, its ids the subtask's own; whatever it
admits the parser accepts, and what it refuses the parser refuses too."""

from __future__ import annotations

import json
from typing import Any

import jsonschema
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from progvlm.cloud.answer_schema import SceneCheck, answer_schema, llguidance_grammar, response_format
from progvlm.cloud.parsing import parse_response
from progvlm.cloud.vlm.base import VLMResponse
from progvlm.common.actions import CATALOG
from progvlm.common.errors import ParseError
from progvlm.common.limits import Limits

LIMITS = Limits(x_min_m=0.25, x_max_m=0.75, y_min_m=-0.4, y_max_m=0.5, z_min_m=0.01, z_max_m=0.6,
                max_insert_force_n=24.0, max_grasp_force_n=50.0)
CHECK = SceneCheck(frozenset({3, 7, 11, 12}), {"object_id": frozenset({3}), "target_id": frozenset({7}),
                                               "look_at.target_id": frozenset({3, 7})}, LIMITS)


def branches(schema: dict[str, Any]) -> dict[str, dict[str, Any]]:
    items = schema["properties"]["calls"]["items"]
    return {b["properties"]["name"]["enum"][0]: b["properties"]["args"] for b in items.get("anyOf", [items])}


def test_bounds_are_the_edge_limits_and_ids_the_subtask_ids() -> None:
    coarse = branches(answer_schema("coarse", CHECK))
    fine = branches(answer_schema("fine", CHECK))
    assert set(coarse) == {n for n, f in CATALOG.items() if "coarse" in f.modes}
    assert set(fine) == {n for n, f in CATALOG.items() if "fine" in f.modes}
    x, z = coarse["move_to"]["properties"]["x"], coarse["move_to"]["properties"]["z"]
    assert (x["minimum"], x["maximum"], z["minimum"], z["maximum"]) == (0.25, 0.75, 0.01, 0.6)
    assert fine["insert"]["properties"]["max_force"]["maximum"] == 24.0
    assert fine["grasp"]["properties"]["force"]["maximum"] == 50.0
    assert fine["move_linear"]["properties"]["dz"] == {"type": "number", "minimum": -0.3, "maximum": 0.3}
    assert fine["grasp"]["properties"]["object_id"]["enum"] == [3]
    assert fine["insert"]["properties"]["target_id"]["enum"] == [7]
    assert coarse["look_at"]["properties"]["target_id"]["enum"] == [3, 7]
    assert fine["insert"]["properties"]["search"]["enum"] == ["none", "spiral", "lateral", "slot", "twist"]
    assert fine["insert"]["required"] == ["target_id", "depth"]  # optional arguments stay optional


def test_a_function_with_no_id_to_name_is_left_out() -> None:
    pick = SceneCheck(frozenset({3, 7}), {"object_id": frozenset({3}), "target_id": frozenset()}, LIMITS)
    fine = branches(answer_schema("fine", pick))
    assert "insert" not in fine and "align" not in fine and "grasp" in fine


def test_strict_flavour_requires_every_property() -> None:
    schema = answer_schema("fine", CHECK, strict=True)
    assert schema["required"] == ["calls", "reason"]
    for args in branches(schema).values():
        assert args["required"] == list(args["properties"]) and args["additionalProperties"] is False
    fmt = response_format(schema)
    assert fmt["type"] == "json_schema" and fmt["json_schema"]["strict"] is True


def test_grammar_is_llguidance_json_in_compact_form() -> None:
    grammar = llguidance_grammar(answer_schema("coarse", CHECK), max_calls=2)
    head, _, body = grammar.partition("start: %json ")
    assert head == "%llguidance {}\n"
    inner = json.loads(body)
    assert inner["properties"]["calls"]["maxItems"] == 2
    assert inner["x-guidance"]["whitespace_flexible"] is False


def _answer(calls: list[dict[str, Any]]) -> VLMResponse:
    return VLMResponse(text=json.dumps({"calls": calls}))


@pytest.mark.parametrize("call", [
    {"name": "move_to", "args": {"x": 0.8, "y": 0.0, "z": 0.2}},  # outside the edge's box (catalogue allows 0.9)
    {"name": "grasp", "args": {"object_id": 7}},  # the target, not the part
    {"name": "grasp", "args": {"object_id": 3, "force": 60.0}},  # over the edge's grasp cap
    {"name": "insert", "args": {"target_id": 7, "depth": 0.01, "zap": 1}},  # unknown argument
])
def test_what_the_schema_refuses_the_parser_refuses(call: dict[str, Any]) -> None:
    mode = "coarse" if call["name"] == "move_to" else "fine"
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({"calls": [call]}, answer_schema(mode, CHECK))
    with pytest.raises(ParseError):
        parse_response(_answer([call]), mode, CHECK)


@st.composite
def admitted_answers(draw: st.DrawFn, mode: str) -> list[dict[str, Any]]:
    """Answers drawn from the schema's own branches, bounds and enums."""
    options = branches(answer_schema(mode, CHECK))
    calls = []
    for _ in range(draw(st.integers(1, 4))):
        name = draw(st.sampled_from(sorted(options)))
        args: dict[str, Any] = {}
        spec = options[name]
        for arg, s in spec["properties"].items():
            if arg not in spec["required"] and draw(st.booleans()):
                continue
            if "enum" in s:
                args[arg] = draw(st.sampled_from(s["enum"]))
            elif s["type"] == "number":
                args[arg] = draw(st.floats(s["minimum"], s["maximum"], allow_nan=False))
            else:
                args[arg] = draw(st.integers(int(s["minimum"]), int(s["maximum"])))
        calls.append({"name": name, "args": args})
    return calls


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(["coarse", "fine"]).flatmap(lambda m: st.tuples(st.just(m), admitted_answers(m))))
def test_whatever_the_schema_admits_parses(case: tuple[str, list[dict[str, Any]]]) -> None:
    mode, calls = case
    jsonschema.validate({"calls": calls}, answer_schema(mode, CHECK))
    plan = parse_response(_answer(calls), mode, CHECK)
    assert [c.name for c in plan.calls] == [c["name"] for c in calls]
