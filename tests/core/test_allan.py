"""imulab.core.allan: published NBS14 values, equality with allantools, EDF, errors."""

from __future__ import annotations

import json

import allantools
import allantools.ci
import numpy as np
import pytest

from imulab.core import allan
from imulab.core.allan import _phase_into, allan_deviation, edf_greenhall
from imulab.core.errors import InputError

# --------------------------------------------------------------------------- NBS14
# NBS14 reference data (NIST SP 1065, section 12.3 "Test suite"; W. Riley,
# "Handbook of Frequency Stability Analysis"): the 9-point frequency record and
# its published overlapping Allan deviations at tau = 1 and 2.
NBS14_FREQ_9 = [892.0, 809.0, 823.0, 798.0, 671.0, 644.0, 883.0, 903.0, 677.0]
NBS14_OADEV_9 = {1: 91.22945, 2: 85.95287}
# The 1000-point record is defined by its generator (SP 1065: n0 = 1234567890,
# n_{i+1} = 16807 n_i mod 2147483647, x_i = n_i / 2147483647), with published
# OADEV at tau = 1, 10, 100.
NBS14_OADEV_1000 = {1: 2.922319e-01, 10: 9.159953e-02, 100: 3.241343e-02}


def nbs14_1000():
    n = [1234567890]
    for _ in range(999):
        n.append((16807 * n[-1]) % 2147483647)
    assert n[1:4] == [395529916, 1209410747, 633705974]  # the three values SP 1065 prints
    return np.array(n, dtype=float) / 2147483647.0


def half_unit_last_digit(value, sig_digits):
    """Half a unit in the last printed place of a value printed to sig_digits."""
    return 0.5 * 10.0 ** (np.floor(np.log10(abs(value))) - (sig_digits - 1))


def test_nbs14_9_point_published_oadev():
    r = allan_deviation(NBS14_FREQ_9, 1.0, taus=[1, 2])
    for tau, adev in zip(r.taus, r.adev):
        pub = NBS14_OADEV_9[int(tau)]
        assert abs(adev - pub) <= half_unit_last_digit(pub, 7), (tau, adev, pub)


def test_nbs14_1000_point_published_oadev():
    r = allan_deviation(nbs14_1000(), 1.0, taus=[1, 10, 100])
    for tau, adev in zip(r.taus, r.adev):
        pub = NBS14_OADEV_1000[int(tau)]
        assert abs(adev - pub) <= half_unit_last_digit(pub, 7), (tau, adev, pub)


# --------------------------------------------------------------------------- allantools
def _check_equal(x, fs, taus, rtol=1e-9):
    ours = allan_deviation(x, fs, taus)
    t2, ad, _, ns = allantools.oadev(x, rate=fs, data_type="freq", taus=taus)
    np.testing.assert_array_equal(ours.taus, t2)
    np.testing.assert_array_equal(ours.n_clusters, ns)
    np.testing.assert_allclose(ours.adev, ad, rtol=rtol, atol=0)
    return ours


@pytest.mark.parametrize("n", [5, 10, 1001, 4096, 12345])
@pytest.mark.parametrize("taus", ["octave", "decade", "all"])
def test_equals_allantools_keywords(n, taus):
    x = np.random.default_rng(n).standard_normal(n) * 0.02 + 0.5
    _check_equal(x, 200.0, taus)


@pytest.mark.parametrize("n", [100_000, 1_000_000])
def test_equals_allantools_long_octave(n):
    rng = np.random.default_rng(7)
    x = rng.standard_normal(n) * 0.01 + 1e-4 * np.cumsum(rng.standard_normal(n)) / np.sqrt(200.0)
    _check_equal(x, 200.0, "octave")
    _check_equal(x, 200.0, np.array([0.005, 0.02, 1.0, 7.5, 60.0]))


