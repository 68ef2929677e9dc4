"""Overlapping Allan deviation of rate samples, with EDF confidence intervals.

The estimator is NIST SP 1065 eq. (11) (the overlapping Allan variance) applied
to the phase (integrated rate) of the samples, exactly as
``allantools.oadev(x, rate=fs, data_type="freq", taus=...)`` defines it:

.. math::

    \\sigma^2(m\\tau_0) = \\frac{1}{2 m^2 (N - 2m)}
        \\sum_{i=0}^{N-2m-1} (S_{i+2m} - 2 S_{i+m} + S_i)^2,

with :math:`S_0 = 0`, :math:`S_{i+1} = S_i + (x_i - \\bar x)` the phase in
units of x times samples and N = n + 1 phase points for n rate samples (each
term is the difference of two adjacent m-sample cluster sums). The result is in
the units of x (rad/s for a gyro, m/s^2 for an accelerometer).

Speed and memory
----------------
Two numba kernels (compiled once, cached on disk in ``__pycache__``;
:func:`warm_up`, run by ``make setup``, fills that cache at install so no
request pays the ~1 s compilation) and one float64 phase
buffer of n + 1 points as the only large temporary: the extra memory is one
copy of one column of the input. The phase is built with the mean removed
first (as allantools does) from block sums whose running prefix is carried in
double-double arithmetic, so its error stays at about one ulp of |S| and does
not grow with n. The second differences of all taus are then fused block by
block (4096 samples): each block is read from memory once for every tau and
the coinciding streams of an octave list hit the cache, and a run of doubling
taus (m, 2m, 4m: octave lists, 1-2-4 of decade lists) is summed in one loop
over its shared streams phase[i + k m] (the kernel is bound by loads: 5 for 3
terms instead of 9), and a run of twelve consecutive taus (an "all" list) by a hand-written
vector kernel (llvmlite, numba's own dependency) in two loops of six taus that load phase[i]
once per step and slide a window over the far stream phase[i + 2 (m + q)] (9 loads for 24 terms,
where LLVM's own vectorisation of the same loop needs 25 for 48 and was bound by loads and FMAs
alike: 22 % less CPU for an "all" list's sums);
when the problem is large (n x taus >= 4e7) and the machine has a core free the work is shared out over
the threads (``prange``): blocks for a short tau list (octave, decade: a row of sums per chunk), tau ranges
of equal work for a long one (>= 256 taus, an "all" list: each range owns its taus' sums, so threads add
no memory and give the one-thread result bit for bit), else it runs on the calling thread. Sums of
squares are accumulated per block.
``bench/allan.py`` prints the speed and peak memory against allantools.

Confidence
----------
Equivalent degrees of freedom (EDF) follow Greenhall & Riley (2003),
"Uncertainty of stability variances based on finite differences" (the
algorithm of ``allantools.ci.edf_greenhall``, re-implemented here so the core
depends on numpy, scipy and numba only; ``tests/core/test_allan.py`` checks it
against allantools). The power-law noise type alpha (S_y(f) ~ f^alpha) that the
EDF needs is read from the local log-log slope mu of the curve itself
(sigma ~ tau^mu, alpha = -2 mu - 1: white rate noise alpha = 0, flicker
alpha = -1, random walk alpha = -2; slopes near -1 are taken as white phase
noise alpha = +2, i.e. quantization, but only in the leading run of short
taus where such noise lives), unless given; with the type read from the
curve the EDF is also kept non-increasing in tau. The interval is the
chi-squared one of NIST SP 1065 eq. (45):
``edf s^2 / chi2(1 - p/2, edf) <= sigma^2 <= edf s^2 / chi2(p/2, edf)``.

References
----------
* NIST SP 1065, Handbook of Frequency Stability Analysis (2008), eqs. (11), (45).
* C. A. Greenhall, W. J. Riley, "Uncertainty of stability variances based on
  finite differences", 35th PTTI (2003).
* IEEE Std 952-1997 (Allan variance for inertial sensors), Annex C.
"""

from __future__ import annotations

import os
import threading
from dataclasses import dataclass, field
from functools import cached_property

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from .errors import InputError
from .lazy import lazy

stats = lazy("scipy.stats")  # loaded at the first confidence interval, not at import (core/lazy.py)

__all__ = ["AllanResult", "allan_deviation", "edf_greenhall", "noise_type_from_slope", "ONE_SIGMA", "warm_up"]

#: Probability inside +-1 sigma of a normal distribution (the default confidence).
ONE_SIGMA = 0.6826894921370859

_TAU_KEYWORDS = ("octave", "decade", "all")


# --------------------------------------------------------------------------- kernels
_BLOCK = 1024  # samples per block of the phase kernel (the span of its short running sums)
#: Samples per block of the second-difference sums: the streams of a block stay in L2 (5 streams x 32 KiB
#: for a doubling triple). 4096 measured 11-13 % less CPU than 1024 for octave and decade lists at 1e7
#: samples (fewer kernel calls and loop ends per tau; the far streams run longer between switches) and
#: 1-2 % less for an "all" list at 1e5, whose three streams then come from L2 rather than L1.
_SUM_BLOCK = 4096


@numba.njit(cache=True, fastmath=True, nogil=True)
def _block_sum(x, shift):
    """sum(x - shift) over a view; fastmath lets LLVM vectorise (reorder) it.

    The loop runs over ``range(x.shape[0])`` of a view, not over ``range(start, stop)``
    of the whole array: numba then knows the index is not negative and drops its
    wrap-around select per load (which had turned the vector loads into scalar
    loads and inserts).
    """
    acc = 0.0
    for i in range(x.shape[0]):
        acc += x[i] - shift
    return acc


@numba.njit(cache=True, nogil=True)
def _block_sum_strict(x, shift):
    """sum(x - shift) over a view in a fixed order (four interleaved sums, no fastmath).

    The offset of a block's running sum must not depend on how LLVM vectorised a reduction
    (a contiguous and a strided column compile differently under fastmath): four independent
    chains in IEEE order give the same bits for every layout and still overlap the add latency.
    """
    a0 = 0.0
    a1 = 0.0
    a2 = 0.0
    a3 = 0.0
    n4 = x.shape[0] - x.shape[0] % 4
    for i in range(0, n4, 4):
        a0 += x[i] - shift
        a1 += x[i + 1] - shift
        a2 += x[i + 2] - shift
        a3 += x[i + 3] - shift
    for i in range(n4, x.shape[0]):
        a0 += x[i] - shift
    return (a0 + a1) + (a2 + a3)


@numba.njit(cache=True, nogil=True)
def _running_into(x, out, mean, hi, lo):
    """out[i] = hi + (lo + sum_{j<=i} (x_j - mean)) over views; returns the block's running sum.

    On views for the same reason as :func:`_block_sum` (no wrap-around selects: 18 % less time
    per sample at 1e7 samples, bit-identical). No fastmath: the caller's two-sum needs IEEE order.
    """
    local = 0.0
    for i in range(x.shape[0]):
        local += x[i] - mean
        out[i] = hi + (lo + local)
    return local


@numba.njit(cache=True, nogil=True)
def _running2_into(xa, oa, xb, ob, mean, ha, la, hb, lb):
    """:func:`_running_into` of two blocks in one loop (offsets (ha, la) and (hb, lb)).

    A running sum is a chain of dependent adds (one add's latency per sample); two
    independent chains in one loop halve that bound. Returns both blocks' running sums.
    """
    a = 0.0
    b = 0.0
    for i in range(xa.shape[0]):
        a += xa[i] - mean
        oa[i] = ha + (la + a)
        b += xb[i] - mean
        ob[i] = hb + (lb + b)
    return a, b


