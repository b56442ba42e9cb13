"""VLM answer -> validated action calls.

Accepted forms, tried in this order:

1. tool calls (``ToolCall(name, arguments_json)``);
2. one JSON object ``{"calls": [{"name": ..., "args": {...}}], "relations": [...], ...}``
   (or a bare list of calls), optionally inside a fenced code block;
3. function-call text, one call per line or separated by ``;``:
   ``move_to(x=0.4, y=0.1, z=0.2)``. Each call is parsed with :mod:`ast` and its
   arguments read with :func:`ast.literal_eval` only: keywords with literal
   values, no names, attributes, nested calls, lambdas or starred arguments.
   Nothing is ever evaluated.

Every call is then checked with :func:`~progvlm.common.actions.validate_call`
(catalogue, mode, types, bounds) and against the scene: object ids must exist,
and where the subtask fixes them, name its own objects. Any fault raises
:class:`~progvlm.common.errors.ParseError` with a message written to be sent
back to the VLM; :func:`request_plan` re-asks a bounded number of times.
"""

from __future__ import annotations

import ast
import json
import math
import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from progvlm.cloud.topology import SemanticRelation
from progvlm.cloud.vlm.base import VLM, VLMResponse
from progvlm.common.actions import CATALOG, ValidatedCall, validate_call
from progvlm.common.errors import ActionError, ParseError, VLMError
from progvlm.common.messages import ActionCall

MAX_TEXT = 20_000
MAX_CALLS = 8
_FENCE = re.compile(r"```(?:json|python)?\s*(.*?)```", re.S)


@dataclass(frozen=True)
class Plan:
    calls: tuple[ValidatedCall, ...]
    relations: tuple[SemanticRelation, ...] = ()
    features: dict[int, dict[str, Any]] = field(default_factory=dict)
    reason: str = ""
    source: str = ""
    """``tools``, ``json`` or ``text``: which form the answer used."""

    def action_calls(self) -> list[ActionCall]:
        return [c.to_call() for c in self.calls]


@dataclass(frozen=True)
class SceneCheck:
    """What the calls may refer to: ids in the scene, and the subtask's own objects per argument."""

    object_ids: frozenset[int]
    fixed: dict[str, int] = field(default_factory=dict)
    """``{"target_id": 3}``: this argument, when present, must equal this id."""


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a finite number")


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"{text[:20]} is not a finite number")
    return value


def _loads(text: str) -> Any:
    return json.loads(text, parse_constant=_no_constant, parse_float=_finite_float)


