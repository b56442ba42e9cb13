"""Limits: the edge's bounds travel in the scene graph, through both decoders, and narrow the catalogue."""

from __future__ import annotations

import numpy as np
import pytest
from progvlm.common import codec
from progvlm.common.actions import CATALOG, functions, prompt_catalogue, tool_schemas, validate_call
from progvlm.common.errors import BoundsError, DecodeError
from progvlm.common.limits import DEFAULT_LIMITS, Limits
from progvlm.common.messages import SceneGraph


def _scene(limits: Limits | None) -> SceneGraph:
    return SceneGraph(focus=[0.4, 0.0, 0.1], T_base_ee=np.eye(4), limits=limits)


def test_limits_cross_the_wire_in_the_scene_graph() -> None:
    limits = Limits(x_min_m=0.21, z_max_m=0.55, max_insert_force_n=22.5, max_grasp_force_n=44.0, max_speed_mps=0.15)
    raw = codec.encode(_scene(limits))
    model = codec.decode_as(raw, SceneGraph)
    view = codec.decode_view(raw, SceneGraph)
    assert model.limits is not None and model.limits.intervals() == limits.intervals()  # float32 on the wire, rounded
    assert view.limits is not None and view.limits.max_insert_force_n == pytest.approx(22.5)
    assert codec.decode_as(codec.encode(_scene(None)), SceneGraph).limits is None  # absent: the edge's defaults


def _envelope(limits: object) -> bytes:
    import msgpack

    body = {"focus": [0.4, 0.0, 0.1], "T_base_ee": np.eye(4).tolist(), "limits": limits}
    return msgpack.packb({"schema": "scene_graph", "version": SceneGraph.VERSION, "seq": 1, "stamp_ns": 1,
                          "body": body})


def test_hostile_limits_are_refused_by_both_decoders() -> None:
    good = Limits().model_dump()
    assert codec.decode_as(_envelope(good), SceneGraph).limits == Limits()
    for bad in ({**good, "max_insert_force_n": -1.0}, {**good, "x_min_m": 1e9}, {**good, "max_speed_mps": 0.0},
                {**good, "max_grasp_force_n": float("nan")}, {**good, "extra": 1}, {**good, "z_max_m": "high"}, [1, 2]):
        for decode in (codec.decode_as, codec.decode_view):
            with pytest.raises(DecodeError):
                decode(_envelope(bad), SceneGraph)


def test_the_catalogue_is_narrowed_to_the_limits_and_no_wider() -> None:
    narrow = Limits(x_max_m=0.5, max_insert_force_n=12.0)
    bounded = {f.name: f for f in functions(narrow)}
    assert bounded["move_to"].arg("x").hi == 0.5 and bounded["move_to"].arg("x").lo == narrow.x_min_m
    assert bounded["insert"].arg("max_force").hi == 12.0 and bounded["insert"].arg("max_force").default == 12.0
    assert bounded["retreat"] == CATALOG["retreat"]  # unlimited functions untouched
    wide = Limits(x_min_m=-5.0, x_max_m=5.0, max_insert_force_n=500.0)
    assert {f.name: f for f in functions(wide)}["move_to"].arg("x").hi == CATALOG["move_to"].arg("x").hi
    assert "max_force:float[1,12] N" in prompt_catalogue(narrow)
    insert = next(t for t in tool_schemas("fine", narrow) if t["function"]["name"] == "insert")
    assert insert["function"]["parameters"]["properties"]["max_force"]["maximum"] == 12.0
    with pytest.raises(BoundsError):
        validate_call({"name": "insert", "args": {"target_id": 1, "depth": 0.01, "max_force": 13.0}}, "fine", narrow)
    assert validate_call({"name": "insert", "args": {"target_id": 1, "depth": 0.01}}, "fine", narrow).args[
        "max_force"] == 12.0


def test_default_limits_are_the_catalogue_shown_without_a_scene() -> None:
    assert "move_to(x:float[0.2,0.8] m" in prompt_catalogue(DEFAULT_LIMITS)
    assert "max_force:float[1,30] N" in prompt_catalogue(DEFAULT_LIMITS)