@numba.njit(cache=True, nogil=True)
def _two_sum_add(hi, lo, v):
    """(hi, lo) + v in double-double: Knuth's error-free two-sum hi + v = t + err, err added to lo."""
    t = hi + v
    bb = t - hi
    lo += (hi - (t - bb)) + (v - bb)
    return t, lo


@numba.njit(cache=True, nogil=True)
def _phase_into(x, out, block):
    """out[0] = 0, out[i+1] = sum_{j<=i} (x_j - mean(x)); returns sum(x) (non-finite if x holds NaN or inf).

    Two passes. The mean from vectorised block sums combined by a Neumaier
    sum (that sum is also the caller's finiteness check: no pass over x of
    its own); then block by block a short running sum of (x - mean) is added to the
    offset of all previous blocks, which is carried in double-double (hi, lo)
    arithmetic with Knuth's error-free two-sum. Each stored point is within
    about one ulp of |S| of the exact value whatever n is (a plain running
    sum drifts by ~sqrt(n) ulps and more). Blocks go two at a time: the second's
    offset from the first's sum (:func:`_block_sum_strict`), so both running sums are computed in one
    loop (:func:`_running2_into`: 10 % less time at 1e7 samples than one chain; four
    chains of quarter blocks were slower, their eight short streams defeat the prefetch).
    No fastmath in this function: the two-sum needs strict IEEE order. Serial on purpose:
    thread barriers cost more than they save on a shared machine.
    """
    n = x.shape[0]
    s = 0.0
    c = 0.0
    for start in range(0, n, block):
        v = _block_sum(x[start:min(start + block, n)], 0.0)
        t = s + v
        if abs(s) >= abs(v):
            c += (s - t) + v
        else:
            c += (v - t) + s
        s = t
    total = s + c
    mean = total / n
    out[0] = 0.0
    hi = 0.0
    lo = 0.0
    start = 0
    while start + 2 * block <= n:
        mid = start + block
        end = mid + block
        hb, lb = _two_sum_add(hi, lo, _block_sum_strict(x[start:mid], mean))
        _, b = _running2_into(x[start:mid], out[start + 1:mid + 1], x[mid:end], out[mid + 1:end + 1],
                              mean, hi, lo, hb, lb)
        hi, lo = _two_sum_add(hb, lb, b)
        start = end
    while start < n:
        stop = min(start + block, n)
        hi, lo = _two_sum_add(hi, lo, _running_into(x[start:stop], out[start + 1:stop + 1], mean, hi, lo))
        start = stop
    return total


@numba.njit(cache=True, fastmath=True, nogil=True)
def _sum_d2(a, b, c):
    """sum((a - 2 b + c)^2) over equal-length views (vectorised reduction)."""
    acc = 0.0
    for i in range(a.shape[0]):
        d = a[i] - 2.0 * b[i] + c[i]
        acc += d * d
    return acc


@numba.njit(cache=True, fastmath=True, nogil=True)
def _sum_d2_pair(p0, p1, p2, p4):
    """The sums of taus m and 2m from the views p_k = phase[i + k m]: 4 loads for 2 terms, not 6."""
    a0 = 0.0
    a1 = 0.0
    for i in range(p0.shape[0]):
        c = p0[i]
        q = p2[i]
        d = q - 2.0 * p1[i] + c
        a0 += d * d
        d = p4[i] - 2.0 * q + c
        a1 += d * d
    return a0, a1


# Left to LLVM on purpose: a hand-written vector form (as _sum_d2_run6: five <4 x double> loads
# per 4 samples, each term an FMA over (p_far + p0), two steps into six sums) ran 0.19 ns a
# sample in L1/L2 against this loop's 0.32 (4096 samples, m = 1), but only 15-25 % faster for a
# whole decade list at 3e4 samples and equal from 1e5 up (1-3 % of the sums at 1e7, within the
# spread: load 3-8 on 2 cores, interleaved): at 1e7 the sums are bound by memory (the m = 1
# triple alone streams the phase at 11.6 GB/s, 6.9 ms; the seven triples fused take 37 ms,
# about 5.4 such passes of the far streams that miss the L3). Splitting them into sweeps per
# group, or blocks of 8192-32768, measured no better.
@numba.njit(cache=True, fastmath=True, nogil=True)
def _sum_d2_triple(p0, p1, p2, p4, p8):
    """The sums of taus m, 2m and 4m from the views p_k = phase[i + k m]: 5 loads for 3 terms, not 9."""
    a0 = 0.0
    a1 = 0.0
    a2 = 0.0
    for i in range(p0.shape[0]):
        c = p0[i]
        q = p2[i]
        r = p4[i]
        d = q - 2.0 * p1[i] + c
        a0 += d * d
        d = r - 2.0 * q + c
        a1 += d * d
        d = p8[i] - 2.0 * r + c
        a2 += d * d
    return a0, a1, a2


#: Group size that marks a run of consecutive taus (m, m + 1, ..., m + 7; doubling runs have <= 3).
_RUN = 12


@numba.njit(cache=True, fastmath=True, nogil=True)
def _sum_d2_run(p0, p1, p2):
    """The sums of the consecutive taus m .. m + 11 from p0 = phase[i], p1 = phase[i + m + q],
    p2 = phase[i + 2 (m + q)]: phase[i] is loaded once for the 12 terms (25 loads, not 36).
    The plain form of :func:`_sum_d2_run6` (which :func:`_run_into` uses for whole steps): it sums
    the last < 4 samples of a block, and the tests hold the vector kernel to it;
    and the accumulators keep the vector units busy (an "all" list is bound by loads and FMAs;
    12 measured 6 % faster than 8, 16 spills registers)."""
    a0 = a1 = a2 = a3 = a4 = a5 = a6 = a7 = a8 = a9 = a10 = a11 = 0.0
    for i in range(p0.shape[0]):
        c = p0[i]
        d = p2[i] - 2.0 * p1[i] + c
        a0 += d * d
        d = p2[i + 2] - 2.0 * p1[i + 1] + c
        a1 += d * d
        d = p2[i + 4] - 2.0 * p1[i + 2] + c
        a2 += d * d
        d = p2[i + 6] - 2.0 * p1[i + 3] + c
        a3 += d * d
        d = p2[i + 8] - 2.0 * p1[i + 4] + c
        a4 += d * d
        d = p2[i + 10] - 2.0 * p1[i + 5] + c
        a5 += d * d
        d = p2[i + 12] - 2.0 * p1[i + 6] + c
        a6 += d * d
        d = p2[i + 14] - 2.0 * p1[i + 7] + c
        a7 += d * d
        d = p2[i + 16] - 2.0 * p1[i + 8] + c
        a8 += d * d
        d = p2[i + 18] - 2.0 * p1[i + 9] + c
        a9 += d * d
        d = p2[i + 20] - 2.0 * p1[i + 10] + c
        a10 += d * d
        d = p2[i + 22] - 2.0 * p1[i + 11] + c
        a11 += d * d
    return a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11


