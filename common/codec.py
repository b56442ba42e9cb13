"""msgpack codec for wire messages.

Envelope (a msgpack map, exactly these keys)::

    {"schema": "scene_graph", "version": 2, "seq": 7, "stamp_ns": 1700000000, "body": {...}}

The body is the message's fields as plain msgpack values. A body field equal to
its documented default (docs/wire-schemas.json) is left out, and the decoder
fills it in. Small fixed-shape arrays (vectors, matrices, covariances) are plain
float arrays (see :mod:`progvlm.common.arrays`); a message with
``WIRE_FLOAT32`` packs every float as float32. A big ndarray is msgpack ExtType
code 1 whose data is itself msgpack ``[dtype_str, [dim0, dim1, ...], raw_bytes]``
with ``dtype_str`` a little-endian numpy dtype (``"<f8"``, ``"<f4"``, ``"<i4"``,
``"<i8"``, ``"|u1"``, ``"|b1"``) and ``raw_bytes`` in C order. Nothing is ever
pickled. Decoding is strict (strict pydantic validation: no string-to-number
coercion): every failure is a typed :class:`~progvlm.common.errors.DecodeError`.

Both directions run in pydantic-core and msgpack's C code: encoding is the
model's compiled serializer then one ``packb``; decoding is one ``unpackb``
then the model's compiled validator. Python code runs once per array.

:func:`decode_view` is the compiled path: msgspec decodes the envelope straight
into read-only Structs generated from the same models
(:mod:`progvlm.common.compiled`), 5-10x faster than :func:`decode`, accepting
the same payloads and raising the same errors. :func:`encode` takes a model or
a view and writes the same bytes for both; a view that was decoded from a payload
is forwarded as that payload's body under a new header
(:func:`~progvlm.common.compiled.source_body`), without encoding it again.
"""

from __future__ import annotations

import math
from typing import Any, TypeVar

import msgpack
import msgspec
import numpy as np
from progvlm.common import compiled
from progvlm.common.arrays import NON_FINITE
from progvlm.common.errors import (
    DecodeError,
    EncodeError,
    InvalidPayloadError,
    MalformedPayloadError,
    NonFiniteError,
    OversizedPayloadError,
    SchemaMismatchError,
    SchemaVersionError,
    TruncatedPayloadError,
    UnknownSchemaError,
)
from progvlm.common.messages import SCHEMAS, Message
from pydantic import ValidationError
from pydantic_core import PydanticSerializationError

M = TypeVar("M", bound=Message)

EXT_NDARRAY = 1
DEFAULT_MAX_BYTES = 16 * 2**20
ENVELOPE_KEYS = frozenset({"schema", "version", "seq", "stamp_ns", "body"})
ALLOWED_DTYPES = frozenset({"<f8", "<f4", "<f2", "<i8", "<i4", "<i2", "|i1", "<u8", "<u4", "<u2", "|u1", "|b1"})
_MAX_ARRAY_DIMS = 8
_DTYPES = {d: np.dtype(d) for d in ALLOWED_DTYPES}


_PREFIXES: dict[tuple[str, tuple[int, ...]], bytes] = {}


def _bin_header(n: int) -> bytes:
    # msgpack bin8/bin16/bin32 headers. Written by hand (with the cached prefix below) because
    # packing [dtype, shape, bytes] through msgpack.packb per small array cost more than the
    # transport itself for a scene graph; the bytes produced are exactly what packb makes.
    if n < 0x100:
        return b"\xc4" + n.to_bytes(1, "big")
    if n < 0x10000:
        return b"\xc5" + n.to_bytes(2, "big")
    return b"\xc6" + n.to_bytes(4, "big")


def _default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        arr = obj if obj.flags.c_contiguous else np.ascontiguousarray(obj)
        dtype = arr.dtype
        if dtype.byteorder == ">":
            dtype = dtype.newbyteorder("<")
            arr = arr.astype(dtype)
        key = (dtype.str, arr.shape)
        prefix = _PREFIXES.get(key)
        if prefix is None:
            if dtype.str not in ALLOWED_DTYPES:
                raise EncodeError(f"array dtype {arr.dtype} is not allowed on the wire; allowed: {sorted(ALLOWED_DTYPES)}")
            prefix = b"\x93" + msgpack.packb(dtype.str) + msgpack.packb(list(arr.shape))
            if len(_PREFIXES) < 4096:
                _PREFIXES[key] = prefix
        raw = arr.tobytes()
        return msgpack.ExtType(EXT_NDARRAY, prefix + _bin_header(len(raw)) + raw)
    if isinstance(obj, np.generic):
        return obj.item()
    raise EncodeError(f"cannot encode {type(obj).__name__}")


def _enc_hook(obj: Any) -> Any:
    # msgspec's hook for what it cannot write itself: the same ndarray extension bytes as _default.
    out = _default(obj)
    return msgspec.msgpack.Ext(out.code, out.data) if isinstance(out, msgpack.ExtType) else out


