"""What planning cost, per prompt and per subtask: model calls (re-asks included), prompts built and prompt
tokens, for the run report and the cloud's statistics.

Tokens are counted when read (the statistics thread, the run report), never while planning: the first count
waits for the token counter's encoding to load (about 2.4 s), which a restarted cloud's first plan must not.
Planning only appends to a log under a short lock; a reader drains it.
"""

from __future__ import annotations

import threading

from progvlm.cloud.prompts import Prompt
from progvlm.common.messages import GoalMode


class PlanLedger:
    def __init__(self) -> None:
        self._pending: list[tuple[GoalMode, Prompt, str]] = []
        self._counted: list[tuple[GoalMode, int]] = []
        self._by_subtask: dict[str, dict[str, int]] = {}
        self._log_lock = threading.Lock()
        self._count_lock = threading.Lock()

    def prompt_built(self, mode: GoalMode, prompt: Prompt, sub_id: str) -> None:
        with self._log_lock:
            self._pending.append((mode, prompt, sub_id))

    def answered(self, sub_id: str, attempts: int) -> None:
        """One plan of ``sub_id`` took ``attempts`` model calls."""
        with self._log_lock:
            row = self._row(sub_id)
            row["calls"] += attempts
            row["plans"] += 1

    @property
    def tokens(self) -> list[tuple[GoalMode, int]]:
        """Each prompt's mode and tokens, in order, counting what was logged since the last read."""
        with self._count_lock:  # one reader at a time; planning takes only the log's lock, never this one
            with self._log_lock:
                pending, self._pending = self._pending, []
            for mode, prompt, sub_id in pending:
                n = prompt.tokens.total
                self._counted.append((mode, n))
                with self._log_lock:
                    self._row(sub_id)["prompt_tokens"] += n
            return list(self._counted)

    @property
    def by_subtask(self) -> dict[str, dict[str, int]]:
        """Per subtask id: ``calls``, ``plans`` and ``prompt_tokens`` (tokens counted as :attr:`tokens` does)."""
        self.tokens  # noqa: B018 - counts what is pending
        with self._log_lock:
            return {k: dict(v) for k, v in self._by_subtask.items()}

    def _row(self, sub_id: str) -> dict[str, int]:
        return self._by_subtask.setdefault(sub_id, {"calls": 0, "plans": 0, "prompt_tokens": 0})
