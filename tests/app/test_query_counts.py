"""Lists of calibrations cost a constant number of SQL statements, whatever their length.

The read model (:mod:`imulab.app.records.readmodel`) loads the rows of a list and
then their captures, approvals, limits and noise each in one statement; a list
of 100 calibrations costs what a list of 10 does. Counted with a SQLAlchemy
``before_cursor_execute`` listener on the test's connection, per request.
"""

from __future__ import annotations

import uuid

import numpy as np
import pytest
import sqlalchemy as sa

from imulab.core import sim

FS, SECONDS = 100.0, 2.0
MODEL = "QC-MODEL"


def _calibrate(client, auth, serial, seed):
    caps = sim.six_face_captures(sim.ImuModel.gx3_25(seed), fs=FS, seconds=SECONDS, rng=np.random.default_rng(seed))
    r = client.post(f"/api/units/{serial}/accel-calibrations",
                    json={"rate_hz": FS, "units": "m/s^2", "faces": {k: v.tolist() for k, v in caps.items()}},
                    headers=auth("fixture"))
    assert r.status_code == 201, r.text
    return r.json()


def _copies(session_factory, template_id: int, n: int) -> None:
    """``n`` more draft revisions of the template's unit, written straight to the tables (fast)."""
    from imulab.app.auth.service import Principal
    from imulab.app.calibrations import service
    from imulab.app.calibrations.models import Calibration
    from imulab.app.units.models import Unit

    with session_factory() as s:
        cal = s.get(Calibration, template_id)
        unit = s.get(Unit, cal.unit_id)
        result = {**cal.parameters, **cal.details, "uncertainty": cal.uncertainty, "checks": cal.checks,
                  "method": cal.method}
        raw = [service.RawCapture(f, np.zeros((2, 3)) + i, "m/s^2", FS) for i, f in enumerate(("+x", "-x"))]
        for _ in range(n):
            service.store(s, unit, kind="accel", result=result, conditions=cal.conditions, raw=raw,
                          principal=Principal(token_id=None, name="qc", role="fixture"))
        s.commit()


@pytest.fixture()
def counter(connection):
    seen: list[str] = []

    def count(conn, cursor, statement, parameters, context, executemany):
        seen.append(statement)

    sa.event.listen(connection, "before_cursor_execute", count)
    yield seen
    sa.event.remove(connection, "before_cursor_execute", count)


def _statements(client, auth, counter, path: str) -> int:
    counter.clear()
    r = client.get(path, headers=auth("technician"))
    assert r.status_code == 200, r.text
    return len(counter)


def _lists(serial: str) -> list[str]:
    return [f"/api/units/{serial}/calibrations", f"/api/units/{serial}/history",
            f"/api/models/{MODEL}/fleet?basis=latest", "/api/units"]


def test_lists_of_10_and_100_calibrations_cost_the_same_statements(client, auth, session_factory, counter):
    # A model with limits (noise too, so the verdict looks for a noise analysis) and, per unit, an approved
    # revision superseded by a newer approved one: every branch of the read model is in the lists.
    r = client.put(f"/api/models/{MODEL}/limits", headers=auth("admin"),
                   json={"accel": {"bias_max": 1.0, "scale_error_max": 0.1, "noise_max": 1.0}})
    assert r.status_code == 200, r.text
    counts = {}
    for n in (10, 100):
        serial = f"QC-{uuid.uuid4().hex[:8]}"
        assert client.post("/api/units", json={"serial": serial, "model": MODEL},
                           headers=auth("fixture")).status_code == 201
        first = _calibrate(client, auth, serial, seed=1)
        second = _calibrate(client, auth, serial, seed=2)
        for cal in (first, second):
            assert client.post(f"/api/calibrations/{cal['id']}/approve", headers=auth("supervisor")).status_code == 200
        _copies(session_factory, first["id"], n - 2)
        listed = client.get(f"/api/units/{serial}/calibrations", headers=auth("technician")).json()
        assert len(listed) == n
        assert [c["status"] for c in listed][-2:] == ["approved", "superseded"]
        counts[n] = {path.replace(serial, "{serial}"): _statements(client, auth, counter, path)
                     for path in _lists(serial)}
    print("statements per list:", counts)
    assert counts[10] == counts[100], counts
