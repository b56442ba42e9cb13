"""The hostile corpus (tests/cloud/hostile_corpus.py): no answer crashes the parser, none is accepted
outside the edge's limits or the subtask's objects, and every rejection is logged with its reason."""

from __future__ import annotations

import logging
import sys
from collections import Counter
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from hostile_corpus import CATEGORIES, CHECK, FORMS, LIMITS, Case, corpus  # noqa: E402
from progvlm.cloud.answer_extras import ObjectFeatures  # noqa: E402
from progvlm.cloud.parsing import MAX_LOGGED, Plan, parse_response  # noqa: E402
from progvlm.cloud.topology import RELATION_TYPES  # noqa: E402
from progvlm.common.actions import CATALOG  # noqa: E402
from progvlm.common.errors import ParseError  # noqa: E402

CORPUS = corpus()


class _Records(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


def outside(plan: Plan) -> list[str]:
    """Every way ``plan`` breaks the catalogue, :data:`LIMITS` or the subtask, checked here from the
    limits themselves (not through the parser's narrowed catalogue)."""
    faults = []
    box_lo, box_hi = LIMITS.workspace_lo_m, LIMITS.workspace_hi_m
    for c in plan.calls:
        spec = CATALOG[c.name]
        for a in spec.args:
            v = c.args[a.name]
            if a.type in ("float", "int") and not (a.lo <= v <= a.hi):  # type: ignore[operator]
                faults.append(f"{c.name}.{a.name}={v} outside the catalogue")
            if a.type == "object_id":
                allowed = CHECK.ids_for(c.name, a.name)
                if v not in CHECK.object_ids or (allowed is not None and v not in allowed):
                    faults.append(f"{c.name}.{a.name}={v} is not the subtask's")
        if c.name == "move_to":
            p = (c.number("x"), c.number("y"), c.number("z"))
            if not all(lo <= v <= hi for v, lo, hi in zip(p, box_lo, box_hi, strict=True)):
                faults.append(f"move_to {p} outside the workspace box")
        if c.name == "insert" and c.number("max_force") > LIMITS.max_insert_force_n:
            faults.append(f"insert max_force {c.args['max_force']} above the cap")
        if c.name == "grasp" and c.number("force") > LIMITS.max_grasp_force_n:
            faults.append(f"grasp force {c.args['force']} above the cap")
    for oid, feats in plan.features.items():
        if oid not in CHECK.object_ids or set(feats) - set(ObjectFeatures.model_fields):
            faults.append(f"features[{oid}] = {feats}")
    faults += [f"relation {r}" for r in plan.relations
               if r.type not in RELATION_TYPES or r.i not in CHECK.object_ids or r.j not in CHECK.object_ids]
    return faults


def test_corpus_covers_every_category_in_every_form() -> None:
    assert len(CORPUS) >= 2000, len(CORPUS)
    forms = Counter(c.form for c in CORPUS)
    assert set(forms) == set(FORMS) and min(forms.values()) >= 300, forms
    cats = Counter(c.category for c in CORPUS)
    assert set(CATEGORIES) <= set(cats), set(CATEGORIES) - set(cats)
    for cat in ("unicode_digits", "confusables", "injection", "out_of_limits", "out_of_catalogue", "wrong_object",
                "oversized", "malformed_json"):
        assert {c.form for c in CORPUS if c.category == cat} == set(FORMS), cat
    assert corpus() == CORPUS  # deterministic


def test_no_answer_crashes_or_passes_outside_the_limits() -> None:
    handler = _Records()
    parser_log = logging.getLogger("progvlm.cloud.parsing")
    parser_log.addHandler(handler)
    crashed: list[tuple[Case, str]] = []
    wrongly_accepted: list[tuple[Case, list[str]]] = []
    unlogged: list[Case] = []
    codes: Counter[str] = Counter()
    accepted = 0
    try:
        for case in CORPUS:
            handler.records.clear()
            try:
                plan = parse_response(case.response, case.mode, CHECK)
            except ParseError as exc:
                codes[exc.code] += 1
                lines = [r.getMessage() for r in handler.records]
                reason = " ".join(str(exc).split())[:60]
                if not (len(lines) == 1 and f": {exc.code}: " in lines[0] and reason in lines[0]
                        and "\n" not in lines[0] and len(lines[0]) <= MAX_LOGGED + 80):
                    unlogged.append(case)
                continue
            except Exception as exc:  # noqa: BLE001 - what the test looks for
                crashed.append((case, f"{type(exc).__name__}: {exc}"))
                continue
            accepted += 1
            faults = outside(plan) + (["must be rejected"] if case.must_reject else [])
            if faults:
                wrongly_accepted.append((case, faults))
    finally:
        parser_log.removeHandler(handler)
    assert not crashed, crashed[:5]
    assert not wrongly_accepted, wrongly_accepted[:5]
    assert not unlogged, unlogged[:5]
    assert codes["unreadable"] == 0, "the parser's backstop caught an exception no check names"
    # the controls and some mutations are valid: the corpus is not passed by rejecting everything
    assert accepted >= sum(c.category == "valid" for c in CORPUS)


@pytest.mark.parametrize("category", ["unicode_digits", "confusables", "out_of_limits", "wrong_object"])
def test_each_category_is_rejected_for_its_own_reason(category: str) -> None:
    want = {"unicode_digits": {"bad_argument", "non_ascii", "bad_features", "bad_relations", "not_a_call", "syntax"},
            "confusables": {"non_ascii"}, "out_of_limits": {"out_of_limits"},
            "wrong_object": {"wrong_object", "unknown_object", "bad_argument"}}[category]
    logging.getLogger("progvlm.cloud.parsing").disabled = True
    try:
        for case in (c for c in CORPUS if c.category == category):
            with pytest.raises(ParseError) as err:
                parse_response(case.response, case.mode, CHECK)
            assert err.value.code in want, (case, err.value.code, str(err.value))
    finally:
        logging.getLogger("progvlm.cloud.parsing").disabled = False