def test_equals_allantools_1e7_samples():
    # 1e-9 must hold on the longest records too: white noise on a large bias
    # (an accelerometer z axis) plus a bias random walk, where the phase of a
    # plain running sum grows to ~1e7 * |error| and cancellation is worst.
    n = 10_000_000
    rng = np.random.default_rng(11)
    x = -9.80665 + 8e-3 * rng.standard_normal(n)
    x += np.cumsum(rng.standard_normal(n)) * 1e-6
    _check_equal(x, 200.0, np.array([1 / 200.0, 0.64, 81.92, 5242.88]))


def test_explicit_taus_rounded_sorted_and_noted():
    x = np.random.default_rng(1).standard_normal(5000)
    r = _check_equal(x, 200.0, [0.5, 0.0123, 0.0125, 0.1])
    # 0.0123 s -> 2.46 samples and 0.0125 s -> 2.5 samples both round to m = 2 (0.01 s)
    np.testing.assert_allclose(r.taus, [0.01, 0.1, 0.5])
    assert list(r.m) == [2, 20, 100]
    assert any("rounded" in note and "0.0123" in note for note in r.notes)
    assert any("duplicate" in note for note in r.notes)


def test_two_dimensional_equals_columns():
    x = np.random.default_rng(3).standard_normal((20_000, 3)) * [1.0, 1e-3, 50.0]
    r = allan_deviation(x, 100.0, "octave")
    assert r.adev.shape == (len(r.taus), 3) and r.edf.shape == r.adev.shape
    for j in range(3):
        rj = allan_deviation(x[:, j], 100.0, "octave")
        np.testing.assert_allclose(r.adev[:, j], rj.adev, rtol=1e-15)
        np.testing.assert_allclose(r.adev_hi[:, j], rj.adev_hi, rtol=1e-15)
    # A Fortran-ordered or non-float input gives the same numbers.
    np.testing.assert_allclose(allan_deviation(np.asfortranarray(x), 100.0).adev, r.adev, rtol=1e-15)


def test_phase_within_an_ulp_of_exact():
    # The running sum of the float64 terms (x_i - mean) must be within a few
    # ulps of max |S| of its exact value (an 80-bit long-double sum, 2^11 times
    # finer than float64), while a plain float64 running sum drifts far more.
    # (Which float64 mean is removed does not matter: a mean offset is a
    # linear phase ramp, which the second differences cancel exactly.)
    if np.finfo(np.longdouble).eps >= np.finfo(np.float64).eps:
        pytest.skip("no extended precision on this platform")
    n = 2_000_000
    rng = np.random.default_rng(5)
    x = 3.0 + 1e-3 * rng.standard_normal(n) + np.cumsum(rng.standard_normal(n)) * 1e-5
    ours = np.empty(n + 1)
    _phase_into(x, ours, 1024)
    terms = x - float(np.mean(x.astype(np.longdouble)))
    exact = np.concatenate([[0], np.cumsum(terms.astype(np.longdouble))])
    naive = np.concatenate([[0], np.cumsum(terms)])
    # remove the (harmless) ramp from a last-ulp difference of the removed mean
    ramp = np.arange(n + 1) * ((ours[-1] - float(exact[-1])) / n)
    err = float(np.max(np.abs((ours - ramp).astype(np.longdouble) - exact)))
    err_naive = float(np.max(np.abs(naive.astype(np.longdouble) - exact)))
    ulp = float(np.spacing(np.max(np.abs(ours))))
    # Bound: the final rounding of hi + (lo + local) is 0.5 ulp of |S|; the
    # block's own running sum (<= 1024 terms, |local| << |S|) adds far less,
    # so ~1 ulp; 4 ulp leaves a factor of 4 (a plain running sum is ~500 ulp off here).
    assert err <= 4 * ulp, (err, ulp)
    assert err < err_naive / 10, (err, err_naive)