# The run kernel written as vector code (llvmlite, numba's own dependency): LLVM vectorises
# _sum_d2_run along i with one unaligned load of phase[i + 2 (m + q)] per term, and with its
# multiply-adds that loop is bound by loads and FMAs alike (25 loads and 24 FMAs per 48 terms).
# The far stream's offsets 2 (m + q) step by two, so a window of its vectors slides across
# steps (i += 4: the vector of tau q + 2 is tau q's next one): 2 new loads per 6 taus
# instead of 6 (9 loads per 24 terms). Each difference is (p2 + p0) - 2 p1, the add first:
# the FMA then overwrites that temporary, not the window vector or the -2 (LLVM's order,
# (p2 - 2 p1) + p0, cost a register copy per term and a spill). Measured against the
# alternatives (same run, load 6 on 2 cores): 6 taus, 236-245 ms for the 2.5e9 terms of an
# "all" list at 1e5 samples; LLVM's loop 307-315; 4 taus 279-292; 8 taus 263-282 (spills);
# two of six taus as (p2 + p0) - (p1 + p1) on the add pipes 259-263, and with 2 p1 carried to
# the next step 242-252 (moving work from the FMA pipes to the add pipes, which on paper bound
# this loop at 2 FMAs per 4 terms, measured slower in every mix tried on this AMD family 25 CPU).
_VEC_TAUS = 6


def _vec_step(builder, ops, i, win, acc):
    """One step of :func:`_sum_d2_run6` (i .. i + 3 for its six taus); returns the slid window."""
    vload, const, fma, minus2 = ops["load"], ops["const"], ops["fma"], ops["minus2"]
    c = vload(ops["p0"], i)
    win = win + [vload(ops["p2"], builder.add(i, const(2 * q))) for q in (_VEC_TAUS - 2, _VEC_TAUS - 1)]
    for q in range(_VEC_TAUS):
        d = builder.call(fma, [vload(ops["p1"], builder.add(i, const(q))), minus2, builder.fadd(win[q], c)])
        acc[q] = builder.call(fma, [d, d, acc[q]])
    return win[2:]


def _vec_loop(builder, ops, count, wins, accs):
    """Steps 0 .. count - 1 (4 samples each), the window and the sums carried in allocas."""
    const = ops["const"]
    with cgutils.for_range(builder, count) as loop:
        win = [builder.load(w) for w in wins]
        acc = [builder.load(a) for a in accs]
        win = _vec_step(builder, ops, builder.mul(loop.index, const(4)), win, acc)
        for w, v in zip(wins, win):
            builder.store(v, w)
        for a, v in zip(accs, acc):
            builder.store(v, a)


def _sum_d2_run6_codegen(context, builder, sig, args):
    """LLVM IR of :func:`_sum_d2_run6`."""
    i64 = ir.IntType(64)
    v4 = ir.VectorType(ir.DoubleType(), 4)
    data = context.make_array(sig.args[0])(context, builder, args[0]).data
    s, m, count = (context.cast(builder, v, t, types.int64) for v, t in zip(args[1:], sig.args[1:]))

    def const(v):
        return ir.Constant(i64, v)

    def vload(ptr, off):
        return builder.load(builder.bitcast(builder.gep(ptr, [off]), v4.as_pointer()), align=8)

    ops = {"load": vload, "const": const, "minus2": ir.Constant(v4, [-2.0] * 4),
           "fma": cgutils.get_or_insert_function(builder.module, ir.FunctionType(v4, [v4] * 3), "llvm.fma.v4f64"),
           "p0": builder.gep(data, [s]), "p1": builder.gep(data, [builder.add(s, m)]),
           "p2": builder.gep(data, [builder.add(s, builder.add(m, m))])}
    accs = [cgutils.alloca_once_value(builder, ir.Constant(v4, [0.0] * 4)) for _ in range(_VEC_TAUS)]
    wins = [cgutils.alloca_once(builder, v4) for _ in range(_VEC_TAUS - 2)]
    for q, w in enumerate(wins):
        builder.store(vload(ops["p2"], const(2 * q)), w)
    _vec_loop(builder, ops, count, wins, accs)
    out = []
    for a in accs:
        v = builder.load(a)
        e = [builder.extract_element(v, const(j)) for j in range(4)]
        out.append(builder.fadd(builder.fadd(e[0], e[1]), builder.fadd(e[2], e[3])))
    return context.make_tuple(builder, sig.return_type, out)


@intrinsic
def _sum_d2_run6(typingctx, phase, s, m, count):
    """The sums over i in [s, s + 4 count) of (phase[i + 2 (m + q)] - 2 phase[i + m + q] + phase[i])^2,
    q = 0 .. 5, as vector code (see the comment above :data:`_VEC_TAUS`); phase C-contiguous.

    Reads phase[s + 2 m .. s + 2 m + 9] even when count is 0 (the caller's terms reach that far).
    """
    if not (isinstance(phase, types.Array) and phase.ndim == 1 and phase.layout == "C"
            and phase.dtype == types.float64):
        return None
    return types.UniTuple(types.float64, _VEC_TAUS)(phase, s, m, count), _sum_d2_run6_codegen


@numba.njit(cache=True, nogil=True)
def _run_into(phase, m, s, e, acc, j):
    """acc[j + q] += the terms i in [s, e) of tau m + q, q < :data:`_RUN`: the vector kernel
    (:func:`_sum_d2_run6`, two calls of six taus) on whole steps of 4 samples, :func:`_sum_d2_run` on the rest."""
    count = (e - s) // 4
    lo = _sum_d2_run6(phase, s, m, count)
    hi = _sum_d2_run6(phase, s, m + _VEC_TAUS, count)
    t = s + 4 * count
    rest = _sum_d2_run(phase[t:e], phase[t + m:e + m + _RUN - 1], phase[t + 2 * m:e + 2 * m + 2 * _RUN - 2])
    for q in range(_VEC_TAUS):
        acc[j + q] += lo[q] + rest[q]
        acc[j + _VEC_TAUS + q] += hi[q] + rest[_VEC_TAUS + q]


@numba.njit(cache=True, nogil=True)
def _tau_groups(ms):
    """Groups of taus summed in one loop, as (first index, size) arrays (ms ascending, unique).

    A run of :data:`_RUN` consecutive m (an "all" list, or a user's range) shares
    phase[i] (size :data:`_RUN`); otherwise a run of up to three doubling taus
    (m, 2m, 4m: octave lists, and 1, 2, 4 x 10^k of decade lists) shares its
    streams phase[i + k m]; any other tau is a group of one.
    """
    n = ms.shape[0]
    start = np.empty(n, np.int64)
    size = np.empty(n, np.int64)
    g = 0
    j = 0
    while j < n:
        if j + _RUN <= n and ms[j + _RUN - 1] - ms[j] == _RUN - 1:
            k = _RUN
        else:
            k = 1
            while k < 3 and j + k < n and ms[j + k] == 2 * ms[j + k - 1]:
                k += 1
        start[g] = j
        size[g] = k
        g += 1
        j += k
    return start[:g].copy(), size[:g].copy()  # compact: the n-long scratch is freed


