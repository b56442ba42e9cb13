"""The planner (Algorithm 1) with the offline VLM against an in-process edge stub built from recorded scenes."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest
from cloud_stub_edge import InProcessLink, StubWorld, load_fixture
from config_cases import check_ranges
from progvlm.cloud.memory import TaskMemory
from progvlm.cloud.planner import Planner, PlannerConfig, RunReport
from progvlm.cloud.store import MemoryStore
from progvlm.cloud.vlm.base import VLM
from progvlm.cloud.vlm.faults import FaultyVLM
from progvlm.cloud.vlm.offline import OfflineVLM
from progvlm.cloud.vlm.registry import make_vlm
from progvlm.cloud.vlm.replay import RecordingVLM, ReplayVLM
from progvlm.common.actions import validate_call
from progvlm.common.errors import ConfigError


def run(tmp: Path, fixture: str, vlm: VLM | None = None, **cfg: object) -> tuple[RunReport, StubWorld, InProcessLink, Planner]:
    world = StubWorld(load_fixture(fixture))
    link = InProcessLink(world)
    store = MemoryStore(tmp / fixture)
    planner = Planner(vlm or make_vlm("offline"), TaskMemory(store), link, PlannerConfig(**cfg))  # type: ignore[arg-type]
    report = planner.run()
    store.close()
    return report, world, link, planner


@pytest.mark.parametrize("fixture", ["docking_scene", "truss_scene"])
def test_offline_completes_both_families(tmp_path: Path, fixture: str) -> None:
    report, world, link, planner = run(tmp_path, fixture)
    assert report.status == "done", report
    assert all(s.status == "done" for s in report.subtasks)
    n_placements = len(report.subtasks) // 2
    events = Counter(kind for kind, _ in world.events)
    assert events["seated"] == n_placements and events["released_seated"] == n_placements
    assert events["grasped"] == n_placements  # no finished pick repeated
    for goal in link.goals:  # every goal that left the cloud fits the catalogue and the scene
        for call in goal.calls:
            validate_call(call, goal.mode)
    assert report.tpsr == 1.0 and 0.5 < report.msr <= 1.0
    assert {m for m, _ in report.tokens} == {"coarse", "fine"}
    assert link.snapshots[-1].done
    held = next(c.args["object_id"] for g in link.goals for c in g.calls if c.name == "grasp")
    target = next(c.args["target_id"] for g in link.goals for c in g.calls if c.name == "insert")
    assert planner.topology.features[target]["role"] == "target"  # F from the VLM's answers
    assert planner.topology.features[held]["graspable"] is True


def test_fine_loop_adapts_from_measured_feedback(tmp_path: Path) -> None:
    _, world, link, _ = run(tmp_path, "docking_scene")
    grasps = [g for g in link.goals if any(c.name == "grasp" for c in g.calls)]
    assert len(grasps) == 2  # the fixture's plug slips on the first grasp
    first, second = (next(c for c in g.calls if c.name == "grasp") for g in grasps)
    assert second.args["force"] > first.args["force"]
    assert second.args["width"] == pytest.approx(0.022)  # the measured width
    assert [c.name for c in grasps[1].calls][0] == "release"
    inserts = [next(c for c in g.calls if c.name == "insert") for g in link.goals if any(c.name == "insert" for c in g.calls)]
    assert len(inserts) >= 2
    assert inserts[1].args["yaw_offset_deg"] != inserts[0].args["yaw_offset_deg"]  # corrected from yaw_error_deg
    assert inserts[-1].args["yaw_offset_deg"] == pytest.approx(world.hidden["yaw_bias_deg"], abs=2.5)


def test_task_memory_carries_a_correction_to_the_next_bar(tmp_path: Path) -> None:
    with_mem, _, _, _ = run(tmp_path / "a", "truss_scene")
    without, world, _, _ = run(tmp_path / "b", "truss_scene", memory=False)
    assert with_mem.status == without.status == "done"
    assert Counter(k for k, _ in world.events)["seated"] == 2  # a seated bar is released, never pulled out
    g2 = {s.id: s for s in with_mem.subtasks}["g2.insert"]
    g2_nomem = {s.id: s for s in without.subtasks}["g2.insert"]
    assert g2.failures == 0 < g2_nomem.failures


def test_without_interaction_fine_motion_is_single_shot(tmp_path: Path) -> None:
    report, world, link, _ = run(tmp_path, "docking_scene", interaction=False)
    assert report.status == "failed"
    assert [s.status for s in report.subtasks] == ["failed", "pending"]
    assert sum(1 for g in link.goals if g.mode == "fine") == 1


def test_without_dual_layer_prompts_hold_only_pixels_and_depth(tmp_path: Path) -> None:
    _, _, _, planner = run(tmp_path, "truss_scene", dual_layer=False, max_iterations=2)
    coarse = next(p.payload for p in planner.prompts if p.mode == "coarse")
    objs = coarse["S_global"]["objects"]
    assert objs and all(set(o) == {"id", "category", "pixel_uv", "depth_m"} for o in objs)
    assert "relations" not in coarse["S_global"] and coarse["E_motion"] == {"edges": [], "features": {}}
    fine = next(p.payload for p in planner.prompts if p.mode == "fine")
    assert fine["S_local"]["held"]["components"] == [] and "entry_minus_ee_m" not in fine["S_local"]


def test_recovers_from_injected_faults(tmp_path: Path) -> None:
    vlm = FaultyVLM(OfflineVLM(), rate=0.3, seed=7)
    report, _, _, _ = run(tmp_path, "truss_scene", vlm=vlm, max_reasks=3)
    assert report.status == "done"
    assert vlm.injected and report.counters["plan_attempts"] > report.counters["plan_valid"]
    assert report.tpsr < 1.0


@pytest.mark.parametrize("style", ["tools", "text"])
def test_answer_forms_give_the_same_goals(tmp_path: Path, style: str) -> None:
    _, _, ref, _ = run(tmp_path / "json", "docking_scene")
    _, _, other, _ = run(tmp_path / style, "docking_scene", vlm=OfflineVLM(style=style))
    assert [[c.model_dump() for c in g.calls] for g in other.goals] == [[c.model_dump() for c in g.calls] for g in ref.goals]


def test_replay_reproduces_a_recorded_run(tmp_path: Path) -> None:
    rec = tmp_path / "rec.jsonl"
    _, _, first, _ = run(tmp_path / "a", "truss_scene", vlm=RecordingVLM(OfflineVLM(), rec))
    replay = ReplayVLM(rec)
    _, _, second, _ = run(tmp_path / "b", "truss_scene", vlm=replay)
    assert replay.misses == 0
    assert [g.calls for g in second.goals] == [g.calls for g in first.goals]


def test_resume_from_memory_does_not_repeat_finished_subtasks(tmp_path: Path) -> None:
    world = StubWorld(load_fixture("truss_scene"))
    link = InProcessLink(world)
    with MemoryStore(tmp_path) as store:
        report = Planner(OfflineVLM(), TaskMemory(store), link, PlannerConfig(max_iterations=3)).run()
    assert report.status == "max_iterations"
    done_before = [s.id for s in report.subtasks if s.status == "done"]
    assert done_before
    n_goals = len(link.goals)
    with MemoryStore(tmp_path) as store:  # a new process: same state dir, same world
        report = Planner(OfflineVLM(), TaskMemory(store), link, PlannerConfig()).run()
    assert report.status == "done"
    later = {g.subtask_id for g in link.goals[n_goals:]}
    assert not later & set(done_before)
    assert Counter(k for k, _ in world.events)["grasped"] == 2


def test_config_is_validated() -> None:
    with pytest.raises(ConfigError, match=r"^PlannerConfig.tau_m must be in \(0, 1\], got 0$"):
        PlannerConfig(tau_m=0)
    with pytest.raises(ConfigError, match=r"^PlannerConfig.max_iterations must be >= 1, got 0$"):
        PlannerConfig(max_iterations=0)
    assert check_ranges(PlannerConfig) >= 15


class StrictLink(InProcessLink):
    """Refuses goals not planned on the newest scene (as the edge does past max_scene_age_s), and the first goal as busy."""

    def __init__(self, world: StubWorld) -> None:
        super().__init__(world)
        self.refusals: list[str] = []

    def send_goal(self, goal, timeout_s):  # type: ignore[no-untyped-def]
        from progvlm.common.messages import GoalReply

        if not self.refusals:
            self.refusals.append("busy")
            return GoalReply(goal_id=goal.goal_id, accepted=False, reason_code="busy", reason="still running")
        if goal.scene_seq != self.world.seq:
            self.refusals.append("stale_scene")
            return GoalReply(goal_id=goal.goal_id, accepted=False, reason_code="stale_scene", reason="old")
        return super().send_goal(goal, timeout_s)


def test_plans_are_revalidated_on_the_newest_scene_and_transient_refusals_cost_nothing(tmp_path: Path) -> None:
    world = StubWorld(load_fixture("docking_scene"))
    link = StrictLink(world)
    with MemoryStore(tmp_path) as store:
        report = Planner(OfflineVLM(), TaskMemory(store), link, PlannerConfig()).run()
        pick = TaskMemory(store).get("g1.pick")
    assert report.status == "done"
    assert link.refusals == ["busy"]  # every later goal carried the newest scene's seq
    assert report.counters["goals_refused"] == 1
    assert pick.progress.coarse_failures == 0


class BlindLink(InProcessLink):
    """An edge that cannot see for a while: it refuses the first ``n`` goals as planned on a stale scene,
    as an edge whose camera drops most frames does, with its reason."""

    def __init__(self, world: StubWorld, n: int) -> None:
        super().__init__(world)
        self.n = n

    def send_goal(self, goal, timeout_s):  # type: ignore[no-untyped-def]
        from progvlm.common.messages import GoalReply

        if self.n > 0:
            self.n -= 1
            return GoalReply(goal_id=goal.goal_id, accepted=False, reason_code="stale_scene",
                             reason="the camera frame is 2.07 s old (limit 2.0 s)")
        return super().send_goal(goal, timeout_s)


def test_transient_refusals_back_off_doubling_to_a_bound_and_say_why(tmp_path: Path,
                                                                      caplog: pytest.LogCaptureFixture) -> None:
    world = StubWorld(load_fixture("docking_scene"))
    link = BlindLink(world, 5)
    config = PlannerConfig(refusal_backoff_s=0.01, refusal_backoff_max_s=0.04)
    with caplog.at_level("WARNING", logger="progvlm.cloud.goals"), MemoryStore(tmp_path) as store:
        report = Planner(OfflineVLM(), TaskMemory(store), link, config).run()
    assert report.status == "done"
    lines = [r.getMessage() for r in caplog.records if "refused by the edge" in r.getMessage()]
    assert len(lines) == 5
    assert all("stale_scene: the camera frame is 2.07 s old" in line for line in lines)
    delays = [float(line.rsplit(" in ", 1)[1].split()[0]) for line in lines]
    assert delays == [0.01, 0.02, 0.04, 0.04, 0.04]  # doubling, bounded


def test_a_target_out_of_view_is_looked_for_where_it_was_last_seen(tmp_path: Path) -> None:
    world = StubWorld(load_fixture("truss_scene"))
    link = InProcessLink(world)

    execute = world.execute

    def execute_and_lose_the_slot(goal):  # type: ignore[no-untyped-def]
        res = execute(goal)
        if world.events == [("grasped", 0)] and "grasped" in world.log[-1]["events"]:
            world.hide.add(2)  # the edge loses slot 2 from view right after the first bar is grasped
        return res

    world.execute = execute_and_lose_the_slot  # type: ignore[method-assign]
    with MemoryStore(tmp_path) as store:
        planner = Planner(OfflineVLM(), TaskMemory(store), link, PlannerConfig())
        report = planner.run()
    assert report.status == "done" and report.tpsr == 1.0
    looked = [g for g in link.goals if [c.name for c in g.calls] == ["move_to", "observe"]]
    assert len(looked) == 1 and looked[0].calls[0].name == "move_to"
    assert looked[0].calls[0].args["x"] == pytest.approx(0.60, abs=1e-3)  # the slot's last seen position


def test_objects_re_identified_by_the_edge_are_followed(tmp_path: Path) -> None:
    """The edge may report an object under a new id after a grasp; the TTP follows it."""
    world = StubWorld(load_fixture("truss_scene"))
    link = InProcessLink(world)
    execute = world.execute

    def execute_and_renumber(goal):  # type: ignore[no-untyped-def]
        res = execute(goal)
        if world.events == [("grasped", 0)] and "grasped" in world.log[-1]["events"]:
            slot = world.objects.pop(3)  # slot 3 (the second placement's target) comes back as 13
            world.objects[13] = slot.model_copy(update={"id": 13})
        return res

    world.execute = execute_and_renumber  # type: ignore[method-assign]
    with MemoryStore(tmp_path) as store:
        report = Planner(OfflineVLM(), TaskMemory(store), link, PlannerConfig()).run()
        g2 = TaskMemory(store).get("g2.insert")
    assert report.status == "done"
    assert g2.objects == (1, 13) and g2.progress.rebound == ((3, 13),)
    assert any(c.args.get("target_id") == 13 for g in link.goals for c in g.calls)


def test_a_target_that_stays_lost_fails_its_subtask(tmp_path: Path) -> None:
    world = StubWorld(load_fixture("docking_scene"))
    link = InProcessLink(world)
    execute = world.execute

    def execute_and_lose_it(goal):  # type: ignore[no-untyped-def]
        res = execute(goal)
        if "grasped" in world.log[-1]["events"]:
            world.objects.pop(1)  # the receptacle is never seen again
        return res

    world.execute = execute_and_lose_it  # type: ignore[method-assign]
    with MemoryStore(tmp_path) as store:
        report = Planner(OfflineVLM(), TaskMemory(store), link, PlannerConfig(max_unseen_steps=3)).run()
        insert = TaskMemory(store).get("g1.insert")
    assert report.status == "failed" and insert.status == "failed"
    assert "lost from view" in insert.progress.reason
    looks = [g for g in link.goals if g.subtask_id == "g1.insert"]
    assert len(looks) == 2 and all(g.calls[-1].name == "observe" for g in looks)
    xs = [g.calls[0].args["x"] for g in looks]
    assert xs[1] == pytest.approx(xs[0] - 0.08)  # the second look is from another side


def test_a_task_that_cannot_be_decomposed_yet_looks_over_the_workspace_first(tmp_path: Path) -> None:
    world = StubWorld(load_fixture("truss_scene"))
    world.hide.add(3)  # slot D is not seen from the ready pose
    link = InProcessLink(world)
    execute = world.execute

    def execute_and_reveal(goal):  # type: ignore[no-untyped-def]
        res = execute(goal)
        if goal.goal_id.startswith("look-"):
            world.hide.discard(3)  # seen from the first look-over pose
        return res

    world.execute = execute_and_reveal  # type: ignore[method-assign]
    with MemoryStore(tmp_path) as store:
        planner = Planner(OfflineVLM(), TaskMemory(store), link, PlannerConfig())
        report = planner.run()
    looks = [g for g in link.goals if g.goal_id.startswith("look-")]
    assert len(looks) == 1 and [c.name for c in looks[0].calls] == ["move_to", "observe"]
    assert report.status == "done" and report.tpsr == 1.0


def test_an_insert_seen_seated_is_active_in_memory_when_its_goal_is_sent(tmp_path: Path) -> None:
    # The scene shows the part seated before any result said so: the step records that progress, and must
    # not write the row it read before marking the subtask active (status "pending") over it.
    world = StubWorld(load_fixture("docking_scene"))
    statuses: list[str] = []

    class Watching(InProcessLink):
        def send_goal(self, goal, timeout_s):  # type: ignore[no-untyped-def]
            statuses.append(memory.get(goal.subtask_id).status)
            return super().send_goal(goal, timeout_s)

    link = Watching(world)
    with MemoryStore(tmp_path / "m") as store:
        memory = TaskMemory(store)
        planner = Planner(make_vlm("offline"), memory, link, PlannerConfig())
        planner.observe()
        assert planner.scene is not None
        planner.ensure_task(planner.scene.instruction)
        pick = memory.next_subtask()
        assert pick is not None and pick.kind == "pick"
        memory.set_status(pick.id, "done")
        insert = memory.next_subtask()
        assert insert is not None and insert.kind == "insert" and insert.status == "pending"
        held = int(insert.objects[0])
        world.objects[held] = world.objects[held].model_copy(update={"state": "seated"})
        world.gripper = 0.02  # still closed on it: seated, not yet released
        planner.observe(planner.scene.seq)
        planner.step(insert)
        row = memory.get(insert.id)
    assert row.progress.seated
    assert statuses and set(statuses) == {"active"}, statuses


@pytest.mark.parametrize("height_m", [0.02, 0.08, 0.15])
def test_a_pick_goes_fine_where_approach_leaves_the_tool_over_a_part_of_any_height(height_m: float) -> None:
    """``approach`` stops the tool a standoff over the part's top; the coarse/fine switch measures from
    there, so a tall part (whose centre is far below the tool) does not keep the pick coarse."""
    import numpy as np
    from progvlm.cloud.state import SubtaskRow
    from progvlm.common.messages import SceneGraph, SceneObject

    half = np.array([0.01, 0.01, height_m / 2])
    sigma = half / np.sqrt(3.0)  # a solid prism's envelope: half-extent = sqrt(3) sigma
    part = SceneObject(id=0, category="plug", mean=[0.5, 0.0, height_m / 2], cov=np.diag(sigma**2).tolist(),
                       zone="near")
    T = np.eye(4)
    T[:3, 3] = [0.5, 0.0, height_m + 0.05]  # where `approach(standoff=0.05)` leaves the tool
    planner = Planner.__new__(Planner)
    planner.config = PlannerConfig()
    sub = SubtaskRow("g1.pick", "pick", (0,))
    assert planner.choose_mode(sub, SceneGraph(focus=[0, 0, 0], T_base_ee=T.tolist(), objects=[part])) == "fine"
    T[2, 3] += 0.1  # and 10 cm higher it is still coarse
    assert planner.choose_mode(sub, SceneGraph(focus=[0, 0, 0], T_base_ee=T.tolist(), objects=[part])) == "coarse"


@pytest.mark.parametrize("tip_m", [0.03, 0.10])
def test_an_insert_goes_fine_where_approach_leaves_the_tool_with_a_long_part_in_hand(tip_m: float) -> None:
    """Carrying a part that reaches ``tip_m`` below the tool, ``approach(standoff=0.06)`` stops the
    tool that much higher over the entry: the switch allows for it (a 10 cm reach kept it coarse)."""
    import numpy as np
    from progvlm.cloud import sections
    from progvlm.cloud.state import SubtaskRow
    from progvlm.common.messages import SceneGraph, SceneObject

    hole = SceneObject(id=1, category="receptacle", mean=[0.5, 0.0, 0.01], cov=np.diag([1e-4, 1e-4, 3e-5]).tolist(),
                       zone="near")
    entry = sections.entry_point(hole)
    T = np.eye(4)
    T[:3, 3] = entry + [0.0, 0.0, 0.06 + tip_m]
    half_z = (tip_m + 0.01) / 2  # the part reaches tip_m below the tool and 1 cm above it
    peg = SceneObject(id=0, category="plug", mean=[*entry[:2], T[2, 3] - tip_m + half_z],
                      cov=np.diag([(0.005 / np.sqrt(3)) ** 2] * 2 + [(half_z / np.sqrt(3)) ** 2]).tolist(),
                      zone="near", state="grasped")
    planner = Planner.__new__(Planner)
    planner.config = PlannerConfig()
    sub = SubtaskRow("g1.insert", "insert", (0, 1))
    scene = SceneGraph(focus=[0, 0, 0], T_base_ee=T.tolist(), objects=[peg, hole])
    assert planner.choose_mode(sub, scene) == "fine"
    T[2, 3] -= 0.05  # aligned 1 cm over the entry: still fine
    peg.mean[2] -= 0.05
    assert planner.choose_mode(sub, SceneGraph(focus=[0, 0, 0], T_base_ee=T.tolist(), objects=[peg, hole])) == "fine"