_MSGSPEC = msgspec.msgpack.Encoder(enc_hook=_enc_hook)
"""For float64 messages: msgspec writes the bytes packb writes (smallest int forms, str8/bin8 headers, maps
in insertion order) about 3x faster; packb stays for float32 messages, as msgspec has no float32 mode."""


def _ext_hook(code: int, data: bytes) -> Any:
    if code != EXT_NDARRAY:
        raise MalformedPayloadError(f"unknown msgpack extension type {code}")
    try:
        dtype_str, shape, raw = msgpack.unpackb(data, raw=False, use_list=True, strict_map_key=True)
    except (ValueError, TypeError, msgpack.UnpackException) as exc:
        raise MalformedPayloadError(f"bad ndarray extension: {exc}") from None
    dtype = _DTYPES.get(dtype_str) if isinstance(dtype_str, str) else None
    if dtype is not None and type(shape) is list and len(shape) == 1 and type(shape[0]) is int and type(raw) is bytes:
        if shape[0] * dtype.itemsize == len(raw):  # fast path: 1-D arrays, the common case
            return np.frombuffer(raw, dtype=dtype).copy()
    if not isinstance(dtype_str, str) or dtype_str not in ALLOWED_DTYPES:
        raise MalformedPayloadError(f"ndarray dtype {dtype_str!r} not allowed")
    if (
        not isinstance(shape, list)
        or len(shape) > _MAX_ARRAY_DIMS
        or not all(isinstance(n, int) and not isinstance(n, bool) and 0 <= n for n in shape)
    ):
        raise MalformedPayloadError(f"ndarray shape {shape!r} is not a list of non-negative ints")
    if not isinstance(raw, bytes):
        raise MalformedPayloadError("ndarray data is not bytes")
    dtype = np.dtype(dtype_str)
    expected = math.prod(shape) * dtype.itemsize
    if len(raw) != expected:
        raise TruncatedPayloadError(f"ndarray of shape {shape} {dtype_str} needs {expected} bytes, got {len(raw)}")
    return np.frombuffer(raw, dtype=dtype).reshape(shape).copy()


_BODY_EXCLUDE = {"seq", "stamp_ns"}
_MAP5, _BODY_KEY = b"\x85", msgpack.packb("body")
"""The envelope written around a forwarded body: a 5-key map whose first four keys msgspec packs, then "body"."""


def encode(msg: Message | msgspec.Struct, seq: int | None = None, stamp_ns: int | None = None) -> bytes:
    """Serialize ``msg`` (a model or its view) to the envelope bytes; ``seq``/``stamp_ns`` replace its own if given.

    A model and its view encode to the same bytes."""
    if isinstance(msg, msgspec.Struct):
        return _encode_view(msg, seq, stamp_ns)
    if not msg.SCHEMA:
        raise EncodeError(f"{type(msg).__name__} has no schema name")
    try:
        body = msg.__pydantic_serializer__.to_python(msg, exclude=_BODY_EXCLUDE, exclude_defaults=True)
    except PydanticSerializationError as exc:
        raise EncodeError(f"{msg.SCHEMA}: {exc}") from exc
    envelope = {
        "schema": msg.SCHEMA,
        "version": msg.VERSION,
        "seq": msg.seq if seq is None else seq,
        "stamp_ns": msg.stamp_ns if stamp_ns is None else stamp_ns,
        "body": body,
    }
    try:
        return _pack(envelope, msg.WIRE_FLOAT32)
    except (TypeError, OverflowError, ValueError, msgspec.EncodeError) as exc:
        raise EncodeError(str(exc)) from exc


def _pack(envelope: dict[str, Any], float32: bool) -> bytes:
    if not float32:
        return _MSGSPEC.encode(envelope)
    packed: bytes = msgpack.packb(envelope, default=_default, use_bin_type=True, use_single_float=True)
    return packed


def _encode_view(view: msgspec.Struct, seq: int | None, stamp_ns: int | None) -> bytes:
    try:
        cls = compiled.message_of(type(view))
    except TypeError as exc:
        raise EncodeError(str(exc)) from None
    raw = compiled.source_body(view)
    if raw is not None:  # a received view, forwarded: its body bytes as they came, under a new header
        header = _MSGSPEC.encode({
            "schema": cls.SCHEMA, "version": cls.VERSION, "seq": view.seq if seq is None else seq,  # type: ignore[attr-defined]
            "stamp_ns": view.stamp_ns if stamp_ns is None else stamp_ns,  # type: ignore[attr-defined]
        })
        return b"".join((_MAP5, header[1:], _BODY_KEY, raw))
    body = msgspec.to_builtins(view, builtin_types=(bytes,))
    own_seq, own_stamp = body.pop("seq", 0), body.pop("stamp_ns", 0)
    envelope = {
        "schema": cls.SCHEMA,
        "version": cls.VERSION,
        "seq": own_seq if seq is None else seq,
        "stamp_ns": own_stamp if stamp_ns is None else stamp_ns,
        "body": body,
    }
    return _pack(envelope, cls.WIRE_FLOAT32)


