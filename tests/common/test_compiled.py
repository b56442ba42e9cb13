"""The compiled path (msgspec views) accepts, rejects and yields what the pydantic path does, and encodes the same bytes."""

from __future__ import annotations

import math
from typing import Any

import msgpack
import msgspec
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from progvlm.bench import transport as bench_transport
from progvlm.common import codec, compiled
from progvlm.common import messages as m
from progvlm.common.arrays import FLOAT32_MAX
from progvlm.common.errors import DecodeError, NonFiniteError
from test_codec import STRATEGIES, _envelope, _equal, _scene

BAD_VALUES: list[Any] = [
    math.nan, math.inf, -math.inf, -1, 0, 1, 2**63 - 1, 2**63, 2**64 - 1, -(2**63), 3.5, -0.5, 1.5, 0.0, 1e39, -1e39,
    FLOAT32_MAX, 1e300, True, False, None, "", "x", "near", "bore", "fine", "a" * 65, "a" * 129, "a" * 300, "A_b",
    "abc\n", [], [1.0] * 2, [1.0] * 3, [0.5] * 6, [[1.0] * 3] * 3, [[1.0] * 4] * 4, [1, 2, 3], ["1", 2, 3], {}, {"a": 1},
    b"xx", msgpack.ExtType(1, msgpack.packb(["<f8", [3], np.zeros(3).tobytes()])), msgpack.ExtType(7, b"x"),
]


