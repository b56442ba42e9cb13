"""Turn decoded messages and raw payloads into JSON-friendly dicts (for tap and logs)."""

from __future__ import annotations

import base64
import json
from typing import Any

import numpy as np
from progvlm.common import codec
from progvlm.common.errors import DecodeError
from progvlm.common.messages import Message


def _plain(obj: Any, float32: bool = False) -> Any:
    if float32 and type(obj) is float:
        # The shortest decimal that is the same float32 (0.3, not 0.30000001192092896).
        return float(np.format_float_positional(np.float32(obj), unique=True, trim="-"))
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist(), float32)
    if isinstance(obj, bytes):
        return {"bytes_b64": base64.b64encode(obj).decode("ascii")} if len(obj) <= 64 else {"bytes": len(obj)}
    if isinstance(obj, dict):
        return {str(k): _plain(v, float32) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v, float32) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def message_view(msg: Message) -> dict[str, Any]:
    """``{"schema", "version", "seq", "stamp_ns", "body"}`` with arrays as nested lists (a float32
    message's floats as their shortest float32 decimals)."""
    body = msg.model_dump(mode="python", exclude={"seq", "stamp_ns"})
    return {"schema": msg.SCHEMA, "version": msg.VERSION, "seq": msg.seq, "stamp_ns": msg.stamp_ns,
            "body": _plain(body, msg.WIRE_FLOAT32)}


def payload_view(key: str, payload: bytes) -> dict[str, Any]:
    """Decode one payload for display; a bad payload gives an ``error`` entry, never an exception."""
    try:
        msg = codec.decode(payload)
    except DecodeError as exc:
        return {"key": key, "error": type(exc).__name__, "detail": str(exc), "bytes": len(payload)}
    return {"key": key, **message_view(msg)}


def dumps(view: dict[str, Any]) -> str:
    return json.dumps(view, separators=(",", ":"), allow_nan=False, default=str)
