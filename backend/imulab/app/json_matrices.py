"""JSON bodies whose large matrices of numbers are parsed straight into numpy arrays.

A calibration body is mostly matrices of samples (``[[ax, ay, az], ...]``: a
six-face body is 12 000 rows, a rate-table body 48 000). Parsed as JSON they
become one Python list per row and one float object per number, which the
validation then walks again and the request finally frees: most of what a
calibration POST costs the server. Here each such matrix is cut out of the
body before the parse and read as one flat list of numbers (orjson, which
checks every number against the JSON grammar exactly as it would in place),
and becomes one (rows, width) float64 array; the rest of the body (the
"skeleton": units, rates, labels, a placeholder per matrix) is parsed as
usual, so the validation sees the same document with arrays where the lists
were.

A span is taken only when it is certainly a JSON array of equally long arrays
of numbers, at least :data:`MIN_BYTES` long: ``[`` then rows ``[n, ..., n]``
separated by commas, then ``]``, with nothing but number characters, commas
and whitespace inside. Anything else (a ragged row, a ``true``, a string, a
nesting deeper than two, a span inside a string) is left in the skeleton and
parsed and validated as before, with the same answers and the same error
messages. The values are bit for bit those of a plain parse (the same parser
reads the same digits); the schema's ``Samples`` type accepts the arrays
(:data:`imulab.app.calibrations.schemas.Samples`).
"""

from __future__ import annotations

import re
import secrets

import numpy as np
import orjson

from . import strict_json
from .strict_json import StrictJSONRoute

#: Matrices shorter than this stay in the skeleton (cutting them out would save nothing).
MIN_BYTES = 4096

#: The opening of a matrix: two brackets, then a number (so ``[[[`` matches at its innermost pair).
_OPEN = re.compile(rb"\[\s*\[(?=\s*[-0-9])")
_CLOSE = re.compile(rb"\]\s*\]")
#: Bytes a matrix of JSON numbers can hold.
_MATRIX_BYTES = b"0123456789.eE+-,[] \t\r\n"
_BRACKETS_TO_SPACES = bytes.maketrans(b"[]", b"  ")
_COMMA, _LBRACKET, _RBRACKET = 44, 91, 93


def matrix(span: bytes) -> np.ndarray | None:
    """``span`` (``[[...], ...]``) as a (rows, width) float64 array, or None if it is anything else.

    The rows are found from the brackets and their widths from the commas
    inside each (numpy, one pass); the numbers are then read as one flat JSON
    list ``[n, n, ...]`` (brackets turned into spaces, so that two numbers
    never run together), whose grammar orjson checks: a missing or doubled
    comma, an empty row or a malformed number makes that list invalid, and
    the span is left to the ordinary parse.
    """
    if span.translate(None, _MATRIX_BYTES):  # a quote, a letter, a brace: not a matrix of numbers
        return None
    b = np.frombuffer(span, dtype=np.uint8)
    opens, closes = np.flatnonzero(b == _LBRACKET), np.flatnonzero(b == _RBRACKET)
    rows = len(opens) - 1
    if rows < 1 or len(closes) != rows + 1 or opens[0] != 0 or closes[-1] != len(span) - 1:
        return None
    row_open, row_close = opens[1:], closes[:-1]
    if not (np.all(row_open < row_close) and np.all(row_close[:-1] < row_open[1:])):
        return None  # a row inside a row
    commas = np.flatnonzero(b == _COMMA)
    per_row = np.searchsorted(commas, row_close) - np.searchsorted(commas, row_open)
    width = int(per_row[0]) + 1
    if np.any(per_row != width - 1):
        return None  # ragged
    try:
        flat = orjson.loads(b"[" + span.translate(_BRACKETS_TO_SPACES) + b"]")
        values = np.array(flat, dtype=np.float64)
    except (orjson.JSONDecodeError, TypeError, ValueError, OverflowError):
        return None
    if values.shape != (rows * width,):
        return None
    return values.reshape(rows, width)


def _cut(body: bytes, marker: str) -> tuple[bytes, list[np.ndarray]]:
    """The body with every matrix replaced by the JSON string ``marker + index``, and the matrices.

    ``marker`` starts with NUL, written ``\\u0000`` in the skeleton. Each
    search goes on after the span it tried (taken or not), so a body is read
    once, whatever it holds.
    """
    pieces, arrays, pos = [], [], 0
    escaped = marker.replace("\x00", "\\u0000").encode()
    while (m := _OPEN.search(body, pos)) is not None:
        end = _CLOSE.search(body, m.end() - 1)
        if end is None:
            break
        a = matrix(body[m.start():end.end()]) if end.end() - m.start() >= MIN_BYTES else None
        if a is not None:
            pieces += [body[pos:m.start()], b'"%s%d"' % (escaped, len(arrays))]
            arrays.append(a)
        else:
            pieces.append(body[pos:end.end()])
        pos = end.end()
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
