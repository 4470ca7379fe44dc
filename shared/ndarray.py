"""numpy arrays on the wire: raw little-endian bytes + dtype + shape (ARCHITECTURE §3).

A pydantic field type, ``NdArray``, accepts either a numpy array or the wire dict
``{"dtype": "<f4", "shape": [d], "data": b"..."}`` and serialises back to the dict, so a
message model holds real arrays while the codec only ever sees plain msgpack types.
"""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from pydantic import PlainSerializer, PlainValidator

#: dtypes allowed on the bus; anything else (objects, strings, big-endian) is refused.
ALLOWED_DTYPES = frozenset({"<f4", "<f2", "<f8", "|u1", "<u2", "<i4", "<i8", "|i1", "|b1"})
MAX_DIMS = 4


def _dtype_name(dtype: np.dtype) -> str:
    """Little-endian name of a dtype ('>f4' and '=f4' both become '<f4')."""
    return np.dtype(dtype).newbyteorder("<").str


def array_to_wire(array: np.ndarray) -> dict[str, Any]:
    """Array → ``{"dtype", "shape", "data"}`` with little-endian C-contiguous bytes."""
    arr = np.asarray(array)
    name = _dtype_name(arr.dtype)
    if name not in ALLOWED_DTYPES:
        raise ValueError(f"dtype {arr.dtype} cannot travel on the bus; allowed: {sorted(ALLOWED_DTYPES)}")
    arr = np.ascontiguousarray(arr, dtype=np.dtype(name))
    return {"dtype": name, "shape": list(arr.shape), "data": arr.tobytes()}


def array_from_wire(value: Any) -> np.ndarray:
    """Wire dict (or an array) → read-only numpy array, checking dtype, shape and byte count."""
    if isinstance(value, np.ndarray):
        return value
    if not isinstance(value, dict) or set(value) != {"dtype", "shape", "data"}:
        raise ValueError("array must be a map with exactly the keys dtype, shape, data")
    dtype, shape, data = value["dtype"], value["shape"], value["data"]
    if not isinstance(dtype, str) or dtype not in ALLOWED_DTYPES:
        raise ValueError(f"array dtype {dtype!r} is not allowed; allowed: {sorted(ALLOWED_DTYPES)}")
    if (
        not isinstance(shape, (list, tuple))
        or len(shape) > MAX_DIMS
        or not all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape)
    ):
        raise ValueError(f"array shape {shape!r} must be a list of at most {MAX_DIMS} non-negative ints")
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ValueError("array data must be bytes")
    expected = int(np.prod(shape, dtype=np.int64)) * np.dtype(dtype).itemsize
    if len(data) != expected:
        raise ValueError(f"array data has {len(data)} bytes, shape {list(shape)} of {dtype} needs {expected}")
    return np.frombuffer(bytes(data), dtype=np.dtype(dtype)).reshape(shape)


NdArray = Annotated[
    np.ndarray,
    PlainValidator(array_from_wire),
    PlainSerializer(array_to_wire, return_type=dict),
]
