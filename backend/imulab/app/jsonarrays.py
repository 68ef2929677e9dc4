"""Large JSON arrays of numbers -> float64 numpy arrays, without a Python object per number.

One owner of the concept, two entries:

* In the body, before the parse (:class:`Parsed`, :class:`MatrixJSONRoute`):
  a calibration body is mostly matrices of samples (``[[ax, ay, az], ...]``:
  a six-face body is 12 000 rows, a rate-table body 48 000, a replay 60 000
  rows of 7). Parsed as JSON they become one Python list per row and one float
  object per number, which the validation then walks again and the request
  finally frees: most of what such a POST costs the server. Here each matrix
  is cut out of the body before the parse and read by one compiled pass
  (:mod:`imulab.core.fastjson`: the JSON grammar checked, each number written
  straight into one (rows, width) float64 array); the rest of
  the body (the "skeleton": units, rates, labels, a placeholder per matrix) is
  parsed as usual, so the validation sees the same document with arrays where
  the lists were.
* In the validation (:func:`rows_to_array`, :func:`float_rows`): rows that are
  still lists (a small body, a span the cut left alone) are checked and
  flattened in C loops (``set(map(...))``, ``np.fromiter``), and only walked in
  Python to name the first bad row; an array from the cut passes with a shape
  check. :func:`csv_rows` reads a CSV of plain numbers through the same parser.

A span is cut only when it is certainly a JSON array of equally long arrays of
numbers, at least :data:`MIN_BYTES` long: ``[`` then rows ``[n, ..., n]``
separated by commas, then ``]``, with nothing but number characters, commas
and whitespace inside. Anything else (a ragged row, a ``true``, a string, a
nesting deeper than two, a span inside a string) is left in the skeleton and
parsed and validated as before, with the same answers and the same error
messages. The values are bit for bit those of a plain parse (each the double
nearest its decimal). Values in lists convert as pydantic's lax floats do (a
number, a numeric string, a boolean); NaN and infinities are refused.
"""

from __future__ import annotations

import itertools
import re
import secrets
from typing import Annotated, Any

import numpy as np
import orjson
from pydantic import PlainSerializer, PlainValidator, WithJsonSchema

from ..core import fastjson
from . import strict_json
from .strict_json import StrictJSONRoute

#: Matrices shorter than this stay in the skeleton (cutting them out would save nothing).
MIN_BYTES = 4096

#: The opening of a matrix: two brackets, then a number (so ``[[[`` matches at its innermost pair).
_OPEN = re.compile(rb"\[\s*\[(?=\s*[-0-9])")
_CLOSE = re.compile(rb"\]\s*\]")


def _cut(body: bytes, marker: str) -> tuple[bytes, list[np.ndarray]]:
    """The body with every matrix replaced by the JSON string ``marker + index``, and the matrices.

    Each matrix is read where it starts by one compiled pass
    (:func:`imulab.core.fastjson.read_matrix`: the grammar checked (RFC 8259
    numbers, equally long rows, no nesting), the doubles nearest the decimals,
    the bits orjson gives), which also finds its end; anything else (a
    string, a ``true``, a ragged row, a malformed number) is left to the
    ordinary parse up to the next ``]]``. ``marker`` starts with NUL, written
    ``\\u0000`` in the skeleton. Each search goes on after the span it tried
    (taken or not), so a body is read once, whatever it holds.
    """
    pieces, arrays, pos = [], [], 0
    escaped = marker.replace("\x00", "\\u0000").encode()
    buf, scratch = np.frombuffer(body, dtype=np.uint8), np.empty(len(body) // 2 + 1)
    while (m := _OPEN.search(body, pos)) is not None:
        a, end = fastjson.read_matrix(body, buf, m.start(), scratch)
        if a is not None and end - m.start() >= MIN_BYTES:
            pieces += [body[pos:m.start()], b'"%s%d"' % (escaped, len(arrays))]
            arrays.append(a)
        else:
            if a is None:
                close = _CLOSE.search(body, m.end() - 1)
                if close is None:
                    break
                end = close.end()
            pieces.append(body[pos:end])
        pos = end
    pieces.append(body[pos:])
    return b"".join(pieces), arrays


def _put(node, marker: str, arrays: list[np.ndarray]) -> int:
    """Replace the placeholders in the parsed skeleton by their arrays; how many were replaced."""
    n = 0
    items = node.items() if isinstance(node, dict) else enumerate(node)
    for k, v in list(items):
        if type(v) is str:
            if v.startswith(marker):
                node[k] = arrays[int(v[len(marker):])]
                n += 1
        elif type(v) in (dict, list):
            n += _put(v, marker, arrays)
    return n


class Parsed:
    """A body cut into its skeleton and matrices: :meth:`duplicate_key` and :meth:`value`.

    Where the cut does not give a valid document with every placeholder in a
    place of its own (a matrix inside a string, say), the body is kept whole
    and parsed as before.
    """

    def __init__(self, body: bytes):
        self.body, self.skeleton, self.doc = body, body, None
        if len(body) < MIN_BYTES:
            return
        marker = f"\x00matrix-{secrets.token_hex(8)}-"  # no client can guess it
        skeleton, arrays = _cut(body, marker)
        if not arrays:
            return
        try:
            doc = orjson.loads(skeleton)
        except orjson.JSONDecodeError:
            return
        if type(doc) in (dict, list) and _put(doc, marker, arrays) == len(arrays):
            self.skeleton, self.doc = skeleton, doc

    def duplicate_key(self):
        """:func:`strict_json.duplicate_key_error` of the body (scanned on the skeleton: the matrices hold no keys)."""
        return strict_json.duplicate_key_error(self.skeleton)

    def value(self):
        """The parsed body, with the matrices as arrays."""
        return self.doc if self.doc is not None else strict_json.loads(self.body)


class MatrixJSONRoute(StrictJSONRoute):
    """Routes whose bodies carry sample matrices: parsed by :class:`Parsed`."""

    body_parser = Parsed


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