_BULLET = re.compile(r"^\s*(?:[-*\u2022]|\d+[.)])\s*")
_LOOKS_LIKE_CALL = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*\s*\(")


def _call_from_node(node: ast.expr, src: str) -> dict[str, Any]:
    if not isinstance(node, ast.Call) or not isinstance(node.func, ast.Name):
        raise ParseError(f"{src[:60]!r}: only plain calls like move_to(x=0.4) are allowed")
    if node.args:
        raise ParseError(f"{node.func.id}: use keyword arguments only (name=value)")
    args: dict[str, Any] = {}
    for kw in node.keywords:
        if kw.arg is None:
            raise ParseError(f"{node.func.id}: **kwargs is not allowed")
        try:
            value = ast.literal_eval(kw.value)
        except (ValueError, TypeError, SyntaxError, RecursionError, MemoryError):
            raise ParseError(f"{node.func.id}({kw.arg}=...): value must be a literal number, string or bool") from None
        if kw.arg in args:
            raise ParseError(f"{node.func.id}: argument {kw.arg!r} given twice")
        args[kw.arg] = value
    return {"name": node.func.id, "args": args}


def _parse_expr(src: str) -> ast.expr:
    try:
        return ast.parse(src, mode="eval").body
    except (SyntaxError, ValueError, RecursionError, MemoryError) as exc:
        raise ParseError(f"{src[:60]!r} is not a valid call: {type(exc).__name__}") from None


def parse_call_text(text: str) -> list[dict[str, Any]]:
    """Function-call text -> ``[{"name", "args"}]`` using ``ast`` literals only, never evaluated.

    The whole text may be a Python-like sequence of calls; otherwise each line (or ``;`` part)
    that starts with ``name(`` must be exactly one call, lines without ``(`` are ignored as prose,
    and any other line is rejected (attribute access, lambdas, expressions around calls)."""
    try:
        module = ast.parse(text, mode="exec")
        if module.body and all(isinstance(st, ast.Expr) and isinstance(st.value, ast.Call) for st in module.body):
            return [_call_from_node(st.value, text) for st in module.body]  # type: ignore[attr-defined]
    except (SyntaxError, ValueError, RecursionError, MemoryError):
        pass
    out: list[dict[str, Any]] = []
    for raw_line in re.split(r"[\n;]", text):
        line = _BULLET.sub("", raw_line).strip().rstrip(",.")
        if not line:
            continue
        if _LOOKS_LIKE_CALL.match(line):
            out.append(_call_from_node(_parse_expr(line), line))
        elif "(" in line or ")" in line:
            raise ParseError(f"{line[:60]!r} is neither a plain call nor prose")
    return out


def _raw_calls(resp: VLMResponse) -> tuple[list[Any], dict[str, Any], str]:
    """The call list, the rest of a JSON answer, and the form used."""
    if resp.tool_calls:
        calls = []
        for tc in resp.tool_calls:
            try:
                args = _loads(tc.arguments) if tc.arguments.strip() else {}
            except (ValueError, RecursionError) as exc:
                raise ParseError(f"tool call {tc.name}: arguments are not valid JSON ({exc})") from None
            calls.append({"name": tc.name, "args": args})
        extra: dict[str, Any] = {}
        if resp.text.strip().startswith("{"):
            try:
                data = _loads(resp.text)
                extra = data if isinstance(data, dict) else {}
            except (ValueError, RecursionError):
                extra = {}
        return calls, extra, "tools"
    text = resp.text
    if len(text) > MAX_TEXT:
        raise ParseError(f"answer is {len(text)} characters; the limit is {MAX_TEXT}")
    fenced = _FENCE.findall(text)
    for candidate in [*fenced, text]:
        stripped = candidate.strip()
        if stripped[:1] in "{[":
            try:
                data = _loads(stripped)
            except (ValueError, RecursionError) as exc:
                raise ParseError(f"answer is not valid JSON: {exc}") from None
            if isinstance(data, list):
                return data, {}, "json"
            if isinstance(data, dict) and "calls" in data:
                if not isinstance(data["calls"], list):
                    raise ParseError("'calls' must be a list of {name, args} objects")
                return data["calls"], data, "json"
            if isinstance(data, dict) and "name" in data:
                return [data], {}, "json"
            raise ParseError("JSON answer must be an object with a 'calls' list")
    calls = parse_call_text(text)
    if not calls:
        raise ParseError("no action calls found; answer with the tools or the JSON schema, not prose")
    return calls, {}, "text"


def parse_response(resp: VLMResponse, mode: str, check: SceneCheck) -> Plan:
    """Parse and validate one answer; raise :class:`ParseError` naming the first fault."""
    raw, extra, source = _raw_calls(resp)
    if not raw:
        raise ParseError("the answer holds no calls")
    if len(raw) > MAX_CALLS:
        raise ParseError(f"{len(raw)} calls; at most {MAX_CALLS} per answer")
    calls: list[ValidatedCall] = []
    for k, item in enumerate(raw):
        if not isinstance(item, dict) or not isinstance(item.get("name"), str):
            raise ParseError(f"call {k}: must be an object with a string 'name' and an 'args' object")
        if set(item) - {"name", "args", "arguments"}:
            raise ParseError(f"call {k}: unexpected keys {sorted(set(item) - {'name', 'args', 'arguments'})}")
        args = item.get("args", item.get("arguments", {}))
        try:
            vc = validate_call({"name": item["name"], "args": args}, mode)
        except ActionError as exc:
            raise ParseError(f"call {k}: {exc}") from None
        except (OverflowError, ValueError, TypeError) as exc:  # int(inf), int(nan), unhashable values
            raise ParseError(f"call {k}: {item['name']}: bad argument value ({type(exc).__name__})") from None
        for a in vc.spec.args:
            if a.type != "object_id":
                continue
            oid = int(vc.args[a.name])  # type: ignore[arg-type]
            if oid not in check.object_ids:
                raise ParseError(f"call {k}: {vc.name}({a.name}={oid}): no such object; ids: {sorted(check.object_ids)}")
            want = check.fixed.get(a.name)
            if want is not None and oid != want:
                raise ParseError(f"call {k}: {vc.name}({a.name}={oid}): this subtask's {a.name} is {want}")
        calls.append(vc)
    return Plan(tuple(calls), _relations(extra.get("relations"), check), _features(extra.get("features"), check),
                str(extra.get("reason", ""))[:400], source)


def _relations(raw: Any, check: SceneCheck) -> tuple[SemanticRelation, ...]:
    out = []
    for r in raw if isinstance(raw, list) else []:
        if isinstance(r, dict) and isinstance(r.get("i"), int) and isinstance(r.get("j"), int) and isinstance(r.get("type"), str):
            cons: dict[str, Any] = r["constraints"] if isinstance(r.get("constraints"), dict) else {}
            out.append(SemanticRelation(r["i"], r["j"], r["type"], cons))
    return tuple(out[:32])


def _features(raw: Any, check: SceneCheck) -> dict[int, dict[str, Any]]:
    out: dict[int, dict[str, Any]] = {}
    for k, v in (raw.items() if isinstance(raw, dict) else []):
        if isinstance(k, str) and k.isdigit() and int(k) in check.object_ids and isinstance(v, dict):
            out[int(k)] = v
    return out


@dataclass
class PlanStats:
    """Counts for TPSR: every answer is a planning attempt; a valid one is a success."""

    attempts: int = 0
    valid: int = 0
    errors: list[str] = field(default_factory=list)
    responses: list[VLMResponse] = field(default_factory=list)


def request_plan(
    vlm: VLM, messages: list[dict[str, Any]], tools: list[dict[str, Any]] | None, mode: str, check: SceneCheck,
    max_reasks: int = 2, on_attempt: Callable[[bool], None] | None = None,
) -> tuple[Plan | None, PlanStats]:
    """Ask, parse, validate; on failure re-ask with the error attached, at most ``max_reasks`` times."""
    stats = PlanStats()
    convo = list(messages)
    for _ in range(max_reasks + 1):
        try:
            resp = vlm.complete(convo, tools or None)
        except VLMError as exc:
            stats.attempts += 1
            stats.errors.append(f"{type(exc).__name__}: {exc}")
            if on_attempt:
                on_attempt(False)
            continue
        stats.attempts += 1
        stats.responses.append(resp)
        try:
            plan = parse_response(resp, mode, check)
        except ParseError as exc:
            stats.errors.append(str(exc))
            if on_attempt:
                on_attempt(False)
            convo = [*convo, {"role": "assistant", "content": _echo(resp)},
                     {"role": "user", "content": f"Your answer was rejected: {exc}. Answer again with valid calls."}]
            continue
        stats.valid += 1
        if on_attempt:
            on_attempt(True)
        return plan, stats
    return None, stats


def _echo(resp: VLMResponse) -> str:
    if resp.tool_calls:
        return json.dumps({"calls": [{"name": t.name, "arguments": t.arguments[:2000]} for t in resp.tool_calls]})
    return resp.text[:4000]


def known_functions() -> Iterable[str]:
    return CATALOG.keys()
