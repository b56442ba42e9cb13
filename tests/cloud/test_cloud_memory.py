"""Task memory: TTP order, SS, MSH queries, atomic result recording, durability across reopen."""

from __future__ import annotations

import sqlite3
from dataclasses import replace
from pathlib import Path

import pytest
from cloud_stub_edge import load_fixture
from progvlm.cloud.decompose import RuleDecomposer
from progvlm.cloud.memory import Outcome, TaskMemory
from progvlm.cloud.state import Progress
from progvlm.cloud.store import FILENAME, MemoryStore
from progvlm.common import codec
from progvlm.common.errors import MemoryStoreError
from progvlm.common.messages import ActionCall, ActionGoal, SceneGraph, TaskMemorySnapshot

TRUSS = SceneGraph.model_validate(load_fixture("truss_scene")["scene"])
INSTR = "insert bar A into slot B and bar C into slot D"


def new_memory(tmp: Path) -> TaskMemory:
    mem = TaskMemory(MemoryStore(tmp))
    mem.start_task("t1", INSTR, RuleDecomposer().decompose(INSTR, TRUSS))
    return mem


def goal(mem: TaskMemory, sid: str, name: str = "grasp") -> ActionGoal:
    args = {"object_id": 0} if name == "grasp" else {"dz": 0.1}
    return ActionGoal(goal_id=mem.next_goal_id(), scene_seq=3, subtask_id=sid, mode="fine",
                      calls=[ActionCall(name=name, args=args)])


def test_wal_and_full_sync(tmp_path: Path) -> None:
    mem = new_memory(tmp_path)
    db = mem.store._db
    assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert db.execute("PRAGMA synchronous").fetchone()[0] == 2  # FULL


def _reads_through_a_task(mem: TaskMemory) -> list[object]:
    """Every kind of read, after every kind of write, and after a transaction rolled back."""
    seen: list[object] = []

    def look() -> None:
        inflight = mem.inflight()  # (the stamps are the clock's: each store was written at its own time)
        seen.append((mem.task_id, mem.counters(), mem.subtasks(), [replace(m, stamp_ns=0) for m in mem.history()],
                     None if inflight is None else replace(inflight, stamp_ns=0), mem.store.has_motion("t1-g1"),
                     mem.next_subtask()))

    look()
    mem.bump("iterations")
    look()
    inflight = mem.prepare_goal(goal(mem, "g1.pick"))
    look()
    mem.goal_accepted(inflight.goal_id)
    look()
    mem.resolve_goal(inflight, "succeeded", {"grasped": True}, Outcome("done", Progress(seated=True), True))
    look()
    with pytest.raises(RuntimeError), mem.store.transaction():
        mem.bump("iterations")
        mem.set_status("g1.insert", "failed")
        look()  # inside the transaction: its own writes
        raise RuntimeError("rolled back")
    look()
    return seen


def test_a_working_copy_reads_what_a_durable_store_reads_without_an_fsync(tmp_path: Path) -> None:
    durable = new_memory(tmp_path / "durable")
    copy = TaskMemory(MemoryStore(tmp_path / "copy", working_copy=True))
    copy.start_task("t1", INSTR, RuleDecomposer().decompose(INSTR, TRUSS))
    assert copy.store._db.execute("PRAGMA synchronous").fetchone()[0] == 0  # OFF: the edge's image is durable
    assert _reads_through_a_task(copy) == _reads_through_a_task(durable)
    assert copy.counters()["iterations"] == 1 and copy.get("g1.insert").status == "pending"  # the rollback held


def test_order_dependencies_and_status(tmp_path: Path) -> None:
    mem = new_memory(tmp_path)
    assert mem.next_subtask().id == "g1.pick"  # type: ignore[union-attr]
    mem.set_status("g1.pick", "done")
    assert mem.next_subtask().id == "g1.insert"  # type: ignore[union-attr]
    mem.set_status("g1.insert", "failed")
    assert mem.next_subtask() is None and mem.failed and not mem.done


def test_resolve_is_atomic_and_idempotent(tmp_path: Path) -> None:
    mem = new_memory(tmp_path)
    inflight = mem.prepare_goal(goal(mem, "g1.pick"))
    with pytest.raises(MemoryStoreError, match="in flight"):
        mem.prepare_goal(goal(mem, "g1.pick"))
    row = mem.resolve_goal(inflight, "succeeded", {"grasped": True}, Outcome("done", Progress(seated=True), True))
    assert row.status == "done" and row.attempts == 1 and row.failures == 0 and mem.inflight() is None
    assert row.progress == Progress(seated=True) == mem.get("g1.pick").progress
    again = mem.resolve_goal(inflight, "succeeded", {}, Outcome("done", None, True))  # replayed: no second motion
    assert again.attempts == 1 and len(mem.history()) == 1


