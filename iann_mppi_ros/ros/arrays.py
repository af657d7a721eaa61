"""Fast conversion between numpy arrays and numeric sequence fields of ROS messages.

rosidl's Python messages store unbounded numeric sequences (e.g. ``float32[] states``) as
``array.array``. Assigning a numpy array or a list makes the generated setter check every
element in Python, which costs milliseconds for a [1500, 8, 4] float32 payload. These helpers
go through the buffer protocol instead: one contiguous copy in, a zero-copy view out.
(rclpy's own conversion then copies ``array.array`` fields with memcpy, not per element.)

Messages carry flat data plus an explicit shape field (e.g. ``PredictBatch`` has
``ego_futures_shape`` / ``ego_futures``), so :func:`array_to_msg_field` returns the shape of
what it stored and :func:`msg_field_to_array` takes the shape to restore.
"""

from __future__ import annotations

import array
import math
from collections.abc import Sequence
from typing import Any

import numpy as np


def _field_dtype(current: Any, field: str) -> np.dtype:
    if isinstance(current, array.array):
        dtype = np.dtype(current.typecode)
        if dtype.itemsize != current.itemsize:  # platform-dependent C types such as 'l'
            raise TypeError(f"field {field!r}: typecode {current.typecode!r} has no numpy twin")
        return dtype
    if isinstance(current, np.ndarray):  # fixed-size and bounded arrays are numpy already
        return current.dtype
    raise TypeError(f"field {field!r} is not a numeric sequence (got {type(current).__name__})")


def _cast(values: Any, dtype: np.dtype, field: str) -> np.ndarray:
    src = np.asarray(values)
    if src.dtype == dtype:
        return np.ascontiguousarray(src)
    if dtype.kind in "iu":
        if src.size == 0:
            return np.zeros(src.shape, dtype=dtype)
        if src.dtype.kind not in "iub":
            raise TypeError(f"field {field!r} holds {dtype} but got {src.dtype} values")
        info = np.iinfo(dtype)
        if int(src.min()) < info.min or int(src.max()) > info.max:
            raise ValueError(f"field {field!r}: values out of range for {dtype}")
    elif dtype.kind == "f" and src.dtype.kind not in "iubf":
        raise TypeError(f"field {field!r} holds {dtype} but got {src.dtype} values")
    return np.ascontiguousarray(src, dtype=dtype)


def array_to_msg_field(msg: Any, field: str, values: Any) -> tuple[int, ...]:
    """Store ``values`` (any shape; flattened row-major) in the numeric sequence ``msg.field``.

    The element type follows the field's declaration (float32[] -> float32, uint32[] ->
    uint32, ...). Floats are cast to the field's precision; integers must fit the field's
    range (ValueError otherwise) and floats are refused for integer fields (TypeError).
    Returns the shape of ``values`` so the caller can fill the matching ``*_shape`` field.
    """
    current = getattr(msg, field)
    dtype = _field_dtype(current, field)
    data = _cast(values, dtype, field)
    if isinstance(current, np.ndarray):
        setattr(msg, field, data.reshape(-1))
    else:
        # One copy, straight from the array's buffer (not tobytes() and then a second copy).
        stored = array.array(current.typecode)
        stored.frombytes(memoryview(data.reshape(-1)).cast("B"))
        setattr(msg, field, stored)
    return tuple(int(n) for n in data.shape)


def msg_field_to_array(
    msg: Any, field: str, shape: Sequence[int] | None = None, *, copy: bool = False
) -> np.ndarray:
    """Return the numeric sequence ``msg.field`` as a numpy array of ``shape`` (flat if None).

    Without ``copy`` the result is a view sharing memory with the message (no per-element
    work); pass ``copy=True`` when the array must outlive or be independent of the message.
    Raises ValueError when the number of elements does not match ``shape``.
    """
    current = getattr(msg, field)
    dtype = _field_dtype(current, field)
    flat = current if isinstance(current, np.ndarray) else np.frombuffer(current, dtype=dtype)
    if shape is not None:
        shape = tuple(int(n) for n in shape)
        if any(n < 0 for n in shape) or math.prod(shape) != flat.size:
            raise ValueError(
                f"field {field!r} has {flat.size} elements, which does not fit shape {shape}"
            )
        flat = flat.reshape(shape)
    return flat.copy() if copy else flat
