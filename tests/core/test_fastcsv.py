"""The compiled CSV reader gives the double nearest each decimal (the bits of float()) or refuses."""

from __future__ import annotations

import numpy as np
import pytest

from imulab.core import capture_csv, fastcsv


def _reference(text: bytes) -> np.ndarray:
    return np.array([[float(v) for v in line.split(b",")] for line in text.strip().split(b"\n")])


@pytest.mark.parametrize("fmt", ["%.9g", "%.6f", "%.15g", "%.17g", "%.3e", "%g", "%.0f", "%.25f"])
def test_values_are_the_nearest_doubles(fmt):
    rng = np.random.default_rng(5)
    vals = np.concatenate([rng.normal(0, 1, 900), rng.normal(0, 1e-5, 900), rng.uniform(-1e4, 1e4, 900),
                           10.0 ** rng.uniform(-30, 30, 30)])  # a few off the fast path (read by float())
    rng.shuffle(vals)
    text = "\n".join(",".join(fmt % v for v in vals[i:i + 3]) for i in range(0, len(vals), 3)).encode()
    got = fastcsv.parse_rows(text, 3)
    if got is None:  # too many values off the fast path: the general reader's job
        assert fmt in ("%.17g", "%.25f"), "only files with many 17-digit values go to the general reader"
        return
    assert np.array_equal(got.view(np.int64), _reference(text).view(np.int64))


def test_forms_it_reads():
    got = fastcsv.parse_rows(b"-0,1e5,+2.\r\n.5,-1.25E-3,12345678901234567890\n\n", 3)
    assert got.tolist() == [[-0.0, 1e5, 2.0], [0.5, -1.25e-3, 1.2345678901234567e19]]
    assert np.signbit(got[0, 0])


@pytest.mark.parametrize("body", [b"1,2,3\n4,5\n", b"1,2,nan\n", b"1, 2,3\n", b"1,2,3\n\n4,5,6\n", b"1e,2,3\n",
                                  b"1,2,3,4\n", b"a,b,c\n", b"1;2;3\n", b"--1,2,3\n"])
def test_refuses_what_the_general_reader_must_name(body):
    assert fastcsv.parse_rows(body, 3) is None


def test_capture_csv_reads_the_same_either_way():
    rows = np.column_stack([np.arange(50) * 0.005, np.random.default_rng(2).normal(0, 1, (50, 6))])
    text = capture_csv.HEADER + "\n" + capture_csv.format_rows(rows)
    fast = capture_csv.read(text.encode()).rows
    slow = np.loadtxt(text.splitlines(), delimiter=",", skiprows=1)
    assert np.array_equal(fast, slow)