def unpack_envelope(payload: bytes | bytearray | memoryview, max_bytes: int = DEFAULT_MAX_BYTES) -> dict[str, Any]:
    """Parse and check the envelope without validating the body."""
    if len(payload) > max_bytes:
        raise OversizedPayloadError(f"payload is {len(payload)} bytes, limit {max_bytes}")
    try:
        env = msgpack.unpackb(
            bytes(payload), raw=False, ext_hook=_ext_hook, strict_map_key=True, use_list=True
        )
    except DecodeError:
        raise
    except msgpack.OutOfData:
        raise TruncatedPayloadError("payload ends before the envelope is complete") from None
    except msgpack.ExtraData:
        raise MalformedPayloadError("trailing bytes after the envelope") from None
    except (ValueError, TypeError, msgpack.UnpackException) as exc:
        # msgpack reports a cut-off stream as ValueError("Unpack failed: incomplete input")
        if "incomplete" in str(exc):
            raise TruncatedPayloadError("payload ends before the envelope is complete") from None
        raise MalformedPayloadError(f"not a msgpack envelope: {exc}") from None
    if type(env) is not dict or env.keys() != ENVELOPE_KEYS:
        keys = sorted(env) if isinstance(env, dict) else type(env).__name__
        raise MalformedPayloadError(f"envelope must be a map with keys {sorted(ENVELOPE_KEYS)}, got {keys}")
    if type(env["body"]) is not dict:
        raise MalformedPayloadError("envelope body is not a map")
    return env


def decode(
    payload: bytes | bytearray | memoryview, expected: type[M] | None = None, max_bytes: int = DEFAULT_MAX_BYTES
) -> Message:
    """Decode bytes into the message the envelope names; check it is ``expected`` if given."""
    env = unpack_envelope(payload, max_bytes)
    schema = env["schema"]
    cls = SCHEMAS.get(schema) if isinstance(schema, str) else None
    if cls is None:
        raise UnknownSchemaError(f"unknown schema {schema!r}; known: {sorted(SCHEMAS)}")
    if type(env["version"]) is not int or env["version"] != cls.VERSION:  # an ndarray's != is no bool
        raise SchemaVersionError(f"{schema} version {env['version']!r}, this build speaks {cls.VERSION}")
    if expected is not None and cls is not expected:
        raise SchemaMismatchError(f"expected {expected.SCHEMA}, got {schema}")
    data = env["body"]  # a fresh dict of this call's unpackb: ours to fill in
    if "seq" in data or "stamp_ns" in data:
        raise MalformedPayloadError("body must not repeat seq or stamp_ns")
    data["seq"], data["stamp_ns"] = env["seq"], env["stamp_ns"]
    try:
        msg: Message = cls.__pydantic_validator__.validate_python(data, strict=True)
        return msg
    except ValidationError as exc:
        kinds = {err["type"] for err in exc.errors()}
        if kinds & {NON_FINITE, "finite_number"}:
            raise NonFiniteError(f"{schema}: {_summarize(exc)}") from None
        raise InvalidPayloadError(f"{schema}: {_summarize(exc)}") from None


def decode_view(
    payload: bytes | bytearray | memoryview, expected: type[M] | None = None, max_bytes: int = DEFAULT_MAX_BYTES
) -> Any:
    """Decode into the compiled view (:mod:`progvlm.common.compiled`) of the message the envelope names, which
    must be ``expected`` if given: read-only, checked in C.

    Accepts exactly what :func:`decode` accepts and raises the same typed errors: a payload the compiled
    schema rejects (a bad one, or a valid but rare form such as a covariance sent as 3x3) goes through
    :func:`decode`, which names the error or returns the model, handed back as its view."""
    if len(payload) > max_bytes:
        raise OversizedPayloadError(f"payload is {len(payload)} bytes, limit {max_bytes}")
    view = compiled.decode(payload, expected)
    return compiled.view_of(decode(payload, expected, max_bytes)) if view is None else view


def decode_as(payload: bytes | bytearray | memoryview, expected: type[M], max_bytes: int = DEFAULT_MAX_BYTES) -> M:
    """Typed form of :func:`decode` for a stream with one schema."""
    msg = decode(payload, expected, max_bytes)
    assert isinstance(msg, expected)
    return msg


def _summarize(exc: ValidationError, limit: int = 3) -> str:
    parts = []
    for err in exc.errors()[:limit]:
        loc = ".".join(str(p) for p in err["loc"])
        parts.append(f"{loc}: {err['msg']}")
    more = exc.error_count() - limit
    return "; ".join(parts) + (f" (+{more} more)" if more > 0 else "")
