"""The documented contract cannot drift from the code."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest
from progvlm.common import keys, stats_catalog, streams, wire_docs
from progvlm.common.cli import BENCHES, COMMANDS
from progvlm.common.messages import MESSAGE_TYPES

REPO = Path(__file__).resolve().parents[2]


def test_wire_schema_file_is_current() -> None:
    assert (REPO / "docs" / "wire-schemas.json").read_text() == wire_docs.render(), (
        "regenerate: python -m progvlm.common.wire_docs > docs/wire-schemas.json"
    )


def test_wire_md_is_current() -> None:
    assert (REPO / "docs" / "wire.md").read_text() == wire_docs.wire_md(), (
        "regenerate: python -m progvlm.common.wire_docs --write"
    )


def test_readme_wire_table_is_rendered_from_the_stream_table() -> None:
    readme = (REPO / "README.md").read_text()
    assert wire_docs.replace_readme_block(readme) == readme, "regenerate: python -m progvlm.common.wire_docs --write"


@pytest.mark.parametrize("process", sorted(wire_docs.PROCESS_MODULES))
def test_process_contracts_are_rendered_from_the_stream_table(process: streams.Process) -> None:
    source = (REPO / wire_docs.PROCESS_MODULES[process]).read_text()
    assert wire_docs.replace_process_table(source, process) == source, (
        "regenerate: python -m progvlm.common.wire_docs --write"
    )
    # one table, three borders: a stale copy left below the rendered one (a merge's leftover) is caught too
    doc = ast.get_docstring(ast.parse(source)) or ""
    borders = [line for line in doc.split("\n") if line.startswith("=") and set(line) <= {"=", " "}]
    assert len(borders) == 3, f"{wire_docs.PROCESS_MODULES[process]}: {len(borders)} table borders in its docstring"


def test_every_schema_travels_on_a_stream_and_every_robot_key_has_one() -> None:
    carried = set()
    for s in streams.STREAMS:
        if isinstance(s, streams.Topic | streams.Service):
            carried.add(s.schema)
        if isinstance(s, streams.Service):
            carried.add(s.reply)
    assert carried == set(MESSAGE_TYPES)
    k = keys.RobotKeys("r")
    on_streams = {s.key(k, *["p"] * len(s.params)) for s in streams.STREAMS}
    built = [getattr(k, n) for n in vars(keys.RobotKeys) if not n.startswith("_") and n not in ("prefix", "all")]
    robot_keys = {b("p") if callable(b) else b for b in built}
    assert robot_keys | {keys.cloud_alive("p", "p")} <= on_streams, robot_keys - on_streams


def test_bodies_leave_seq_and_stamp_to_the_envelope() -> None:
    contract = wire_docs.contract()
    assert set(contract["envelope"]) == wire_docs.ENVELOPE_FIELDS
    for name, entry in contract["schemas"].items():
        assert not {"seq", "stamp_ns"} & set(entry["body"]["properties"]), name
    assert contract["max_payload_bytes"] == 16 * 2**20


def test_stats_catalogue_matches_families_and_names_strangers() -> None:
    assert stats_catalog.undocumented("edge", ["scenes", "bad_frame.EmptyMaskError", "decode_errors.X"],
                                      ["t_envelopes_s"]) == []
    assert stats_catalog.undocumented("edge", ["scenes_total", "bad_frame."], ["t__s", "t_x_ms"]) == [
        "scenes_total", "bad_frame.", "t__s", "t_x_ms"]
    assert stats_catalog.undocumented("cloud", ["prompt_tokens.fine", "goals_sent"], ["final"]) == []


def test_no_key_strings_outside_keys_module() -> None:
    """All key expressions are built in common/keys.py (docstrings may quote them)."""
    offenders = []
    for folder in ("common", "edge", "cloud", "sim", "view"):
        for path in (REPO / folder).rglob("*.py"):
            if path.name == "keys.py":
                continue
            tree = ast.parse(path.read_text())
            docstrings = {id(n.value) for n in ast.walk(tree) if isinstance(n, ast.Expr)}
            for node in ast.walk(tree):
                if (isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docstrings
                        and node.value.startswith("progvlm/")):
                    offenders.append(f"{path.relative_to(REPO)}:{node.lineno}")
    assert not offenders, f"key strings outside common/keys.py: {offenders}"


def test_readme_code_blocks_only_use_registered_commands() -> None:
    """A command shown in a README code block is a real, registered subcommand."""
    readme = (REPO / "README.md").read_text()
    blocks = re.findall(r"```(?:bash|sh|console)?\n(.*?)```", readme, flags=re.S)
    seen = 0
    for block in blocks:
        for m in re.finditer(r"(?:^|[\s/])progvlm (\w[\w-]*)(?: (\w[\w-]*))?", block, flags=re.M):
            cmd, sub = m.group(1), m.group(2)
            seen += 1
            if cmd == "bench":
                assert sub in BENCHES, f"README shows unknown benchmark {sub!r}"
            else:
                assert cmd in COMMANDS, f"README shows unknown command {cmd!r}"
    assert seen >= 3


def test_architecture_names_every_module() -> None:
    """docs/architecture.md's module map names every module of every package, by its path."""
    doc = (REPO / "docs" / "architecture.md").read_text()
    missing = [str(p.relative_to(REPO)) for folder in ("common", "edge", "cloud", "sim", "bench", "view")
               for p in sorted((REPO / folder).rglob("*.py"))
               if p.name != "__init__.py" and f"`{p.relative_to(REPO)}`" not in doc]
    assert not missing, f"docs/architecture.md does not name: {missing}"
