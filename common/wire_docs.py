"""Render the wire contract from the code: docs/wire-schemas.json (every schema's body), docs/wire.md (the
stream table, envelope, limits and statistics), the README's wire table and the edge's and cloud's I/O
contract docstrings. A test holds each rendered copy equal to what this module makes; after changing a
stream, a message or a counter, run

    python -m progvlm.common.wire_docs --write
"""

from __future__ import annotations

import argparse
import json
import sys
import textwrap
from pathlib import Path
from typing import Any

from progvlm.common import codec, keys, stats_catalog, streams
from progvlm.common.actions import CATALOG_VERSION, tool_schemas
from progvlm.common.messages import MESSAGE_TYPES, CameraPreview, Message

REPO = Path(__file__).resolve().parents[1]
ENVELOPE_FIELDS = {"schema", "version", "seq", "stamp_ns", "body"}
README_BEGIN = "<!-- wire-table:begin (rendered by python -m progvlm.common.wire_docs --write) -->"
README_END = "<!-- wire-table:end -->"
CONTRACT_HEADER = "I/O contract (rendered from the stream table, :mod:`progvlm.common.streams`; keys under ``progvlm/<robot>/``):"
PROCESS_MODULES = {"edge": "edge/node.py", "cloud": "cloud/node.py"}
ENVELOPE = {
    "schema": "str: the schema name (a key of 'schemas')",
    "version": "int: the schema's version; a reader of another version refuses the payload",
    "seq": "uint63: published samples count from 1 per publisher; a reply counts from 1 per queryable; a query's "
    "request carries its sender's own value (0 unless set)",
    "stamp_ns": "uint63: the message's own stamp if it has one (the camera's or robot's clock; sim time in "
    "simulation), else the writer's clock when it was put or replied; a query's request carries its sender's own "
    "(0 unless set)",
    "body": "map: the schema's fields, without seq and stamp_ns",
}


def body_schema(cls: type[Message]) -> dict[str, Any]:
    """The JSON schema of a body: the model's, less ``seq`` and ``stamp_ns``, which travel in the envelope."""
    schema = cls.model_json_schema(mode="validation")
    schema["properties"] = {k: v for k, v in schema["properties"].items() if k not in ("seq", "stamp_ns")}
    return schema


def _stream_entry(s: streams.Stream) -> dict[str, Any]:
    entry: dict[str, Any] = {"key": s.template, "kind": s.kind, "direction": s.direction, "rate": s.rate,
                             "qos": {"congestion": s.qos.congestion, "priority": s.qos.priority,
                                     "reliable": s.qos.reliable}}
    if isinstance(s, streams.Topic | streams.Service):
        entry["schema"] = s.schema.SCHEMA
    if isinstance(s, streams.Service):
        entry["reply"] = s.reply.SCHEMA
    if isinstance(s, streams.Topic):
        entry["late_joiner_cache"] = s.cache
    return entry


def contract() -> dict[str, Any]:
    return {
        "envelope": ENVELOPE,
        "max_payload_bytes": codec.DEFAULT_MAX_BYTES,
        "body": "map of the schema's fields; a field equal to its default is left out (take the default from here)",
        "fixed_arrays": "msgpack float arrays: a vector [x, y, z], a matrix its rows (row-major), "
        "a covariance its upper triangle [xx, xy, xz, yy, yz, zz]",
        "ndarray_ext": {"code": 1, "data": "msgpack [dtype_str, shape list[int], raw bytes C-order little-endian]"},
        "streams": {s.name: _stream_entry(s) for s in streams.STREAMS},
        "schemas": {
            cls.SCHEMA: {
                "version": cls.VERSION,
                "floats": "float32" if cls.WIRE_FLOAT32 else "float64",
                "body": body_schema(cls),
            }
            for cls in MESSAGE_TYPES
        },
        "action_catalogue": {"version": CATALOG_VERSION, "functions": tool_schemas()},
    }


def render() -> str:
    return json.dumps(contract(), indent=1, sort_keys=True) + "\n"


# --- tables ----------------------------------------------------------------------------------------
def _schema_cell(s: streams.Stream, tick: str = "") -> str:
    if isinstance(s, streams.Service):
        return f"query {tick}{s.schema.SCHEMA}{tick}, reply {tick}{s.reply.SCHEMA}{tick}"
    if isinstance(s, streams.Topic):
        return f"{tick}{s.schema.SCHEMA}{tick}"
    return "liveliness token"


