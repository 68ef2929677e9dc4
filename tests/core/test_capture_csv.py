"""The capture CSV (imulab.core.capture_csv): one writer, one reader, exact round trip, errors naming the field."""

from __future__ import annotations

import io

import numpy as np
import pytest

from imulab.core import capture_csv
from imulab.core.errors import InputError


def _rows(n=50, fs=200.0):
    rng = np.random.default_rng(3)
    t = np.arange(n) / fs
    data = rng.normal(0, 0.05, (n, 6)).astype(np.float32) + np.float32([0, 0, -9.81, 0, 0, 0])
    return np.column_stack([t, data.astype(float)])


def test_round_trip_is_exact_for_float32_samples():
    rows = _rows()
    buf = io.StringIO()
    capture_csv.write(buf, rows)
    text = buf.getvalue()
    assert text.splitlines()[0] == capture_csv.HEADER == "t,ax,ay,az,gx,gy,gz"
    table = capture_csv.read(text.encode())
    np.testing.assert_array_equal(table.samples.astype(np.float32), rows[:, 1:].astype(np.float32))
    np.testing.assert_allclose(table.t, rows[:, 0], atol=5e-7)
    assert table.rate_hz == pytest.approx(200.0)
    np.testing.assert_array_equal(table.rows, np.column_stack([table.t, table.samples]))


def test_header_without_t_only_when_allowed():
    text = "ax,ay,az,gx,gy,gz\n0,0,-9.8,0,0,0\n"
    assert capture_csv.read(text, allow_no_t=True).t is None
    with pytest.raises(InputError, match="first line must be the header t,ax") as e:
        capture_csv.read(text, field="imu")
    assert e.value.field == "imu"


def test_a_wrong_header_is_quoted_as_written():
    """The message quotes the first line with its spaces and case (issue 15: a message lost its spaces)."""
    with pytest.raises(InputError) as e:
        capture_csv.read("\ufeffTime Stamp, AX, AY, AZ, GX, GY, GZ\r\n0,0,0,-9.8,0,0,0\n", field="imu")
    assert e.value.message.endswith("got 'Time Stamp, AX, AY, AZ, GX, GY, GZ'")
    assert capture_csv.read(" T, AX ,ay,az,gx,gy,GZ\n0,0,0,-9.8,0,0,0\n").samples.shape == (1, 6)  # as before


@pytest.mark.parametrize("body,match", [
    ("", "no rows"),
    ("0,1,2\n", "expected 7 columns"),
    ("0,0,0,-9.8,0,0,nan\n", "line 2, column gz"),
    ("0,0,0,-9.8,0,0,0\n0,0,0,-9.8,0,0,0\n", "increase strictly"),
    ("0,0,0,-9.8,0,0,x\n", "could not read"),
])
def test_bad_files_name_the_field_and_the_fix(body, match):
    with pytest.raises(InputError, match=match) as e:
        capture_csv.read((" T, ax,AY,az,gx,gy,gz\n" + body).encode(), field="file")
    assert e.value.field == "file"
