"""JSON rows of numbers -> float arrays, inside the request's validation.

A replay body carries 60,000 rows of 7 numbers for a 300 s drive at 200 Hz.
Validated as ``list[list[float]]`` pydantic visits each of the 420,000 values,
and the service then copies the lists into an array. :func:`float_rows` is a
pydantic type that takes the parsed JSON lists (orjson, strict_json.py) to an
``(n, width)`` float64 array in one pass of C loops (type and length checks
with ``set(map(...))``, the values with ``np.fromiter``), and only walks the
rows in Python to name the first bad one when something is wrong. Its OpenAPI
schema stays an array of arrays of numbers.

Values convert as pydantic's lax floats do (a number, a numeric string, a
boolean); anything else names its row and value. NaN and infinities (the
standard library parser's ``NaN`` literals) are refused.
"""

from __future__ import annotations

import itertools
from typing import Annotated, Any

import numpy as np
from pydantic import PlainSerializer, PlainValidator, WithJsonSchema

def _first_bad_row(rows: list, width: int) -> str:
    """Where and why ``rows`` is not a list of ``width``-long lists of numbers (the slow path: errors only)."""
    for i, row in enumerate(rows):
        if type(row) is not list:
            return f"row {i} is not a list of {width} numbers"
        if len(row) != width:
            return f"row {i} has {len(row)} values; every row needs {width}"
        for j, v in enumerate(row):
            try:
                float(v)
            except (TypeError, ValueError):
                return f"row {i}, value {j} ({str(v)[:20]!r}) is not a number"
    return "the rows could not be read as numbers"


def rows_to_array(rows: Any, width: int) -> np.ndarray:
    """``rows`` (a JSON list of ``width``-long lists of numbers) -> an ``(n, width)`` float64 array.

    Raises
    ------
    ValueError
        Naming the first bad row, or the count of non-finite values and the first row holding one.
    """
    if isinstance(rows, np.ndarray):
        a = np.asarray(rows, dtype=float)
        if a.ndim != 2 or a.shape[1] != width:
            raise ValueError(f"expected rows of {width} numbers, got an array of shape {a.shape}")
    elif type(rows) is not list:
        raise ValueError(f"expected a list of rows of {width} numbers ([[...], ...])")
    elif not rows:
        return np.empty((0, width))
    else:
        if set(map(type, rows)) != {list} or set(map(len, rows)) != {width}:
            raise ValueError(_first_bad_row(rows, width))
        try:
            a = np.fromiter(itertools.chain.from_iterable(rows), dtype=float, count=len(rows) * width)
        except OverflowError:
            raise ValueError("a value is too large for a 64-bit float") from None
        except (TypeError, ValueError):
            raise ValueError(_first_bad_row(rows, width)) from None
        a = a.reshape(len(rows), width)
    bad = ~np.isfinite(a)
    if bad.any():
        row = int(np.argwhere(bad)[0][0])
        raise ValueError(f"{int(bad.sum())} value(s) are NaN or infinite (first in row {row}); drop those samples "
                         "or retake the capture")
    return a


def float_rows(width: int, *, min_rows: int = 0):
    """A pydantic field type: JSON rows of ``width`` numbers, validated into an ``(n, width)`` float64 array
    (serialized back as lists of lists)."""

    def validate(value):
        a = rows_to_array(value, width)
        if len(a) < min_rows:
            raise ValueError(f"need at least {min_rows} rows, got {len(a)}")
        return a

    schema = {"type": "array", "items": {"type": "array", "items": {"type": "number"},
                                         "minItems": width, "maxItems": width}}
    if min_rows:
        schema["minItems"] = min_rows
    return Annotated[Any, PlainValidator(validate), PlainSerializer(lambda a: np.asarray(a).tolist()),
                     WithJsonSchema(schema)]
