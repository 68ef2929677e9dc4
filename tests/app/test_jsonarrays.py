"""Large JSON arrays of numbers -> float arrays (imulab.app.jsonarrays): the matrices cut out of a body before
the parse (the same document as a plain parse, bit for bit, and the plain parse with its answers wherever a span
is not certainly a matrix), the rows validated into arrays, and the packed replay trajectories."""

from __future__ import annotations

import json

import numpy as np
import orjson
import pytest
from pydantic import BaseModel, ValidationError

from imulab.app import jsonarrays as jm
from imulab.app import strict_json
from imulab.app.jsonarrays import float_rows, rows_to_array
from imulab.app.replays import packed


class Body(BaseModel):
    samples: float_rows(3)


def test_rows_become_one_float_array():
    a = rows_to_array([[1, 2.5, -3e-9], [4, 5, 6]], 3)
    assert a.dtype == np.float64 and a.shape == (2, 3)
    np.testing.assert_array_equal(a, [[1, 2.5, -3e-9], [4, 5, 6]])
    assert rows_to_array([], 3).shape == (0, 3)
    # As pydantic's lax floats: numeric strings and booleans convert.
    np.testing.assert_array_equal(rows_to_array([["1.5", True, 0]], 3), [[1.5, 1.0, 0.0]])


@pytest.mark.parametrize("rows, says", [
    ([[1, 2], [3, 4, 5]], "row 0 has 2 values; every row needs 3"),
    ([[1, 2, 3], 4], "row 1 is not a list"),
    ([[1, 2, 3], [4, "x", 6]], "row 1, value 1"),
    ([[1, 2, 3], [4, [5], 6]], "row 1, value 1"),
    ([[1, 2, 3], [4, None, 6]], "NaN or infinite (first in row 1)"),
    ({"a": 1}, "expected a list of rows of 3 numbers"),
])
def test_bad_rows_name_the_row(rows, says):
    with pytest.raises(ValueError) as err:
        rows_to_array(rows, 3)
    assert says in str(err.value)


def test_the_model_field_validates_to_an_array_and_keeps_its_schema():
    b = Body.model_validate({"samples": [[0, 1, 2]]})
    assert isinstance(b.samples, np.ndarray) and b.samples.shape == (1, 3)
    assert b.model_dump() == {"samples": [[0.0, 1.0, 2.0]]}
    with pytest.raises(ValidationError) as err:
        Body.model_validate({"samples": [[0, 1]]})
    assert err.value.errors()[0]["loc"] == ("samples",)
    schema = Body.model_json_schema()["properties"]["samples"]
    assert schema["type"] == "array" and schema["items"]["items"] == {"type": "number"}


def test_packed_trajectories_round_trip_to_the_bit():
    rng = np.random.default_rng(0)
    n = 1001
    traj = {"t": np.arange(n) / 200.0, "lat_deg": 45 + rng.normal(size=n) * 1e-3,
            "lon_deg": 7 + rng.normal(size=n) * 1e-3, "alt_m": rng.normal(size=n),
            "velocity_ned": rng.normal(size=(n, 3)), "rph_deg": rng.normal(size=(n, 3)) * 100}
    stored = packed.pack(traj)
    assert all(isinstance(stored[k], str) for k in packed.COLUMNS)
    back = packed.unpack(stored)
    for k, v in traj.items():
        np.testing.assert_array_equal(back[k], v)
    # Results stored before (plain lists) read the same.
    legacy = packed.unpack({k: np.asarray(v).tolist() for k, v in traj.items()})
    for k, v in traj.items():
        np.testing.assert_array_equal(legacy[k], v)
    # Decimated for display: every k-th sample, the answer's JSON lists.
    shown = packed.decimate(back, 100)
    assert len(shown["t"]) <= 100 and shown["rph_deg"].shape[1] == 3
    doc = orjson.loads(packed.dumps({"x": shown}))
    assert doc["x"]["t"] == shown["t"].tolist() and doc["x"]["rph_deg"][3] == shown["rph_deg"][3].tolist()


# The matrices cut out of a body before the parse.

ROWS = 400  # 400 rows of three numbers: well above MIN_BYTES


def _plain(doc):
    """``doc`` with every array as nested lists (what a plain parse gives)."""
    if isinstance(doc, np.ndarray):
        return doc.tolist()
    if isinstance(doc, dict):
        return {k: _plain(v) for k, v in doc.items()}
    if isinstance(doc, list):
        return [_plain(v) for v in doc]
    return doc


