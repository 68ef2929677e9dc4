"""The capture CSV: the one reader and writer of ``t,ax,ay,az,gx,gy,gz`` files.

``imulab capture`` writes it, ``GET /api/recordings/{id}/data?format=csv``
streams it, and the noise and replay uploads read it (docs/contract.md §1):
a header line, then one row per sample with t in seconds from the device timer
(unwrapped), accelerations in m/s^2 and rates in rad/s. t is written to the
microsecond and the data with 9 significant digits, so float32 samples survive
the round trip exactly.

Examples
--------
>>> import io, numpy as np
>>> buf = io.StringIO()
>>> write(buf, np.array([[0.0, 0, 0, -9.8, 0, 0, 0.001], [0.005, 0, 0, -9.8, 0, 0, 0.001]]))
>>> table = read(buf.getvalue())
>>> table.samples.shape, round(table.rate_hz)
((2, 6), 200)
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from typing import TextIO

import numpy as np

from . import fastcsv
from .errors import InputError

__all__ = ["COLUMNS", "HEADER", "CaptureTable", "format_rows", "write", "read"]

#: Columns of a capture, in order.
COLUMNS = ("t", "ax", "ay", "az", "gx", "gy", "gz")
#: The header line (without its newline).
HEADER = ",".join(COLUMNS)
#: The header of a file without times (noise uploads only; the rate is then given apart).
HEADER_NO_T = ",".join(COLUMNS[1:])
#: Number formats: t to the microsecond, data with 9 significant digits (float32 exactly).
FORMATS = ["%.6f"] + ["%.9g"] * 6


@dataclass(frozen=True)
class CaptureTable:
    """A capture read from CSV: ``samples`` (n, 6) ax..gz and ``t`` (n,) in s, or None for a file without t."""

    samples: np.ndarray
    t: np.ndarray | None

    @property
    def rate_hz(self) -> float | None:
        """The sample rate from t, 1 / median(diff t), Hz (None without t or with one row)."""
        if self.t is None or len(self.t) < 2:
            return None
        return float(1.0 / np.median(np.diff(self.t)))

    @property
    def rows(self) -> np.ndarray:
        """``(n, 7)`` rows ``t, ax, ..., gz`` (a file with t only)."""
        if self.t is None:
            raise ValueError("this capture has no t column")
        return np.column_stack([self.t, self.samples])


def format_rows(rows: np.ndarray) -> str:
    """``(n, 7)`` rows as CSV lines (no header), in the capture's number formats."""
    buf = io.StringIO()
    np.savetxt(buf, np.asarray(rows, dtype=float).reshape(-1, len(COLUMNS)), fmt=FORMATS, delimiter=",")
    return buf.getvalue()


def write(fh: TextIO, rows: np.ndarray | None = None, *, header: bool = True) -> None:
    """Write the header (unless ``header`` is False) and ``rows`` (n, 7) to ``fh``."""
    if header:
        fh.write(HEADER + "\n")
    if rows is not None and len(rows):
        fh.write(format_rows(rows))


def read(data: bytes | str, *, field: str = "file", allow_no_t: bool = False) -> CaptureTable:
    """Parse a capture CSV; every problem is an :class:`InputError` on ``field`` saying what to fix.

    The rows are read by :func:`imulab.core.fastcsv.parse_rows` (one compiled pass, the doubles nearest
    the decimals); a file it refuses (``nan``, spaces, a ragged row, 17-digit values) is read by
    ``numpy.loadtxt``, whose messages name the problem. The checks below apply either way.

    Parameters
    ----------
    data : bytes or str
        The file (UTF-8). The header is required, spaces and case in it are ignored.
    field : str
        The name of the input in the error messages (``"file"``, ``"imu"``).
    allow_no_t : bool
        Also accept ``ax,ay,az,gx,gy,gz`` (no t column).

    Returns
    -------
    CaptureTable
        With t strictly increasing and every value finite.
    """
    raw = bytes(data) if isinstance(data, bytes | bytearray) else data.encode("utf-8")
    raw = raw[3:] if raw.startswith(b"\xef\xbb\xbf") else raw  # a byte-order mark
    first_raw, _, body = raw.partition(b"\n")
    first = first_raw.decode("utf-8", errors="replace").strip()
    header = [h.strip().lower() for h in first.split(",")]
    with_t = header == list(COLUMNS)
    if not with_t and not (allow_no_t and header == list(COLUMNS[1:])):
        also = f" or {HEADER_NO_T}" if allow_no_t else ""
        raise InputError(field, f"the first line must be the header {HEADER} (as `imulab capture` writes){also}; "
                                f"got {first[:60]!r}")  # as written: its spaces and case are what to fix
    if not body or body.isspace():  # (not body.strip(): that copies the whole file)
        raise InputError(field, "the file has a header but no rows of samples")
    rows = fastcsv.parse_rows(body, len(header))
    if rows is None:
        try:
            text = raw.decode("utf-8", errors="replace")
            rows = np.loadtxt(io.StringIO(text), delimiter=",", skiprows=1, ndmin=2)
        except ValueError as exc:
            raise InputError(field, f"could not read the CSV: {exc}") from None
    if rows.shape[1] != len(header):
        raise InputError(field, f"expected {len(header)} columns, got {rows.shape[1]}")
    # One reduction, no n x 7 mask: a non-finite value makes the sum non-finite (a finite sum that
    # overflowed also does, and then the scan below finds nothing to report).
    bad = np.argwhere(~np.isfinite(rows)) if not np.isfinite(rows.sum()) else ()
    if len(bad):
        r, c = (int(v) for v in bad[0])
        raise InputError(field, f"line {r + 2}, column {header[c]}: {rows[r, c]} is not a finite number; "
                                "drop or interpolate such rows first")
    if not with_t:
        return CaptureTable(samples=rows, t=None)
    if np.any(np.diff(rows[:, 0]) <= 0):
        raise InputError(field, "column t must increase strictly (duplicated or out-of-order rows)")
    return CaptureTable(samples=rows[:, 1:], t=rows[:, 0])