@numba.njit(cache=True, nogil=True)
def _block_into(phase, ms, gstart, gsize, s, block, acc):
    """acc[j] += the terms i in [s, s + block) of tau ms[j], for every tau (see _second_difference_sums).

    A group of taus (a doubling run m, 2m, 4m or a run of consecutive taus, see
    :func:`_tau_groups`) is summed in one loop over the shared streams up to where its
    longest tau's terms end; the shorter taus' remaining terms of the
    block (near the end of the record) are summed one tau at a time.
    """
    big = phase.shape[0]
    for g in range(gstart.shape[0]):
        j = gstart[g]
        size = gsize[g]
        m = ms[j]
        if big - 2 * m <= s:
            break  # ms ascending: no later tau has terms in this block either
        e = min(s + block, big - 2 * ms[j + size - 1])
        lo = s
        if e > s:
            if size == _RUN:
                _run_into(phase, m, s, e, acc, j)
            elif size == 3:
                r3 = _sum_d2_triple(phase[s:e], phase[s + m:e + m], phase[s + 2 * m:e + 2 * m],
                                    phase[s + 4 * m:e + 4 * m], phase[s + 8 * m:e + 8 * m])
                acc[j] += r3[0]
                acc[j + 1] += r3[1]
                acc[j + 2] += r3[2]
            elif size == 2:
                r2 = _sum_d2_pair(phase[s:e], phase[s + m:e + m], phase[s + 2 * m:e + 2 * m],
                                  phase[s + 4 * m:e + 4 * m])
                acc[j] += r2[0]
                acc[j + 1] += r2[1]
            else:
                acc[j] += _sum_d2(phase[s + 2 * m:e + 2 * m], phase[s + m:e + m], phase[s:e])
            lo = e
        for q in range(j, j + size):
            mq = ms[q]
            eq = min(s + block, big - 2 * mq)
            if eq > lo:
                acc[q] += _sum_d2(phase[lo + 2 * mq:eq + 2 * mq], phase[lo + mq:eq + mq], phase[lo:eq])


@numba.njit(cache=True, parallel=True, nogil=True)
def _second_difference_sums(phase, ms, gstart, gsize, block, partial):
    """partial[c, j] += sum_i (phase[i+2m] - 2 phase[i+m] + phase[i])^2, m = ms[j].

    Fused over taus: for each block of i, every tau is evaluated before moving
    on, so the block's data is read from memory once and the tau streams that
    coincide (offset 2m of tau m is offset m of tau 2m in an octave list) are
    cache hits; runs of doubling taus (``gstart``, ``gsize`` from
    :func:`_tau_groups`) share their loads in one loop (the kernel is bound
    by loads, not arithmetic: 5 loads for 3 terms instead of 9 made it ~30 %
    faster). Blocks are dealt to the chunks c round-robin, which balances
    the work whatever the tau list; the chunks (four per thread) go to the
    threads dynamically, so a thread slowed by other load does not hold the
    others up.
    """
    big = phase.shape[0]
    nchunk = partial.shape[0]
    nb = (big - 2 * ms[0] + block - 1) // block  # ms ascending: ms[0] has the most terms
    for c in numba.prange(nchunk):
        for b in range(c, nb, nchunk):
            _block_into(phase, ms, gstart, gsize, b * block, block, partial[c])


@numba.njit(cache=True, nogil=True)
def _group_cuts(ms, gstart, gsize, big, ntask):
    """Cut the groups into ``ntask`` contiguous ranges of about equal work (terms N - 2m summed over
    their taus): ``cuts[t] .. cuts[t + 1]`` are task t's groups (a task may be empty)."""
    ng = gstart.shape[0]
    work = np.empty(ng + 1)
    work[0] = 0.0
    for g in range(ng):
        w = 0.0
        for q in range(gstart[g], gstart[g] + gsize[g]):
            w += big - 2.0 * ms[q]
        work[g + 1] = work[g] + w
    cuts = np.empty(ntask + 1, np.int64)
    g = 0
    for t in range(ntask + 1):
        target = work[ng] * t / ntask
        while g < ng and work[g] < target:
            g += 1
        cuts[t] = g
    cuts[ntask] = ng
    return cuts


@numba.njit(cache=True, parallel=True, nogil=True)
def _second_difference_sums_split(phase, ms, gstart, gsize, cuts, block, acc):
    """The sums of :func:`_second_difference_sums` into one row ``acc``, for long tau lists.

    The tasks own disjoint tau ranges (``cuts`` from :func:`_group_cuts`, about equal work) and
    write only their own taus' entries of ``acc``: no per-chunk rows of sums (for an "all"
    list those rows were 0.5x the input each, which broke the 2x memory bound when threaded).
    Each task streams the phase once for its taus (an "all" list's phase is in L2 at the sizes
    where that list is affordable).
    """
    big = phase.shape[0]
    for t in numba.prange(cuts.shape[0] - 1):
        g0 = cuts[t]
        g1 = cuts[t + 1]
        if g1 > g0:
            nb = (big - 2 * ms[gstart[g0]] + block - 1) // block
            for b in range(nb):
                _block_into(phase, ms, gstart[g0:g1], gsize[g0:g1], b * block, block, acc)


@numba.njit(cache=True, nogil=True)
def _second_difference_sums_serial(phase, ms, gstart, gsize, block, partial):
    """The same sums on the calling thread (small problems: no thread start-up)."""
    big = phase.shape[0]
    nb = (big - 2 * ms[0] + block - 1) // block
    for b in range(nb):
        _block_into(phase, ms, gstart, gsize, b * block, block, partial[0])


@numba.njit(cache=True, nogil=True)
def _finish_into(sums, ms, n, out):
    """out[j] = sqrt(sums[j] / (2 (n + 1 - 2 m))) / m, m = ms[j]: eq. (11) from the sums of squares.

    In place (``sums`` may be ``out`` itself): no per-tau temporaries.
    """
    for j in range(ms.shape[0]):
        m = ms[j]
        out[j] = np.sqrt(sums[j] / (2.0 * (n + 1 - 2 * m))) / m


@numba.njit(cache=True, nogil=True)
def _window_add(sums, lt, y, sign):
    if np.isfinite(y):
        sums[0] += sign
        sums[1] += sign * lt
        sums[2] += sign * y
        sums[3] += sign * lt * lt
        sums[4] += sign * lt * y


@numba.njit(cache=True, nogil=True)
def _slope_of(sums):
    sw, sx, sy, sxx, sxy = sums[0], sums[1], sums[2], sums[3], sums[4]
    den = sw * sxx - sx * sx
    if sw >= 2 and abs(den) > 0:
        return (sw * sxy - sx * sy) / den
    return np.nan


@numba.njit(cache=True, nogil=True)
def _alpha_from_curve(taus, adev, half_width, out):
    """out[i] = the noise type of tau i from the least-squares log-log slope of adev within
    +-half_width dex (:func:`noise_type_from_slope`; a window with fewer than two usable points
    widens to the neighbours on each side), white phase noise (+2) kept only in the leading run.

    One pass with a sliding window (both ends move forward with tau: taus ascending) whose five
    sums are updated as points enter and leave: O(len(taus)) time and no per-tau temporaries.
    """
    t = taus.shape[0]
    sums = np.zeros(5)
    near = np.zeros(5)
    lo = 0
    hi = 0
    left_white = False
    for i in range(t):
        li = np.log10(taus[i])
        while hi < t and np.log10(taus[hi]) <= li + half_width + 1e-12:
            _window_add(sums, np.log10(taus[hi]), np.log10(adev[hi]), 1.0)
            hi += 1
        while lo < hi and np.log10(taus[lo]) < li - half_width - 1e-12:
            _window_add(sums, np.log10(taus[lo]), np.log10(adev[lo]), -1.0)
            lo += 1
        if sums[0] < 1.5:  # fewer than two usable points: the neighbours
            near[:] = 0.0
            for q in range(max(i - 1, 0), min(i + 2, t)):
                _window_add(near, np.log10(taus[q]), np.log10(adev[q]), 1.0)
            s = _slope_of(near)
        else:
            s = _slope_of(sums)
        if not np.isfinite(s):
            a = 0
        elif s < -0.75:
            a = 2
        elif s < -0.25:
            a = 0
        elif s < 0.25:
            a = -1
        else:
            a = -2
        # White phase noise (quantization) belongs to the shortest taus: a -1 slope after the
        # curve has left it is scatter of the last, few-cluster points, read as white rate noise.
        if a != 2:
            left_white = True
        elif left_white:
            a = 0
        out[i] = a


