"""Rows of plain decimal numbers (a capture CSV's body) to a float array, in one compiled pass.

An hour of 200 Hz samples is 720,000 lines of 7 numbers (65 MB). ``numpy.loadtxt``
reads it in ~1.3 s of CPU, the JSON parser route (lines joined into ``[[...]]``
for orjson) in ~2.4 s, ``pandas.read_csv``'s C engine in ~0.26 s (pandas is not
a dependency). This kernel reads it in ~0.15 s (bench/replay_upload_stages.py).

Exactness: each number is read as an integer mantissa m and a power of ten e
(``[+-]digits[.digits][(e|E)[+-]digits]``); when m <= 2^53 and |e| <= 22 both m
and 10^|e| are exact doubles and the value is ``m * 10^e`` or ``m / 10^-e``, one
correctly rounded operation: the double nearest the decimal (Clinger, "How to
read floating point numbers accurately", PLDI 1990, the fast path every strtod
takes), so the same bits as ``float()``. The few well-formed numbers off that
path (over 15 significant digits, tiny or huge exponents) are read afterwards
by ``float()`` (at most one value in 64). Anything else (``nan``, spaces, blank
lines inside, a ragged row) is refused, and the caller's general reader
(``numpy.loadtxt``) reads the file and names what is wrong.
"""

from __future__ import annotations

import numba
import numpy as np

from .decimal_scan import exponent

__all__ = ["parse_rows", "warm_up"]

#: 10^0 .. 10^22, every one an exact double.
_POW10 = np.array([10.0**k for k in range(23)])
_MAX_EXACT = 2**53

_OK, _REFUSED = 0, 1


@numba.njit(cache=True, nogil=True)
def _parse(buf, width, out, slow):  # pragma: no cover - compiled
    """Fill ``out`` (rows, width) from ``buf`` (uint8); returns (rows read, status, byte offset, slow count).

    A well-formed number off the fast path (over 18 significant digits, |e| > 22 with m > 2^53...) gets
    its (row, column, start, end) in ``slow`` for :func:`float` to read; more than ``len(slow)`` refuse."""
    n = buf.size
    i = 0
    row = 0
    k = 0
    while i < n:
        if buf[i] == 10 or buf[i] == 13:  # a blank line: only trailing ones are accepted
            j = i
            while j < n and (buf[j] == 10 or buf[j] == 13):
                j += 1
            if j < n:
                return row, _REFUSED, i, k
            return row, _OK, n, k
        if row >= out.shape[0]:
            return row, _REFUSED, i, k
        for col in range(width):
            neg = False
            c = buf[i] if i < n else 0
            if c == 45 or c == 43:  # - +
                neg = c == 45
                i += 1
            start = i - 1 if neg or c == 43 else i
            m = 0
            e = 0
            digits = 0
            sig = 0
            while i < n and 48 <= buf[i] <= 57:
                if sig < 19:
                    m = m * 10 + (buf[i] - 48)
                else:
                    e += 1  # beyond int64: only the slow path below reads this value
                digits += 1
                if m > 0:
                    sig += 1
                i += 1
            if i < n and buf[i] == 46:  # .
                i += 1
                while i < n and 48 <= buf[i] <= 57:
                    if sig < 19:
                        m = m * 10 + (buf[i] - 48)
                        e -= 1
                    digits += 1
                    if m > 0:
                        sig += 1
                    i += 1
            if digits == 0:
                return row, _REFUSED, i, k
            i, x, ok = exponent(buf, i, n)  # a huge exponent leaves the fast path below: float() reads it
            if not ok:
                return row, _REFUSED, i, k
            e += x
            if m == 0:
                out[row, col] = -0.0 if neg else 0.0
            elif sig <= 18 and m <= _MAX_EXACT and -22 <= e <= 22:
                v = m * _POW10[e] if e >= 0 else m / _POW10[-e]
                out[row, col] = -v if neg else v
            else:
                if k >= slow.shape[0]:
                    return row, _REFUSED, i, k
                slow[k, 0], slow[k, 1], slow[k, 2], slow[k, 3] = row, col, start, i
                k += 1
            if col < width - 1:
                if i >= n or buf[i] != 44:  # ,
                    return row, _REFUSED, i, k
                i += 1
        if i < n and buf[i] == 13:
            i += 1
        if i < n:
            if buf[i] != 10:
                return row, _REFUSED, i, k
            i += 1
        row += 1
    return row, _OK, n, k


def parse_rows(body: bytes, width: int) -> np.ndarray | None:
    """``body`` (lines of ``width`` comma-separated decimals, no header) as an ``(n, width)`` float64 array,
    each value the double nearest its decimal; None for anything else (the caller's general reader then
    reads it and says what is wrong)."""
    buf = np.frombuffer(body, dtype=np.uint8)
    out = np.empty((body.count(b"\n") + 1, width))
    slow = np.empty((max(64, out.size // 64), 4), dtype=np.int64)
    rows, status, _, k = _parse(buf, width, out, slow)
    if status != _OK or rows == 0:
        return None
    for r, c, a, b in slow[:k].tolist():  # the few values off the fast path: Python's exact float()
        out[r, c] = float(body[a:b])
    return out[:rows]


def warm_up() -> None:
    """Compile (or load from the on-disk cache) the kernel (``make setup`` runs it)."""
    parse_rows(b"0.005,-1.5e-3,9.80665\n", 3)
