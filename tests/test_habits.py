"""The test suite's own habits: tests wait on conditions, not on the clock, and each is unit or integration."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import kinds

TESTS = Path(__file__).resolve().parent
MARK = "deliberate:"
"""The comment that lets a sleep stand: the delay is the behaviour under test (a slow server, a process's
lifetime, a window in which something must not happen), e.g. ``time.sleep(2.0)  # deliberate: a slow replier``."""


def _is_sleep(call: ast.Call) -> bool:
    f = call.func
    return (isinstance(f, ast.Attribute) and f.attr == "sleep" and isinstance(f.value, ast.Name)
            and f.value.id == "time") or (isinstance(f, ast.Name) and f.id == "sleep")


def bare_sleeps(source: str) -> list[int]:
    """Lines of ``time.sleep`` calls that are neither a poll's pause nor marked ``# deliberate:`` (on the
    call's line or the line above).

    A poll is a ``while`` loop on a condition (``while not done() and time.monotonic() < deadline``): its
    sleep only paces the re-check. A sleep anywhere else is a guess at how long something takes."""
    lines = source.splitlines()
    bad: list[int] = []

    def visit(node: ast.AST, in_poll: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda | ast.ClassDef):
                visit(child, False)  # a function defined inside a loop is not the loop's pause
                continue
            poll = in_poll or (isinstance(child, ast.While)
                               and not (isinstance(child.test, ast.Constant) and child.test.value))
            if isinstance(child, ast.Call) and _is_sleep(child) and not poll:
                if not any(MARK in line for line in lines[max(0, child.lineno - 2):child.lineno]):  # its line or above
                    bad.append(child.lineno)
            visit(child, poll)

    visit(ast.parse(source), False)
    return bad


def test_no_test_sleeps_on_a_guess() -> None:
    found = {str(p.relative_to(TESTS)): bare_sleeps(p.read_text()) for p in sorted(TESTS.rglob("*.py"))}
    found = {k: v for k, v in found.items() if v}
    assert found == {}, (f"time.sleep outside a poll loop, at {found}: wait on the condition with a deadline "
                         f"(Bus.wait_alive, TypedPublisher.wait_matched, an Event), or mark it '# {MARK} why'")


def test_the_sleep_rule_tells_a_poll_from_a_guess() -> None:
    src = (
        "import time\n"
        "time.sleep(0.3)  # let the other side join\n"                       # 2: a guess
        "while not done() and time.monotonic() < deadline:\n"
        "    time.sleep(0.05)\n"                                             # a poll's pause
        "while True:\n"
        "    time.sleep(1)\n"                                                # 6: no condition
        "time.sleep(2.0)  # deliberate: a slow server\n"
        "while waiting:\n"
        "    def later():\n"
        "        time.sleep(1)\n"                                            # 10: not the loop's own pause
        "# deliberate: the replier is slow\n"
        "handler = lambda q: (time.sleep(0.3), q)\n"
    )
    assert bare_sleeps(src) == [2, 6, 10]


def test_every_test_module_is_classified() -> None:
    modules = {p.relative_to(TESTS).as_posix() for p in TESTS.rglob("test_*.py")}
    assert sorted(modules - set(kinds.MODULES)) == [], "classify these modules in tests/kinds.py"
    assert sorted(set(kinds.MODULES) - modules) == [], "tests/kinds.py names modules that are gone"
    assert {k.split("::")[0] for k in kinds.TESTS} <= modules


def test_every_test_is_exactly_one_of_unit_or_integration() -> None:
    """Collected, slow ones included: none is both, none is neither."""
    out = subprocess.run(
        [sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider",
         "-m", "(unit and integration) or not (unit or integration)", str(TESTS)],
        capture_output=True, text=True, timeout=600, cwd=TESTS.parent,
    )
    assert out.returncode == 5, out.stdout[-3000:] + out.stderr[-2000:]  # 5: nothing selected
    assert "no tests collected" in out.stdout and "deselected" in out.stdout, out.stdout[-2000:]