def _paths(node: Any, here: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every position in a decoded msgpack tree (map values and array items)."""
    out = [here]
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, (*here, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += _paths(v, (*here, i))
    return out


def _mutate(env: dict[str, Any], path: tuple[Any, ...], op: str, value: Any) -> None:
    parent: Any = env
    for k in path[:-1]:
        parent = parent[k]
    last = path[-1]
    if op == "set":
        parent[last] = value
    elif op == "delete":
        del parent[last]
    elif op == "add" and isinstance(parent[last], dict):
        parent[last]["zz_extra"] = value
    elif op == "add" and isinstance(parent[last], list):
        parent[last].append(value)


def _builtins(view: Any) -> Any:
    """Every field of a view, defaults included (``msgspec.to_builtins`` leaves out those that are the default)."""
    if isinstance(view, msgspec.Struct):
        return {f: _builtins(getattr(view, f)) for f in view.__struct_fields__}
    if isinstance(view, tuple | list):
        return [_builtins(v) for v in view]
    if isinstance(view, dict):
        return {k: _builtins(v) for k, v in view.items()}
    return view


def _outcome(payload: bytes, cls: type[m.Message]) -> m.Message | type[DecodeError]:
    try:
        return codec.decode_as(payload, cls)
    except DecodeError as exc:
        return type(exc)


@pytest.mark.parametrize("cls", m.MESSAGE_TYPES, ids=lambda c: c.SCHEMA)
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_canonical_bytes_take_the_compiled_path_and_encode_back_the_same(cls: type[m.Message], data: st.DataObject) -> None:
    msg = data.draw(STRATEGIES[cls])
    raw = codec.encode(msg)
    view = compiled.decode(raw, cls)
    assert view is not None, "the compiled schema rejects bytes the codec itself wrote"
    assert _equal(_builtins(view), _builtins(compiled.view_of(codec.decode(raw))))
    assert codec.encode(view) == raw
    assert codec.encode(compiled.view_of(msg)) == raw  # a view of the original (float64) model: the same bytes
    assert codec.encode(view, seq=5, stamp_ns=6) == codec.encode(msg, seq=5, stamp_ns=6)
    copy = msgspec.structs.replace(view)  # not decoded: encoded from its values, not forwarded
    assert compiled.source_body(copy) is None and codec.encode(copy, seq=5, stamp_ns=6) == codec.encode(msg, seq=5, stamp_ns=6)


def test_a_forwarded_foreign_view_decodes_to_the_same_view() -> None:
    # A foreign sender's scene graph: float64 where progvlm writes float32, a default field sent explicitly.
    env = msgpack.unpackb(codec.encode(bench_transport.scene_2kb()))
    env["body"]["objects"][0]["confidence"] = 0.123456789012345
    env["body"]["objects"][1]["zone"] = "mid"
    raw = msgpack.packb(env, use_single_float=False)
    view = codec.decode_view(raw, m.SceneGraph)
    assert compiled.source_body(view) is not None
    forwarded = codec.encode(view, seq=9, stamp_ns=10)
    again = codec.decode_view(forwarded, m.SceneGraph)
    assert (again.seq, again.stamp_ns) == (9, 10)
    assert msgspec.structs.replace(again, seq=view.seq, stamp_ns=view.stamp_ns) == view
    assert again.objects[0].confidence == 0.123456789012345  # the value as received, not rounded to float32
    assert codec.encode(codec.decode(forwarded, m.SceneGraph), 1, 1) == codec.encode(codec.decode(raw, m.SceneGraph), 1, 1)


@pytest.mark.parametrize("cls", m.MESSAGE_TYPES, ids=lambda c: c.SCHEMA)
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_both_paths_accept_and_reject_the_same_payloads(cls: type[m.Message], data: st.DataObject) -> None:
    """One field of a valid envelope replaced, deleted or extended: the compiled schema accepts exactly what
    pydantic accepts, with equal values (types included), and decode_view raises decode's error class."""
    env = msgpack.unpackb(codec.encode(data.draw(STRATEGIES[cls])), raw=False)
    paths = _paths(env)[1:]
    path = data.draw(st.sampled_from(paths))
    op = data.draw(st.sampled_from(["set", "set", "set", "delete", "add"]))
    _mutate(env, path, op, data.draw(st.sampled_from(BAD_VALUES)))
    try:
        payload = msgpack.packb(env, use_bin_type=True, use_single_float=data.draw(st.booleans()))
    except OverflowError:  # a float beyond float32 in a float32 packing
        payload = msgpack.packb(env, use_bin_type=True)
    ref = _outcome(payload, cls)
    fast = compiled.decode(payload, cls)
    if isinstance(ref, m.Message):
        assert fast is not None, f"compiled rejects a payload pydantic accepts ({path} {op})"
        assert _equal(_builtins(fast), _builtins(compiled.view_of(ref)))
        assert _equal(_builtins(codec.decode_view(payload, cls)), _builtins(fast))
    else:
        assert fast is None, f"compiled accepts a payload pydantic rejects with {ref.__name__} ({path} {op})"
        with pytest.raises(ref):
            codec.decode_view(payload, cls)


def _same_error(payload: bytes, cls: type[m.Message] = m.SceneGraph, **kw: Any) -> type[DecodeError]:
    with pytest.raises(DecodeError) as ref:
        codec.decode(payload, cls, **kw)
    with pytest.raises(DecodeError) as got:
        codec.decode_view(payload, cls, **kw)
    assert type(got.value) is type(ref.value) and str(got.value) == str(ref.value)
    return type(got.value)


@pytest.mark.parametrize("cut", [1, 2, 10, 50, 200])
def test_truncated(cut: int) -> None:
    raw = codec.encode(_scene())
    _same_error(raw[: len(raw) - cut])


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_garbage_raises_the_same_decode_errors(blob: bytes) -> None:
    assert compiled.decode(blob, m.SceneGraph) is None
    _same_error(blob)


def test_typed_errors() -> None:
    raw = codec.encode(_scene())
    _same_error(raw, max_bytes=64)
    for payload in (_envelope(schema="launch_missiles"), _envelope(version=1), msgpack.packb([1, 2, 3]), raw + b"\x00",
                    _envelope(body=msgpack.ExtType(42, b"xx")), _envelope(body={"focus": [1, 2]}), _envelope(extra=1)):
        _same_error(payload)
    _same_error(raw, m.RobotStateMsg)
    body = msgpack.unpackb(raw)["body"]
    _same_error(_envelope(body=body | {"seq": 4}))  # the header repeated in the body


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite(bad: float) -> None:
    scene = _scene()
    scene.objects[0].mean[1] = bad
    assert _same_error(codec.encode(scene)) is NonFiniteError
    raw = msgpack.unpackb(codec.encode(m.ActionResult(goal_id="g", status="failed", measured={"force": 1.0})), raw=False)
    raw["body"]["measured"]["force"] = bad
    assert _same_error(msgpack.packb(raw), m.ActionResult) is NonFiniteError


def test_rare_valid_forms_fall_back_to_the_reference_path() -> None:
    """A covariance sent as its 3x3 matrix is valid (pydantic symmetrises it); the compiled schema only knows the
    six-value wire form, so decode_view hands the reference result back as a view."""
    env = msgpack.unpackb(codec.encode(_scene()), raw=False)
    env["body"]["objects"][0]["cov"] = (np.eye(3) * 2e-4).tolist()
    payload = msgpack.packb(env)
    assert compiled.decode(payload, m.SceneGraph) is None
    view = codec.decode_view(payload, m.SceneGraph)
    assert view.objects[0].cov == (2e-4, 0.0, 0.0, 2e-4, 0.0, 2e-4)
    assert np.array_equal(compiled.sym3(view.objects[0].cov), np.eye(3) * 2e-4)


def test_views_are_read_only_and_keep_field_names() -> None:
    view = codec.decode_view(codec.encode(bench_transport.scene_2kb()), m.SceneGraph)
    with pytest.raises(AttributeError):
        view.frame_seq = 3
    assert [f.name for f in msgspec.structs.fields(type(view))] == list(m.SceneGraph.model_fields)
    assert [f.name for f in msgspec.structs.fields(type(view.objects[0]))] == list(m.SceneObject.model_fields)
    assert np.array(view.T_base_ee).shape == (4, 4) and isinstance(view.objects, tuple)
    assert compiled.model_of(type(view)) is m.SceneGraph


def test_pattern_end_is_the_end_of_the_text() -> None:
    """pydantic's Rust regex reads "$" as the end; Python's re would let "insert\\n" through."""
    goal = msgpack.unpackb(codec.encode(bench_transport.goal()), raw=False)
    goal["body"]["calls"][0]["name"] = "insert\n"
    payload = msgpack.packb(goal)
    assert compiled.decode(payload, m.ActionGoal) is None
    _same_error(payload, m.ActionGoal)
