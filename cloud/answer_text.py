"""Finding calls in answer text: fenced blocks, and function-call text read with :mod:`ast` literals only.

    move_to(x=0.4, y=0.1, z=0.2)        one call per line, or separated by ``;``
    - grasp(object_id=0, force=20.0)    bullets and numbering are dropped

Arguments are keywords whose values :func:`ast.literal_eval` accepts: no names,
attributes, nested calls, lambdas or starred arguments; nothing is ever evaluated.
Every call must be pure ASCII: Python folds identifiers by NFKC, so full-width
``ｍｏｖｅ＿ｔｏ`` would otherwise parse as ``move_to``. Faults raise
:class:`~progvlm.common.errors.ParseError` with a code; every step is linear in the
length of the text (no backtracking regex spans more than one line's prefix).
"""

from __future__ import annotations

import ast
import re
from collections.abc import Iterator
from typing import Any

from progvlm.common.errors import ParseError

FENCE = "```"
MAX_FENCES = 16
"""Fenced blocks looked at per answer (an answer has one or two)."""
MAX_MODULE_LINES = 128
"""Above this many lines (or ``;`` parts), or ``MAX_CALLS * MAX_CALL_CHARS`` characters, the text is not
parsed as one Python module: a real plan is at most a few calls of a few lines each, and parsing
costs ~25 us per statement."""
_FENCE_TAG = re.compile(r"(?:json|python|py)?[ \t]*", re.ASCII)
_BULLET = re.compile(r"[ \t]*(?:[-*\u2022]|[0-9]{1,3}[.)])[ \t]*", re.ASCII)
_LOOKS_LIKE_CALL = re.compile(r"[A-Za-z_][A-Za-z0-9_]*[ \t]*\(", re.ASCII)
MAX_CALL_CHARS = 600
"""Characters of one call (the longest catalogue call with every argument is about 250)."""


def fenced_blocks(text: str) -> list[str]:
    """The bodies of complete ```` ``` ```` blocks, language tag (json, python) removed.

    Written with ``str.find`` rather than a regex: ```` ```\\s*(.*?)``` ```` backtracks
    quadratically on an unclosed fence followed by whitespace (20k spaces took 40 s)."""
    out: list[str] = []
    start = text.find(FENCE)
    while start >= 0 and len(out) < MAX_FENCES:
        end = text.find(FENCE, start + len(FENCE))
        if end < 0:
            break
        body = text[start + len(FENCE):end]
        tag = _FENCE_TAG.match(body)  # anchored, one bounded pass
        out.append(body[tag.end() if tag else 0:])
        start = text.find(FENCE, end + len(FENCE))
    return out


def _paren_lines(text: str) -> Iterator[str]:
    """The lines (split at newlines and ``;``) that hold a parenthesis; the rest is prose.

    Found from each parenthesis outwards with ``str.find``/``rfind``: each line costs a scan of the
    rest of the text at most, and the caller takes at most ``max_calls + 1`` lines (each is a call,
    or it raises), so the whole is linear in the text."""
    pos, n = 0, len(text)
    while pos < n:
        hits = [i for i in (text.find("(", pos), text.find(")", pos)) if i >= 0]
        if not hits:
            return
        i = min(hits)
        start = max(text.rfind("\n", pos, i), text.rfind(";", pos, i)) + 1 if pos < i else pos
        ends = [j for j in (text.find("\n", i), text.find(";", i)) if j >= 0]
        end = min(ends) if ends else n
        yield text[max(start, pos):end]
        pos = end + 1


def _call_from_node(node: ast.expr, src: str) -> dict[str, Any]:
    if not isinstance(node, ast.Call) or not isinstance(node.func, ast.Name):
        raise ParseError(f"{src[:60]!r}: only plain calls like move_to(x=0.4) are allowed", "not_a_call")
    if node.args:
        raise ParseError(f"{node.func.id}: use keyword arguments only (name=value)", "not_a_call")
    args: dict[str, Any] = {}
    for kw in node.keywords:
        if kw.arg is None:
            raise ParseError(f"{node.func.id}: **kwargs is not allowed", "not_a_call")
        try:
            value = ast.literal_eval(kw.value)
        except (ValueError, TypeError, SyntaxError, RecursionError, MemoryError):
            raise ParseError(f"{node.func.id}({kw.arg}=...): value must be a literal number, string or bool",
                             "not_a_call") from None
        if kw.arg in args:
            raise ParseError(f"{node.func.id}: argument {kw.arg!r} given twice", "bad_argument")
        args[kw.arg] = value
    return {"name": node.func.id, "args": args}


def _parse_expr(src: str) -> ast.expr:
    try:
        return ast.parse(src, mode="eval").body
    except (SyntaxError, ValueError, RecursionError, MemoryError) as exc:
        raise ParseError(f"{src[:60]!r} is not a valid call: {type(exc).__name__}", "syntax") from None


def _too_many(n: int, max_calls: int) -> ParseError:
    return ParseError(f"more than {max_calls} calls ({n} at least); at most {max_calls} per answer", "too_many_calls")


def parse_call_text(text: str, max_calls: int = 8) -> list[dict[str, Any]]:
    """Function-call text -> ``[{"name", "args"}]`` using ``ast`` literals only, never evaluated.

    The whole text may be a Python-like sequence of calls (ASCII only); otherwise each line (or
    ``;`` part) that starts with ``name(`` must be exactly one ASCII call, lines without ``(`` are
    ignored as prose, and any other line is rejected (attribute access, lambdas, expressions)."""
    if (text.isascii() and len(text) <= max_calls * MAX_CALL_CHARS
            and text.count("\n") + text.count(";") < MAX_MODULE_LINES):
        try:
            module = ast.parse(text, mode="exec")
        except (SyntaxError, ValueError, RecursionError, MemoryError):
            module = None
        if module is not None and module.body:
            # The text is Python. An import, assignment, definition or attribute access beside the
            # calls is code, not prose to skip over; bullets ("- call()") and bare words fall through
            # to the line-by-line reading below.
            for st in module.body:
                code = st.value if isinstance(st, ast.Expr) else st
                if not isinstance(st, ast.Expr) or isinstance(code, ast.Attribute | ast.Subscript):
                    raise ParseError(f"line {st.lineno}: a {type(code).__name__} statement; only plain calls like "
                                     "move_to(x=0.4) are allowed", "not_a_call")
            if all(isinstance(st, ast.Expr) and isinstance(st.value, ast.Call) for st in module.body):
                if len(module.body) > max_calls:
                    raise _too_many(len(module.body), max_calls)
                return [_call_from_node(st.value, text) for st in module.body]  # type: ignore[attr-defined]
    out: list[dict[str, Any]] = []
    for raw_line in _paren_lines(text):
        if len(raw_line) > MAX_CALL_CHARS:
            raise ParseError(f"{raw_line[:40]!r}...: a call of {len(raw_line)} characters; at most {MAX_CALL_CHARS}",
                             "too_large")
        bullet = _BULLET.match(raw_line)
        line = raw_line[bullet.end():] if bullet else raw_line
        line = line.strip().rstrip(",.")
        if not line.isascii():
            raise ParseError(f"{line[:60]!r}: calls must be ASCII (names, keywords and values)", "non_ascii")
        if not _LOOKS_LIKE_CALL.match(line):
            raise ParseError(f"{line[:60]!r} is neither a plain call nor prose", "not_a_call")
        if len(out) >= max_calls:
            raise _too_many(len(out) + 1, max_calls)
        out.append(_call_from_node(_parse_expr(line), line))
    return out