def _bits(doc):
    """The float bits of every number (so 0.0 and -0.0, and every last digit, are told apart)."""
    if isinstance(doc, np.ndarray):
        return doc.view(np.int64).tolist()
    if isinstance(doc, dict):
        return {k: _bits(v) for k, v in doc.items()}
    if isinstance(doc, list):
        return [_bits(v) for v in doc]
    if isinstance(doc, float):
        return np.float64(doc).view(np.int64).item()
    return doc


def _same_as_plain(body: bytes) -> dict:
    parsed = jm.Parsed(body)
    value, plain = parsed.value(), strict_json.loads(body)
    assert _plain(value) == plain
    as_arrays = {k: (np.asarray(v, dtype=float) if isinstance(v, list) and v and isinstance(v[0], list) else v)
                 for k, v in plain.items()} if isinstance(plain, dict) else plain
    assert _bits(value) == _bits(as_arrays)
    return value


@pytest.mark.parametrize("dumps", [lambda d: json.dumps(d).encode(), orjson.dumps,
                                   lambda d: json.dumps(d, indent=2).encode(),
                                   lambda d: json.dumps(d, separators=(",", ":")).encode()],
                         ids=["json", "orjson", "indent", "compact"])
def test_matrices_become_arrays_with_the_exact_values(dumps):
    rng = np.random.default_rng(3)
    a = rng.standard_normal((ROWS, 3)) * 10.0 ** rng.integers(-300, 300, size=(ROWS, 3))
    a[0] = [0.0, -0.0, 5e-324]  # zero, negative zero, the smallest subnormal
    b = rng.integers(-10 ** 15, 10 ** 15, size=(ROWS, 6)).tolist()  # integers become floats, as pydantic makes them
    body = dumps({"rate_hz": 200.0, "faces": {"+x": a.tolist()}, "ints": b, "label": "[[1, 2]]"})
    value = _same_as_plain(body)
    assert isinstance(value["faces"]["+x"], np.ndarray) and value["faces"]["+x"].shape == (ROWS, 3)
    assert isinstance(value["ints"], np.ndarray) and value["ints"].dtype == np.float64
    assert value["label"] == "[[1, 2]]"


def _rows(n=ROWS, width=3) -> str:
    return "[" + ", ".join("[" + ", ".join(f"{i * width + j}.5" for j in range(width)) + "]" for i in range(n)) + "]"


@pytest.mark.parametrize("bad", [
    "[1.5, 2.5]",  # a ragged row
    "[1.5, 2.5, true]",  # a JSON literal
    '[1.5, 2.5, "3"]',  # a string
    "[1.5, 2.5, 01]", "[1.5, 2.5, +1]", "[1.5, 2.5, .5]", "[1.5, 2.5, 1.]", "[1.5, 2.5, 1e]",  # not JSON numbers
    "[1.5 2.5, 3.5]", "[1.5,, 3.5]", "[1.5, 2.5, 3.5,]", "[]",  # separators
    "[1.5, 2.5, NaN]",  # Python's NaN literal: the plain path names the field
])
def test_anything_but_a_matrix_is_parsed_as_before(bad):
    rows = _rows()
    body = ('{"samples": ' + rows[:-1] + ", " + bad + "]}").encode()
    parsed = jm.Parsed(body)
    assert parsed.skeleton == body  # nothing cut out: the whole body goes through the plain parse
    try:
        plain = strict_json.loads(body)
    except json.JSONDecodeError:
        with pytest.raises(json.JSONDecodeError):
            parsed.value()
    else:
        assert _plain(parsed.value()) == plain


def test_three_dimensional_arrays_and_matrices_inside_strings():
    rows = _rows()
    body = ('{"extra": [' + rows + ", " + rows + '], "faces": {"+x": ' + rows + "}}").encode()
    value = _same_as_plain(body)
    assert all(isinstance(m, np.ndarray) for m in value["extra"])
    # A matrix inside a string: the cut skeleton is not valid JSON, so the whole body takes the plain parse.
    body = ('{"note": "' + rows + '", "faces": {"+x": ' + rows + "}}").encode()
    assert jm.Parsed(body).skeleton == body
    assert _same_as_plain(body)["note"] == rows


def test_a_repeated_key_is_found_in_the_skeleton():
    rows = _rows()
    body = ('{"faces": {"+x": ' + rows + ', "+x": ' + rows + "}}").encode()
    err = jm.Parsed(body).duplicate_key()
    assert err is not None and err.field == "faces.+x"


def test_a_body_of_brackets_is_read_once():
    """No quadratic rescans: a body of 200 000 nested brackets parses (or fails) at the plain parse's speed."""
    body = b"[" * 100_000 + b"1" + b"]" * 100_000
    parsed = jm.Parsed(body)
    assert parsed.skeleton == body