# --------------------------------------------------------------------------- EDF and CI
@pytest.mark.parametrize("alpha", [2, 1, 0, -1, -2])
def test_edf_equals_allantools_greenhall(alpha):
    for N in (11, 101, 1001, 12346, 1_000_001):
        for m in (1, 2, 3, 5, 10, 33, 34, 50, 100, 1000, 10_000, 100_000):
            if m > (N - 2) // 2:
                continue
            try:
                ref = allantools.ci.edf_greenhall(alpha, 2, m, N, overlapping=True)
            except NotImplementedError:  # alpha = 2 with N <= 4 m: no formula in the paper
                continue
            assert edf_greenhall(alpha, m, N) == pytest.approx(ref, rel=1e-12)


@pytest.mark.parametrize("alpha", [0, -1, -2])
def test_edf_array_equals_the_scalar_algorithm_on_long_taus(alpha):
    # The compiled basic sum of the long taus of an "all" list (r <= 3, J > J_MAX)
    # and the table branches against edf_greenhall tau by tau.
    N = 20_001
    m = np.array([1, 7, 40, 3000, 3999, 4000, 4001, 5000, 6667, 8000, 9999, 10_000])
    ours = allan._edf_array(np.full(m.size, alpha), m, N)
    ref = [edf_greenhall(alpha, int(k), N) for k in m]
    np.testing.assert_allclose(ours, ref, rtol=1e-12, atol=0)


def test_interval_is_computed_on_first_use_and_kept():
    r = allan_deviation(np.random.default_rng(6).standard_normal(4000), 1.0, "octave")
    assert "edf" not in vars(r)
    lo = r.adev_lo
    assert r.adev_lo is lo and np.all(lo < r.adev) and np.all(r.adev < r.adev_hi)
    assert r.edf.shape == r.adev.shape

def test_interval_equals_allantools_confidence_interval():
    x = np.random.default_rng(2).standard_normal(3000)
    r = allan_deviation(x, 1.0, "octave", alpha=0)
    for adev, edf, lo, hi in zip(r.adev, r.edf, r.adev_lo, r.adev_hi):
        ref_lo, ref_hi = allantools.ci.confidence_interval(adev, edf)
        assert lo == pytest.approx(ref_lo, rel=1e-12) and hi == pytest.approx(ref_hi, rel=1e-12)
        assert lo < adev < hi


def test_interval_coverage_white_noise():
    # White rate noise of sigma per sample has adev(m) = sigma / sqrt(m) exactly.
    # Over 400 records the 1-sigma interval must hold the truth in 68.3 % of
    # them; binomial sd = sqrt(0.683 * 0.317 / 400) = 2.3 %, so +-7 % is 3 sd.
    rng = np.random.default_rng(9)
    hits = {1: 0, 16: 0, 128: 0}
    trials = 400
    for _ in range(trials):
        r = allan_deviation(rng.standard_normal(2048), 1.0, [1, 16, 128])
        for m, lo, hi in zip(r.m, r.adev_lo, r.adev_hi):
            hits[int(m)] += lo <= 1.0 / np.sqrt(m) <= hi
    for m, h in hits.items():
        assert abs(h / trials - 0.683) < 0.07, (m, h / trials)


def test_noise_type_from_the_curve():
    rng = np.random.default_rng(4)
    white = allan_deviation(rng.standard_normal(100_000), 1.0, "octave")
    assert np.all(white.alpha[:10] == 0)
    walk = allan_deviation(np.cumsum(rng.standard_normal(100_000)), 1.0, "octave")
    assert np.all(walk.alpha[2:12] == -2)
    step = np.diff(np.round(rng.standard_normal(100_001) * 0.01 + np.arange(100_001) * 0.3))  # quantized angle
    quant = allan_deviation(step, 1.0, "octave")
    assert np.all(quant.alpha[:6] == 2)


