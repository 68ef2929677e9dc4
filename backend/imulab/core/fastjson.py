"""A JSON matrix of numbers (``[[n, ..., n], ...]``) to a float64 array, in one compiled pass.

A calibration body is mostly such matrices (a rate-table body: 24 of 2000 rows
of 3, 144 000 numbers in 3.2 MB). Read by a JSON parser, each number becomes a
Python float in a list before numpy copies it out: ~95 ns a number, most of
what the request's parse costs. This kernel checks the matrix's grammar
(RFC 8259 numbers, brackets, commas, whitespace; equally long rows) and writes
the doubles straight into the array: ~38 ns a number on the rate-table body
(bench/fastjson_kernel.py; orjson ~115 ns a number for the whole body), the
bytes read with single loads (:func:`_byte`, :func:`_load8`: no negative-index
fix-up, eight digits in one word) and the 128-bit product and the leading
zeros as single instructions (:func:`_mul128`, :func:`_leading_zeros`).

Exactness: each number is read as a decimal significand w (up to 19 digits)
and a power of ten q. When w <= 2^53 and |q| <= 22, ``w * 10^q`` is one
correctly rounded operation on exact doubles (Clinger, "How to read floating
point numbers accurately", PLDI 1990). Otherwise (the 16-17 digits Python's
``repr`` writes for noisy samples) w is multiplied by a 128-bit truncation of
5^q and rounded as in Eisel-Lemire (Lemire, "Number parsing at a gigabyte per
second", Software: Practice and Experience 51(8), 2021, §5-6; that the 128-bit
product always suffices for 19-digit w: Mushtak and Lemire, "Fast number
parsing without fallback", SPE 53(6), 2023). Numbers with more than 19
significant digits, subnormal results and overflows are read afterwards by
Python's ``float()`` (they are rare). So every value is the double nearest its
decimal: the same bits as ``float()``, ``json`` and orjson give.
"""

from __future__ import annotations

import sys

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from .decimal_scan import exponent

__all__ = ["parse_matrix", "read_matrix", "warm_up"]

_SMALLEST_Q, _LARGEST_Q = -342, 308


def _power_of_five_128() -> np.ndarray:
    """(q, 2) uint64: the high and low words of 5^q normalised to 128 bits (truncated; for q < 0 the
    reciprocal, rounded up), q = -342..308, as in the reference tables of Eisel-Lemire."""
    out = []
    for q in range(_SMALLEST_Q, _LARGEST_Q + 1):
        if q < 0:
            p5 = 5 ** -q
            z = p5.bit_length() if p5 & (p5 - 1) else p5.bit_length() - 1  # smallest z with 2^z >= 5^-q
            c = 2 ** (z + 127) // p5 + 1 if q >= -27 else 2 ** (2 * z + 128) // p5 + 1
            while c >= 1 << 128:
                c //= 2
        else:
            c = 5 ** q
            c <<= max(0, 127 - (c.bit_length() - 1))
            c >>= max(0, c.bit_length() - 128)
        out.append((c >> 64, c & (2 ** 64 - 1)))
    return np.array(out, dtype=np.uint64)


_P5 = _power_of_five_128()
_POW10 = np.array([10.0 ** k for k in range(23)])
_U = np.uint64


@intrinsic
def _mul128(typingctx, a, b):  # pragma: no cover - compiled
    """(high, low) words of the 128-bit product of two uint64: one widening multiplication (LLVM's i128;
    ``mul`` on x86-64), not four 32-bit products and their carries."""
    sig = types.UniTuple(types.uint64, 2)(types.uint64, types.uint64)

    def codegen(context, builder, signature, args):
        i128 = ir.IntType(128)
        p = builder.mul(builder.zext(args[0], i128), builder.zext(args[1], i128))
        hi = builder.trunc(builder.lshr(p, ir.Constant(i128, 64)), ir.IntType(64))
        return context.make_tuple(builder, signature.return_type, [hi, builder.trunc(p, ir.IntType(64))])

    return sig, codegen


