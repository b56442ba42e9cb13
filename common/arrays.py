"""Numpy array field types for pydantic models, in two kinds.

**Fixed** small float arrays (``Vec3``, ``Vec6``, ``Vec7``, ``Mat3``, ``Mat4``, the
symmetric ``Cov3``) are float64 ndarrays in Python and plain msgpack float
arrays on the wire: a vector as ``[x, y, z]``, a matrix as its rows
``[[...], [...]]``, a symmetric 3×3 as its upper triangle
``[xx, xy, xz, yy, yz, zz]``. pydantic-core checks the length and that every
value is finite (error type ``finite_number``) before one Python call turns the
list into an array (strict floats: ints and numpy scalars pass, strings and
bools do not); the ``...f`` variants (``Vec3f``, ``Mat4f``, ``Cov3f``) also
bound every value to the float32 range, for messages that travel as float32
(``Message.WIRE_FLOAT32``).

**Array** ``Array(shape, dtype)`` is any-shape (``None`` in a shape means any
length) and travels as the codec's ndarray extension (raw bytes, for big
arrays); non-finite values are rejected with the error type ``non_finite``.
"""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from pydantic import GetPydanticSchema, PlainSerializer, PlainValidator, SerializationInfo, WithJsonSchema
from pydantic_core import PydanticCustomError, core_schema

NON_FINITE = "non_finite"
FLOAT32_MAX = float(np.finfo(np.float32).max)
"""The largest float32: a float64 value at most this big never becomes infinity as float32."""

_TRIU = (0, 1, 2, 4, 5, 8)
"""Flat row-major indices of a 3×3 matrix's upper triangle: xx, xy, xz, yy, yz, zz."""


# --- fixed: native msgpack float arrays, validated by pydantic-core ----------------------------------


def _tolist(arr: Any) -> Any:
    # A value set with model_copy(update=...) skips validation and may be a list or any array-like.
    return arr.tolist() if type(arr) is np.ndarray else np.asarray(arr, dtype=np.float64).tolist()


def _sym_to_wire(arr: Any) -> list[float]:
    flat: list[float] = np.asarray(arr, dtype=np.float64).ravel().tolist()
    return [flat[i] for i in _TRIU]


def _sym_from_value(value: list[Any]) -> np.ndarray:
    if len(value) == 6:  # the wire form, the upper triangle
        a, b, c, d, e, f = value
        return np.array((a, b, c, b, d, e, c, e, f)).reshape(3, 3)
    mat = np.array(value)
    if not np.allclose(mat, mat.T, rtol=1e-6, atol=1e-12 * float(np.abs(mat).max())):
        raise PydanticCustomError("not_symmetric", "a covariance must be symmetric, got {m}", {"m": str(mat.tolist())})
    sym: np.ndarray = (mat + mat.T) * 0.5
    return sym


def _float_items(float32: bool) -> core_schema.FloatSchema:
    if float32:
        return core_schema.float_schema(strict=True, allow_inf_nan=False, ge=-FLOAT32_MAX, le=FLOAT32_MAX)
    return core_schema.float_schema(strict=True, allow_inf_nan=False)


def _nested(shape: tuple[int, ...], items: core_schema.CoreSchema) -> core_schema.CoreSchema:
    out = items
    for dim in reversed(shape):
        out = core_schema.list_schema(out, min_length=dim, max_length=dim)
    return out


def _json_items(shape: tuple[int, ...], float32: bool) -> dict[str, Any]:
    items: dict[str, Any] = {"type": "number"}
    if float32:
        items.update(minimum=-FLOAT32_MAX, maximum=FLOAT32_MAX)
    for dim in reversed(shape):
        items = {"type": "array", "items": items, "minItems": dim, "maxItems": dim}
    return items