#: Below this many second-difference terms (n x taus) the serial kernel is used.
_PARALLEL_MIN_TERMS = 40_000_000


def _sums_into(phase, ms, gstart, gsize, threaded, cuts, partial):
    """partial[0] = the sums of squares of every tau of ``ms`` (eq. (11) numerators).

    On the calling thread, or threaded: over tau ranges (``cuts``, long tau lists, one row)
    or over blocks into the chunk rows of ``partial``, which are then added into row 0.
    """
    partial[:] = 0.0
    if not threaded:
        _second_difference_sums_serial(phase, ms, gstart, gsize, _SUM_BLOCK, partial)
        return
    # Hand the tasks out one by one (dynamic schedule): robust on a busy machine.
    # Set from Python: inside the kernel it would defeat caching.
    previous = numba.set_parallel_chunksize(1)
    try:
        if cuts is not None:
            _second_difference_sums_split(phase, ms, gstart, gsize, cuts, _SUM_BLOCK, partial[0])
        else:
            _second_difference_sums(phase, ms, gstart, gsize, _SUM_BLOCK, partial)
    finally:
        numba.set_parallel_chunksize(previous)
    for c in range(1, partial.shape[0]):
        partial[0] += partial[c]


#: From this many taus on, threads own tau ranges (one row of sums) instead of blocks (a row each).
_SPLIT_MIN_TAUS = 256


def _cores_free() -> bool:
    """Whether the other cores are idle enough for the threaded kernel.

    On a busy machine the threads wait on each other: measured with the load
    average at 7 per core, the threaded kernel took 10 s of wall time (2.3 s
    of CPU) for what the serial one does in 0.2 s at 1e7 samples. So threads
    are used only when the 1-minute load average leaves a core free.
    """
    try:
        load = os.getloadavg()[0]
    except OSError:  # not available on this platform
        return False
    return load + 1.0 <= (os.cpu_count() or 1)


def warm_up(background: bool = False):
    """Compile (or load from the on-disk cache) every kernel of this module.

    ``make setup`` calls this once so the cache in ``__pycache__`` is filled at
    install: the first analysis of a server's life then only loads machine
    code (tens of ms) instead of compiling (~1 s). With ``background=True`` it
    runs in a daemon thread and returns the thread (for a server start that
    must not wait); the kernels release the GIL but compilation does not.
    """
    if background:
        th = threading.Thread(target=warm_up, name="allan-warm-up", daemon=True)
        th.start()
        return th
    x = np.sin(np.arange(64.0))
    allan_deviation(x, 1.0).adev_hi  # contiguous column; the interval computed on first use
    _edf_mid(np.array([2.0]), 0, 1.0, _J_MAX)  # the long taus' EDF (only long "all" lists reach it)
    allan_deviation(np.column_stack([x, x]), 1.0)  # strided columns of a 2-D record
    phase = np.empty(x.size + 1)
    _phase_into(x, phase, _BLOCK)
    ms = np.array([1, 2, 4], dtype=np.int32)
    gstart, gsize = _tau_groups(ms)
    _second_difference_sums(phase, ms, gstart, gsize, _SUM_BLOCK, np.zeros((2, ms.size)))
    _second_difference_sums_serial(phase, ms, gstart, gsize, _SUM_BLOCK, np.zeros((1, ms.size)))
    cuts = _group_cuts(ms, gstart, gsize, phase.size, 2)
    _second_difference_sums_split(phase, ms, gstart, gsize, cuts, _SUM_BLOCK, np.zeros(ms.size))
    return None


# --------------------------------------------------------------------------- EDF
# Greenhall & Riley (2003), eqs. (7)-(10), tables 2 and 3 (d = 2 columns are
# what the Allan variance uses; alpha rows +2 .. -2).
_TABLE2_D2 = {2: (35.0 / 18.0, 1.0), 1: (790.0, 410.0), 0: (2.0 / 3.0, 1.0 / 3.0), -1: (0.852, 0.375), -2: (1.079, 0.368)}
_TABLE3_D2 = (15.23, 12.0)
_J_MAX = 100


def _sw(t, alpha):
    """Greenhall eq. (7), vectorised over t."""
    t = np.asarray(t, dtype=float)
    at = np.abs(t)
    if alpha == 2:
        return -at
    if alpha in (0, -2, -4):
        return at ** (3 - alpha)
    if alpha in (1, -1, -3):
        out = np.zeros_like(at)
        nz = at > 0
        out[nz] = t[nz] ** (3 - alpha) * np.log(at[nz])
        return out
    raise ValueError(f"alpha {alpha} outside -4..2")


def _sx(t, F, alpha):
    """Greenhall eq. (8)."""
    if np.isinf(F):
        return _sw(t, alpha + 2)
    return F * F * (2.0 * _sw(t, alpha) - _sw(t - 1.0 / F, alpha) - _sw(t + 1.0 / F, alpha))


def _sz(t, F, alpha):
    """Greenhall eq. (9) for d = 2."""
    return (6.0 * _sx(t, F, alpha) - 4.0 * _sx(t - 1.0, F, alpha) - 4.0 * _sx(t + 1.0, F, alpha)
            + _sx(t - 2.0, F, alpha) + _sx(t + 2.0, F, alpha))


def _basic_sum(J, M, S, F, alpha):
    """Greenhall eq. (10)."""
    J = int(J)
    first = _sz(0.0, F, alpha) ** 2
    second = (1.0 - J / M) * _sz(J / S, F, alpha) ** 2
    j = np.arange(1, J, dtype=float)
    third = float(np.sum(2.0 * (1.0 - j / M) * _sz(j / S, F, alpha) ** 2)) if J > 1 else 0.0
    return float(first + second + third)


def _edf_simple_white_pm(N, m):
    """NIST SP 1065 table 5, alpha = +2 (used where Greenhall gives no formula)."""
    return (N + 1.0) * (N - 2.0 * m) / (2.0 * (N - m))