@intrinsic
def _leading_zeros(typingctx, x):  # pragma: no cover - compiled
    """The leading zero bits of a nonzero uint64: one instruction (LLVM's ctlz; ``lzcnt``/``bsr``), not a
    loop of one shift a bit."""
    def codegen(context, builder, signature, args):
        return builder.ctlz(args[0], ir.Constant(ir.IntType(1), 1))

    return types.int64(types.uint64), codegen


def _contiguous_bytes(t) -> bool:
    """Whether numba type ``t`` is a C-contiguous uint8 array (element i at byte offset i)."""
    return isinstance(t, types.Array) and t.dtype == types.uint8 and t.layout == "C"


@intrinsic
def _load8(typingctx, buf, i):  # pragma: no cover - compiled
    """The 8 bytes at ``buf[i]`` (a C-contiguous uint8 array; the caller checks ``i + 8 <= buf.size``) as
    one little-endian uint64: one unaligned load, not eight loads, each with numba's negative-index check."""
    if not _contiguous_bytes(buf):
        return None

    def codegen(context, builder, signature, args):
        arr = context.make_array(signature.args[0])(context, builder, args[0])
        ptr = builder.gep(arr.data, [args[1]])
        word = builder.load(builder.bitcast(ptr, ir.IntType(64).as_pointer()), align=1)
        return word if sys.byteorder == "little" else builder.bswap(word)

    return types.uint64(buf, types.intp), codegen


@intrinsic
def _byte(typingctx, buf, i):  # pragma: no cover - compiled
    """``buf[i]`` for 0 <= i < buf.size (the caller checks): a load without numba's negative-index fix-up."""
    if not _contiguous_bytes(buf):
        return None

    def codegen(context, builder, signature, args):
        arr = context.make_array(signature.args[0])(context, builder, args[0])
        return builder.load(builder.gep(arr.data, [args[1]]))

    return types.uint8(buf, types.intp), codegen


@numba.njit(cache=True, nogil=True, inline="always")
def _eisel_lemire(w, q, p5):  # pragma: no cover - compiled
    """The bits of the double nearest w * 10^q (w > 0, at most 19 digits), or 0 where the result is
    subnormal or infinite (the caller reads those with ``float()``)."""
    if q < _SMALLEST_Q or q > _LARGEST_Q:
        return _U(0)
    lz = _leading_zeros(w)
    w = w << _U(lz)
    idx = q - _SMALLEST_Q
    hi, lo = _mul128(w, p5[idx, 0])
    mask = _U(0xFFFFFFFFFFFFFFFF) >> _U(55)
    if (hi & mask) == mask:  # the low word may carry: add the next 64 bits of 5^q
        hi2, _ = _mul128(w, p5[idx, 1])
        lo = lo + hi2
        if hi2 > lo:
            hi = hi + _U(1)
    upper = int(hi >> _U(63))
    shift = upper + 9
    mant = hi >> _U(shift)
    power2 = (((152170 + 65536) * q) >> 16) + 63 + upper - lz + 1023
    if power2 <= 0:
        return _U(0)
    # exactly between two doubles (only when 5^q fits one word): round to even
    if lo <= _U(1) and -4 <= q <= 23 and (mant & _U(3)) == _U(1) and (mant << _U(shift)) == hi:
        mant = mant & ~_U(1)
    mant = (mant + (mant & _U(1))) >> _U(1)
    if mant >= (_U(2) << _U(52)):
        mant = _U(1) << _U(52)
        power2 += 1
    if power2 >= 0x7FF:
        return _U(0)
    return (mant & ~(_U(1) << _U(52))) | (_U(power2) << _U(52))


@numba.njit(cache=True, nogil=True, inline="always")
def _blank(c):  # pragma: no cover - compiled
    """Whether byte ``c`` is JSON whitespace (space, LF, CR, tab)."""
    return c == 32 or c == 10 or c == 13 or c == 9