def test_to_dict_is_json():
    r = allan_deviation(np.random.default_rng(0).standard_normal((500, 2)), 10.0, [0.1, 1.0])
    d = json.loads(json.dumps(r.to_dict()))
    assert d["taus"] == [0.1, 1.0] and len(d["adev"]) == 2 and len(d["adev"][0]) == 2
    assert d["n_clusters"] == [500 - 2 + 1, 500 - 20 + 1]


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "kwargs, field, words",
    [
        (dict(x=[1.0, 2.0], fs=1.0), "x", "at least 3"),
        (dict(x=[1.0, np.nan, 2.0, 3.0], fs=1.0), "x", "non-finite"),
        (dict(x=[1.0, np.inf, 2.0, 3.0], fs=1.0), "x", "sample 1"),
        (dict(x=np.zeros((4, 2, 2)), fs=1.0), "x", "shape"),
        (dict(x=["a", "b", "c"], fs=1.0), "x", "numbers"),
        (dict(x=np.ones(10), fs=0.0), "fs", "positive"),
        (dict(x=np.ones(10), fs=float("nan")), "fs", "positive"),
        (dict(x=np.ones(10), fs=1.0, taus="weekly"), "taus", "octave"),
        (dict(x=np.ones(10), fs=1.0, taus=[]), "taus", "empty"),
        (dict(x=np.ones(10), fs=1.0, taus=[-1.0]), "taus", "positive"),
        (dict(x=np.ones(10), fs=100.0, taus=[0.001]), "taus", "shorter than one sample"),
        (dict(x=np.ones(10), fs=1.0, taus=[5.0]), "taus", "longest tau it supports is 4 s"),
    ],
)
def test_bad_input(kwargs, field, words):
    with pytest.raises(InputError) as e:
        allan_deviation(**kwargs)
    assert e.value.field == field
    assert words in e.value.message


def test_kernels_load_from_the_disk_cache_in_a_new_process(tmp_path):
    # What `make setup` does (allan.warm_up) fills numba's cache; a fresh process
    # (a new server) must then load every kernel it runs from that cache and
    # compile none: no compilation at request time. Checked on the dispatchers'
    # hit/miss counters, not on timing.
    import os
    import subprocess
    import sys

    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    subprocess.run([sys.executable, "-c", "from imulab.core import allan; allan.warm_up()"], env=env, check=True,
                   timeout=600)
    assert list(tmp_path.rglob("*.nbi")) and list(tmp_path.rglob("*.nbc"))  # index + machine code
    code = (
        "import json, numpy as np\n"
        "from imulab.core import allan\n"
        "x = np.random.default_rng(0).standard_normal(1000)\n"
        "allan.allan_deviation(x, 10.0)\n"
        "allan.allan_deviation(np.column_stack([x, x]), 10.0, 'all').adev_hi\n"
        "allan._cores_free = lambda: True  # the threaded kernels too\n"
        "allan._PARALLEL_MIN_TERMS = 0\n"
        "allan.allan_deviation(x, 10.0, 'all'); allan.allan_deviation(x, 10.0)\n"
        "ks = (allan._phase_into, allan._second_difference_sums_serial, allan._tau_groups, allan._edf_mid,\n"
        "      allan._second_difference_sums, allan._second_difference_sums_split, allan._group_cuts)\n"
        "print(json.dumps([[sum(k.stats.cache_hits.values()), sum(k.stats.cache_misses.values())] for k in ks]))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], env=env, check=True, capture_output=True, text=True,
                         timeout=600)
    stats = json.loads(out.stdout.strip().splitlines()[-1])
    for hits, misses in stats:
        assert hits >= 1 and misses == 0, stats


def test_warm_up_in_the_background_returns_a_thread():
    th = allan.warm_up(background=True)
    th.join(timeout=600)
    assert not th.is_alive()


