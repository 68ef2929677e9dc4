"""JSON rows -> float arrays inside the validation (app/jsonarrays.py) and the packed replay trajectories."""

from __future__ import annotations

import numpy as np
import orjson
import pytest
from pydantic import BaseModel, ValidationError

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