@numba.njit(cache=True, nogil=True, inline="always")
def _ws(buf, i, n):  # pragma: no cover - compiled
    while i < n and _blank(_byte(buf, i)):
        i += 1
    return i


@numba.njit(cache=True, nogil=True, inline="always")
def _next(buf, i, n):  # pragma: no cover - compiled
    """After an element (whitespace skipped): (offset past a ``,``, 1), (offset past a ``]``, 0), or (i, -1)."""
    i = _ws(buf, i, n)
    if i < n and _byte(buf, i) == 44:
        return i + 1, 1
    if i < n and _byte(buf, i) == 93:
        return i + 1, 0
    return i, -1


@numba.njit(cache=True, nogil=True, inline="always")
def _eight_digits(buf, i, n):  # pragma: no cover - compiled
    """The value of the 8 bytes at ``buf[i]`` if they are all digits, else -1 (SWAR: one word, three
    multiplications instead of eight dependent multiply-adds; Lemire 2021, §7)."""
    if i + 8 > n:
        return -1
    v = _load8(buf, i)
    if ((v & _U(0xF0F0F0F0F0F0F0F0)) | (((v + _U(0x0606060606060606)) & _U(0xF0F0F0F0F0F0F0F0)) >> _U(4))) \
            != _U(0x3333333333333333):
        return -1
    v = ((v & _U(0x0F0F0F0F0F0F0F0F)) * _U(2561)) >> _U(8)
    v = ((v & _U(0x00FF00FF00FF00FF)) * _U(6553601)) >> _U(16)
    v = ((v & _U(0x0000FFFF0000FFFF)) * _U(42949672960001)) >> _U(32)
    return np.int64(v)


@numba.njit(cache=True, nogil=True, inline="always")
def _number(buf, i, n, out, bits, k, p5):  # pragma: no cover - compiled
    """Read the JSON number at ``buf[i]`` into ``out[k]`` (``bits`` is the same memory as uint64); the
    offset after it, -1 if it is not a number, or -2 - offset when ``float()`` must read it."""
    start = i
    neg = i < n and _byte(buf, i) == 45
    if neg:
        i += 1
    if i >= n or not 48 <= _byte(buf, i) <= 57:
        return -1
    w = _U(0)
    sig = 0
    q = 0
    if _byte(buf, i) == 48:  # a leading 0 stands alone
        i += 1
        if i < n and 48 <= _byte(buf, i) <= 57:
            return -1
    else:
        while i < n and 48 <= _byte(buf, i) <= 57:
            if sig < 19:
                w = w * _U(10) + _U(_byte(buf, i) - 48)
                sig += 1
            else:
                sig += 1
                q += 1
            i += 1
    if i < n and _byte(buf, i) == 46:  # .
        i += 1
        if i >= n or not 48 <= _byte(buf, i) <= 57:
            return -1
        while w == _U(0) and i < n and _byte(buf, i) == 48:
            q -= 1  # leading zeros of the fraction: no significant digit yet
            i += 1
        while sig <= 11:  # eight digits at a time while w * 10^8 stays within 19 digits
            e8 = _eight_digits(buf, i, n)
            if e8 < 0:
                break
            w = w * _U(100000000) + _U(e8)
            sig += 8
            q -= 8
            i += 8
        while i < n and 48 <= _byte(buf, i) <= 57:
            if sig < 19:
                w = w * _U(10) + _U(_byte(buf, i) - 48)
                sig += 1
                q -= 1
            else:
                sig += 1
            i += 1
    i, x, ok = exponent(buf, i, n)
    if not ok:
        return -1
    q += x
    if w == _U(0):
        out[k] = -0.0 if neg else 0.0
        return i
    if sig > 19:
        return -2 - start
    if w <= _U(2 ** 53) and -22 <= q <= 22:
        v = float(w) * _POW10[q] if q >= 0 else float(w) / _POW10[-q]
        out[k] = -v if neg else v
        return i
    b = _eisel_lemire(w, q, p5)
    if b == _U(0):
        return -2 - start
    bits[k] = b | (_U(1) << _U(63)) if neg else b
    return i