def edf_greenhall(alpha, m, N):
    """Equivalent degrees of freedom of the overlapping Allan variance.

    Greenhall & Riley (2003), the d = 2, F = m, S = m (unmodified,
    fully overlapped) branch of their algorithm.

    Parameters
    ----------
    alpha : int
        Power-law noise type, S_y(f) ~ f^alpha, one of 2, 1, 0, -1, -2.
    m : int
        Averaging factor (tau = m / fs).
    N : int
        Number of phase points (rate samples + 1).

    Returns
    -------
    float
        EDF. For alpha = +2 with N <= 4 m, where the paper gives no closed
        form, NIST SP 1065 table 5's simple formula is used.
    """
    alpha = int(alpha)
    if alpha not in (2, 1, 0, -1, -2):
        raise ValueError(f"alpha must be one of 2, 1, 0, -1, -2, not {alpha}")
    m = float(m)
    N = float(N)
    d = 2
    S = m
    L = 1.0 + m * d
    M = 1.0 + np.floor(S * (N - L) / m)
    J = min(M, (d + 1) * S)
    r = M / S
    if M < 1:
        raise ValueError("record too short for this m")
    if alpha <= 0:
        if J <= _J_MAX:
            Fp = m if m * (d + 1) <= _J_MAX else np.inf
            inv = _basic_sum(J, M, S, Fp, alpha) / (_sz(0.0, Fp, alpha) ** 2 * M)
        elif r > d + 1:
            a0, a1 = _TABLE2_D2[alpha]
            inv = (a0 - a1 / r) / r
        else:
            mp = _J_MAX / r
            inv = _basic_sum(_J_MAX, _J_MAX, mp, np.inf, alpha) / (_sz(0.0, np.inf, alpha) ** 2 * _J_MAX)
        return float(1.0 / inv)
    if alpha == 1:
        if J <= _J_MAX:
            inv = _basic_sum(J, M, S, m, 1) / (_sz(0.0, m, 1) ** 2 * M)
        elif r > d + 1:
            a0, a1 = _TABLE2_D2[1]
            b0, b1 = _TABLE3_D2
            inv = (a0 - a1 / r) / ((b0 + b1 * np.log(m)) ** 2 * r)
        else:
            mp = _J_MAX / r
            b0, b1 = _TABLE3_D2
            inv = _basic_sum(_J_MAX, _J_MAX, mp, mp, 1) / ((b0 + b1 * np.log(m)) ** 2 * _J_MAX)
        return float(1.0 / inv)
    # alpha == 2
    if np.ceil(r) <= d:
        return float(_edf_simple_white_pm(N, m))
    a0 = 70.0 / 36.0  # binom(4d, 2d) / binom(2d, d)^2 for d = 2
    a1 = d / 2.0
    return float(1.0 / ((a0 - a1 / r) / M))


@numba.njit(cache=True, nogil=True)
def _sw_inf(t, a):
    """Greenhall eq. (7) at alpha + 2, i.e. eq. (8) with F = inf, for alpha = 0, -1, -2."""
    at = abs(t)
    if a == 0:
        return -at
    if a == -2:
        return at * at * at
    return t * t * np.log(at) if at > 0.0 else 0.0


@numba.njit(cache=True, nogil=True)
def _edf_mid(r, a, sz0, jmax):
    """EDF of the long taus (J > J_MAX, r <= 3, alpha <= 0): Greenhall eq. (10) with
    J = M = J_MAX, S = J_MAX / r, F = inf:
    J_MAX sz0^2 / (sz0^2 + sum_{j<J_MAX} 2 (1 - j / J_MAX) sz(j r / J_MAX)^2), sz of eq. (9)."""
    out = np.empty(r.shape[0])
    for k in range(r.shape[0]):
        third = 0.0
        for j in range(1, jmax):
            t = j / (jmax / r[k])
            sz = (6.0 * _sw_inf(t, a) - 4.0 * _sw_inf(t - 1.0, a) - 4.0 * _sw_inf(t + 1.0, a)
                  + _sw_inf(t - 2.0, a) + _sw_inf(t + 2.0, a))
            third += 2.0 * (1.0 - j / jmax) * sz * sz
        out[k] = (sz0 * sz0 * jmax) / (sz0 * sz0 + third)
    return out


def _edf_array(alpha, m, N):
    """edf_greenhall over arrays of alpha and m (same shape), N phase points.

    The table branches (most taus of a long "all" list) are evaluated as array
    expressions; only the few taus that need the basic sum loop go one by one.
    """
    alpha = np.asarray(alpha, dtype=int)
    m = np.asarray(m, dtype=float)
    M = 1.0 + np.floor(N - 1.0 - 2.0 * m)
    J = np.minimum(M, 3.0 * m)
    r = M / m
    out = np.full(alpha.shape, np.nan)
    table = (J > _J_MAX) & (r > 3.0) & (alpha <= 0)
    for a in (0, -1, -2):
        sel = table & (alpha == a)
        a0, a1 = _TABLE2_D2[a]
        out[sel] = r[sel] / (a0 - a1 / r[sel])
    sel2 = (alpha == 2) & (np.ceil(r) > 2)
    out[sel2] = M[sel2] / (70.0 / 36.0 - 1.0 / r[sel2])
    # The long taus of an "all" list (r <= 3, J > J_MAX, alpha <= 0): the basic
    # sum with J = M = J_MAX, S = J_MAX / r, F = inf, compiled (as a numpy array
    # expression it was a third of an "all" analysis at 1e5 samples).
    mid = np.isnan(out) & (J > _J_MAX) & ~(r > 3.0) & (alpha <= 0)
    for a in (0, -1, -2):
        idx = np.flatnonzero((mid & (alpha == a)).ravel())
        if idx.size:
            sz0 = float(_sz(0.0, np.inf, a))
            out.ravel()[idx] = _edf_mid(r.ravel()[idx], a, sz0, _J_MAX)  # out is fresh and contiguous: a view
    rest = np.isnan(out)
    for idx in zip(*np.nonzero(rest)):
        out[idx] = edf_greenhall(int(alpha[idx]), m[idx], N)
    return out


def noise_type_from_slope(slope):
    """Power-law noise type alpha from the log-log slope mu of an Allan deviation.

    sigma(tau) ~ tau^mu with mu = -(alpha + 1) / 2 for -3 < alpha < 1; slopes
    steeper than -3/4 are white phase noise (alpha = +2: quantization), which
    the Allan deviation cannot tell from flicker phase noise (both mu = -1).
    """
    s = np.asarray(slope, dtype=float)
    a = np.where(s < -0.75, 2, np.where(s < -0.25, 0, np.where(s < 0.25, -1, -2)))
    a = np.where(np.isfinite(s), a, 0)
    return a.astype(int)


def _local_slopes(taus, adev, half_width_dex=0.4):
    """Least-squares log-log slope of adev over taus within +-half_width_dex.

    O(len(taus)) with prefix sums (taus ascending); a window holding fewer
    than two usable points widens to the neighbours on each side.
    """
    lt = np.log10(np.asarray(taus, dtype=float))
    with np.errstate(divide="ignore", invalid="ignore"):
        la = np.log10(adev)
    ok = np.isfinite(la)
    w = ok.astype(float)
    y = np.where(ok, la, 0.0)
    cs = [np.concatenate([[0.0], np.cumsum(v)]) for v in (w, w * lt, w * y, w * lt * lt, w * lt * y)]
    t = len(lt)
    lo = np.searchsorted(lt, lt - half_width_dex - 1e-12, side="left")
    hi = np.searchsorted(lt, lt + half_width_dex + 1e-12, side="right")
    cnt = cs[0][hi] - cs[0][lo]
    thin = cnt < 2
    lo = np.where(thin, np.maximum(np.arange(t) - 1, 0), lo)
    hi = np.where(thin, np.minimum(np.arange(t) + 2, t), hi)
    sw, sx, sy, sxx, sxy = (c[hi] - c[lo] for c in cs)
    with np.errstate(divide="ignore", invalid="ignore"):
        den = sw * sxx - sx * sx
        slope = (sw * sxy - sx * sy) / den
    return np.where((sw >= 2) & (np.abs(den) > 0), slope, np.nan)


# --------------------------------------------------------------------------- taus
def _m_dtype(n):
    """Cluster sizes as int32 while they fit (half the memory of an "all" list's m), else int64."""
    return np.int32 if n < 2**31 - 1 else np.int64