def test_similar_cases_by_kind_and_category(tmp_path: Path) -> None:
    mem = new_memory(tmp_path)
    for sid, status in (("g1.pick", "failed"), ("g1.pick", "succeeded"), ("g1.insert", "succeeded")):
        mem.resolve_goal(mem.prepare_goal(goal(mem, sid)), status, {"k": 1}, Outcome("active", None, status == "succeeded"))
    picks = mem.similar("pick", "truss_bar")
    assert [m.status for m in picks] == ["failed", "succeeded"] and all(m.kind == "pick" for m in picks)
    assert mem.similar("insert", "truss_bar")[0].subtask_id == "g1.insert"
    assert mem.similar("pick", "plug") == [] and mem.similar("pick", "truss_bar", exclude_subtask="g1.pick") == []


def test_survives_reopen_and_refuses_another_task(tmp_path: Path) -> None:
    mem = new_memory(tmp_path)
    mem.set_status("g1.pick", "done")
    mem.prepare_goal(goal(mem, "g1.insert", "retreat"))
    mem.bump("iterations", 5)
    mem.store.close()
    again = TaskMemory(MemoryStore(tmp_path))
    assert again.task_id == "t1" and again.instruction == INSTR
    assert again.get("g1.pick").status == "done" and again.inflight().subtask_id == "g1.insert"  # type: ignore[union-attr]
    assert again.counters()["iterations"] == 5
    assert again.next_goal_id() == "t1-g2"  # goal ids never repeat across restarts
    with pytest.raises(MemoryStoreError, match="already holds task 't1'"):
        again.start_task("t2", "dock", RuleDecomposer().decompose(INSTR, TRUSS))


def test_snapshot_is_a_valid_wire_message(tmp_path: Path) -> None:
    mem = new_memory(tmp_path)
    mem.resolve_goal(mem.prepare_goal(goal(mem, "g1.pick")), "succeeded", {"grasped": True, "slip_mm": 0.1},
                     Outcome("done", None, True))
    snap = mem.snapshot()
    back = codec.decode_as(codec.encode(snap), TaskMemorySnapshot)
    assert [s.status for s in back.subtasks] == ["done", "pending", "pending", "pending"]
    assert back.history_tail[0].measured == {"grasped": True, "slip_mm": 0.1}


def test_corrupt_store_is_a_typed_error(tmp_path: Path) -> None:
    (tmp_path / FILENAME).write_bytes(b"not a database" * 100)
    with pytest.raises(MemoryStoreError):
        MemoryStore(tmp_path)


def test_committed_rows_visible_to_another_connection(tmp_path: Path) -> None:
    mem = new_memory(tmp_path)
    mem.set_status("g1.pick", "done")
    other = sqlite3.connect(tmp_path / FILENAME)
    assert other.execute("SELECT status FROM subtasks WHERE id='g1.pick'").fetchone()[0] == "done"
    other.close()


from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

OPS = st.lists(st.tuples(st.sampled_from(["resolve_ok", "resolve_fail", "prepare_only", "reopen"]),
                         st.sampled_from(["g1.pick", "g1.insert", "g2.pick", "g2.insert"])), max_size=15)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(ops=OPS)
def test_memory_invariants_under_random_operations_and_reopens(tmp_path_factory: pytest.TempPathFactory,
                                                              ops: list[tuple[str, str]]) -> None:
    path = tmp_path_factory.mktemp("m")
    mem = new_memory(path)
    expected: dict[str, list[bool]] = {}
    for op, sid in ops:
        if op == "reopen":
            mem.store.close()
            mem = TaskMemory(MemoryStore(path))
            continue
        pending = mem.inflight()
        if pending is not None:  # a goal left in flight is settled before the next one (as the planner does)
            mem.resolve_goal(pending, "unknown", {}, Outcome("active", None, False))
            expected.setdefault(pending.subtask_id, []).append(False)
        inflight = mem.prepare_goal(goal(mem, sid))
        if op == "prepare_only":
            continue
        ok = op == "resolve_ok"
        mem.resolve_goal(inflight, "succeeded" if ok else "failed", {"n": 1}, Outcome("active", None, ok))
        expected.setdefault(sid, []).append(ok)
    ids = [m.goal_id for m in mem.history()]
    assert len(ids) == len(set(ids))
    for row in mem.subtasks():
        outcomes = expected.get(row.id, [])
        assert row.attempts == len(outcomes) == len(mem.history(subtask_id=row.id))
        assert row.failures == outcomes.count(False)
    assert len(mem.store.inflight()) <= 1
    TaskMemorySnapshot.model_validate(mem.snapshot().model_dump())
    mem.store.close()


