"""The MCAP recording format and the replay script read from it, without a network session."""

from __future__ import annotations

import io
import json
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader
from progvlm.common import codec, keys, streams
from progvlm.common import messages as m
from progvlm.common.errors import RecordingError
from progvlm.common.recording import MsgpackDecoderFactory, RecordingWriter, read_entries, read_log, read_metadata
from progvlm.common.replay_script import build_script, compare_goals

K = keys.RobotKeys("fr3")
REPO = Path(__file__).resolve().parents[2]


def _scene(seq: int) -> bytes:
    return codec.encode(m.SceneGraph(focus=np.zeros(3), T_base_ee=np.eye(4), instruction="dock"), seq, 10 * seq)


def _goal(goal_id: str, scene_seq: int, z: float = 0.2) -> bytes:
    return codec.encode(m.ActionGoal(goal_id=goal_id, scene_seq=scene_seq,
                                     calls=[m.ActionCall(name="move_to", args={"x": 0.4, "y": 0.0, "z": z})]))


def _result(goal_id: str, seq: int) -> bytes:
    return codec.encode(m.ActionResult(goal_id=goal_id, status="succeeded"), seq, 10 * seq + 5)


def _reply(goal_id: str) -> bytes:
    return codec.encode(m.GoalReply(goal_id=goal_id, accepted=True))


def _episode(path: Path) -> None:
    """A two-goal episode as the recorder would see it, with the cloud's own samples mixed in."""
    with RecordingWriter(path, {"robot": "fr3", "vlm": "offline"}) as rec:
        rec.write_liveliness(streams.EDGE_ALIVE.key(K, "e1"), True)
        rec.write(K.scene, "put", _scene(1))
        rec.write(K.memory, "put", codec.encode(m.TaskMemorySnapshot(task_id="t-7", instruction="dock", subtasks=[])))
        rec.write(K.scene_request, "query", codec.encode(m.SceneRequest()))
        rec.write(K.action_goal, "query", _goal("t-7-g1", 1))
        rec.write(K.action_goal, "reply", _reply("t-7-g1"))
        rec.write(K.action_result, "put", _result("t-7-g1", 1))
        rec.write(K.scene, "put", _scene(2))
        rec.write(K.stats("edge"), "put", codec.encode(m.Stats(process="edge")))
        rec.write(K.action_goal, "query", _goal("t-7-g2", 2))
        rec.write(K.action_goal, "reply", _reply("t-7-g2"))
        rec.write(K.action_result, "put", _result("t-7-g2", 2))
        rec.write(K.scene, "put", b"\xc1 not a payload")


def test_entries_read_back_in_order_with_their_kind_schema_and_bytes(tmp_path: Path) -> None:
    path = tmp_path / "ep.mcap"
    _episode(path)
    entries = list(read_entries(path))
    assert [e.kind for e in entries[:5]] == ["liveliness", "put", "put", "query", "query"]
    assert entries[0].alive is True and entries[1].raw == _scene(1) and entries[1].schema == "scene_graph"
    assert [t for t in (e.log_time_ns for e in entries)] == sorted({e.log_time_ns for e in entries})
    bad = entries[-1]
    assert bad.error and bad.schema == "" and bad.raw == b"\xc1 not a payload"
    decoded = [msg for e, msg in read_log(path)]
    assert isinstance(decoded[4], m.ActionGoal) and decoded[0] is None and decoded[-1] is None
    assert read_metadata(path)["vlm"] == "offline"


def test_each_channel_is_msgpack_with_the_wire_schema_of_docs(tmp_path: Path) -> None:
    """The JSON schema of every channel is the envelope around the body schema docs/wire-schemas.json holds."""
    path = tmp_path / "ep.mcap"
    _episode(path)
    documented = json.loads((REPO / "docs" / "wire-schemas.json").read_text())["schemas"]
    with path.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    seen = set()
    for channel in summary.channels.values():
        if channel.metadata["kind"] == "liveliness":
            assert channel.message_encoding == "json"
            continue
        if channel.metadata.get("error"):
            assert channel.schema_id == 0
            continue
        schema = summary.schemas[channel.schema_id]
        name = channel.metadata["schema"]
        data = json.loads(schema.data)
        body = data["properties"]["body"]
        assert channel.message_encoding == "msgpack" and schema.encoding == "jsonschema"
        assert schema.name == f"progvlm.{name}.v{documented[name]['version']}"
        # the body's definitions sit at the root, where its "#/$defs/..." references point
        assert {**body, **({"$defs": data["$defs"]} if "$defs" in data else {})} == documented[name]["body"]
        jsonschema.Draft202012Validator.check_schema(data)
        seen.add(name)
    assert {"scene_graph", "action_goal", "goal_reply", "action_result", "task_memory"} <= seen


