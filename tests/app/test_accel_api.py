"""POST /api/units/{serial}/accel-calibrations: results, storage, and every bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
import sqlalchemy as sa

from imulab.core import earth, sim


def faces_body(seed=1, fs=100.0, seconds=2.0, units="m/s^2", model=None, **extra):
    model = model or sim.ImuModel.gx3_25(seed)
    caps = sim.six_face_captures(model, fs=fs, seconds=seconds, rng=np.random.default_rng(seed))
    scale = 1.0 / earth.G0 if units == "g" else 1.0
    body = {"rate_hz": fs, "units": units, "faces": {k: (v * scale).tolist() for k, v in caps.items()}}
    body.update(extra)
    return body, model


def count_rows(session_factory, model):
    with session_factory() as s:
        return s.scalar(sa.select(sa.func.count()).select_from(model))


def stored_counts(session_factory):
    from imulab.app.models import AuditEvent, Calibration, Capture

    return tuple(count_rows(session_factory, m) for m in (Calibration, Capture, AuditEvent))


def post(client, auth, serial, body, role="fixture"):
    return client.post(f"/api/units/{serial}/accel-calibrations", json=body, headers=auth(role))


def test_calibration_recovers_truth_within_stated_sigma(client, auth, unit):
    body, model = faces_body(seed=3)
    r = post(client, auth, unit, body)
    assert r.status_code == 201, r.text
    cal = r.json()
    assert cal["kind"] == "accel" and cal["unit"] == unit and cal["revision"] == 1 and cal["status"] == "draft"
    for key in ("bias", "matrix", "scale", "misalignment"):
        est, sig = np.array(cal[key]), np.array(cal["uncertainty"][key])
        true = np.array(model.accel.truth()[key])
        assert est.shape == true.shape
        # 5 sigma: a single draw of 12 (or 3) roughly normal errors stays inside with p > 0.999.
        assert np.all(np.abs(est - true) <= 5 * sig + 1e-12), (key, est - true, sig)
    assert np.allclose(np.array(cal["matrix"]), np.diag(cal["scale"]) @ np.array(cal["misalignment"]))
    assert all(c["passed"] for c in cal["checks"] if c["severity"] == "error")
    assert cal["conditions"]["gravity_source"] == "standard"


def test_raw_captures_are_stored_with_the_result(client, auth, unit, session_factory):
    from imulab.app.captures.repository import for_calibration, samples

    body, _ = faces_body(seed=4)
    cal = post(client, auth, unit, body).json()
    assert [c["label"] for c in cal["captures"]] == list(earth.FACES)
    with session_factory() as s:
        caps = for_calibration(s, cal["id"])
        for cap in caps:
            got = samples(cap)  # also checks the SHA-256
            assert np.array_equal(got, np.asarray(body["faces"][cap.label]))


def test_list_get_and_export(client, auth, unit):
    body, _ = faces_body(seed=5)
    first = post(client, auth, unit, body).json()
    second = post(client, auth, unit, body).json()
    assert second["revision"] == 2
    listed = client.get(f"/api/units/{unit}/calibrations", headers=auth()).json()
    assert [c["id"] for c in listed] == [second["id"], first["id"]]  # newest first
    got = client.get(f"/api/calibrations/{first['id']}", headers=auth()).json()
    assert got["bias"] == first["bias"]
    r = client.get(f"/api/calibrations/{first['id']}/export", params={"format": "json"}, headers=auth())
    assert r.status_code == 200 and r.headers["content-type"].startswith("application/json")
    doc = r.json()
    assert doc["schema_version"] == 1 and doc["model"]["bias"] == first["bias"]
    corr = np.array(doc["model"]["correction_matrix"])
    assert np.allclose(corr @ np.array(first["matrix"]), np.eye(3))
    assert doc["provenance"]["inputs_sha256"] == first["inputs_sha256"]
    assert client.get(f"/api/calibrations/{first['id']}/export", params={"format": "nope"},
                      headers=auth()).status_code == 422


def test_gravity_from_latitude_and_given(client, auth, unit):
    body, _ = faces_body(seed=6, latitude_deg=45.0, altitude_m=100.0)
    cal = post(client, auth, unit, body).json()
    assert cal["conditions"]["gravity_source"] == "model"
    assert cal["conditions"]["gravity"] == pytest.approx(earth.gravity_vendor(45.0, 100.0))
    body, _ = faces_body(seed=6, gravity=9.81)
    cal = post(client, auth, unit, body).json()
    assert cal["conditions"]["gravity"] == 9.81 and cal["conditions"]["gravity_source"] == "given"


def test_units_g_are_converted_once(client, auth, unit):
    body_si, model = faces_body(seed=7)
    body_g, _ = faces_body(seed=7, units="g")
    a = post(client, auth, unit, body_si).json()
    b = post(client, auth, unit, body_g).json()
    assert np.allclose(a["bias"], b["bias"], atol=1e-9) and np.allclose(a["matrix"], b["matrix"], atol=1e-12)


def _bad(client, auth, unit, session_factory, body, field_part, status=422, raw=None):
    before = stored_counts(session_factory)
    if raw is not None:
        r = client.post(f"/api/units/{unit}/accel-calibrations", content=raw,
                        headers={**auth("fixture"), "Content-Type": "application/json"})
    else:
        r = post(client, auth, unit, body)
    assert r.status_code == status, r.text
    detail = r.json()["detail"]
    text = json.dumps(detail)
    assert field_part in text, (field_part, detail)
    assert stored_counts(session_factory) == before  # nothing stored
    return detail


def test_missing_face(client, auth, unit, session_factory):
    body, _ = faces_body()
    del body["faces"]["-y"]
    d = _bad(client, auth, unit, session_factory, body, "-y")
    assert d[0]["field"] == "faces"


def test_unknown_face(client, auth, unit, session_factory):
    body, _ = faces_body()
    body["faces"]["+w"] = body["faces"].pop("+x")
    _bad(client, auth, unit, session_factory, body, "+w")


def test_duplicate_face(client, auth, unit, session_factory):
    body, _ = faces_body()
    raw = json.dumps(body)
    one = json.dumps({"+x": body["faces"]["+x"]})[1:-1]
    raw = raw.replace('"faces": {', '"faces": {' + one + ", ", 1)
    d = _bad(client, auth, unit, session_factory, None, "twice", raw=raw)
    assert d[0]["field"] == "faces.+x"


def test_too_few_samples(client, auth, unit, session_factory):
    body, _ = faces_body()
    body["faces"]["+z"] = body["faces"]["+z"][:3]
    d = _bad(client, auth, unit, session_factory, body, "faces.+z")
    assert any(ch.isdigit() for ch in d[0]["msg"])  # states the minimum


def test_wrong_shape(client, auth, unit, session_factory):
    body, _ = faces_body()
    body["faces"]["+y"] = [row[:2] for row in body["faces"]["+y"]]
    _bad(client, auth, unit, session_factory, body, "faces.+y")


def test_non_finite(client, auth, unit, session_factory):
    body, _ = faces_body()
    body["faces"]["-x"][5][1] = float("nan")
    raw = json.dumps(body)  # Python writes NaN, as some fixtures' JSON libraries do
    assert "NaN" in raw
    _bad(client, auth, unit, session_factory, None, "faces.-x", raw=raw)


def test_moving_unit(client, auth, unit, session_factory):
    body, _ = faces_body()
    a = np.asarray(body["faces"]["+y"])
    t = np.arange(len(a)) / body["rate_hz"]
    a[:, 0] += 2.0 * np.sin(2 * np.pi * 1.5 * t)  # a hand waving the unit
    body["faces"]["+y"] = a.tolist()
    d = _bad(client, auth, unit, session_factory, body, "faces.+y")
    assert "still" in d[0]["msg"].lower() or "moved" in d[0]["msg"].lower()


def test_label_does_not_match_data(client, auth, unit, session_factory):
    body, _ = faces_body()
    f = body["faces"]
    f["+x"], f["+y"] = f["+y"], f["+x"]
    _bad(client, auth, unit, session_factory, body, "faces.+")


def test_units_implausible(client, auth, unit, session_factory):
    body, _ = faces_body(units="g")
    body["units"] = "m/s^2"  # data in g declared as m/s^2
    d = _bad(client, auth, unit, session_factory, body, "units")
    assert d[0]["field"] == "units"


def test_rate_not_positive(client, auth, unit, session_factory):
    body, _ = faces_body()
    body["rate_hz"] = 0
    _bad(client, auth, unit, session_factory, body, "rate_hz")


def test_body_over_size_limit(client, auth, unit, session_factory):
    # The test app's limit is 2 MiB (conftest); production's is 32 MiB.
    body, _ = faces_body(fs=200.0, seconds=60.0)
    d = _bad(client, auth, unit, session_factory, body, "limit", status=413)
    assert "MiB" in d


def test_unknown_serial(client, auth, session_factory):
    body, _ = faces_body()
    before = stored_counts(session_factory)
    r = post(client, auth, "no-such-unit", body)
    assert r.status_code == 404 and "no-such-unit" in r.json()["detail"]
    assert stored_counts(session_factory) == before


def test_audit_entry_has_input_hash(client, auth, unit):
    body, _ = faces_body(seed=8)
    cal = post(client, auth, unit, body, role="technician").json()
    events = client.get("/api/audit", params={"unit": unit}, headers=auth("supervisor")).json()
    ev = next(e for e in events if e["action"] == "calibration.create.accel")
    assert ev["inputs_sha256"] == cal["inputs_sha256"] and ev["actor"] == "test-technician"


def _large(**extra):
    """A body the compute gate takes (parsed on a worker thread, strict_json.BIG_BODY), as a dict."""
    from imulab.app.strict_json import BIG_BODY

    body, _ = faces_body(seconds=20.0, **extra)
    assert len(json.dumps(body)) >= BIG_BODY
    return body


def _duplicate_face(body):
    one = json.dumps({"+x": body["faces"]["+x"]})[1:-1]
    return json.dumps(body).replace('"faces": {', '"faces": {' + one + ", ", 1), "faces.+x"


def _non_finite(body):
    body["faces"]["-x"][5][1] = float("nan")
    return json.dumps(body), "faces.-x"


def _wrong_shape(body):
    body["faces"]["+y"] = [row[:2] for row in body["faces"]["+y"]]
    return json.dumps(body), "faces.+y"


def _truncated(body):
    return json.dumps(body)[:-7], "body"


@pytest.mark.parametrize("spoil", [_duplicate_face, _non_finite, _wrong_shape, _truncated])
def test_large_bad_bodies_are_refused_naming_the_field(client, auth, unit, session_factory, spoil):
    """The large-body path (the parse off the event loop) answers as the small one: 422, the field, nothing stored."""
    raw, field = spoil(_large())
    d = _bad(client, auth, unit, session_factory, None, field, raw=raw)
    if spoil is _truncated:
        assert d[0]["type"] == "json_invalid" and d[0]["loc"][0] == "body"


def test_large_body_same_key_replays_and_another_body_is_refused(client, auth, unit, session_factory):
    body, key = _large(), "large-body-key-1"
    h = {**auth("fixture"), "Idempotency-Key": key}
    first = client.post(f"/api/units/{unit}/accel-calibrations", json=body, headers=h)
    assert first.status_code == 201, first.text
    counts = stored_counts(session_factory)
    again = client.post(f"/api/units/{unit}/accel-calibrations", json=body, headers=h)
    assert again.status_code == 201 and again.json() == first.json()
    assert again.headers.get("Idempotent-Replayed") == "true"
    body["faces"]["+z"][0][0] += 1e-6
    other = client.post(f"/api/units/{unit}/accel-calibrations", json=body, headers=h)
    assert other.status_code == 422 and other.json()["detail"][0]["field"] == "Idempotency-Key"
    assert stored_counts(session_factory) == counts
