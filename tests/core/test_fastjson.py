"""The compiled JSON matrix reader gives the double nearest each decimal (the bits of float()) or refuses."""

from __future__ import annotations

import json
import random

import numpy as np
import pytest

from imulab.core import fastjson


def _bits(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float64).ravel().view(np.uint64)


def test_repr_of_doubles_of_every_magnitude_reads_back_to_the_bit():
    rng = np.random.default_rng(3)
    vals = np.concatenate([rng.normal(0, 0.01, 30_000), rng.normal(0, 10, 9_000),
                           np.exp(rng.uniform(-700, 700, 20_000)) * rng.choice([-1, 1], 20_000),
                           rng.integers(-2**62, 2**62, 5_000).astype(float),
                           [0.0, -0.0, 5e-324, 2.2250738585072014e-308, 1.7976931348623157e308, 0.1, 0.3]])
    vals = vals[: len(vals) // 3 * 3]
    got = fastjson.parse_matrix(json.dumps(vals.reshape(-1, 3).tolist()).encode())
    assert got.shape == (len(vals) // 3, 3)
    assert np.array_equal(_bits(got), _bits(vals))


def test_decimals_of_up_to_19_digits_any_exponent_and_exact_halfways():
    rnd = random.Random(4)
    texts = []
    for _ in range(30_000):
        d = rnd.randint(1, 19)
        digits = str(rnd.randint(10 ** (d - 1), 10 ** d - 1))
        cut = rnd.randint(0, d)
        frac = "." + digits[cut:] if digits[cut:] else ""
        texts.append(f"{'-' if rnd.random() < 0.5 else ''}{digits[:cut] or '0'}{frac}e{rnd.randint(-330, 300)}")
    for _ in range(3_000):  # odd integers in [2^53, 2^54): exactly between two doubles (ties to even)
        n = rnd.randrange(2**53 + 1, 2**54, 2)
        texts += [str(n), f"{n}0", f"{n * 5}e-1", str(n * 2 ** rnd.randint(1, 20))]
    texts += ["1." + "0" * 30 + "1", "123456789012345678901234567890", "0." + "0" * 29 + "1", "6e-400", "-0.0"]
    got = fastjson.parse_matrix(("[" + ",".join(f"[{t}]" for t in texts) + "]").encode())
    assert np.array_equal(_bits(got), _bits([float(t) for t in texts]))


def test_whitespace_and_forms_it_reads():
    got = fastjson.parse_matrix(b" [ [ 1 , -0 , 2.5E+3 ] ,\n\t[4,5,6e-1]]\r\n")
    assert got.tolist() == [[1.0, -0.0, 2500.0], [4.0, 5.0, 0.6]]
    assert np.signbit(got[0, 1])
    assert np.isinf(fastjson.parse_matrix(b"[[1e400]]")[0, 0])  # float()'s value; the validation refuses it


@pytest.mark.parametrize("span", [b"[[1,2],[3]]", b"[[01]]", b"[[1.]]", b"[[.5]]", b"[[+1]]", b"[[1e]]", b"[[1,]]",
                                  b"[[]]", b"[]", b"[[1]],", b"[[1] [2]]", b"[[NaN]]", b"[[1, 2]", b'[["1"]]',
                                  b"[[1],[2,]]", b"[[-]]", b"[[1e+]]", b"[[--1]]", b"[[1]]x", b"[[[1]]]",
                                  b"[[true]]", b"[[1],]", b"[[1 2]]"])
def test_refuses_anything_but_a_matrix_of_json_numbers(span):
    assert fastjson.parse_matrix(span) is None


def test_random_bit_patterns_repr_d_read_back_to_the_bit():
    """Every finite double is equally likely (uniform bits: every exponent, subnormals included)."""
    bits = np.random.default_rng(13).integers(0, 2**64, 60_000, dtype=np.uint64, endpoint=False)
    vals = bits.view(np.float64)
    vals = vals[np.isfinite(vals)][: 57_000]
    got = fastjson.parse_matrix(("[" + ",".join(f"[{v!r}]" for v in vals.tolist()) + "]").encode())
    assert np.array_equal(_bits(got), _bits(vals))


@pytest.mark.parametrize("digits", range(1, 20))
def test_a_number_ending_anywhere_in_an_eight_byte_word_and_at_the_body_s_end(digits):
    """The eight-digit word reads past the number (into its separator, or stops at the body's end); up to
    19 significant digits, the fast paths' (more are ``float()``'s, a few a matrix)."""
    rnd = random.Random(digits)
    texts = [f"0.{rnd.randint(0, 10 ** digits - 1):0{digits}d}" for _ in range(200)]
    d = min(digits, 18)
    texts += [f"-{rnd.randint(1, 9)}.{rnd.randint(0, 10 ** d - 1):0{d}d}e-{rnd.randint(0, 30)}" for _ in range(200)]
    for sep, close in ((",", "]"), (" ,", " ] "), ("\n,\t", "\r\n]")):
        span = ("[[" + f"]{sep}[".join(texts) + close + "]").encode()
        assert np.array_equal(_bits(fastjson.parse_matrix(span)), _bits([float(t) for t in texts]))
    for t in texts[:20]:  # the body ends right after the digits: refused, never read past
        assert fastjson.parse_matrix(f"[[{t}".encode()) is None
        assert fastjson.parse_matrix(f"[[{t}]]".encode())[0, 0] == float(t)
