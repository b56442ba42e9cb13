"""``progvlm bench prompts`` on prompts recorded from an offline run of the planner (in-process edge stub):
the offline backend agrees with itself on every prompt; a backend that answers prose parses none, and one
that answers out of bounds parses but is never within the limits. Without ``--prompts`` the bench records
its own from one offline episode (sim, edge and cloud processes); held-out seeds it refuses."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parents[1] / "cloud"))  # the cloud tests' in-process edge stub
from cloud_stub_edge import InProcessLink, StubWorld, load_fixture  # noqa: E402
from progvlm.bench.prompts import check_of_schema, main, record, score_model
from progvlm.cloud.answer_schema import answer_schema
from progvlm.cloud.memory import TaskMemory
from progvlm.cloud.planner import Planner, PlannerConfig
from progvlm.cloud.prompts import payload_of
from progvlm.cloud.store import MemoryStore
from progvlm.cloud.vlm.faults import FaultyVLM
from progvlm.cloud.vlm.offline import OfflineVLM
from progvlm.cloud.vlm.prompt_log import PromptRecorder, read_prompts
from progvlm.common.errors import ConfigError
from progvlm.sim.tasks import family


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("rec")
    path = tmp / "prompts.jsonl"
    store = MemoryStore(tmp / "state")
    world = StubWorld(load_fixture("docking_scene"))
    report = Planner(PromptRecorder(OfflineVLM(), path), TaskMemory(store), InProcessLink(world), PlannerConfig()).run()
    store.close()
    assert report.status == "done"
    return path


def test_recorded_schema_gives_back_its_scene_check(recorded: Path) -> None:
    rows = list(read_prompts(recorded))
    assert len(rows) >= 4 and {payload_of(r["messages"])["mode"] for r in rows} == {"coarse", "fine"}  # type: ignore[index]
    for r in rows:
        mode = payload_of(r["messages"])["mode"]  # type: ignore[index]
        assert answer_schema(mode, check_of_schema(r["answer_schema"])) == r["answer_schema"]


def test_offline_agrees_with_itself_on_every_prompt(recorded: Path, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--vlm", "offline", "--prompts", str(recorded), "--out", str(tmp_path)]) == 0
    scores = json.loads((tmp_path / "scores.json").read_text())["offline"]
    assert scores and all(s["agrees"] == s["n"] == s["parses"] == s["within"] for s in scores.values())
    assert "parse% within% agree%" in capsys.readouterr().out


@pytest.mark.parametrize(("kind", "parses"), [("prose", False), ("out_of_range", True)])
def test_a_bad_backend_scores_low(recorded: Path, kind: str, parses: bool) -> None:
    rows = list(read_prompts(recorded))
    scores = score_model(FaultyVLM(OfflineVLM(), rate=1.0, kinds=(kind,)), rows)
    n = sum(s.n for s in scores.values())
    assert sum(s.within for s in scores.values()) == 0 and sum(s.agrees for s in scores.values()) == 0
    assert sum(s.parses for s in scores.values()) == (n if parses else 0)


def test_record_refuses_held_out_seeds_before_any_episode(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="held out"):
        record([3, 10_000], family.NAME, tmp_path)
    assert not list(tmp_path.iterdir())  # refused before the first episode


@pytest.mark.slow  # about 12 s: a whole offline episode
@pytest.mark.integration
def test_without_prompts_the_bench_records_an_offline_episode_and_agrees_with_it(tmp_path: Path) -> None:
    """The default path: ``--seeds 0`` of connector docking, recorded by a whole offline episode
    (``record``), then scored; the bench's own check (offline agrees with its recording) holds."""
    assert main(["--vlm", "offline", "--out", str(tmp_path)]) == 0
    rows = list(read_prompts(tmp_path / "prompts.jsonl"))
    modes = {payload_of(r["messages"])["mode"] for r in rows}  # type: ignore[index]
    assert modes == {"coarse", "fine"} and all(r["answer_schema"] for r in rows)
    assert all(r["response"]["model"] == "offline" for r in rows)
    episode = json.loads((tmp_path / "record-seed0" / "episode.json").read_text())
    assert episode["task"] == "connector-docking" and episode["seed"] == 0
    assert episode["cloud"]["counters"]["plan_attempts"] == len(rows)  # every planner call of the episode is on file
    scores = json.loads((tmp_path / "scores.json").read_text())["offline"]
    assert sum(s["n"] for s in scores.values()) == len(rows)
    assert all(s["agrees"] == s["n"] for s in scores.values())


def test_a_missing_prompts_file_is_reported_not_raised(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--vlm", "offline", "--prompts", str(tmp_path / "none.jsonl"), "--out", str(tmp_path)]) == 2
    assert "does not exist" in capsys.readouterr().err