def _cache_cell(s: streams.Stream) -> str:
    if isinstance(s, streams.Topic) and s.cache:
        return f"last {s.cache} (advanced subscriber)"
    return ""


def _writer_cell(s: streams.Stream) -> str:
    verb = {"put": "puts", "query": "queries", "liveliness": "holds it"}[s.kind]
    who = "each process (its own key)" if s.direction == "any" else (
        s.writers[0] if s.writers else s.direction.split("->")[0])
    return f"{who} {verb}"


def _md_row(cells: list[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def readme_table() -> str:
    """The README's wire table (markdown)."""
    rows = [_md_row(["key", "schema", "who", "rate", "QoS", "late joiners"]), _md_row(["---"] * 6)]
    for s in streams.STREAMS:
        qos = "" if s.kind == "liveliness" else s.qos.describe()
        rows.append(_md_row([f"`{s.template}`", _schema_cell(s, "`"), _writer_cell(s), s.rate, qos, _cache_cell(s)]))
    note = ("\nFrom the stream table in `common/streams.py`; the whole contract (envelope, limits, late joiners, "
            "statistics) is [`docs/wire.md`](docs/wire.md).\n")
    return "\n".join(rows) + "\n" + note


def _how(s: streams.Stream, process: streams.Process) -> str:
    hows = []
    if process in s.writers:
        hows.append({"put": "put", "query": "query", "liveliness": "token"}[s.kind])
    if process in s.readers:
        read = {"put": "sub", "query": "queryable", "liveliness": "watch"}[s.kind]
        hows.append(read + (" (history)" if isinstance(s, streams.Topic) and s.cache else ""))
    return ", ".join(hows)


def _rst_table(header: list[str], rows: list[list[str]], width: int = 116) -> str:
    """An RST simple table whose last column wraps to keep lines within ``width``."""
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header) - 1)]
    last = max(24, width - sum(widths) - 2 * (len(widths)))
    border = "  ".join(["=" * w for w in widths] + ["=" * last])
    out = [border, "  ".join(h.ljust(w) for h, w in zip(header, [*widths, last], strict=True)).rstrip(), border]
    for row in rows:
        wrapped = textwrap.wrap(row[-1], last) or [""]
        out.append("  ".join([*(c.ljust(w) for c, w in zip(row[:-1], widths, strict=True)), wrapped[0]]).rstrip())
        pad = "  ".join(" " * w for w in widths)
        out.extend(f"{pad}  {more}" for more in wrapped[1:])
    out.append(border)
    return "\n".join(out)


def process_table(process: streams.Process) -> str:
    """What ``process`` reads and writes, for its module docstring: keys under ``progvlm/<robot>/`` unless
    they start with ``progvlm/``; QoS as congestion, priority (reliable unless it says best effort)."""
    rows = []
    prefix = f"{keys.ROOT}/<robot>/"
    for s in streams.STREAMS:
        how = _how(s, process)
        if not how:
            continue
        key = s.template.replace("<process>", process) if s.direction == "any" else s.template
        key = key.removeprefix(prefix)
        if isinstance(s, streams.Service):
            schema = f"{s.schema.SCHEMA} -> {s.reply.SCHEMA}"
        else:
            schema = s.schema.SCHEMA if isinstance(s, streams.Topic) else "(token)"
        qos = "" if s.kind == "liveliness" else ", ".join(
            [*([] if s.qos.reliable else ["best effort"]), s.qos.congestion, s.qos.priority]) + "; "
        rows.append([key, how, schema, qos + s.rate + (f"; {s.note}" if s.note else "")])
    return _rst_table(["key", "how", "schema", "QoS; rate; notes"], rows)