def Fixed(shape: tuple[int, ...], *, float32: bool = False) -> Any:  # noqa: N802
    """A float64 ndarray field of fixed ``shape``; a plain (nested) msgpack float array on the wire."""
    inner = _nested(shape, _float_items(float32))
    schema = core_schema.no_info_after_validator_function(  # np.array of the checked (nested) list: float64
        np.array, inner, serialization=core_schema.plain_serializer_function_ser_schema(_tolist)
    )
    return Annotated[np.ndarray, GetPydanticSchema(lambda _tp, _h: schema), WithJsonSchema(_json_items(shape, float32))]


def Symmetric3(*, float32: bool = False) -> Any:  # noqa: N802
    """A symmetric 3×3 float64 ndarray (a covariance); its upper triangle ``[xx, xy, xz, yy, yz, zz]`` on the wire.

    Accepts the 3×3 matrix (symmetric to 1e-6 relative, then averaged with its transpose) or the
    six upper-triangle values."""
    items = _float_items(float32)
    inner = core_schema.union_schema([_nested((6,), items), _nested((3, 3), items)], mode="left_to_right")
    schema = core_schema.no_info_after_validator_function(
        _sym_from_value, inner, serialization=core_schema.plain_serializer_function_ser_schema(_sym_to_wire)
    )
    json_schema = _json_items((6,), float32)
    json_schema["description"] = "symmetric 3x3 as its upper triangle, row-major: xx, xy, xz, yy, yz, zz"
    return Annotated[np.ndarray, GetPydanticSchema(lambda _tp, _h: schema), WithJsonSchema(json_schema)]


Vec3 = Fixed((3,))
Vec6 = Fixed((6,))
Vec7 = Fixed((7,))
Mat3 = Fixed((3, 3))
Mat4 = Fixed((4, 4))
Vec3f = Fixed((3,), float32=True)
Mat4f = Fixed((4, 4), float32=True)
Cov3f = Symmetric3(float32=True)


# --- any shape: the codec's ndarray extension, validated in Python -------------------------------------


def _make_validator(shape: tuple[int | None, ...], dtype: str, finite: bool) -> Any:
    np_dtype = np.dtype(dtype)

    def validate(value: Any) -> np.ndarray:
        try:
            arr = np.asarray(value)
        except Exception as exc:  # noqa: BLE001 - any conversion failure is a validation error
            raise PydanticCustomError("array_type", "cannot convert to an array: {err}", {"err": str(exc)}) from None
        if arr.dtype == object or (arr.dtype.kind not in "biuf"):
            raise PydanticCustomError("array_type", "expected a numeric array, got dtype {d}", {"d": str(arr.dtype)})
        if arr.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, arr.shape, strict=False)):
            raise PydanticCustomError(
                "array_shape", "expected shape {want}, got {got}", {"want": str(shape), "got": str(arr.shape)}
            )
        if np_dtype.kind == "f" and arr.dtype.kind in "biu" or np_dtype.kind == arr.dtype.kind:
            arr = arr.astype(np_dtype, copy=False)
        else:
            raise PydanticCustomError(
                "array_dtype", "expected dtype {want}, got {got}", {"want": str(np_dtype), "got": str(arr.dtype)}
            )
        if finite and np_dtype.kind == "f" and not np.all(np.isfinite(arr)):
            raise PydanticCustomError(NON_FINITE, "array holds NaN or infinity")
        return arr

    return validate


def _serialize(arr: np.ndarray, info: SerializationInfo) -> Any:
    return arr.tolist() if info.mode == "json" else arr


def Array(shape: tuple[int | None, ...], dtype: str = "float64", finite: bool = True) -> Any:  # noqa: N802
    """An ndarray field of ``shape`` and ``dtype`` that travels as the codec's ndarray extension (big arrays)."""
    items: dict[str, Any] = {"type": "number"}
    for dim in reversed(shape):
        items = {"type": "array", "items": items}
        if dim is not None:
            items["minItems"] = items["maxItems"] = dim
    return Annotated[
        np.ndarray,
        PlainValidator(_make_validator(shape, dtype, finite)),
        PlainSerializer(_serialize, when_used="json"),
        WithJsonSchema(items),
    ]
