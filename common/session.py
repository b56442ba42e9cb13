"""Zenoh sessions as progvlm opens them, and what the :class:`~progvlm.common.bus.Bus` derives from a stream:
the session config (scouting, timestamping, lease, no shared memory), a stream's QoS as zenoh arguments,
its concrete key, and the encoding every published sample carries."""

from __future__ import annotations

import functools
import json
from typing import Any

import zenoh
from progvlm.common import streams
from progvlm.common.errors import KeyExprError, TransportError
from progvlm.common.settings import SessionSettings

WILDCARDS = frozenset("*$")
_PRIORITY = {
    "real-time": zenoh.Priority.REAL_TIME,
    "interactive-high": zenoh.Priority.INTERACTIVE_HIGH,
    "interactive-low": zenoh.Priority.INTERACTIVE_LOW,
    "data-high": zenoh.Priority.DATA_HIGH,
    "data": zenoh.Priority.DATA,
    "data-low": zenoh.Priority.DATA_LOW,
    "background": zenoh.Priority.BACKGROUND,
}


@functools.lru_cache(maxsize=64)
def zenoh_qos(qos: streams.QoS, publisher: bool = True) -> dict[str, Any]:
    """A stream's QoS as zenoh keyword arguments (reliability is a publisher's only); callers only unpack it."""
    out: dict[str, Any] = {
        "congestion_control": zenoh.CongestionControl.DROP if qos.congestion == "drop" else zenoh.CongestionControl.BLOCK,
        "priority": _PRIORITY[qos.priority],
    }
    if publisher:
        out["reliability"] = zenoh.Reliability.RELIABLE if qos.reliable else zenoh.Reliability.BEST_EFFORT
    return out


@functools.lru_cache(maxsize=1024)
def stream_key(stream: streams.Stream, robot: str | None, params: tuple[str, ...], concrete: bool) -> str:
    # Cached: a query builds its key on every call, and building one (chunk checks) cost ~10 us of a ~150 us
    # loopback query.
    if concrete and len(params) != len(stream.params):
        raise KeyExprError(f"{stream.name} needs its key parameters {list(stream.params)}, got {list(params)}")
    key = stream.key(robot, *params)
    if concrete and WILDCARDS.intersection(key):
        raise KeyExprError(f"{stream.name}: a writer or querier needs a key without wildcards, got {key!r}")
    return key


ENCODING = zenoh.Encoding("application/msgpack")
"""The encoding of every published stream, set once on the publisher: not a zenoh-predefined id, so it
travels as this string. Queries and replies go without it: they run between the two nodes that share this
contract, no monitoring tool taps them, and on a ~150 us loopback query it cost ~10 us at each end."""


def make_config(settings: SessionSettings) -> zenoh.Config:
    """Build a Zenoh config: the JSON5 file if any, then the overrides."""
    conf = zenoh.Config.from_file(str(settings.config_file)) if settings.config_file else zenoh.Config()
    if settings.mode is not None:
        conf.insert_json5("mode", json.dumps(settings.mode))
    if settings.connect:
        conf.insert_json5("connect/endpoints", json.dumps(settings.connect))
    if settings.listen:
        conf.insert_json5("listen/endpoints", json.dumps(settings.listen))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(settings.multicast_scouting))
    conf.insert_json5("timestamping/enabled", "true")
    conf.insert_json5("transport/link/tx/lease", str(settings.lease_ms))
    # Shared memory off: Zenoh 1.10 hands any payload over 3 kB between peers on one host through the
    # sender's shm pool, and the receiver keeps that pool mapped after the sender's session ends: an
    # edge grew about 20 MB and two /dev/shm mappings per cloud session that sent one. Edge and cloud
    # are separate machines in deployment, where shm never applies; nothing here puts shm buffers.
    conf.insert_json5("transport/shared_memory/enabled", "false")
    return conf


def open_session(settings: SessionSettings | None = None) -> zenoh.Session:
    """Open a session; use it in ``with``."""
    try:
        return zenoh.open(make_config(settings or SessionSettings()))
    except zenoh.ZError as exc:
        raise TransportError(f"cannot open Zenoh session: {exc}") from exc