def wire_md() -> str:
    """docs/wire.md."""
    lines = [
        "# Wire contract",
        "",
        "<!-- Rendered by `python -m progvlm.common.wire_docs --write` from common/streams.py, common/messages.py",
        "and common/stats_catalog.py; tests/common/test_docs.py holds it equal. Edit those, not this file. -->",
        "",
        "Everything an edge and a cloud say to each other, and all a monitoring tool needs to read it. Keys are",
        "built in `common/keys.py`; each stream's schema, direction, QoS, rate and late-joiner cache is one row",
        "of the table in `common/streams.py`, from which `Bus` declares every publisher, subscriber, queryable,",
        "query and liveliness token. The body fields of every schema, with types, bounds and defaults, are in",
        "[`wire-schemas.json`](wire-schemas.json).",
        "",
        "## Streams",
        "",
        _md_row(["stream", "key", "schema", "who", "read by", "rate", "QoS", "late joiners"]),
        _md_row(["---"] * 8),
    ]
    for s in streams.STREAMS:
        qos = "" if s.kind == "liveliness" else s.qos.describe()
        lines.append(_md_row([s.title, f"`{s.template}`", _schema_cell(s, "`"), _writer_cell(s),
                              ", ".join(s.readers) or "monitors only", s.rate, qos, _cache_cell(s)]))
    lines += ["", *(f"- **{s.title}**: {s.note}." for s in streams.STREAMS if s.note), ""]
    lines += [
        "QoS is `reliability, congestion control, priority`. `block` makes a writer wait for room in the",
        "transmission queue; `drop` drops the sample instead, for latest-only streams. The edge's ordered streams",
        "share one priority and leave from its sender thread, because Zenoh keeps the order of samples between",
        "two sessions only within a priority, and the cloud relies on it (a result before the scene that follows",
        "it). The latest-only streams put from the control loop use `data-high`, where no `block` put waits:",
        "Zenoh serialises the puts of one priority under one lock, which a waiting `block` put holds. Queries",
        "target all queryables and take the first valid reply; the querier always gives a timeout. The reply goes",
        "with the query's QoS.",
        "",
        "## Envelope",
        "",
        "Every payload, published or in a query or reply, is one msgpack map with exactly these keys:",
        "",
        "```",
        '{"schema": "scene_graph", "version": 2, "seq": 17, "stamp_ns": 1765584000000000000, "body": {...}}',
        "```",
        "",
        *(f"- `{k}`: {v}." for k, v in ENVELOPE.items()),
        "",
        "`seq` and `stamp_ns` travel only in the envelope: a body that repeats them is malformed. A body field",
        "equal to its default is left out, and the reader takes the default from `wire-schemas.json`. Every",
        "published sample carries the Zenoh encoding `application/msgpack`; queries and replies carry none.",
        "",
        "## Limits",
        "",
        f"- A payload over {codec.DEFAULT_MAX_BYTES // 2**20} MiB ({codec.DEFAULT_MAX_BYTES} bytes,"
        " `codec.DEFAULT_MAX_BYTES`) is refused",
        "  by the reader (`OversizedPayloadError`), counted and skipped; a subscriber goes on.",
        f"- A camera preview's JPEG is at most {_jpeg_max() // 2**20} MiB.",
        "",
        "## Late joiners",
        "",
        *_late_joiner_lines(),
        "",
        "## Goals in the open",
        "",
        "Goals and their replies are queries: they reach the edge's queryable and no subscriber, so no tap sees",
        "them. After each reply leaves, the edge publishes the goal and its answer (accepted, or refused with",
        "`reason_code` and `reason`) as a `goal_log` on `progvlm/<robot>/action/log`; `progvlm tap` shows it.",
        "",
        *_epoch_lines(),
        "",
        "## Statistics",
        "",
        "Each process puts a `stats` message on `progvlm/<robot>/stats/<process>` once a second. Counters are",
        "totals since the process started, gauges the latest value; `<...>` in a name stands for a family.",
        "",
    ]
    for process in stats_catalog.COUNTERS:
        lines += [f"**{process}**", "", _md_row(["name", "kind", "meaning"]), _md_row(["---"] * 3)]
        lines += [_md_row([f"`{n}`", "counter", m]) for n, m in stats_catalog.COUNTERS[process].items()]
        lines += [_md_row([f"`{n}`", "gauge", m]) for n, m in stats_catalog.GAUGES[process].items()]
        lines.append("")
    lines += ["## Benchmark streams", "", "Only `progvlm bench transport` uses these; no edge or cloud does.", "",
              _md_row(["key", "schema", "QoS"]), _md_row(["---"] * 3)]
    lines += [_md_row([f"`{s.template}`", _schema_cell(s, "`"), "" if s.kind == "liveliness" else s.qos.describe()])
              for s in streams.BENCH_STREAMS]
    return "\n".join(lines) + "\n"