@pytest.mark.parametrize("n, taus", [(100_003, "octave"), (100_003, "decade"), (20_011, "all"), (5_000, "octave")])
def test_threaded_and_serial_kernels_equal_the_direct_sums(n, taus):
    # The fused kernels (blocks, runs of doubling taus sharing their loads, the tail
    # of each tau's range summed apart) against the defining sum of NIST SP 1065
    # eq. (11) per tau, as a numpy expression. Both are float64 sums of the same
    # terms in different orders: ~sqrt(terms) ulps apart at worst, 1e-13 is 100x that.
    x = np.random.default_rng(n).standard_normal(n)
    phase = np.empty(n + 1)
    allan._phase_into(x, phase, allan._BLOCK)
    ms, _ = allan._cluster_sizes(taus, n, 1.0)
    gstart, gsize = allan._tau_groups(ms)
    direct = np.array([np.sum((phase[2 * m:] - 2.0 * phase[m:-m] + phase[:-2 * m]) ** 2) for m in ms])
    threaded = np.zeros((8, ms.size))
    allan._second_difference_sums(phase, ms, gstart, gsize, allan._SUM_BLOCK, threaded)
    serial = np.zeros((1, ms.size))
    allan._second_difference_sums_serial(phase, ms, gstart, gsize, allan._SUM_BLOCK, serial)
    split = np.zeros(ms.size)
    cuts = allan._group_cuts(ms, gstart, gsize, n + 1, 8)
    assert cuts[0] == 0 and cuts[-1] == gstart.size and np.all(np.diff(cuts) >= 0)
    allan._second_difference_sums_split(phase, ms, gstart, gsize, cuts, allan._SUM_BLOCK, split)
    np.testing.assert_allclose(threaded.sum(axis=0), direct, rtol=1e-13, atol=0)
    np.testing.assert_allclose(serial[0], direct, rtol=1e-13, atol=0)
    # Tau ranges own their taus' sums: the same terms in the same order as on one thread.
    np.testing.assert_array_equal(split, serial[0])


@pytest.mark.parametrize("m, s, e", [(1, 0, 4096), (37, 100, 2100), (500, 3, 3), (1000, 4000, 4011), (11, 7, 27)])
def test_vector_run_kernel_equals_the_plain_run_kernel(m, s, e):
    # The hand-written vector kernel (a sliding window of the far stream) against the loop LLVM
    # vectorises itself, for 12 consecutive taus from m over samples s .. e (0, 1, 5 and 1024
    # steps of 4; e - s not a multiple of 4: the rest goes through the plain kernel). Same terms
    # in a different order and with a different rounding of each difference: a few ulps of the
    # sum, 1e-13 is 100x that.
    n = 30_000
    phase = np.empty(n + 1)
    allan._phase_into(np.random.default_rng(m).standard_normal(n) + 0.3, phase, allan._BLOCK)
    acc = np.zeros(allan._RUN + 2)
    allan._run_into(phase, m, s, e, acc, 1)
    plain = allan._sum_d2_run(phase[s:e], phase[s + m:e + m + allan._RUN - 1],
                              phase[s + 2 * m:e + 2 * m + 2 * allan._RUN - 2])
    direct = [np.sum((phase[s + 2 * (m + q):e + 2 * (m + q)] - 2.0 * phase[s + m + q:e + m + q] + phase[s:e]) ** 2)
              for q in range(allan._RUN)]
    assert acc[0] == 0.0 and acc[-1] == 0.0  # the taus' own entries only
    np.testing.assert_allclose(acc[1:-1], plain, rtol=1e-13, atol=0)
    np.testing.assert_allclose(acc[1:-1], direct, rtol=1e-13, atol=0)


def test_interval_in_chunks_equals_one_chunk(monkeypatch):
    # The EDF and the interval are evaluated in chunks of taus (memory); element-wise, with the
    # EDF's running minimum carried across chunks, so the bits do not depend on the chunk size.
    x = np.random.default_rng(12).standard_normal((6000, 2)).cumsum(axis=0) * 1e-3 + np.random.default_rng(13).standard_normal((6000, 2))
    whole = allan_deviation(x, 10.0, "all")
    ref = (whole.edf, whole.adev_lo, whole.adev_hi)
    monkeypatch.setattr(allan, "_CI_CHUNK", 7)
    chunked = allan_deviation(x, 10.0, "all")
    for a, b in zip(ref, (chunked.edf, chunked.adev_lo, chunked.adev_hi)):
        np.testing.assert_array_equal(a, b)
    assert np.any(np.diff(whole.edf[:, 0]) == 0)  # the running minimum acted (a carry across chunks was tested)