def _cluster_sizes(taus, n, fs):
    """Cluster sizes m (samples) for a tau request; notes on rounding."""
    m_max = (n - 1) // 2  # at least two overlapping differences (allantools keeps n > 1)
    notes = []
    if isinstance(taus, str):
        if taus not in _TAU_KEYWORDS:
            raise InputError("taus", f"unknown tau list {taus!r}; use one of {', '.join(_TAU_KEYWORDS)} "
                                     "or an array of cluster times in seconds")
        n_phase = n + 1  # allantools generates its lists from the phase length
        if taus == "octave":
            ms = 2 ** np.arange(int(np.floor(np.log2(n_phase))) + 1)
        elif taus == "decade":
            k = int(np.floor(np.log10(n_phase)))
            ms = (np.array([1, 2, 4])[None, :] * 10 ** np.arange(k + 1)[:, None]).ravel()
        else:
            return np.arange(1, m_max + 1, dtype=_m_dtype(n)), notes  # ascending and unique: no np.unique pass
        return ms[ms <= m_max].astype(_m_dtype(n)), notes
    req = np.atleast_1d(np.asarray(taus, dtype=float)).ravel()
    if req.size == 0:
        raise InputError("taus", "empty tau list; give cluster times in seconds or 'octave'")
    if not np.all(np.isfinite(req)) or np.any(req <= 0):
        raise InputError("taus", "cluster times must be finite and positive seconds")
    m = np.round(req * fs)
    t0 = 1.0 / fs
    short = req[m < 1]
    if short.size:
        raise InputError("taus", f"tau {short[0]:.6g} s is shorter than one sample (1/fs = {t0:.6g} s); "
                                 f"the shortest tau is {t0:.6g} s")
    long_ = req[m > m_max]
    if long_.size:
        raise InputError("taus", f"tau {long_[0]:.6g} s needs at least {2 * int(round(long_[0] * fs)) + 1} samples "
                                 f"(two clusters of {int(round(long_[0] * fs))}) but the record has {n} "
                                 f"({n * t0:.6g} s); the longest tau it supports is {m_max * t0:.6g} s: "
                                 "drop the longer taus or record longer")
    off = np.abs(m * t0 - req) > 1e-9 * req
    if np.any(off):
        shown = ", ".join(f"{a:.6g} s -> {b:.6g} s" for a, b in zip(req[off][:5], (m * t0)[off][:5]))
        more = f" (and {off.sum() - 5} more)" if off.sum() > 5 else ""
        notes.append(f"taus rounded to whole samples of 1/fs = {t0:.6g} s: {shown}{more}")
    ms = np.unique(m.astype(_m_dtype(n)))
    if ms.size < req.size:
        notes.append(f"{req.size - ms.size} duplicate tau(s) after rounding were merged; taus are sorted")
    elif np.any(np.diff(req) < 0):
        notes.append("taus are returned sorted")
    return ms, notes


# --------------------------------------------------------------------------- result
@dataclass(frozen=True)
class AllanResult:
    """Overlapping Allan deviation of one record.

    Attributes
    ----------
    taus : (t,) ndarray
        Cluster times in seconds (``m / fs``).
    adev : (t,) or (t, k) ndarray
        Overlapping Allan deviation, units of x.
    m : (t,) ndarray of int
        Cluster size in samples (int32 below 2^31 samples).
    n_clusters : (t,) ndarray of int
        Number of overlapping cluster-pair differences averaged, n - 2m + 1 (computed on access).
    edf : like adev
        Equivalent degrees of freedom (Greenhall & Riley 2003).
    adev_lo, adev_hi : like adev
        Bounds of the chi-squared confidence interval at ``confidence``.
    alpha : like adev, int
        Power-law noise type used for the EDF.
    confidence : float
        Probability inside [adev_lo, adev_hi] (0.683 = 1 sigma).
    fs : float
        Sample rate, Hz.
    n_samples : int
        Number of rate samples.
    notes : tuple of str
        What was done to the request (tau rounding, merging).
    alpha_from_curve : bool
        alpha was read from the curve ("auto"): the EDF is then kept non-increasing in tau.

    ``edf``, ``adev_lo`` and ``adev_hi`` are computed on first access and kept.
    """

    taus: np.ndarray
    adev: np.ndarray
    m: np.ndarray
    alpha: np.ndarray
    confidence: float
    fs: float
    n_samples: int
    notes: tuple = field(default_factory=tuple)
    #: Whether alpha was read from the curve (then the EDF is kept non-increasing in tau).
    alpha_from_curve: bool = False

    # The EDF and the interval are computed on first use (then kept): the
    # chi-squared quantiles cost ~3 us each, more than the deviation itself for
    # a long "all" list, and a caller that plots adev alone need not pay them.
    @property
    def n_clusters(self) -> np.ndarray:
        """Number of overlapping cluster-pair differences averaged, n - 2m + 1."""
        return self.n_samples + 1 - 2 * self.m.astype(np.int64)

    @cached_property
    def edf(self) -> np.ndarray:
        """Equivalent degrees of freedom, like adev (Greenhall & Riley 2003)."""
        alph = np.asarray(self.alpha).reshape(len(self.m), -1)
        edf = np.empty(alph.shape)
        # In chunks of taus: the EDF's float temporaries (m, M, J, r, masks) are O(chunk), not
        # O(taus) (an "all" list's interval peaked at 5.6x the input with them whole).
        for a in range(0, len(self.m), _CI_CHUNK):
            b = a + _CI_CHUNK
            edf[a:b] = _edf_array(alph[a:b], np.broadcast_to(self.m[a:b, None], alph[a:b].shape), self.n_samples + 1)
            if self.alpha_from_curve:
                # With the noise type read from the curve, never let the EDF rise with
                # tau (it falls with m for any fixed type): a conservative guard
                # against a misread slope. The running minimum carries across chunks.
                np.minimum.accumulate(edf[a:b], axis=0, out=edf[a:b])
                if a:
                    np.minimum(edf[a:b], edf[a - 1], out=edf[a:b])
        return edf.reshape(np.shape(self.alpha))

    @cached_property
    def _bounds(self) -> tuple:
        return _interval(self.adev, self.edf, self.confidence)

    @property
    def adev_lo(self) -> np.ndarray:
        """Lower bound of the chi-squared confidence interval at ``confidence``, like adev."""
        return self._bounds[0]

    @property
    def adev_hi(self) -> np.ndarray:
        """Upper bound of the chi-squared confidence interval at ``confidence``, like adev."""
        return self._bounds[1]

    @property
    def avar(self) -> np.ndarray:
        """Overlapping Allan variance (adev squared)."""
        return self.adev**2

    @property
    def relative_sigma(self) -> np.ndarray:
        """Approximate 1-sigma relative uncertainty of adev, 1 / sqrt(2 edf)."""
        return 1.0 / np.sqrt(2.0 * self.edf)

    def to_dict(self) -> dict:
        return {
            "taus": self.taus.tolist(),
            "adev": self.adev.tolist(),
            "m": [int(v) for v in self.m],
            "n_clusters": [int(v) for v in self.n_clusters],
            "edf": self.edf.tolist(),
            "adev_lo": self.adev_lo.tolist(),
            "adev_hi": self.adev_hi.tolist(),
            "alpha": self.alpha.tolist(),
            "confidence": float(self.confidence),
            "fs": float(self.fs),
            "n_samples": int(self.n_samples),
            "notes": list(self.notes),
        }


#: Taus per chunk of the EDF and the interval: their temporaries (and scipy's) stay O(chunk).
_CI_CHUNK = 2048