def _epoch_lines() -> list[str]:
    return [
        "## Epochs: which run sent it",
        "",
        "Every process's bus has an epoch (`common/epochs.py`): its Zenoh session id and the wall-clock",
        "nanoseconds it opened at, written `<zid>-<start_ns>`. It travels three ways:",
        "",
        "- as the Zenoh **attachment** of every put, query and reply (the envelope is unchanged);",
        "- as the **last chunk of the presence tokens**, `progvlm/<robot>/alive/edge/<epoch>` and",
        "  `progvlm/cloud/alive/<id>/<epoch>`, so a watcher sees which run appeared or went;",
        "- **checked per sample** against where Zenoh says it came from: a put's HLC timestamp id (timestamping",
        "  is on in every session) or a reply's replier id must be the tag's session id. A sample whose tag names",
        "  another session is dropped and counted (`forged_epoch`).",
        "",
        "The edge acts only on the scenes it made, in process: its safety checks and executor never read the",
        "scene, result or any other stream back from the bus. The cloud follows one edge epoch at a time: the",
        "newest edge token alive (it logs each new one). It ignores every scene, state, camera preview, result",
        "and feedback sample that is not from that epoch, takes a goal's reply only from it, and counts a result",
        "only for a goal it sent, from the epoch it sent it to. After an edge restart the new epoch's scenes",
        "are followed although their `seq` and `stamp_ns` start lower, and a goal planned on a scene of the",
        "old run is not sent. The sim harness takes the cloud's",
        "statistics only from the cloud whose token epoch it follows.",
        "",
        "What epochs do **not** protect against: a client that copies the tags (a Rust client can stamp its puts",
        "with another session's timestamp id), or declares a token with a newer epoch of its own. Telling clients",
        "apart is the job of mutual TLS and access control (`deploy/tls/`): there only the edge's certificate may",
        "put what the edge puts and declare `progvlm/<robot>/alive/edge/**`, and only the cloud's may query goals,",
        "put `memory` and `stats/cloud` and declare `progvlm/cloud/alive/**`.",
    ]


def _jpeg_max() -> int:
    for meta in CameraPreview.model_fields["jpeg"].metadata:
        if hasattr(meta, "max_length"):
            return int(meta.max_length)
    raise AssertionError("camera_preview.jpeg has no max_length")


def _late_joiner_lines() -> list[str]:
    cached = [s for s in streams.STREAMS if isinstance(s, streams.Topic) and s.cache]
    names = ", ".join(f"`{s.template}` (last {s.cache})" for s in cached)
    return [
        f"The writers of {names} keep their newest samples in a Zenoh advanced publisher's cache. Only an",
        "*advanced subscriber* (`zenoh.ext.declare_advanced_subscriber` with",
        "`HistoryConfig(detect_late_publishers=True)`) fetches that cache when it joins; a plain subscriber,",
        "`zenoh subscribe` or `progvlm tap` sees only what is put after it joined. `Bus.subscribe` declares",
        "the advanced subscriber for these streams. The cache needs timestamping on the writer's session",
        "(every progvlm session has it).",
    ]


# --- writing the rendered copies ------------------------------------------------------------------------
def replace_readme_block(text: str) -> str:
    begin, end = text.index(README_BEGIN), text.index(README_END)
    return text[: begin + len(README_BEGIN)] + "\n" + readme_table() + text[end:]


def replace_process_table(text: str, process: streams.Process) -> str:
    """``text`` (a module's source) with the table after :data:`CONTRACT_HEADER` replaced by the rendered one."""
    lines = text.split("\n")
    start = lines.index(CONTRACT_HEADER) + 2  # the header, one blank line, then the table
    borders, end = 0, start
    while borders < 3:
        if lines[end].startswith("=") and set(lines[end]) <= {"=", " "}:
            borders += 1
        end += 1
    return "\n".join([*lines[:start], process_table(process), *lines[end:]])


def write(repo: Path = REPO) -> list[Path]:
    """Rewrite every rendered copy under ``repo``; return the files that changed."""
    changed = []
    targets: list[tuple[Path, str]] = [(repo / "docs" / "wire-schemas.json", render()), (repo / "docs" / "wire.md", wire_md())]
    readme = repo / "README.md"
    targets.append((readme, replace_readme_block(readme.read_text())))
    for process, rel in PROCESS_MODULES.items():
        path = repo / rel
        targets.append((path, replace_process_table(path.read_text(), process)))  # type: ignore[arg-type]
    for path, new in targets:
        if not path.exists() or path.read_text() != new:
            path.write_text(new)
            changed.append(path)
    return changed


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m progvlm.common.wire_docs", description=__doc__.split("\n\n")[0])
    p.add_argument("--write", action="store_true", help="rewrite every rendered copy in the repository")
    args = p.parse_args(argv)
    if args.write:
        for path in write():
            print(f"wrote {path.relative_to(REPO)}")
    else:
        sys.stdout.write(render())
    return 0


if __name__ == "__main__":
    sys.exit(main())