def test_the_mcap_library_reads_the_file_whole_and_decodes_it_with_the_progvlm_decoder(tmp_path: Path) -> None:
    """A reader that does not seek (it checks every record in order, CRCs included) reads every message, and
    ``iter_decoded_messages`` hands out the models."""
    path = tmp_path / "ep.mcap"
    _episode(path)
    with path.open("rb") as fh:
        stream = io.BytesIO(fh.read())
    stream.seekable = lambda: False  # type: ignore[method-assign]
    reader = make_reader(stream, validate_crcs=True, decoder_factories=[MsgpackDecoderFactory()])
    decoded = [(channel.topic, msg) for _s, channel, _m, msg in reader.iter_decoded_messages()]
    assert len(decoded) == 13 and decoded[-1][1] == b"\xc1 not a payload"  # kept as recorded
    assert decoded[0][1] == {"alive": True}
    assert isinstance(decoded[1][1], m.SceneGraph) and decoded[1][1].seq == 1
    assert [t for t, msg in decoded if isinstance(msg, m.ActionGoal)] == [K.action_goal, K.action_goal]


def test_the_script_cuts_the_edge_side_at_each_goal_and_pairs_its_reply(tmp_path: Path) -> None:
    path = tmp_path / "ep.mcap"
    _episode(path)
    script = build_script(path)
    assert script.robot == "fr3" and script.task_id == "t-7"
    assert [[p.stream.name for p in step] for step in script.steps] == [["scene"], ["result", "scene"], ["result"]]
    assert [g.goal.goal_id for g in script.goals] == ["t-7-g1", "t-7-g2"]
    assert all(g.reply is not None and g.reply.accepted for g in script.goals)
    assert script.steps[1][1].raw == _scene(2)  # bytes as recorded


def test_goals_compare_to_the_bit_and_name_the_fields_that_differ() -> None:
    same = compare_goals([_goal("a", 1), _goal("b", 2)], [_goal("a", 1), _goal("b", 2)])
    assert same.same and same.identical == 2
    moved = compare_goals([_goal("a", 1), _goal("b", 2)], [_goal("a", 1), _goal("b", 2, z=0.25)])
    assert not moved.same and moved.identical == 1
    assert moved.differences == [{"index": 1, "recorded_goal_id": "b", "new_goal_id": "b",
                                  "fields": {"calls[0]": ["move_to(x=0.4, y=0.0, z=0.2)",
                                                         "move_to(x=0.4, y=0.0, z=0.25)"]}}]
    short = compare_goals([_goal("a", 1), _goal("b", 2)], [_goal("a", 1)])
    assert short.differences[0]["fields"] is None and short.differences[0]["new_goal_id"] is None


def test_a_file_that_is_not_a_recording_is_refused_by_name(tmp_path: Path) -> None:
    path = tmp_path / "messages.jsonl"
    path.write_text('{"t_ns": 1}\n')
    with pytest.raises(RecordingError, match="messages.jsonl"):
        build_script(path)


def test_a_goal_recorded_after_its_own_reply_still_gets_it_and_cuts_the_script_there(tmp_path: Path) -> None:
    """The recorder's queryable can see a query after the edge's goal log of it (two routes through the hub):
    the goal is still paired with that reply, and what the edge published after the reply follows the goal."""
    path = tmp_path / "ep.mcap"
    with RecordingWriter(path, {"robot": "fr3"}) as rec:
        rec.write(K.scene, "put", _scene(1))
        rec.write(K.action_goal, "reply", _reply("g1"))
        rec.write(K.action_feedback, "put", codec.encode(m.ActionFeedback(
            goal_id="g1", call_index=0, call_name="move_to", wrench_ee=np.zeros(6), p_base_ee=np.zeros(3))))
        rec.write(K.action_goal, "query", _goal("g1", 1))
        rec.write(K.action_result, "put", _result("g1", 1))
    script = build_script(path)
    assert script.goals[0].reply is not None and script.goals[0].reply.goal_id == "g1"
    assert [[p.stream.name for p in step] for step in script.steps] == [["scene"], ["feedback", "result"]]


def test_a_goal_recorded_before_the_scene_it_was_planned_on_gets_that_scene_in_its_step(tmp_path: Path) -> None:
    """A goal is a query on another priority than the edge's puts: the recorder can see goal 2 before the result
    and the scene it was planned on. The script still plays them before goal 2, as the cloud had them."""
    path = tmp_path / "ep.mcap"
    with RecordingWriter(path, {"robot": "fr3"}) as rec:
        rec.write(K.scene, "put", _scene(1))
        rec.write(K.action_goal, "query", _goal("g1", 1))
        rec.write(K.action_goal, "reply", _reply("g1"))
        rec.write(K.action_goal, "query", _goal("g2", 2))
        rec.write(K.action_result, "put", _result("g1", 1))
        rec.write(K.scene, "put", _scene(2))
        rec.write(K.action_goal, "reply", _reply("g2"))
        rec.write(K.action_result, "put", _result("g2", 2))
        rec.write(K.scene, "put", _scene(3))
    script = build_script(path)
    assert [[p.stream.name for p in step] for step in script.steps] == [["scene"], ["result", "scene"],
                                                                         ["result", "scene"]]
    assert script.steps[1][1].raw == _scene(2) and script.steps[2][1].raw == _scene(3)