def _write_rows(path: Path, subtask_params: str, motion_status: str = "succeeded") -> None:
    """A state directory as this store lays it out on disk (schema 1), written with plain SQL."""
    calls = '[{"name": "grasp", "args": {"object_id": 0, "width": 0.02}}]'
    db = sqlite3.connect(path / FILENAME)
    with db:
        db.execute("INSERT INTO meta VALUES ('task_id', '\"t0\"'), ('instruction', '\"dock\"')")
        db.execute("INSERT INTO subtasks VALUES ('g1.pick', 0, 'g1', 'pick', '[0]', '[]', ?, 'active', 2, 1)",
                   (subtask_params,))
        db.execute("INSERT INTO subtasks VALUES ('g1.insert', 1, 'g1', 'insert', '[0, 2]', '[\"g1.pick\"]', "
                   "'{\"categories\": [\"truss_bar\", \"slot\"], \"goal\": \"insert\"}', 'pending', 0, 0)")
        db.execute("INSERT INTO motions (subtask_id, goal_id, mode, kind, category, calls, status, measured, error, "
                   "stamp_ns) VALUES ('g1.pick', 't0-g1', 'fine', 'pick', 'truss_bar', ?, ?, "
                   "'{\"slip_mm\": 0.4, \"grasped\": false}', 'collision: finger', 5)", (calls, motion_status))
        db.execute("INSERT INTO inflight VALUES ('t0-g2', 'g1.pick', 'fine', ?, 7, 'accepted', 9)", (calls,))
    db.close()


def test_a_store_written_with_free_params_loads_typed(tmp_path: Path) -> None:
    """``params`` as the planner wrote it while it was a free dict: sparse keys, lists for tuples."""
    MemoryStore(tmp_path).close()  # creates the schema
    _write_rows(tmp_path, '{"categories": ["truss_bar"], "goal": "pick up truss_bar 0", "unseen_steps": 0, '
                          '"plan_failures": 1, "fine_failures": 1, "rebound": [[3, 0]], "reason": ""}')
    mem = TaskMemory(MemoryStore(tmp_path))
    pick, insert = mem.subtasks()
    assert pick.objects == (0,) and pick.category == "truss_bar" and pick.goal == "pick up truss_bar 0"
    assert pick.progress == Progress(plan_failures=1, fine_failures=1, rebound=((3, 0),))
    assert insert.depends_on == ("g1.pick",) and insert.progress == Progress()
    (motion,) = mem.history()
    assert motion.calls == (ActionCall(name="grasp", args={"object_id": 0, "width": 0.02}),)
    assert motion.measured == {"slip_mm": 0.4, "grasped": False} and motion.mode == "fine"
    inflight = mem.inflight()
    assert inflight is not None and inflight.state == "accepted" and inflight.calls == motion.calls
    # what it loads, it writes back and reads again unchanged
    row = mem.set_status("g1.pick", "done")
    assert mem.get("g1.pick") == row and row.progress == pick.progress and row.status == "done"
    assert mem.snapshot().subtasks[0].status == "done"


@pytest.mark.parametrize(("params", "motion_status", "match"), [
    ('{"categories": ["truss_bar"], "seated": "maybe"}', "succeeded", r"(?s)subtasks row 'g1.pick'.*progress.seated"),
    ('{"categories": ["truss_bar"], "colour": "red"}', "succeeded", r"(?s)subtasks row 'g1.pick'.*colour"),
    ("not json", "succeeded", r"subtasks row 'g1.pick'"),
    ('{"categories": ["truss_bar"]}', "exploded", r"(?s)motions row 't0-g1'.*status"),
])
def test_a_row_this_build_cannot_read_is_a_typed_error(tmp_path: Path, params: str, motion_status: str,
                                                       match: str) -> None:
    MemoryStore(tmp_path).close()
    _write_rows(tmp_path, params, motion_status)
    mem = TaskMemory(MemoryStore(tmp_path))
    with pytest.raises(MemoryStoreError, match=match):
        mem.subtasks()
        mem.history()


def test_a_recorded_episode_store_loads_and_resumes(tmp_path: Path) -> None:
    db = sqlite3.connect(tmp_path / FILENAME)
    db.executescript((Path(__file__).parent / "fixtures" / "task_memory_truss_v1.sql").read_text())
    db.close()
    mem = TaskMemory(MemoryStore(tmp_path))
    assert mem.done and [s.id for s in mem.subtasks()] == ["g1.pick", "g1.insert", "g2.pick", "g2.insert"]
    inserts = [s for s in mem.subtasks() if s.kind == "insert"]
    assert all(s.progress == Progress(seated=True) and s.categories == ("truss_bar", "slot") for s in inserts)
    history = mem.history()
    assert len(history) == 12 and all(m.status == "succeeded" for m in history)
    assert history[-1].calls[0] == ActionCall(name="release", args={"width": 0.08})
    assert mem.similar("insert", "truss_bar")[-1].subtask_id == "g2.insert"
    assert TaskMemorySnapshot.model_validate(mem.snapshot().model_dump()).done
    assert mem.next_goal_id().endswith("-g13")