def _interval(adev, edf, confidence):
    """(lo, hi) of NIST SP 1065 eq. (45), adev sqrt(edf / chi2(1 - p/2, edf)) and adev sqrt(edf / chi2(p/2, edf)).

    Element-wise, so evaluated in chunks of :data:`_CI_CHUNK` taus into the two results:
    scipy's chi-squared quantiles make several temporaries of their argument's size.
    """
    lo_p = (1.0 - confidence) / 2.0
    lo = np.empty(np.shape(edf))
    hi = np.empty(np.shape(edf))
    with np.errstate(divide="ignore", invalid="ignore"):
        for a in range(0, lo.shape[0] if lo.ndim else 1, _CI_CHUNK):
            sl = slice(a, a + _CI_CHUNK) if lo.ndim else ()
            e = edf[sl]
            lo[sl] = adev[sl] * np.sqrt(e / stats.chi2.ppf(1.0 - lo_p, e))
            hi[sl] = adev[sl] * np.sqrt(e / stats.chi2.ppf(lo_p, e))
    return lo, hi


def _noise_types(alpha, taus_s, adev):
    """The power-law noise type of every tau and column, (t, k) int8: read from the curve's local slopes
    (``alpha="auto"``, :func:`_alpha_from_curve`) or given (one integer, or one per tau)."""
    n_taus, k = adev.shape
    if isinstance(alpha, str):
        if alpha != "auto":
            raise InputError("alpha", f"unknown noise type {alpha!r}; use 'auto' or an integer -2..2")
        alph = np.empty((n_taus, k), dtype=np.int8)
        for j in range(k):
            _alpha_from_curve(taus_s, adev[:, j], 0.4, alph[:, j])
    else:
        a_in = np.asarray(alpha, dtype=int)
        try:
            alph = np.broadcast_to(a_in.reshape(-1, 1) if a_in.ndim == 1 else a_in, (n_taus, k))
        except ValueError:
            raise InputError("alpha", f"noise types of shape {a_in.shape} do not match {n_taus} taus "
                                      f"x {k} columns; give one integer or one per tau") from None
        if np.any((alph < -2) | (alph > 2)):
            raise InputError("alpha", "noise type alpha must be between -2 and 2")
        alph = alph.astype(np.int8)
    return alph


def _check_finite(arr):
    """InputError naming ``x`` when arr holds NaN or inf (a finite sum that overflowed passes)."""
    bad = ~np.isfinite(arr)
    if np.any(bad):
        first = int(np.argwhere(bad)[0][0])
        raise InputError("x", f"{int(bad.sum())} non-finite value(s) (NaN or inf), the first at sample {first}; "
                              "remove or interpolate them before the analysis")


def allan_deviation(x, fs, taus="octave", *, alpha="auto", confidence=ONE_SIGMA) -> AllanResult:
    """Overlapping Allan deviation of rate samples x taken at fs Hz.

    Equal to ``allantools.oadev(x, rate=fs, data_type="freq", taus=taus)``
    (NIST SP 1065 eq. (11) on the mean-removed phase), computed by a parallel
    numba kernel with one phase buffer as the only temporary.

    Parameters
    ----------
    x : array_like, shape (n,) or (n, k)
        Rate samples (e.g. rad/s or m/s^2); columns are independent axes.
    fs : float
        Sample rate, Hz.
    taus : {"octave", "decade", "all"} or array_like of float
        "octave": m = 1, 2, 4, ...; "decade": m = 1, 2, 4, 10, 20, 40, ...;
        "all": every m from 1 to (n - 1) // 2; or cluster times in seconds,
        rounded to whole samples (``notes`` says so), sorted and de-duplicated.
        A tau shorter than one sample or longer than (n - 1) // 2 samples is an
        InputError naming ``taus``.
    alpha : "auto", int or array_like of int, optional
        Noise type for the EDF; "auto" reads it from the local slope of the curve.
    confidence : float, optional
        Probability inside the reported interval (default one sigma, 0.683).

    Returns
    -------
    AllanResult

    Raises
    ------
    InputError
        Non-numeric, non-finite or too short x (field ``x``); fs not a positive
        number (``fs``); an unknown or out-of-range tau request (``taus``).

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> r = allan_deviation(rng.standard_normal(100_000) * 0.01, 100.0)
    >>> float(r.adev[0] * np.sqrt(r.taus[0]))  # white noise: N = sigma / sqrt(fs)
    0.001...
    """
    try:
        fs = float(fs)
    except (TypeError, ValueError):
        raise InputError("fs", f"sample rate must be a number of Hz, got {fs!r}") from None
    if not np.isfinite(fs) or fs <= 0:
        raise InputError("fs", f"sample rate must be a positive number of Hz, got {fs}")
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError("x", "samples must be numbers (a list of rates or a list of rows)") from None
    if arr.ndim not in (1, 2):
        raise InputError("x", f"samples must have shape (n,) or (n, k), got {arr.shape}")
    n = arr.shape[0]
    if n < 3:
        raise InputError("x", f"{n} samples is too few for any tau: at least 3 are needed "
                              f"(two clusters of one sample); record at least {3 / fs:.3g} s")
    if arr.ndim == 2 and arr.shape[1] == 0:
        raise InputError("x", "samples have no columns")
    if not 0.0 < confidence < 1.0:
        raise InputError("confidence", f"confidence must be in (0, 1), got {confidence}")

    ms, notes = _cluster_sizes(taus, n, fs)
    cols = arr[:, None] if arr.ndim == 1 else arr
    k = cols.shape[1]
    gstart, gsize = _tau_groups(ms)
    # The large buffers: the phase (n + 1 points) and the result; the sums of squares are
    # accumulated in the result's own column when one row of sums serves (one thread, or
    # threads owning disjoint tau ranges for a long tau list) and the record has one column,
    # else in per-chunk rows (four chunks per thread, a few taus each: octave, decade lists).
    adev = np.empty((len(ms), k))
    phase = np.empty(n + 1, dtype=np.float64)
    threaded = n * len(ms) >= _PARALLEL_MIN_TERMS and _cores_free()
    split = threaded and len(ms) >= _SPLIT_MIN_TAUS
    cuts = _group_cuts(ms, gstart, gsize, n + 1, 4 * numba.get_num_threads()) if split else None
    nchunk = max(1, min(4 * numba.get_num_threads(), n // max(len(ms), 1))) if threaded and not split else 1
    partial = adev.reshape(1, -1) if nchunk == 1 and k == 1 else np.empty((nchunk, len(ms)))
    for j in range(k):
        # The phase kernel's sum of the column is the finiteness check (no pass of its own);
        # the element-wise scan runs only when that sum is not finite.
        if not np.isfinite(_phase_into(cols[:, j], phase, _BLOCK)):
            _check_finite(arr)
        _sums_into(phase, ms, gstart, gsize, threaded, cuts, partial)
        _finish_into(partial[0], ms, n, adev[:, j])
    del phase, partial

    taus_s = ms / fs
    alph = _noise_types(alpha, taus_s, adev)

    def shape(a):
        return a[:, 0] if arr.ndim == 1 else a  # a view: a one-column array is contiguous

    return AllanResult(
        taus=taus_s,
        adev=shape(adev),
        m=ms,
        alpha=shape(alph),
        confidence=float(confidence),
        fs=fs,
        n_samples=int(n),
        notes=tuple(notes),
        alpha_from_curve=isinstance(alpha, str),
    )
