"""The plan ledger: calls and plans per subtask as they happen, prompt tokens counted only when read."""

from __future__ import annotations

from progvlm.cloud.plan_ledger import PlanLedger
from progvlm.cloud.prompts import MESSAGE_OVERHEAD_TOKENS, Prompt, count_tokens


def _prompt(text: str) -> Prompt:
    return Prompt("fine", [{"role": "user", "content": text}], [], {}, ("system", text, ""))


def test_calls_and_plans_accumulate_per_subtask() -> None:
    ledger = PlanLedger()
    ledger.answered("s1", 1)
    ledger.answered("s1", 3)
    ledger.answered("s2", 2)
    rows = ledger.by_subtask
    assert rows["s1"] == {"calls": 4, "plans": 2, "prompt_tokens": 0}
    assert rows["s2"]["calls"] == 2 and rows["s2"]["plans"] == 1


def test_tokens_are_counted_when_read_and_each_prompt_once() -> None:
    ledger = PlanLedger()
    short, long = _prompt("insert the peg"), _prompt("insert the peg into the hole beside the blue block " * 20)
    ledger.prompt_built("coarse", short, "s1")
    ledger.prompt_built("fine", long, "s1")
    assert not {"tokens", "_tokens"} & set(vars(short))  # nothing counted while planning (Prompt.tokens caches)
    tokens = ledger.tokens
    assert "_tokens" in vars(short)  # the cache the assertion above reads is the one Prompt.tokens fills
    assert [m for m, _ in tokens] == ["coarse", "fine"] and tokens[1][1] > tokens[0][1] > 0
    words = count_tokens("system") + count_tokens("insert the peg")
    assert tokens[0][1] == short.tokens.total == words + 2 * MESSAGE_OVERHEAD_TOKENS
    ledger.prompt_built("fine", short, "s2")
    assert len(ledger.tokens) == 3  # the first two are not counted again
    assert ledger.by_subtask["s1"]["prompt_tokens"] == tokens[0][1] + tokens[1][1]
