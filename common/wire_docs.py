"""Render the wire contract's schemas as JSON (docs/wire-schemas.json); a test keeps it current.

    python -m progvlm.common.wire_docs > docs/wire-schemas.json
"""

from __future__ import annotations

import json
import sys
from typing import Any

from progvlm.common.actions import CATALOG_VERSION, tool_schemas
from progvlm.common.messages import MESSAGE_TYPES


def contract() -> dict[str, Any]:
    return {
        "envelope": {"schema": "str", "version": "int", "seq": "uint63", "stamp_ns": "uint63", "body": "map"},
        "body": "map of the schema's fields; a field equal to its default is left out (take the default from here)",
        "fixed_arrays": "msgpack float arrays: a vector [x, y, z], a matrix its rows (row-major), "
        "a covariance its upper triangle [xx, xy, xz, yy, yz, zz]",
        "ndarray_ext": {"code": 1, "data": "msgpack [dtype_str, shape list[int], raw bytes C-order little-endian]"},
        "schemas": {
            cls.SCHEMA: {
                "version": cls.VERSION,
                "floats": "float32" if cls.WIRE_FLOAT32 else "float64",
                "body": cls.model_json_schema(mode="validation"),
            }
            for cls in MESSAGE_TYPES
        },
        "action_catalogue": {"version": CATALOG_VERSION, "functions": tool_schemas()},
    }


def render() -> str:
    return json.dumps(contract(), indent=1, sort_keys=True) + "\n"


if __name__ == "__main__":
    sys.stdout.write(render())