@numba.njit(cache=True, nogil=True, inline="always")
def _in_number(c):  # pragma: no cover - compiled
    """Whether byte ``c`` may be part of a number (digits, signs, point, exponent mark)."""
    return 48 <= c <= 57 or c == 45 or c == 43 or c == 46 or c == 101 or c == 69


@numba.njit(cache=True, nogil=True)
def _parse(buf, start, out, bits, slow, p5):  # pragma: no cover - compiled
    """Fill ``out`` from the matrix at ``buf[start]``; (rows, width, slow count, offset after it), rows = -1
    if it is not a matrix of equally long rows of numbers (or has more slow values than ``slow`` holds)."""
    n = buf.size
    i = _ws(buf, start, n)
    if i >= n or _byte(buf, i) != 91:
        return -1, 0, 0, i
    i += 1
    rows = 0
    width = -1
    k = 0
    ns = 0
    while True:
        i = _ws(buf, i, n)
        if i >= n or _byte(buf, i) != 91:
            return -1, 0, 0, i
        i += 1
        col = 0
        while True:
            i = _ws(buf, i, n)
            if k >= out.size:
                return -1, 0, 0, i
            j = _number(buf, i, n, out, bits, k, p5)
            if j == -1:
                return -1, 0, 0, i
            if j < -1:
                if ns >= slow.shape[0]:
                    return -1, 0, 0, i
                slow[ns, 0] = k
                slow[ns, 1] = -2 - j
                i = -2 - j
                while i < n and _in_number(_byte(buf, i)):
                    i += 1
                slow[ns, 2] = i
                ns += 1
            else:
                i = j
            k += 1
            col += 1
            i, more = _next(buf, i, n)
            if more < 0:
                return -1, 0, 0, i
            if more == 0:
                break
        if width < 0:
            width = col
        elif col != width:
            return -1, 0, 0, i
        rows += 1
        i, more = _next(buf, i, n)
        if more < 0:
            return -1, 0, 0, i
        if more == 0:
            break
    return rows, width, ns, i


def read_matrix(body: bytes, buf: np.ndarray, start: int, scratch: np.ndarray) -> tuple[np.ndarray | None, int]:
    """The matrix (a JSON array of equally long arrays of numbers) at ``body[start]`` as a (rows, width)
    float64 array, each value the double nearest its decimal, and the offset after it; (None, -1) for
    anything else (a string, a ragged row, a malformed number: the caller's JSON parser then reads it and
    says what is wrong). ``buf``: ``body`` as uint8; ``scratch``: float64, at least ``len(body) // 2 + 1``
    long (a number and its separator take two bytes), reused from one matrix to the next."""
    out = scratch[: (len(body) - start) // 2 + 1]
    slow = np.empty((max(64, len(out) // 64), 3), dtype=np.int64)
    rows, width, ns, end = _parse(buf, start, out, out.view(np.uint64), slow, _P5)
    if rows <= 0:
        return None, -1
    for k, a, b in slow[:ns].tolist():  # the few values off the fast paths: Python's exact float()
        out[k] = float(body[a:b])
    return out[:rows * width].reshape(rows, width).copy(), end


def parse_matrix(span: bytes) -> np.ndarray | None:
    """``span``, the whole of it a matrix (:func:`read_matrix`; whitespace around it allowed), or None."""
    buf = np.frombuffer(span, dtype=np.uint8)
    a, end = read_matrix(span, buf, 0, np.empty(len(span) // 2 + 1))
    return a if a is not None and not span[end:].strip() else None


def warm_up() -> None:
    """Compile (or load from the on-disk cache) the kernel (``make setup`` runs it)."""
    parse_matrix(b"[[0.005, -1.5e-3, 9.806650000000001], [1, 2, 3e400]]")
