"""Coarse and fine prompts: sections, catalogue with bounds, strict schema, image part, offline token counts."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from cloud_stub_edge import InProcessLink, StubWorld, load_fixture
from progvlm.cloud import prompts
from progvlm.cloud.memory import TaskMemory
from progvlm.cloud.planner import Planner, PlannerConfig
from progvlm.cloud.store import MemoryStore
from progvlm.cloud.vlm.offline import OfflineVLM


@pytest.fixture
def planner(tmp_path: Path) -> Planner:
    link = InProcessLink(StubWorld(load_fixture("docking_scene")))
    p = Planner(OfflineVLM(), TaskMemory(MemoryStore(tmp_path)), link, PlannerConfig())
    p.observe()
    p.ensure_task(p.scene.instruction)  # type: ignore[union-attr]
    return p


def test_coarse_and_fine_sections(planner: Planner) -> None:
    sub = planner.memory.next_subtask()
    assert sub is not None
    coarse = prompts.build_prompt("coarse", planner.sections(sub, "coarse"))
    fine = prompts.build_prompt("fine", planner.sections(sub, "fine"))
    # the paper's sections, slowest-changing first (the prompt cache keeps the longest unchanged prefix)
    assert list(coarse.payload)[:6] == ["mode", "TTP_motion", "E_motion", "MSH_similar", "SS_motion", "S_global"]
    assert list(fine.payload)[:6] == ["mode", "TTP_motion", "MSH_similar", "SS_motion", "S_local", "D_t"]
    user = json.loads(coarse.messages[1]["content"])
    assert user["S_global"]["objects"][0]["p_base"] == [0.42, -0.18, 0.032]
    assert fine.payload["S_local"]["held"]["components"][1]["key_dir"] == [1.0, 0.0, 0.0]
    system = coarse.messages[0]["content"]
    assert system == fine.messages[0]["content"]  # one system prefix for both modes: the prompt cache keeps it
    assert "move_to(x:float[0.2,0.8] m" in system and "[coarse only]" in system.split("move_to(")[1].split("\n")[0]
    assert "insert(target_id:object_id, depth:float[0.001,0.15] m" in system
    assert {t["function"]["name"] for t in fine.tools} >= {"align", "insert", "grasp"}
    schema = prompts.output_schema("fine")
    assert schema["additionalProperties"] is False and schema["required"] == ["calls"]
    with pytest.raises(ValueError, match="missing"):
        prompts.build_prompt("fine", {"TTP_motion": {}})


def test_image_part_only_when_given(planner: Planner) -> None:
    sub = planner.memory.next_subtask()
    p = prompts.build_prompt("coarse", planner.sections(sub, "coarse"), image_jpeg=b"\xff\xd8\xff\xe0jpeg")  # type: ignore[arg-type]
    parts = p.messages[1]["content"]
    assert parts[0]["type"] == "text" and json.loads(parts[0]["text"])["mode"] == "coarse"
    assert parts[1]["image_url"]["url"].startswith("data:image/jpeg;base64,/9j/")
    assert p.tokens.image == prompts.IMAGE_TOKENS
    assert prompts.payload_of(p.messages)["mode"] == "coarse"  # type: ignore[index]


def test_token_counts_offline_without_download(planner: Planner, monkeypatch: pytest.MonkeyPatch) -> None:
    import tiktoken.load

    def no_download(url: str) -> bytes:
        raise AssertionError(f"tiktoken tried to download {url}")

    monkeypatch.setattr(tiktoken.load, "read_file", no_download)
    monkeypatch.setattr(prompts, "_method", None)
    monkeypatch.setattr(prompts, "_encoding", None)
    sub = planner.memory.next_subtask()
    coarse = prompts.build_prompt("coarse", planner.sections(sub, "coarse"))  # type: ignore[arg-type]
    fine = prompts.build_prompt("fine", planner.sections(sub, "fine"))  # type: ignore[arg-type]
    assert coarse.tokens.method == "tiktoken:o200k_base"
    assert 300 < coarse.tokens.user < coarse.tokens.total < 6000
    assert fine.tokens.total > 0 and prompts.count_tokens("hello world") == 2


def test_token_count_approximation_when_no_encoding(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("TIKTOKEN_CACHE_DIR", str(tmp_path))  # empty: no cached encoding
    monkeypatch.setattr(prompts, "_method", None)
    monkeypatch.setattr(prompts, "_encoding", None)
    assert prompts.counting_method() == "approx:utf8_bytes/4"
    assert prompts.count_tokens("x" * 40) == 10
    monkeypatch.setattr(prompts, "_method", None)


def test_image_crop_for_fine_mode_and_bad_bytes() -> None:
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.new("RGB", (1280, 960), (10, 20, 30)).save(buf, format="JPEG")
    fine = prompts.crop_jpeg(buf.getvalue(), "fine")
    coarse = prompts.crop_jpeg(buf.getvalue(), "coarse")
    assert fine is not None and coarse is not None
    assert Image.open(io.BytesIO(fine)).size == (512, 384)  # central half, thumbnailed
    assert Image.open(io.BytesIO(coarse)).size == (512, 384)
    assert prompts.crop_jpeg(b"not a jpeg", "fine") is None


def test_planning_sends_without_counting_tokens_and_the_count_comes_when_read(tmp_path: Path) -> None:
    # Run in a fresh interpreter: whether the counter's encoding is loaded must not depend on earlier tests.
    # Planning a step and sending its goal must not load it (~2 s of CPU, once the first plan of a restarted
    # cloud); reading the planner's tokens (statistics, the report) counts every prompt sent.
    import subprocess
    import sys

    code = f"""
import sys
sys.path.insert(0, {str(Path(__file__).parent)!r})
from pathlib import Path
from cloud_stub_edge import InProcessLink, StubWorld, load_fixture
from progvlm.cloud import prompts
from progvlm.cloud.memory import TaskMemory
from progvlm.cloud.planner import Planner, PlannerConfig
from progvlm.cloud.store import MemoryStore
from progvlm.cloud.vlm.offline import OfflineVLM
link = InProcessLink(StubWorld(load_fixture("docking_scene")))
p = Planner(OfflineVLM(), TaskMemory(MemoryStore(Path({str(tmp_path)!r}))), link, PlannerConfig())
p.observe()
p.ensure_task(p.scene.instruction)
p.step(p.memory.next_subtask())
assert link.goals, "no goal was sent"
assert prompts._method is None, "the token counter was loaded before the goal was sent"
tokens = p.tokens
assert prompts._method is not None and tokens and all(n > 0 for _, n in tokens), tokens
print("ok")
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]
