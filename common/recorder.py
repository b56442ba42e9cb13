"""Record every message that crosses Zenoh on a key expression into a JSON-lines file.

Each line is ``{"t_ns", "key", "kind": "put"|"query"|"liveliness", "payload_b64"}`` plus, for samples that
decode, ``"schema"`` and ``"seq"`` (and ``"error"`` for those that don't), so a
log can be re-decoded later with the documented contract alone
(:func:`read_log`). Liveliness changes are recorded as ``kind: "liveliness"``.
"""

from __future__ import annotations

import base64
import json
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Self

import zenoh
from progvlm.common import codec, compiled
from progvlm.common.bus import Bus
from progvlm.common.errors import DecodeError
from progvlm.common.messages import Message


class MessageRecorder:
    """``with MessageRecorder(bus, 'progvlm/fr3/**', path): ...`` writes one line per sample."""

    def __init__(self, bus: Bus, keyexpr: str, path: Path) -> None:
        self.bus, self.keyexpr, self.path = bus, keyexpr, path
        self.count = 0
        self.errors = 0
        self._lock = threading.Lock()
        self._fh: IO[str] | None = None

    def __enter__(self) -> Self:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = self.path.open("a", encoding="utf-8")
        self.bus.subscribe_raw(self.keyexpr, self._on_sample)
        # A non-complete queryable sees goal/cancel queries too; it never replies, so the
        # querier's answer comes from the edge alone (queries target all queryables).
        self.bus._keep(self.bus.session.declare_queryable(self.keyexpr, self._on_query, complete=False))  # noqa: SLF001
        self.bus.watch_liveliness_raw(self.keyexpr, self._on_alive, history=True)
        return self

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None) -> None:
        with self._lock:
            if self._fh is not None:
                self._fh.close()
                self._fh = None

    def _write(self, entry: dict[str, Any]) -> None:
        with self._lock:
            if self._fh is None:
                return
            self._fh.write(json.dumps(entry, separators=(",", ":")) + "\n")
            self._fh.flush()
            self.count += 1

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            return
        self._record(str(sample.key_expr), "put", sample.payload.to_bytes())

    def _record(self, key: str, kind: str, raw: bytes) -> None:
        entry: dict[str, Any] = {"t_ns": time.time_ns(), "key": key, "kind": kind,
                                 "payload_b64": base64.b64encode(raw).decode("ascii")}
        try:
            msg = codec.decode_view(raw)  # only read: the compiled view, checked exactly as codec.decode checks
            entry["schema"], entry["seq"] = compiled.message_of(type(msg)).SCHEMA, msg.seq
        except DecodeError as exc:
            entry["error"] = type(exc).__name__
            self.errors += 1
        self._write(entry)

    def _on_query(self, query: zenoh.Query) -> None:
        raw = query.payload.to_bytes() if query.payload is not None else b""
        self._record(str(query.key_expr), "query", raw)

    def _on_alive(self, key: str, alive: bool) -> None:
        self._write({"t_ns": time.time_ns(), "key": key, "kind": "liveliness", "alive": alive})


def read_log(path: Path) -> Iterator[tuple[dict[str, Any], Message | None]]:
    """Yield ``(entry, decoded message or None)`` for each line; raises DecodeError on a bad recorded payload
    unless the recorder already marked it as an error."""
    with path.open(encoding="utf-8") as fh:
        for line in fh:
            entry = json.loads(line)
            if entry.get("kind") not in ("put", "query") or "error" in entry:
                yield entry, None
                continue
            yield entry, codec.decode(base64.b64decode(entry["payload_b64"]))
